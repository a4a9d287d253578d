"""The replay buffer with the paper's failure quota (§2.2)."""

from __future__ import annotations

import numpy as np

from finger_rl.agents.networks import ACTION_DIM, OBS_DIM


class ReplayBuffer:
    """Transitions (obs, action, reward, next_obs, failure) with a failure quota.

    Failures (transitions that ended with a joint out of range) live in their own ring of
    failure_cap x capacity (2e4 of 1e5 in the paper), the rest in a ring of the remainder, so the
    20 % cap holds on insertion. A minibatch draws round(failure_fraction x batch) failures (6 of
    32) and fills the rest with others. Fallback while fewer failures exist: every failure there
    is, once, and the rest from the others.
    """

    def __init__(self, capacity=100_000, failure_cap=0.2, obs_dim=OBS_DIM):
        self.fail_capacity = int(round(capacity * failure_cap))
        self.other_capacity = capacity - self.fail_capacity
        self.rings = {True: _Ring(self.fail_capacity, obs_dim), False: _Ring(self.other_capacity, obs_dim)}

    def __len__(self):
        return len(self.rings[True]) + len(self.rings[False])

    @property
    def failures(self):
        return len(self.rings[True])

    def add(self, obs, action, reward, next_obs, failure: bool):
        self.rings[bool(failure)].add(obs, action, reward, next_obs, float(failure))

    def sample(self, rng: np.random.Generator, batch_size: int, failure_fraction: float):
        fails, others = self.rings[True], self.rings[False]
        n_fail = min(int(round(failure_fraction * batch_size)), len(fails))
        n_other = batch_size - n_fail
        if len(others) == 0:
            n_fail, n_other = batch_size, 0
        parts = []
        if n_fail:
            parts.append(fails.take(rng.choice(len(fails), n_fail, replace=n_fail > len(fails))))
        if n_other:
            parts.append(others.take(rng.choice(len(others), n_other, replace=n_other > len(others))))
        return tuple(np.concatenate(cols) for cols in zip(*parts, strict=True))

    def state_dict(self):
        return {str(k): r.state_dict() for k, r in self.rings.items()}

    def load_state_dict(self, state):
        for k, r in self.rings.items():
            r.load_state_dict(state[str(k)])


class _Ring:
    NAMES = ("obs", "action", "reward", "next_obs", "failure")

    def __init__(self, capacity, obs_dim=OBS_DIM):
        self.capacity = capacity
        self.fields = tuple(zip(self.NAMES, (obs_dim, ACTION_DIM, None, obs_dim, None), strict=True))
        self.data = {
            name: np.zeros((capacity,) if dim is None else (capacity, dim)) for name, dim in self.fields
        }
        self.size = 0
        self.pos = 0

    def __len__(self):
        return self.size

    def add(self, *values):
        if self.capacity == 0:
            return
        for (name, _), value in zip(self.fields, values, strict=True):
            self.data[name][self.pos] = value
        self.pos = (self.pos + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def take(self, idx):
        return tuple(self.data[name][idx] for name, _ in self.fields)

    def state_dict(self):
        return {
            "size": self.size,
            "pos": self.pos,
            **{k: v[: self.size].copy() for k, v in self.data.items()},
        }

    def load_state_dict(self, state):
        self.size, self.pos = int(state["size"]), int(state["pos"])
        for k in self.data:
            self.data[k][: self.size] = np.asarray(state[k])
