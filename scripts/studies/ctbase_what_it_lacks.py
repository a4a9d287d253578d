"""A study: what the plain computed-torque base (the shipped generalist's, which knows nothing of the
delay or the lag) lacks on a finger with a late encoder and a lagging actuator, piece by piece, and
how much of it a learned state predictor supplies.

Usage: python scripts/studies/ctbase_what_it_lacks.py [--seed 0] [--rounds 6] [--save FILE]

On the 51 episodes of scripts/bench/hardware_rl.py (the hardware reference's 17 conditions at
scale 1 on three paths), each with that bench's summary, its ratio to the base alone's mean error
(failures 10 mm) and the episodes not completed:

1. the base alone (agents.hardware_policy.ComputedTorqueMemory, no residual);
2. + the told lag's exact inversion (LagAware: the base's command is the torque wanted; the command
   sent is the one whose filtered torque is that, the step's change scaled by one factor into what
   the lag can reach), the base's disturbance estimate still told the command sent;
3. + the estimate told the torque the lag filter applied (the policy's own bookkeeping) instead;
4. + the base on the finger's true current state (an oracle: what a perfect predictor would give);
5. + the base on a Smith-style prediction by the nominal model over the last d applied torques,
   its estimate paired with the torque d steps back (SmithTwin: engineered, no learning);
6. + the base on a learned prediction (Predictor): an MLP, trained by regression on the true
   state (the env's get_state()), from the observed state, its last three velocity changes, the
   last 5 applied torques, d, the scale, the clock and the base's disturbance estimate to the
   current state's difference from the observed one (zero for d = 0). Its data: 4 batches of 32
   hardware draws driven by SmithTwin, then `--rounds` rounds in which the policy of 6 drives 32
   new draws and their steps join the data (the targets are the true states, whoever drives).
   Reported after each fit; --save writes the last fit's predictor (for ctbase_predictor_rl.py).

2-6 are engineered but for 6's predictor; nothing here is RL.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from finger_rl.agents import hardware_policy as hp
from finger_rl.agents.generalist_step import base_action, disturbance_update, network_input
from finger_rl.io import atomic_torch_save
from finger_rl.learn import hardware as hw
from finger_rl.tasks import fleet
from finger_rl.tasks.env_checks import TORQUE_SCALE as TS

BENCH = Path(__file__).resolve().parents[1] / "bench"
PENDING = 5  # applied torques the predictor sees (the hardware draws' largest delay)


class LagAware(hp.ComputedTorqueMemory):
    """The base through the told lag's exact inversion (module docstring, 2; 3 with told_applied)."""

    told_applied = False

    def __init__(self, scales, delays, lags):
        super().__init__(scales, delays, lags)
        self.history = np.zeros((self.n, hp.CT_HISTORY, 3))  # applied torques (N m), newest last

    def wanted(self):
        """The base's torque (N m), its change from the applied one scaled into the lag's reach."""
        lo, hi = self.reach()
        want = np.clip(self.base, -1, 1) * TS
        return np.clip(
            self.applied + hp.reachable_fraction(self.applied, want - self.applied, lo, hi), lo, hi
        )

    def propose(self, extra=None):
        """The command (N, 3) in [-1, 1] whose filtered torque is the wanted one, plus `extra` (N m,
        scaled by one factor into the lag's reach) when given."""
        a = self.alpha[:, None]
        target = self.wanted()
        if extra is not None:
            lo, hi = self.reach()
            target = np.clip(target + hp.reachable_fraction(target, np.asarray(extra, float), lo, hi), lo, hi)
        return np.clip(np.where(a < 1, self.applied + (target - self.applied) / a, target) / TS, -1, 1)

    def command(self, residual):
        return self.commit(self.propose())

    def commit(self, command):
        command = np.clip(np.asarray(command, float), -1.0, 1.0)
        applied = self.lagged(command)
        self.inner.advance(self.obs, applied / TS if self.told_applied else command)
        self.applied = applied
        self.history = np.concatenate([self.history[:, 1:], applied[:, None]], axis=1)
        self.commands = np.concatenate([command[:, None], self.commands[:, :-1]], axis=1)
        self.k += 1
        return command


class ToldApplied(LagAware):
    told_applied = True


class SmithTwin(ToldApplied):
    """5: the base on the nominal model's prediction over the last d applied torques."""

    def __init__(self, scales, delays, lags):
        super().__init__(scales, delays, lags)
        self.raw_previous, self.estimate = None, np.zeros((self.n, 3))

    def features(self, obs):
        obs = np.asarray(obs, float)
        rows, k, d = np.arange(self.n), self.k, self.delays
        model = self.inner.model
        if self.raw_previous is not None:  # the estimate, on the observed pair and the torque then
            then = self.history[rows, -1 - d] / TS
            update = disturbance_update(model, self.estimate, obs, self.raw_previous, then, 0.1)
            self.estimate = np.where((k - d >= 1)[:, None], update, self.estimate)
        self.raw_previous = obs.copy()
        q, v = hp.smith_roll(
            model, obs[:, 2:5], obs[:, 5:8], self.history, np.minimum(d, k), self.estimate * TS
        )
        predicted = np.concatenate([obs[:, :2], q, v], axis=1)
        inner = self.inner
        inner.pending = self.estimate
        x = network_input(
            predicted, inner.scales, k, inner.previous, inner.previous_obs, inner.reference, self.estimate
        )
        inner.base = base_action(model, x, inner.base_kind)
        self.base, self.obs = inner.base, predicted


class Predictor(nn.Module):
    """6's MLP: predictor_inputs -> the current state's difference from the observed one, scaled."""

    def __init__(self, n_inputs, hidden=(256, 256)):
        super().__init__()
        sizes, layers = [n_inputs, *hidden, 6], []
        for a, b in zip(sizes[:-1], sizes[1:], strict=True):
            layers += [nn.Linear(a, b), nn.Tanh()]
        self.body = nn.Sequential(*layers[:-1])
        self.register_buffer("x_shift", torch.zeros(n_inputs))
        self.register_buffer("x_scale", torch.ones(n_inputs))
        self.register_buffer("y_scale", torch.ones(6))

    def forward(self, x):
        return self.body((x - self.x_shift) / self.x_scale) * self.y_scale


def predictor_inputs(memory, obs):
    if getattr(memory, "seen_k", None) != memory.k:  # the last 3 observed velocity changes, once a step
        previous, now = getattr(memory, "seen", None), obs[:, 5:8].copy()
        memory.changes = (
            [np.zeros_like(now)] * 3 if previous is None else [now - previous, *memory.changes[:2]]
        )
        memory.seen, memory.seen_k = now, memory.k
    recent = memory.history[:, ::-1][:, :PENDING].reshape(memory.n, -1) / TS  # newest first
    return np.concatenate(
        [
            obs[:, 2:5] - hp._CENTER,
            obs[:, 5:8] / 10.0,
            recent,
            memory.delays[:, None] / 5.0,
            (memory.scales - 1.0)[:, None],
            memory.inner.disturbance,
            np.full((memory.n, 1), min(memory.k, 50) / 50.0),
            *[change / 0.2 for change in memory.changes],
        ],
        axis=1,
    )


def difference(obs, q, v):
    """The predictor's target: (true - observed) angles x 100, velocities / 2."""
    return np.concatenate([(q - obs[:, 2:5]) * 100.0, (v - obs[:, 5:8]) / 2.0], axis=1)


def predicted(net, memory, obs):
    with torch.no_grad():
        y = net(torch.as_tensor(predictor_inputs(memory, obs), dtype=torch.float32)).numpy().astype(float)
    y *= (memory.delays > 0)[:, None]
    out = obs.copy()
    out[:, 2:5] += y[:, :3] / 100.0
    out[:, 5:8] += y[:, 3:] * 2.0
    return out


def driven(cases, seed, net=None):
    """(predictor inputs, targets, episodes kept) of `cases` driven by SmithTwin, or with `net` by 6."""
    batch = fleet.episodes(cases, seed)
    told = hw.told(batch)
    twin, memory = SmithTwin(*told), ToldApplied(*told)
    xs, ys = [], []
    while not batch.done:
        alive, obs = batch.alive.copy(), batch.obs
        xs.append(predictor_inputs(memory, obs)[alive])
        ys.append(difference(obs, *batch.state())[alive])
        twin.features(obs)
        if net is None:
            command = twin.propose()
            memory.features(obs)
        else:
            memory.features(predicted(net, memory, obs))
            command = memory.propose()
        memory.commit(command)
        twin.commit(command)
        batch.step(command)
    batch.env.close()
    kept = sum(m["failure_step"] is None for m in batch.metrics())
    return np.concatenate(xs), np.concatenate(ys), kept


def fit(net, x, y, updates, lr, rng):
    """Squared error in units of the targets' spread, on the rows not whipping toward a failure."""
    calm = (np.abs(x[:, 3:6]).max(1) < 2.0) & (np.abs(y[:, 3:]).max(1) < 10.0)
    xt, yt = torch.as_tensor(x[calm], dtype=torch.float32), torch.as_tensor(y[calm], dtype=torch.float32)
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    for _ in range(updates):
        idx = torch.as_tensor(rng.integers(0, len(xt), 512))
        loss = (((net(xt[idx]) - yt[idx]) / net.y_scale) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


def controller(kind, net=None):
    """A fleet controller for variant `kind` (module docstring)."""
    memory_of = {"base": hp.ComputedTorqueMemory, "inversion": LagAware, "smith": SmithTwin}

    class Controller:
        def start(self, batch):
            self.memory = memory_of.get(kind, ToldApplied)(*hw.told(batch))

        def act(self, batch, obs):
            m = self.memory
            if kind == "oracle":
                obs = np.concatenate([obs[:, :2], *batch.state()], axis=1)
            elif kind == "learned":
                obs = predicted(net, m, obs)
            m.features(obs)
            return m.command(np.zeros((m.n, 3)))

    return Controller()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--save", type=Path, default=None, help="write the last predictor here")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    sys.path.insert(0, str(BENCH))
    import hardware_reference as ref  # the reference's conditions and paths
    import hardware_rl as bench  # its episodes and summary

    fingers, keys = bench.bench_fingers(ref)
    results = {}

    def report(label, kind, net=None):
        rows = fleet.run(fingers, controller(kind, net), seed=0)
        cells = [
            ("yes" if m["completed"] else f"fail@{m['failure_step']}", m["mean_mm"], m["final_mm"])
            for m in rows
        ]
        results[label] = cells
        extra = "" if label == "base alone" else f"; {bench.against_base(cells, results['base alone'])}"
        print(f"{label}: {bench.summary(cells)}{extra}", flush=True)
        missed = [f"{k[0]}/{k[1]} {c[0]}" for k, c in zip(keys, cells, strict=True) if c[0] != "yes"]
        print("  not completed: " + ("; ".join(missed) or "-"), flush=True)

    report("base alone", "base")
    report("+ the lag's inversion", "inversion")
    report("+ the estimate told the applied torque", "applied")
    report("+ the true current state (oracle)", "oracle")
    report("+ the nominal model's Smith prediction", "smith")
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    xs, ys = [], []
    for b in range(4):
        x, y, _ = driven([hw.hardware_case(rng) for _ in range(32)], 1000 * args.seed + b)
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    net = Predictor(x.shape[1])
    spread = x.std(0)
    net.x_shift.copy_(torch.as_tensor(x.mean(0)))
    net.x_scale.copy_(torch.as_tensor(np.where(spread > 1e-6, spread, 1.0)))
    moving = (np.abs(y).sum(1) > 0) & (np.abs(x[:, 3:6]).max(1) < 2.0) & (np.abs(y[:, 3:]).max(1) < 10.0)
    net.y_scale.copy_(torch.as_tensor(y[moving].std(0)))
    for r in range(args.rounds + 1):
        fit(net, x, y, 8000 if r == 0 else 2000, 1e-3 if r == 0 else 3e-4, rng)
        label = f"+ a learned prediction, fit {r} ({len(x)} samples, {time.perf_counter() - t0:.0f} s)"
        report(label, "learned", net)
        if r < args.rounds:
            dx, dy, kept = driven([hw.hardware_case(rng) for _ in range(32)], 1000 * args.seed + 100 + r, net)
            print(f"  round {r + 1}: it drove 32 new draws, {kept} kept in range", flush=True)
            x, y = np.concatenate([x, dx]), np.concatenate([y, dy])
    if args.save is not None:
        atomic_torch_save(args.save, {"state": net.state_dict(), "n_inputs": x.shape[1]})
    return 0


if __name__ == "__main__":
    sys.exit(main())
