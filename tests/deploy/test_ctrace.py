"""The C tracer (finger_rl.deploy.ctrace): the chain's equations run on it give C that computes
what the Python forms do, each repeated expression written once, its FLOPs and cosf counted."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

from finger_rl.deploy import cbuild, residual
from finger_rl.deploy.ctrace import CTrace
from finger_rl.sim import equations as eq
from finger_rl.sim.chain import ChainBatch


def test_a_repeated_expression_is_written_once_and_counted_once():
    t = CTrace()
    x, y = t.symbol("x"), t.symbol("y")
    a, b = x * y + 2.0, x * y + 2.0
    c = -(t.sin(a) - t.cos(b))
    assert a.text == b.text
    assert t.lines == [
        "const float t0 = x * y;",
        "const float t1 = t0 + 2.0f;",
        "const float t2 = t1 - BASE_HALF_PI;",
        "const float t3 = cosf(t2);",
        "const float t4 = cosf(t1);",
        "const float t5 = t3 - t4;",
        "const float t6 = -t5;",
    ]
    assert (t.flops, t.cosf, c.text) == (5, 2, "t6")


def test_nominal_chain_in_c_is_the_numpy_chain(tmp_path, rng):
    """nominal_chain, compiled, against ChainBatch (float64) at random sizes and states."""
    cc = cbuild.find_compiler()
    if cc is None:
        pytest.skip("no C compiler")
    p = residual.base_parameters("computed-torque")
    main = """
#include <stdio.h>
int main(void)
{
    float s, q[3], v[3], m[6], bias[3];
    int j;
    while (scanf("%f %f %f %f %f %f %f", &s, q, q + 1, q + 2, v, v + 1, v + 2) == 7) {
        nominal_chain(s, q, v, m, bias);
        for (j = 0; j < 6; ++j) printf("%.9g ", m[j]);
        printf("%.9g %.9g %.9g\\n", bias[0], bias[1], bias[2]);
    }
    return 0;
}
"""
    src = tmp_path / "chain.c"
    src.write_text("#include <math.h>\n" + residual.c_chain_constants(p) + residual.c_chain() + main)
    exe = tmp_path / "chain"
    subprocess.run([*cc, "-std=c99", "-O2", "-Wall", str(src), "-o", str(exe), "-lm"], check=True)
    n = 200
    s = rng.choice([0.9, 1.0, 1.125, 1.25], n)  # a few sizes (each is meshed once), exact in float32
    q, v = rng.uniform(-math.pi, math.pi, (n, 3)), rng.uniform(-20.0, 20.0, (n, 3))
    rows = np.column_stack([s, q, v]).astype(np.float32).astype(float)
    text = "\n".join(" ".join(f"{x:.9g}" for x in row) for row in rows)
    out = np.loadtxt(
        subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True).stdout.splitlines()
    )
    s, q, v = rows[:, 0], rows[:, 1:4], rows[:, 4:7]
    chain = ChainBatch(s)
    m = chain.mass_matrix(q)
    want = np.column_stack([m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 1, 1], m[:, 1, 2], m[:, 2, 2]])
    bias = np.stack(eq.bias_entries(chain.constants, q.T, v.T, np), 1)
    np.testing.assert_allclose(out[:, :6], want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
    np.testing.assert_allclose(out[:, 6:], bias, rtol=1e-4, atol=1e-6 * np.abs(bias).max())
