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
# the learnable variant for standard RL libraries (finger_rl.control.learnable_v2): normalised
# absolute joint-position targets through a computed-torque servo, the phase and the desired joint
# angles in the observation, a start inside the range, an alive bonus
LEARNABLE_ENV_ID = "finger_rl/FingerTrajectoryLearnable-v2"
# its second version, kept as it was (finger_rl.control.learnable): joint-position targets offset
# from the paper's path, whose zero action already tracks the path
LEARNABLE_V1_ENV_ID = "finger_rl/FingerTrajectoryLearnable-v1"
# its first version, kept as it was: raw torques with gravity compensation and a failure cost that
# charges the steps it cuts off (masked bootstrapping); random exploration leaves the range at once
LEARNABLE_V0_ENV_ID = "finger_rl/FingerTrajectoryLearnable-v0"

_V0_KWARGS = {"failure_cost": "steps_left", "gravity_compensation": True}
for _id, _kwargs in ((ENV_ID, {}), (LEARNABLE_V0_ENV_ID, _V0_KWARGS)):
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
# no vector entry point: make_vec steps copies of them (SyncVectorEnv)
# reward_threshold: SPEC §5's -650 plus the alive bonus, 5 a step
for _id, _entry in (
    (LEARNABLE_V1_ENV_ID, "finger_rl.control.learnable:FingerTrajectoryLearnableEnv"),
    (LEARNABLE_ENV_ID, "finger_rl.control.learnable_v2:FingerTrajectoryLearnableV2Env"),
):
    if _id not in registry:
        # v2 holds each action for 10 of the 1 ms steps (finger_rl.control.learnable_v2.HOLD): 100 actions
        steps = 100 if _id == LEARNABLE_ENV_ID else 1000
        register(
            id=_id,
            entry_point=_entry,
            max_episode_steps=steps,
            reward_threshold=4350.0,
            disable_env_checker=False,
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


def load_policy(source="pretrained", threads=1, residual=True):
    """A deterministic policy callable (obs (8,) -> action (3,)) of a shipped name ("pretrained",
    the generalist; "generalist"; "specialist"), a run directory or a .pt file; sets torch to
    `threads` intra-op threads (None: leave them). residual=False: the same policy with its
    learned residual's output zeroed, its base alone (a one-line CheckpointError for a policy
    without a residual, e.g. the specialist); see finger_rl.learn.policy."""
    # here, not at the top: `import finger_rl` (the env registration) does not load torch
    from finger_rl.learn.policy import load_policy as _load

    return _load(source, threads, residual)
