"""The control layer: model-based controllers, no learning.

- controllers.py: computed torque (RNEA) plus PD, the reference every policy is held against
- demonstrator.py: the generalist's teacher, computed torque made robust at the range edges
- hand_controllers.py: computed torque over the whole hand
- learnable.py: `finger_rl/FingerTrajectoryLearnable-v1`, the paper's task driven through the
  computed-torque servo (joint-position offsets as actions), so it sits above the controller
- learnable_v2.py: `finger_rl/FingerTrajectoryLearnable-v2`, the same servo on normalised absolute
  joint-position targets, the desired angles in the observation
"""
