"""`finger-rl export RUN|CKPT|--pretrained --format c --out DIR`: the policy as C99.

    finger-rl export --pretrained --format c --out policy_c            # float32 weights
    finger-rl export --pretrained --format c --c-weights int8 --out policy_c8

writes DIR/finger_policy.h and DIR/finger_policy.c (csource.py says what they hold). Before
anything is written the export is checked against the torch actor on CHECK_OBSERVATIONS
observations (network.check_observations): the numpy forward pass of the very arrays written,
and, when a C compiler is found (cbuild.find_compiler), the compiled C itself through a text
harness. float32 must agree to TOLERANCE_NM; the int8 variant's measured error is stated in
the header, rounded up to two digits (the bound the tests hold it to). Both files are then
written atomically and together (io.atomic_write_texts: both to temporaries, then renamed back to
back), so a failure while writing either leaves the old pair (only the second rename failing
after the first could part them).
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import finger_rl
from finger_rl.agents.hardware_policy import DEFAULT_BASE, PREDICTED_BASE, HardwarePolicy
from finger_rl.deploy import cbuild, ccontroller, csource, cstep, hwcpredicted, hwcsource, hwcstep
from finger_rl.deploy import network as nw
from finger_rl.errors import ExportError
from finger_rl.io import atomic_write_texts, check_writable_dir
from finger_rl.learn.policy import load_policy
from finger_rl.tasks.env_checks import TORQUE_SCALE

# light imports only at module level: the CLI builds its parser from add_arguments below

WEIGHTS = ("float32", "int8")
# the hardware policy bases with a C step, and the module that writes it
HARDWARE_C = {DEFAULT_BASE: hwcsource, PREDICTED_BASE: hwcpredicted}
TOLERANCE_NM = 1e-5  # float32 C against torch
CHECK_OBSERVATIONS = 1000
INT8_BOUND_LABEL = "int8 error bound"


@dataclass
class CExportResult:
    header: Path
    source: Path
    network: object  # network.ActorNetwork
    max_abs_diff_nm: float  # C (or, without a compiler, its numpy twin) against torch
    checked_by: str  # "compiled C" or "numpy (no C compiler)"
    error_bound_nm: float | None  # the int8 variant's stated bound

    def summary(self) -> str:
        n = self.network
        bound = (
            f"; stated {INT8_BOUND_LABEL} {self.error_bound_nm:.2g} N m"
            if self.error_bound_nm is not None
            else ""
        )
        return (
            f"wrote {self.header} and {self.source} ({n.weights} "
            f"weights, {n.weight_bytes() / 1024:.1f} KiB const data, "
            f"obs dim {n.obs_dim}, {n.macs()} MACs/call, Cortex-M7 @ "
            f"600 MHz ~{csource.m7_time_us(n):.0f} us/call by count): "
            f"max |C - torch policy x 0.1| = {self.max_abs_diff_nm:.2e} "
            f"N m on {CHECK_OBSERVATIONS} observations "
            f"({self.checked_by}){bound}"
        )


def round_up(x: float, digits: int = 2) -> float:
    """x rounded up to `digits` significant digits (a bound that the measured value respects)."""
    if x <= 0:
        return 0.0
    e = math.floor(math.log10(x)) - digits + 1
    return math.ceil(x / 10.0**e) * 10.0**e


def export_c(
    source, out_dir, weights: str = "float32", compile_check: bool = True, policy=None
) -> CExportResult:
    """Export the policy of `source` ('pretrained', a run directory or a .pt file) as C to
    out_dir. ExportError if the C disagrees with torch (float32: by more than TOLERANCE_NM).
    compile_check=False skips compiling the check harness (for callers that compile it themselves).
    policy: the already loaded policy of `source` (finger_rl.load_policy), not loaded again.
    A generalist's export holds its whole per-step controller too (ccontroller.py); the compiled
    check then also runs it against the Python policy over cstep.CHECK_STEPS steps."""

    if weights not in WEIGHTS:
        raise ExportError(f"unknown --c-weights {weights!r}; use one of {', '.join(WEIGHTS)}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ExportError(f"--out {out_dir} is a file; the C export writes a folder")
    check_writable_dir(out_dir)
    policy = load_policy(source) if policy is None else policy
    if isinstance(policy, HardwarePolicy):  # its whole step, history and lag state (HARDWARE_C)
        if weights != "float32":
            raise ExportError("a hardware policy's C export has float32 weights only; drop --c-weights int8")
        return export_hardware_c(policy, out_dir, compile_check)
    names = nw.input_names(policy)
    net = nw.read_actor(policy.actor, TORQUE_SCALE, names)
    if names is not None:  # a generalist: its controller, the network input built in C
        net = dataclasses.replace(net, controller=ccontroller.parameters(policy))
    if weights == "int8":
        net = nw.quantise_int8(net)
    provenance = {
        "source": policy.source,
        "algo": policy.config.get("algo", "ddpg"),
        "config": policy.config.get("name"),
        "finger_rl_version": finger_rl.__version__,
    }
    obs = nw.check_observations(net, CHECK_OBSERVATIONS)
    reference = nw.torch_torque(policy.actor, obs, TORQUE_SCALE)
    twin = np.abs(nw.torque(net, obs) - reference).max()
    if weights == "float32" and not twin <= TOLERANCE_NM:
        raise ExportError(
            "the C export's arrays disagree with the torch actor "
            f"by {twin:.3g} N m (> {TOLERANCE_NM:g}); nothing written"
        )
    source_text = csource.source_text(net)
    controller_diff = None
    diff, checked_by = (
        float(twin),
        "numpy forward pass of the written arrays ("
        + ("no C compiler found)" if compile_check else "compile check skipped)"),
    )
    if compile_check and cbuild.find_compiler() is not None:
        with tempfile.TemporaryDirectory(prefix="finger-rl-cexport-") as tmp:
            tmp = Path(tmp)
            (tmp / csource.SOURCE).write_text(source_text)
            (tmp / csource.HEADER).write_text(csource.header_text(net, provenance, "(pending)"))
            got = cbuild.run_harness(cbuild.build_harness(tmp), obs)
            if net.controller is not None and weights == "float32":  # raises ExportError beyond its tolerance
                controller_diff = cstep.check(cstep.CController(cbuild.build_shared(tmp, tmp)), policy)
        diff, checked_by = float(np.abs(got - reference).max()), "compiled C (cc -O2), text harness"
        if weights == "float32" and not diff <= TOLERANCE_NM:
            raise ExportError(
                "the compiled C disagrees with the torch actor by "
                f"{diff:.3g} N m (> {TOLERANCE_NM:g}); nothing written"
            )
    bound = round_up(diff) if weights == "int8" else None
    reference_name = "torch actor" if net.base is None else "torch policy (actor + base)"
    checked = (
        f"max |torque - {reference_name} x {TORQUE_SCALE:g}| = "
        f"{diff:.3g} N m over {CHECK_OBSERVATIONS} observations\n"
        f" *   (finger_rl.deploy.network.check_observations, seed 0), by {checked_by}"
    )
    if controller_diff is not None:
        checked += (
            ";\n *   finger_controller_step against the Python "
            "policy (each step from its state, same float32 readings,"
            f"\n *   {cstep.CHECK_STEPS} steps of a swing stream at size 1; "
            f"finger_rl.deploy.cstep.check): max {controller_diff:.3g} N m"
        )
    if bound is not None:
        checked += (
            f";\n *   {INT8_BOUND_LABEL}: {bound:.2g} N m on those "
            f"observations ({100 * bound / TORQUE_SCALE:.2g} % of the"
            f" {TORQUE_SCALE:g} N m range;\n *   measured, not a worst-case guarantee)"
        )
    header, src = atomic_write_texts(
        {
            out_dir / csource.HEADER: csource.header_text(net, provenance, checked),
            out_dir / csource.SOURCE: source_text,
        }
    )
    return CExportResult(header, src, net, diff, checked_by, bound)


@dataclass
class HardwareCExportResult:
    header: Path
    source: Path
    max_abs_diff_nm: float | None  # the compiled step against the Python policy (None: not compiled)
    checked_by: str

    def summary(self) -> str:
        diff = "not measured" if self.max_abs_diff_nm is None else f"{self.max_abs_diff_nm:.2e} N m"
        return (
            f"wrote {self.header} and {self.source} (the hardware policy's whole step: "
            f"finger_hardware_reset/step, told scale, delay and lag): max |C - Python policy| = "
            f"{diff} ({self.checked_by})"
        )


def has_hardware_c(policy) -> bool:
    """Whether a HardwarePolicy has a C step: on the default base and on computed-torque-predicted."""
    return policy.base in HARDWARE_C


def hardware_c(policy):
    """The module that writes a HardwarePolicy's C (HARDWARE_C: its source_text and header_text),
    or a one-line ExportError for a base without a C step."""
    if not has_hardware_c(policy):
        raise ExportError(
            f"a hardware policy on the {policy.base!r} base has no C export (only the bases "
            f"{' and '.join(HARDWARE_C)}); serve it with --backend torch"
        )
    return HARDWARE_C[policy.base]


def export_hardware_c(policy, out_dir, compile_check: bool = True) -> HardwareCExportResult:
    """A HardwarePolicy's C (hwcsource.py, or hwcpredicted.py for base computed-torque-predicted)
    to out_dir, checked first, when a compiler is found, against the Python policy over
    hwcstep.CHECK_STEPS steps with delay and lag on, each C step from the policy's state and the C
    on its own state (hwcstep.check, whose text the header states; ExportError beyond its tolerance
    or where fewer steps could be compared, nothing written). The other bases have no C step (ExportError)."""
    writer = hardware_c(policy)
    out_dir = Path(out_dir)
    check_writable_dir(out_dir)
    provenance = {"source": policy.source, "finger_rl_version": finger_rl.__version__}
    source_text = writer.source_text(policy)
    diff, checked_by = None, "no C compiler found: not compiled" if compile_check else "compile check skipped"
    told = hwcstep.CHECK_TOLD
    if compile_check and cbuild.find_compiler() is not None:
        with tempfile.TemporaryDirectory(prefix="finger-rl-cexport-") as tmp:
            tmp = Path(tmp)
            (tmp / hwcsource.SOURCE).write_text(source_text)
            (tmp / hwcsource.HEADER).write_text(writer.header_text(policy, provenance, "(pending)"))
            controller = hwcstep.CHardware(cbuild.build_shared(tmp, tmp), policy.base)
            checked = hwcstep.check(controller, policy, told)
        diff = checked.max_abs_diff_nm
        checked_by = f"compiled C (cc -O2) against the Python policy over {checked.text()}; hwcstep.check"
    checked = checked_by if diff is None else f"max |torque - Python policy| = {diff:.3g} N m by {checked_by}"
    checked = "\n *   ".join(textwrap.wrap(checked, 100))
    header_text = writer.header_text(policy, provenance, checked)
    header, src = atomic_write_texts(
        {out_dir / hwcsource.HEADER: header_text, out_dir / hwcsource.SOURCE: source_text}
    )
    return HardwareCExportResult(header, src, diff, checked_by)


def add_arguments(parser):
    """The C export's own options, added to `finger-rl export`'s parser."""
    parser.add_argument(
        "--c-weights",
        choices=WEIGHTS,
        default="float32",
        help="with --format c: float32 (default; agrees with torch to "
        "1e-5 N m) or int8 (4x smaller, error stated in the header)",
    )


def run(source, args) -> int:
    """`finger-rl export --format c`: args.out is the folder."""
    print(export_c(source, args.out, args.c_weights).summary())
    return 0
