"""Learning agents on the paper's networks, as siblings on shared parts: DDPG (the paper's),
TD3 and SAC (ddpg.py, td3.py, sac.py) over networks.py, buffer.py, noise.py and base.py.
`make_agent` picks one by the config's `algo`."""

from __future__ import annotations

from finger_rl.agents.ddpg import DDPG
from finger_rl.agents.networks import make_actor  # noqa: F401  (load_policy, export)
from finger_rl.agents.sac import SAC
from finger_rl.agents.td3 import TD3

ALGOS = ("ddpg", "td3", "sac")


def make_agent(config):
    if config.algo == "td3":
        return TD3(config)
    if config.algo == "sac":
        return SAC(config)
    return DDPG(config)
