"""Training configurations, importable from here too; they live in finger_rl/training/config.py."""

# every name here is re-exported (noqa: F401): importable from here too
from finger_rl.errors import ConfigError  # noqa: F401
from finger_rl.training.config import (
    FAST,  # noqa: F401
    FAST_DEVIATIONS,  # noqa: F401
    PAPER,  # noqa: F401
    PRESETS,  # noqa: F401
    TrainConfig,  # noqa: F401
    config_from_dict,  # noqa: F401
    config_toml,  # noqa: F401
    deviations_text,  # noqa: F401
    load_config,  # noqa: F401
)
