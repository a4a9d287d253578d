"""`finger-rl serve`: the policy, or the computed-torque reference, in a real-time 1 kHz loop
driving the simulated finger, with the selector streamed over UDP by an sEMG decoder.

    finger-rl serve --pretrained --udp-port 12346 --seconds 60 --log serve.csv
    finger-rl serve --controller computed-torque --udp-port 12346 --log serve.csv   # until Ctrl-C

Each 1 ms step: read the pending datagrams, at most selector_link.MAX_PER_POLL of them (LibEMG's
OnlineEMGRegressor format or "w_s,w_l"; bad ones counted and ignored, the newest good one used),
compute the torque from the finger's state and
the selector in force, integrate the simulated finger one control step (finger_rl.sim.dynamics,
rk4-2), log the row (servelog), then sleep until ~SPIN_NS before the next deadline and
busy-wait the rest (time.perf_counter_ns). The deadlines are absolute (start + k ms), so
lateness does not accumulate; a step whose work ends after the next deadline is a missed
deadline. The garbage collector is off during the loop. The policy runs on the fastest path
that builds (backends.py: the C export through ctypes, else ONNX Runtime, else torch); a
generalist on the C path runs its whole step in C, its network input built there too
(torque_sources.CStepControl).

The selector's meaning over time (a design choice; the paper's episode is one 1 s motion):
- the motion is the paper's 1 s path, repeated: a cycle starts with the finger at rest and
  follows the path of the selector in force; after 1000 steps (or if a joint leaves its range,
  counted as a range exit) the simulated finger is put back at rest and the next cycle starts;
- a new selector takes effect at the next step, mid-cycle (the policy observes it; the target
  in the log is that selector's waypoint at the cycle's time);
- before the first good datagram, the selector is --selector (default sinusoidal), counted as
  received at start.

Safe hold: when no good datagram has arrived for --timeout-ms (default 250 ms), the loop
holds the current posture, 1 mrad inside the joint ranges (torque_sources.SafeHold), by computed torque:
tau = C(q, v) v + g(q) + D(q) (kp (q_hold - q) - kd v), omega_n = 150 rad/s, clipped to
+-0.1 N m per joint (and g(q_hold) if that were ever not finite; zero if that were not either).
The cycle's clock pauses; the next good datagram resumes the motion from where it paused. The
same hold replaces any torque that is not finite, so the loop never applies or logs a NaN.

Scheduling: the loop asks for SCHED_FIFO (--no-realtime: not) and 1 ns timer slack, and
runs each code path once before the clock starts (warm_up). On a shared machine CFS wakes a
sleeping task late by up to a time slice; scripts/bench/bench_serve.py measures both ways.

--seconds is at most MAX_SECONDS (one day): the loop keeps 24 bytes of timing per step in memory
for its summary (2 GB for a day; allocated PREALLOC_STEPS at a time), and its log grows by about
0.2 kB per step. A larger value is a usage error before anything is written. Without --seconds
the loop runs until a signal or for MAX_SECONDS, whichever comes first ("stopped_by":
"MAX_SECONDS" in the summary), so that its memory stays bounded.

SIGINT and SIGTERM end the loop at the end of the current step; the log is flushed, fsynced
and renamed into place, a summary printed and written to FILE.summary.json, and the command
exits 0. A live status line goes to stderr.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import signal
import sys
import tempfile
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from finger_rl.agents.hardware_policy import HardwarePolicy
from finger_rl.deploy import backends, servelog
from finger_rl.deploy.selector_link import FUTURE_TOLERANCE_S, SelectorReceiver
from finger_rl.deploy.torque_sources import (
    PolicyControl,
    ReferenceControl,
    SafeHold,
    generalist_control,
    hardware_control,
)
from finger_rl.errors import ConfigError
from finger_rl.io import atomic_write_text
from finger_rl.learn import arg_types
from finger_rl.learn.policy import load_policy
from finger_rl.model import finger as fg
from finger_rl.sim import dynamics as dy
from finger_rl.sim.actuator import lag_gain
from finger_rl.sim.variations import LAG_MAX_MS, OBSERVATION_DELAY_MAX
from finger_rl.tasks import trajectory as tr
from finger_rl.tasks.env_checks import TORQUE_SCALE
from finger_rl.tasks.reward import in_range_1

PERIOD_NS = 1_000_000  # 1 kHz
SPIN_NS = 200_000  # busy-wait the last 0.2 ms before each deadline
REANCHOR_PERIODS = 20  # further behind than this, the schedule restarts from now (counted)
TIMEOUT_S = 0.25
STATUS_EVERY_NS = 500_000_000
RT_PRIORITY = 10
MAX_SECONDS = 86_400.0
PREALLOC_STEPS = 600_000  # 10 min of step timings, grown by doubling (a few ms, once per doubling)


@dataclass
class ServeOptions:
    seconds: float | None
    scale: float = 1.0
    selector: tuple = (1.0, 0.0)
    timeout_s: float = TIMEOUT_S
    status: bool = True
    spin_ns: int = SPIN_NS
    observation_delay: int = 0  # steps: the simulated encoder's lateness
    action_lag: float = 0.0  # ms: the simulated actuator's first-order lag


class ServeLoop:
    """The 1 kHz loop; run() returns the summary dict."""

    def __init__(self, control, receiver, log, options: ServeOptions):
        self.control, self.receiver, self.log, self.opt = control, receiver, log, options
        self.dynamics = dy.FingerDynamics(fg.PAPER_FINGER.at_scale(options.scale))
        self.hold = SafeHold(self.dynamics, TORQUE_SCALE)
        self.limit = TORQUE_SCALE
        self.stop_reason = None
        self.timed = bool(options.seconds)
        self.total = int(round((options.seconds if self.timed else MAX_SECONDS) * 1000))
        capacity = min(self.total + 1, PREALLOC_STEPS)
        self.periods_ns = np.zeros(capacity, np.int64)
        self.work_ns = np.zeros(capacity, np.int64)  # from the step's start to its log row
        self.late_ns = np.zeros(capacity, np.int64)  # the step's start after its deadline (wake-up lateness)
        self.latencies_us = []
        self.missed = self.reanchors = self.range_exits = self.holds = self.nonfinite = 0
        self.lag_gain = lag_gain(options.action_lag)

    def _signal(self, signum, _frame):
        self.stop_reason = signal.Signals(signum).name

    def warm_up(self, steps: int = 50):
        """Run each path of a step once off the clock (first calls allocate and import lazily)."""
        q, v = fg.REST.copy(), np.zeros(3)
        for k in range(steps):
            tau = self.control.torque(q, v, tuple(self.opt.selector), (k + 0.5) * tr.CONTROL_DT)
            self.hold.engage(q)
            self.hold.torque(q, v)
            q, v = self.dynamics.step(q, v, np.clip(tau, -self.limit, self.limit))
            fg.fingertip(q, self.dynamics.lengths)
        tr.desired_fingertip(self.opt.selector, 0.04, self.dynamics.lengths)
        self.control.select(tuple(self.opt.selector))

    def run(self) -> dict:
        handlers = {s: signal.signal(s, self._signal) for s in (signal.SIGINT, signal.SIGTERM)}
        self.warm_up()
        gc.collect()
        gc.disable()
        try:
            steps = self._loop()
        finally:
            gc.enable()
            for s, h in handlers.items():
                signal.signal(s, h)
            if self.opt.status:
                sys.stderr.write("\n")
        return self._summary(steps)

    def _loop(self) -> int:
        dyn, control, hold, log, rx = self.dynamics, self.control, self.hold, self.log, self.receiver
        lengths, dt, limit = dyn.lengths, tr.CONTROL_DT, self.limit
        weights = tuple(float(w) for w in self.opt.selector)
        control.select(weights)
        q, v = fg.REST.copy(), np.zeros(3)
        # the finger's encoder: the state d steps ago (the start before the cycle); its actuator's lag state
        delay, gain = self.opt.observation_delay, self.lag_gain
        seen = deque([(q, v)] * (delay + 1), maxlen=delay + 1)
        applied = np.zeros(3)
        control_mode = "policy" if isinstance(control, PolicyControl) else "computed-torque"
        k_cycle, cycle, mode = 0, 0, control_mode
        timeout_ns, spin_ns = int(self.opt.timeout_s * 1e9), self.opt.spin_ns
        total = self.total
        start = time.perf_counter_ns()
        deadline, last_good, prev_tick, next_status = start, start, start, start + STATUS_EVERY_NS
        step, target_key, target = 0, None, None
        while self.stop_reason is None and step < total:
            _wait_until(deadline, spin_ns)
            tick = time.perf_counter_ns()
            got = rx.poll()
            latency = ""
            if got is not None:
                (new, arrival_ns), last_good = got, tick
                if new != weights:
                    weights = new
                    control.select(weights)
                if mode == "hold":
                    mode = control_mode
            elif mode != "hold" and tick - last_good > timeout_ns:
                mode = "hold"
                hold.engage(q)
                self.holds += 1
            if mode == "hold":
                tau = hold.torque(q, v)
            else:
                k_cycle += 1
                tau = control.torque(*seen[0], weights, (k_cycle - 0.5) * dt)
                if not np.all(np.isfinite(tau)):
                    self.nonfinite += 1
                    hold.engage(q)
                    tau = hold.torque(q, v)
                tau = np.clip(tau, -limit, limit)
            if got is not None:
                latency = f"{(time.time_ns() - arrival_ns) / 1e3:.1f}"
                self.latencies_us.append(float(latency))
            applied = applied + gain * (tau - applied) if gain < 1.0 else tau
            q, v = dyn.step(q, v, applied)
            seen.append((q, v))
            tip = fg.fingertip(q, lengths)
            # the waypoint's instant in ms (one control step is 1 ms): 40 ceil(k / 40), in integers
            waypoint = (weights, tr.WAYPOINT_PERIOD_STEPS * -(-max(k_cycle, 1) // tr.WAYPOINT_PERIOD_STEPS))
            if (
                waypoint != target_key
            ):  # the target changes every 40 ms or with the selector: compute it then only
                target_key, target = waypoint, tr.desired_fingertip(weights, waypoint[1] * 1e-3, lengths)
            error_mm = 1e3 * math.hypot(target[0] - tip[0], target[1] - tip[1])
            period, work = tick - prev_tick, time.perf_counter_ns() - tick
            prev_tick = tick
            if step == self.periods_ns.size:  # a run past its preallocation: double it (rare)
                size = min(2 * step, total + 1)
                arrays = (self.periods_ns, self.work_ns, self.late_ns)
                self.periods_ns, self.work_ns, self.late_ns = (np.resize(a, size) for a in arrays)
            self.periods_ns[step], self.work_ns[step], self.late_ns[step] = period, work, tick - deadline
            step += 1
            log.write(
                (
                    step * dt,
                    (tick - start) / 1e9,
                    cycle,
                    k_cycle * dt,
                    mode,
                    weights[0],
                    weights[1],
                    *q,
                    *v,
                    *tau,
                    tip[0],
                    tip[1],
                    target[0],
                    target[1],
                    error_mm,
                    period / 1e3,
                    work / 1e3,
                    latency,
                    rx.bad,
                )
            )
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
                self.nonfinite += 1
                k_cycle = tr.EPISODE_STEPS  # a state that blew up: start a fresh cycle
            if mode != "hold" and (k_cycle >= tr.EPISODE_STEPS or not in_range_1(*q)):
                self.range_exits += k_cycle < tr.EPISODE_STEPS
                q, v, k_cycle, cycle = fg.REST.copy(), np.zeros(3), 0, cycle + 1
                seen.extend([(q, v)] * (delay + 1))
                applied = np.zeros(3)
            if self.opt.status and tick >= next_status:
                next_status = tick + STATUS_EVERY_NS
                self._status(step, mode, weights, tau, cycle)
            deadline += PERIOD_NS
            done = time.perf_counter_ns()
            if done > deadline:
                self.missed += 1
                if done - deadline > REANCHOR_PERIODS * PERIOD_NS:
                    deadline, self.reanchors = done, self.reanchors + 1
        return step

    def _status(self, step, mode, weights, tau, cycle):
        recent = self.periods_ns[max(1, step - 500) : step]
        p99 = np.percentile(recent, 99) / 1e3 if recent.size else 0.0
        rx = self.receiver.counts
        line = (
            f"[serve] t {step / 1000:7.2f} s  {mode:<15} w=({weights[0]:.2f},{weights[1]:.2f})  "
            f"tau=({1e3 * tau[0]:6.1f},{1e3 * tau[1]:6.1f},{1e3 * tau[2]:6.1f}) mN m  cycle {cycle}  "
            f"p99 period {p99:6.0f} us  missed {self.missed}  "
            f"datagrams {rx['good']} good, {self.receiver.bad} bad"
        )
        sys.stderr.write(("\r" + line) if sys.stderr.isatty() else line + "\n")
        sys.stderr.flush()

    def _summary(self, steps: int) -> dict:
        periods = self.periods_ns[1:steps] / 1e3  # the first step has no period

        def stats(x):
            x = np.asarray(x, float)
            if x.size == 0:
                return None
            return {
                "p50": float(np.percentile(x, 50)),
                "p99": float(np.percentile(x, 99)),
                "max": float(x.max()),
                "n": int(x.size),
            }

        return {
            "steps": steps,
            "stopped_by": self.stop_reason or ("--seconds" if self.timed else "MAX_SECONDS"),
            "controller": self.control.name,
            "observation_delay": self.opt.observation_delay,
            "action_lag_ms": self.opt.action_lag,
            "policy_told": told(self.control),
            "period_us": stats(periods),
            "work_us": stats(self.work_ns[:steps] / 1e3),
            "wake_late_us": stats(self.late_ns[:steps] / 1e3),
            "missed_deadlines": self.missed,
            "missed_pct": 100.0 * self.missed / max(steps, 1),
            "reanchors": self.reanchors,
            "datagram_to_torque_us": stats(self.latencies_us),
            "datagrams": dict(self.receiver.counts),
            "datagram_flow": dict(self.receiver.flow),
            "bad_datagrams": self.receiver.bad,
            "safe_holds": self.holds,
            "range_exits": self.range_exits,
            "nonfinite_replaced": self.nonfinite,
            "kernel_timestamps": self.receiver.kernel_stamps,
        }


def told(control) -> str:
    """What the control was told of the finger's delay and lag (a hardware policy is; others are not).
    `told` is what the control resets its policy with: (scale, delay, lag) for a hardware policy,
    (scale,) for a generalist's C step, absent for the rest."""
    values = getattr(control, "told", None)
    if values is None or len(values) < 3:
        return "neither delay nor lag (it takes neither)"
    return f"scale {values[0]:g}, observation delay {values[1]} steps, action lag {values[2]:g} ms"


def _wait_until(deadline_ns: int, spin_ns: int):
    remaining = deadline_ns - time.perf_counter_ns()
    if remaining > spin_ns:
        time.sleep((remaining - spin_ns) / 1e9)
    while time.perf_counter_ns() < deadline_ns:
        pass


def _tighten_timer_slack():
    """Linux: 1 ns timer slack (default 50 us) so time.sleep wakes closer to its target."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK
    except (OSError, AttributeError):
        pass


def _realtime() -> str:
    """SCHED_FIFO where this process may have it: the loop sleeps most of each period, so it
    leaves the CPU to others, and is woken on time instead of after another task's time slice.
    (No mlockall: with torch mapped it would pin hundreds of MB.)"""

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        return f"SCHED_FIFO priority {RT_PRIORITY}"
    except (AttributeError, PermissionError, OSError) as exc:
        return f"not granted ({type(exc).__name__}), normal scheduling"


def add_arguments(p):
    """`finger-rl serve`'s arguments (its parser is built by finger_rl.cli.app)."""

    future_ms = FUTURE_TOLERANCE_S * 1e3
    arg_types.policy_source(p, "serve")
    p.add_argument(
        "--controller",
        choices=("computed-torque",),
        default=None,
        help="serve the model-based reference instead of a policy",
    )
    p.add_argument(
        "--udp-port", type=_port, required=True, help="UDP port on 127.0.0.1 for the selector datagrams"
    )
    p.add_argument(
        "--seconds",
        type=_seconds,
        default=None,
        help=f"run this long, at most {MAX_SECONDS:g} (one day; default: until Ctrl-C, at most one day)",
    )
    p.add_argument("--log", type=Path, required=True, help="CSV file: one row per control step")
    p.add_argument("--scale", type=float, default=1.0, help="finger scale (default 1)")
    p.add_argument(
        "--observation-delay",
        type=_delay,
        default=0,
        help=f"the simulated encoder is this many whole 1 ms steps late, 0-{OBSERVATION_DELAY_MAX} "
        "(default 0); a hardware policy is told it",
    )
    p.add_argument(
        "--action-lag",
        type=_lag,
        default=0.0,
        help=f"the simulated actuator's first-order lag in ms, 0-{LAG_MAX_MS:g} (default 0); "
        "a hardware policy is told it",
    )
    p.add_argument(
        "--selector",
        default="sinusoidal",
        help="the selector before the first datagram: a name or w_s,w_l (default sinusoidal)",
    )
    p.add_argument(
        "--timeout-ms",
        type=_positive,
        default=TIMEOUT_S * 1e3,
        help=f"no good datagram for this long -> safe hold (default {TIMEOUT_S * 1e3:g})",
    )
    p.add_argument(
        "--max-age-ms",
        type=_nonnegative,
        default=100.0,
        help=f"LibEMG datagrams time-stamped longer ago are stale, and more than {future_ms:g} ms "
        "ahead bad (default 100; 0: neither test, for a sender on another clock)",
    )
    p.add_argument(
        "--backend",
        choices=("auto", "c", "onnx", "torch"),
        default="auto",
        help="policy path (default auto: C via ctypes, else ONNX Runtime, else torch)",
    )
    p.add_argument(
        "--no-realtime",
        dest="realtime",
        action="store_false",
        help="do not ask for SCHED_FIFO (by default the loop asks, and runs without it where refused)",
    )
    p.add_argument(
        "--spin-us",
        type=_nonnegative,
        default=SPIN_NS / 1e3,
        help="busy-wait this long before each deadline, sleep before "
        f"(default {SPIN_NS / 1e3:g}; 1000: never sleep, a whole core)",
    )
    p.add_argument("--quiet", action="store_true", help="no status line")


def _checked(kind, ok, what):
    """An argparse type: text -> kind(text) where ok(value), else a one-line usage error."""

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"{what}, got {text!r}")
        return value

    return parse


_port = _checked(int, lambda v: 1 <= v <= 65535, "a UDP port is 1-65535")
_positive = _checked(float, lambda v: math.isfinite(v) and v > 0, "expected a positive number")
_nonnegative = _checked(float, lambda v: math.isfinite(v) and v >= 0, "expected a number >= 0")
_delay = _checked(
    int, lambda v: 0 <= v <= OBSERVATION_DELAY_MAX, f"expected whole steps 0-{OBSERVATION_DELAY_MAX}"
)
_lag = _checked(float, lambda v: 0 <= v <= LAG_MAX_MS, f"expected a lag in ms, 0-{LAG_MAX_MS:g}")
_seconds = _checked(
    float,
    lambda v: 0 < v <= MAX_SECONDS,
    f"expected a positive number of seconds up to {MAX_SECONDS:g} (one day: the loop keeps "
    f"each step's timing in memory)",
)


def run(args) -> int:
    given = [x for x in (args.source, args.pretrained or None, args.controller) if x is not None]
    if len(given) != 1:
        raise ConfigError(
            "give exactly one of RUN_DIR|CHECKPOINT, --pretrained or --controller computed-torque"
        )
    scale = fg.validate_scale(args.scale)
    selector = tuple(float(w) for w in tr.parse_selector(args.selector))
    delay, lag = args.observation_delay, args.action_lag
    keep = None  # the hardware policy's C build folder, alive while serving
    if args.controller:
        control = ReferenceControl(selector, scale)
    elif isinstance(policy := _hardware_policy(args), HardwarePolicy):
        keep = tempfile.TemporaryDirectory(prefix="finger-rl-serve-")
        library, note = backends.hardware_library(policy, args.backend, keep.name)
        control = hardware_control(policy, library, scale, delay, lag)
        if note:
            print(f"backends skipped: {note}", file=sys.stderr)
    else:
        backend, policy, note = backends.make_backend(
            "pretrained" if args.pretrained else args.source, args.backend
        )
        own_inputs = policy.input_names is not None  # a generalist, which builds its network input each step
        control = generalist_control(backend, policy, scale) if own_inputs else PolicyControl(backend, scale)
        if note:
            print(f"backends skipped: {note}", file=sys.stderr)
    receiver = SelectorReceiver(args.udp_port, args.max_age_ms / 1e3)
    log = servelog.LogWriter(args.log)
    try:
        options = ServeOptions(
            args.seconds,
            scale,
            selector,
            args.timeout_ms / 1e3,
            not args.quiet,
            int(args.spin_us * 1e3),
            delay,
            lag,
        )
        loop = ServeLoop(control, receiver, log, options)
    except BaseException:
        receiver.close()
        log.discard()
        if keep is not None:
            keep.cleanup()
        raise
    _tighten_timer_slack()
    rt = _realtime() if args.realtime else "off"
    print(
        f"serving {control.name} at 1 kHz on udp://127.0.0.1:{args.udp_port} (realtime {rt}); log {args.log}",
        flush=True,
    )
    print(
        f"finger: observation delay {delay} steps, action lag {lag:g} ms; the policy is told {told(control)}",
        flush=True,
    )
    try:
        summary = loop.run()
    finally:
        receiver.close()
        path = log.close()
        if keep is not None:
            keep.cleanup()
    summary["log"] = str(path)
    atomic_write_text(path.with_name(path.stem + ".summary.json"), json.dumps(summary, indent=1))
    print(report(summary), flush=True)
    return 0


def _hardware_policy(args):
    """The policy of args (a HardwarePolicy is served by its own path), or None for --pretrained's."""
    if args.pretrained:
        return None
    return load_policy(args.source)


def report(s: dict) -> str:
    """The summary in a few lines."""

    def fmt(d):
        return (
            "n/a"
            if not d
            else f"p50 {d['p50']:.0f} us, p99 {d['p99']:.0f} us, max {d['max']:.0f} us (n {d['n']})"
        )

    return "\n".join(
        [
            f"{s['steps']} steps ({s['stopped_by']}), {s['controller']}; finger delay "
            f"{s['observation_delay']} steps, lag {s['action_lag_ms']:g} ms; "
            f"the policy told {s['policy_told']}",
            f"period: {fmt(s['period_us'])}; missed deadlines "
            f"{s['missed_deadlines']} ({s['missed_pct']:.3f} %)",
            f"datagram to torque: {fmt(s['datagram_to_torque_us'])}",
            f"datagrams: {s['datagrams']['good']} good, {s['bad_datagrams']} bad "
            + str({k: n for k, n in s["datagrams"].items() if k != "good" and n})
            + "; superseded {superseded}, polls at the limit {capped_polls}, dropped by the kernel "
            "{kernel_dropped}".format(**s["datagram_flow"]),
            f"safe holds {s['safe_holds']}, range exits {s['range_exits']}, "
            f"non-finite torques replaced {s['nonfinite_replaced']}",
            f"wrote {s['log']}",
        ]
    )
