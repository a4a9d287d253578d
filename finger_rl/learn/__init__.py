"""The learn layer: training, and reading what training wrote.

- config.py, config_checks.py: training configs as typed data and their validation
- state.py, rundir.py, evaluator.py, pretrain.py, loop.py, trainer.py: one run of Algorithm 1
- imitation.py: the generalist's behaviour cloning and DAgger; hand_training.py: the hand's
- demos.py: computed-torque demonstrations as a Minari dataset
- sweep_spec.py, sweep.py, sweep_report.py: sweeps over seeds, scales and algorithms
- policy.py: trained and shipped policies as callables (`finger_rl.load_policy`)
- arg_types.py: the command-line argument types (demos and sweep add their own flags)
"""
