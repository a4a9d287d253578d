"""finger_rl: deep-RL control of a prosthetic index finger.

The package is in layers, each a subpackage importing only the ones below it
(docs/architecture.md): model (the finger and the hand as data), sim (their dynamics), tasks
(trajectories, reward, the Gymnasium envs), control (computed torque), agents (DDPG, TD3, SAC,
the generalist's actor), eval (rollouts, metrics, figures, replays), learn (training, policies),
deploy (export, C, the serve loop) and cli (the `finger-rl` command). Here: the env ids, their
registration, and `load_policy`.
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
HAND_ENV_ID = "finger_rl/HandTrajectory-v0"  # the whole hand (finger_rl.tasks.hand_env)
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
    # here, not at the top: `import finger_rl` (the env registration) does not load torch
    from finger_rl.learn.policy import load_policy as _load

    return _load(source, threads)
