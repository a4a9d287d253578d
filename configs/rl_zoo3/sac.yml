# rl-zoo3 hyperparameters for the learnable variant (docs/learnable.md):
#   python -m rl_zoo3.train --algo sac --env finger_rl/FingerTrajectoryLearnable-v2 --gym-packages finger_rl \
#     --conf-file configs/rl_zoo3/sac.yml --num-threads 1
# v2's position-target servo makes exploration safe, so these are SB3's SAC defaults.
finger_rl/FingerTrajectoryLearnable-v2:
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
# v1 (targets offset from the paper's path) kept for its earlier runs: SB3's SAC defaults.
finger_rl/FingerTrajectoryLearnable-v1:
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
# v0 (raw torques) kept for its earlier runs: a narrow initial policy, since a full random torque
# ends an episode in a few steps on this finger (CALIBRATION.md).
finger_rl/FingerTrajectoryLearnable-v0:
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  policy_kwargs:
    log_std_init: -3
    net_arch: [256, 256]
