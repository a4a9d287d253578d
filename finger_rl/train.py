"""The training loop's names, importable from here too; the loop lives in finger_rl/training/
(loop.py reads top to bottom)."""

from finger_rl.training.pretrain import NOISE_FADE_STEPS, NOISE_FREE_STEPS, START_REPEATS, START_STEPS  # noqa: F401
from finger_rl.training.rundir import CLONE_LOG, EPISODE_LOG, EVAL_LOG  # noqa: F401
from finger_rl.training.state import BEST, CHECKPOINT, LoopState, load_checkpoint  # noqa: F401
from finger_rl.training.trainer import Trainer  # noqa: F401
