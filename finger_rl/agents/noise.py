"""Ornstein-Uhlenbeck exploration noise (the Keras DDPG example the paper follows)."""

from __future__ import annotations

import math

import numpy as np


class OUNoise:
    """x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1), one process per finger and joint
    (size (N, 3) for N fingers). reset(i) restarts finger i's process at 0."""

    def __init__(self, rng: np.random.Generator, theta=0.15, sigma=0.2, dt=0.01, size=3):
        self.rng, self.theta, self.sigma, self.dt = rng, theta, sigma, dt
        self.x = np.zeros(size)

    def reset(self, i=None):
        if i is None:
            self.x = np.zeros_like(self.x)
        else:
            self.x[i] = 0.0

    def __call__(self):
        self.x = (
            self.x
            + self.theta * (0.0 - self.x) * self.dt
            + self.sigma * math.sqrt(self.dt) * self.rng.standard_normal(self.x.shape)
        )
        return self.x
