"""finger_rl: deep-RL control of a prosthetic index finger.

The finger model is in `finger_rl.model.finger` (Table 1, ranges, frames) with its URDF in
`finger_rl.model.urdf`; the dynamics in `finger_rl.sim.dynamics`; the task in `finger_rl.tasks.env`; the
agents in `finger_rl.agents`; training in `finger_rl.learn`; the command line in
`finger_rl.cli.app`.
"""

from gymnasium.envs.registration import register, registry

ENV_ID = "finger_rl/FingerTrajectory-v0"
# the paper's task with a failure cost that charges the steps it cuts off and gravity
# compensation, so that standard RL libraries (masked bootstrapping, zero-mean exploration) learn
LEARNABLE_ENV_ID = "finger_rl/FingerTrajectoryLearnable-v0"

for _id, _kwargs in (
    (ENV_ID, {}),
    (LEARNABLE_ENV_ID, {"failure_cost": "steps_left", "gravity_compensation": True}),
):
    if _id not in registry:
        register(
            id=_id,
            entry_point="finger_rl.tasks.env:FingerTrajectoryEnv",
            vector_entry_point="finger_rl.tasks.vector_env:FingerTrajectoryVectorEnv",
            max_episode_steps=1000,
            reward_threshold=-650.0,  # SPEC §5
            disable_env_checker=False,
            kwargs=_kwargs,
        )
HAND_ENV_ID = "finger_rl/HandTrajectory-v0"  # the whole hand (finger_rl.hand)
if HAND_ENV_ID not in registry:
    register(
        id=HAND_ENV_ID,
        entry_point="finger_rl.tasks.hand_env:HandTrajectoryEnv",
        vector_entry_point="finger_rl.tasks.hand_env:HandTrajectoryVectorEnv",
        disable_env_checker=False,
    )

__version__ = "0.1.0"


def load_policy(source="pretrained", threads=1):
    """A deterministic policy callable (obs (8,) -> action (3,)) of a shipped name ("pretrained",
    the generalist; "generalist"; "specialist"), a run directory or a .pt file; sets torch to
    `threads` intra-op threads (None: leave them); see finger_rl.learn.policy."""
    from finger_rl.learn.policy import load_policy as _load

    return _load(source, threads)
