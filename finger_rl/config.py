"""Training configurations; they live in finger_rl/training/config.py now. These names stay
importable from here."""

from finger_rl.errors import ConfigError  # noqa: F401
from finger_rl.training.config import (
    FAST,
    FAST_DEVIATIONS,
    PAPER,
    PRESETS,
    TrainConfig,
    config_from_dict,  # noqa: F401
    config_toml,
    deviations_text,
    load_config,
)
