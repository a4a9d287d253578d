# rl-zoo3 hyperparameters for the learnable variant (see sac.yml). SB3's TD3 defaults, with the
# Gaussian exploration noise of 0.1 that rl-zoo3's own TD3 files use (SB3's default has none).
finger_rl/FingerTrajectoryLearnable-v2:
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1
# v1 (targets offset from the paper's path) kept for its earlier runs: the same settings.
finger_rl/FingerTrajectoryLearnable-v1:
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  noise_type: 'normal'
  noise_std: 0.1
# v0 (raw torques) kept for its earlier runs: small exploration noise, since 0.1 of full scale
# ends an episode within a few steps on this finger (CALIBRATION.md).
finger_rl/FingerTrajectoryLearnable-v0:
  n_timesteps: !!float 3e5
  policy: 'MlpPolicy'
  learning_starts: 1000
  batch_size: 256
  gamma: 0.99
  noise_type: 'normal'
  noise_std: 0.02
  policy_kwargs:
    net_arch: [256, 256]
