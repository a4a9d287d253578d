"""Benchmark of policy inference: microseconds per action for one observation on one CPU thread.

Usage: python scripts/bench/bench_policy.py [RUN_DIR|CHECKPOINT|pretrained] [--calls N] [--repeats R]

Without a source it times a freshly initialised actor of the `fast` config: latency does not
depend on the weights, only on the network's shape. Each backend gets the same (1, 8) float32
observation and returns the (1, 3) joint torque in N m:
  - eager torch: finger_rl.deploy.export.TorquePolicy (the actor x 0.1) under torch.inference_mode, and
    FoldedTorquePolicy, the same function with the normalisation folded in (what is exported);
  - the Policy API: finger_rl.load_policy(...)(obs), numpy in and out (action, not torque);
  - TorchScript: the `finger-rl export --format torchscript` file, torch.jit.load;
  - ONNX: the `--format onnx` file in onnxruntime, intra_op_num_threads = inter_op_num_threads = 1,
    through session.run() and through an IOBinding whose buffers are bound once per call site.
torch runs with torch.set_num_threads(1). Each figure is the median over R repeats of N calls
after a warm-up; target: <= 20 us per action.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from finger_rl.deploy import export as ex
from finger_rl.deploy.export_formats import (
    INPUT_NAME,
    OUTPUT_NAME,
    check_observations,
    load_exported,
    onnx_bytes,
    onnx_session,
)
from finger_rl.errors import ExportError
from finger_rl.learn.policy import load_policy

TARGET_US = 20.0
BOUND, UNFOLDED = "ONNX Runtime IOBinding", "ONNX IOBinding, unfolded (reference)"


def cpu_times():
    """(steal, total) jiffies of all CPUs from /proc/stat, or None off Linux. Steal is time the
    hypervisor gave this VM's CPUs to others: it inflates every figure below."""
    try:
        fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    return fields[7] if len(fields) > 7 else 0, sum(fields[:8])


def time_calls(fn, obs, calls, repeats, warmup=2000):
    for _ in range(warmup):
        fn(obs)
    per_call = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn(obs)
        per_call.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(per_call), min(per_call)


def bound_session(session, obs):
    """A callable running `session` through an IOBinding whose buffers are bound once, as a
    control loop would: copy the observation in, run, read the torque out."""
    binding = session.io_binding()
    inp, out = np.zeros(obs.shape, np.float32), np.zeros((1, 3), np.float32)
    binding.bind_input(INPUT_NAME, "cpu", 0, np.float32, inp.shape, inp.ctypes.data)
    binding.bind_output(OUTPUT_NAME, "cpu", 0, np.float32, out.shape, out.ctypes.data)

    def run(x):
        np.copyto(inp, x)
        session.run_with_iobinding(binding)
        return out

    return run


def fresh_policy_file(folder: Path) -> Path:
    from finger_rl.agents import make_actor
    from finger_rl.learn.config import load_config

    torch.manual_seed(0)
    config = load_config("fast")
    path = folder / "fresh-policy.pt"
    torch.save(
        {
            "format": "finger_rl/policy-v1",
            "actor": make_actor(config).state_dict(),
            "config": config.to_dict(),
        },
        path,
    )
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "source",
        nargs="?",
        default=None,
        help="a run directory, checkpoint, policy file or 'pretrained' (default: a fresh fast-config actor)",
    )
    parser.add_argument("--calls", type=int, default=20_000, help="calls per repeat")
    parser.add_argument("--repeats", type=int, default=7, help="repeats; the median is reported")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        source = args.source or fresh_policy_file(tmp)
        policy = load_policy(source)
        with_scale = bool(getattr(policy, "observe_scale", False))
        # one observation, (1, 8) float32 ((1, 9) with the scale)
        obs = check_observations(8, with_scale=with_scale)[3:4]
        module = ex.TorquePolicy(policy.actor).eval()
        folded = ex.FoldedTorquePolicy(policy.actor).eval()

        def eager(m):
            def run(x):
                with torch.inference_mode():
                    return m(torch.from_numpy(x))

            return run

        rows = [
            ("eager torch (TorquePolicy)", eager(module)),
            ("eager torch (FoldedTorquePolicy)", eager(folded)),
            ("Policy API (numpy, eager)", lambda x: policy(x[0, :8])),
        ]
        ts = ex.export_policy(source, "torchscript", tmp / "policy.pt")
        rows.append(("TorchScript (trace, frozen)", load_exported(ts.path)))
        onnx_note = None
        try:
            onnx_path = ex.export_policy(source, "onnx", tmp / "policy.onnx")
            rows.append(
                (f"ONNX Runtime run() ({onnx_path.exporter})", load_exported(onnx_path.path, threads=1))
            )
            rows.append((BOUND, bound_session(onnx_session(onnx_path.path, threads=1), obs)))
            # the same network exported without folding (TorquePolicy as written): the reference
            # the folded export is measured against, in this process
            with torch.no_grad():
                unfolded = onnx_bytes(module, torch.from_numpy(obs), {}, onnx_path.exporter)
            rows.append((UNFOLDED, bound_session(onnx_session(unfolded, threads=1), obs)))
        except ExportError as exc:
            onnx_note = str(exc)

        print(
            f"policy: {policy.source}  |  torch {torch.__version__}, {torch.get_num_threads()} thread, "
            f"python {platform.python_version()}, {platform.machine()}"
        )
        print(
            f"one {tuple(obs.shape)} float32 observation per call; median "
            f"of {args.repeats} x {args.calls} calls; target {TARGET_US:g} us"
        )
        print(f"{'backend':<34} {'us/action':>10} {'best':>8} {'/ target':>9}")
        before = cpu_times()
        medians = {}
        for name, fn in rows:
            median, best = time_calls(fn, obs, args.calls, args.repeats)
            medians[name] = median
            print(f"{name:<34} {median:10.2f} {best:8.2f} {median / TARGET_US:8.2f}x")
        after = cpu_times()
        if before and after and after[1] > before[1]:
            print(
                "CPU steal during the runs: "
                f"{100 * (after[0] - before[0]) / (after[1] - before[1]):.1f} "
                "% (time the hypervisor took; 0 on a dedicated machine)"
            )
        if UNFOLDED in medians:
            print(
                f"folded / unfolded ONNX (IOBinding): {medians[BOUND] / medians[UNFOLDED]:.2f} "
                "(below 1: the folded export is faster)"
            )
        if onnx_note:
            print(f"ONNX Runtime: skipped ({onnx_note})")
        reference = ex.TorquePolicy(policy.actor)(torch.from_numpy(obs)).detach().numpy()
        for name, fn in rows:
            if name.startswith(("eager", "Policy API")):  # the reference itself, or an action, not a torque
                continue
            print(f"{name}: max |torque - eager| = {np.abs(np.asarray(fn(obs)) - reference).max():.2e} N m")
    return 0


if __name__ == "__main__":
    import record  # scripts/bench/record.py: writes results/bench/NAME.txt

    with record.recorded(__file__):
        sys.exit(main())
