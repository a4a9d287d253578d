"""Benchmark: meshing finger sizes, this tree's frustum meshing against the plain-loop form.

Usage: python scripts/bench/bench_mesh.py [--sizes 100] [--rounds 7]

The plain form, kept here, is the construction as first written: the faces appended one segment
at a time, the watertight check and the volume check on every mesh, and the mass properties
integrated again on a copy of the mesh set to the density. This tree's form
(finger_rl.model.frustum) builds the faces once per segment count with numpy, checks them
watertight once, and reuses the volume check's integration. Two levels are timed, each over
`sizes` scales in [0.9, 1.25]:
  - mesh + mass properties: the three phalanges' meshes and trimesh mass properties;
  - chain parameters: lagrange.ChainParameters.of at each scale (what chain.chain_parameters
    caches for the generalist), with the plain form patched into finger_rl.model.frustum for
    the reference.
Both forms' outputs are compared bit for bit first. The figure is the best of `rounds`
interleaved rounds in this process's CPU time, and the ratio plain / this tree.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time

import numpy as np
import trimesh

from finger_rl.model import finger as fg
from finger_rl.model import frustum
from finger_rl.sim import lagrange as lg


def plain_mesh(length, a0, b0, a1, b1, segments=frustum.MESH_SEGMENTS):
    n = int(segments)
    vertices = frustum.frustum_vertices(length, a0, b0, a1, b1, n)  # the same in both forms
    c0, c1 = 2 * n, 2 * n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces.append([i, j, n + j])
        faces.append([i, n + j, n + i])
        faces.append([c0, j, i])
        faces.append([c1, n + i, n + j])
    mesh = trimesh.Trimesh(vertices=vertices, faces=np.array(faces), process=False)
    if not mesh.is_watertight or mesh.volume <= 0:
        raise RuntimeError("frustum mesh is not a closed, outward-facing solid")
    return mesh


def plain_mass_properties(mesh, density):
    mesh = mesh.copy()
    mesh.density = density
    return frustum.MassProperties(
        mass=float(mesh.mass),
        com=np.array(mesh.center_mass, dtype=float),
        inertia=np.array(mesh.moment_inertia, dtype=float),
    )


@contextlib.contextmanager
def plain_form():
    """finger_rl.model.frustum with the plain form in place of this tree's."""
    saved = frustum.frustum_mesh, frustum.mesh_mass_properties
    frustum.frustum_mesh, frustum.mesh_mass_properties = plain_mesh, plain_mass_properties
    try:
        yield
    finally:
        frustum.frustum_mesh, frustum.mesh_mass_properties = saved


def meshed(fingers, mesh_fn, props_fn):
    out = []
    for f in fingers:
        for p in f.scaled_phalanges:
            mesh = mesh_fn(*p.dimensions)
            out.append((mesh, props_fn(mesh, f.density)))
    return out


def chains(fingers, plain: bool):
    with plain_form() if plain else contextlib.nullcontext():
        return [lg.ChainParameters.of(f) for f in fingers]


def same_bits(x, y) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def check(fingers) -> int:
    """Fields of both forms compared bit for bit; exits on any difference."""
    compared = 0
    new = meshed(fingers, frustum.frustum_mesh, frustum.mesh_mass_properties)
    old = meshed(fingers, plain_mesh, plain_mass_properties)
    for (m_new, p_new), (m_old, p_old) in zip(new, old, strict=True):
        pairs = [
            (m_new.vertices, m_old.vertices),
            (m_new.faces, m_old.faces),
            (p_new.mass, p_old.mass),
            (p_new.com, p_old.com),
            (p_new.inertia, p_old.inertia),
        ]
        for a, b in pairs:
            compared += 1
            if not same_bits(a, b):
                raise SystemExit("the two forms differ")
    for c_new, c_old in zip(chains(fingers, False), chains(fingers, True), strict=True):
        for a, b in zip(
            (c_new.l, c_new.lc, c_new.m, c_new.inertia),
            (c_old.l, c_old.lc, c_old.m, c_old.inertia),
            strict=True,
        ):
            compared += 1
            if not same_bits(a, b):
                raise SystemExit("the two forms' chain parameters differ")
    return compared


def cpu_ms(fn) -> float:
    start = time.process_time()
    fn()
    return (time.process_time() - start) * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    fingers = [fg.PAPER_FINGER.at_scale(float(s)) for s in np.linspace(0.9, 1.25, args.sizes)]
    checks = [fg.PAPER_FINGER.at_scale(float(s)) for s in np.linspace(0.9, 1.25, 200)]
    checks += [fg.PAPER_FINGER.at_scale(s) for s in (0.5, 2.0)]
    compared = check(checks)  # also builds this tree's face cache before the timing
    forms = {
        ("mesh + mass properties", "this tree"): lambda: meshed(
            fingers, frustum.frustum_mesh, frustum.mesh_mass_properties
        ),
        ("mesh + mass properties", "plain"): lambda: meshed(fingers, plain_mesh, plain_mass_properties),
        ("chain parameters", "this tree"): lambda: chains(fingers, False),
        ("chain parameters", "plain"): lambda: chains(fingers, True),
    }
    best = dict.fromkeys(forms, float("inf"))
    for _ in range(args.rounds):
        for key, fn in forms.items():
            best[key] = min(best[key], cpu_ms(fn))
    print(
        f"{len(checks)} scales x 3 phalanges: {compared} arrays of the two forms compared, all bitwise equal"
    )
    print(f"{args.sizes} finger sizes (3 meshes each), best of {args.rounds} interleaved rounds, CPU time")
    print(f"{'level':24s} {'this tree ms/size':>18s} {'plain ms/size':>14s} {'plain / this':>13s}")
    for level in ("mesh + mass properties", "chain parameters"):
        new, old = best[(level, "this tree")] / args.sizes, best[(level, "plain")] / args.sizes
        print(f"{level:24s} {new:18.3f} {old:14.3f} {old / new:13.2f}")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
