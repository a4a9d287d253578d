"""The training layer: config (config.py, config_checks.py), the whole-checkpoint state and its
stop rule (state.py), the run directory (rundir.py), pretraining (pretrain.py), the evaluator
(evaluator.py), the loop (loop.py) and the Trainer that holds a run's parts (trainer.py)."""
