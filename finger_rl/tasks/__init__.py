"""The tasks layer: what the finger is asked to do, and the Gymnasium envs that ask it.

- trajectory.py: desired paths, selectors and streams, the 40 ms waypoints
- reward.py: the reward and the range rule; env_checks.py: what both envs check and share
- env.py: FingerTrajectoryEnv; vector_env.py: FingerTrajectoryVectorEnv; render.py: its frames
- fleet.py: many fingers' episodes in one `gymnasium.make_vec` env, for a batch controller (the
  generalist's training, checks and robustness table)
- hand_task.py, hand_env.py: the hand's task and `finger_rl/HandTrajectory-v0`
"""
