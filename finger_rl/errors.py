"""Typed errors. Each says in one line what was wrong, so a CLI can print it and exit 2."""


class FingerRLError(Exception):
    """Base of every error finger_rl raises on bad input."""


class ScaleError(FingerRLError, ValueError):
    """A finger scale outside the accepted range, or not a finite number."""


class AnthropometryError(FingerRLError, ValueError):
    """A missing, malformed or implausible anthropometry description."""


class InertiaSourceError(FingerRLError, ValueError):
    """An unknown inertia source, or a tensor that is not physically valid."""


class SelectorError(FingerRLError, ValueError):
    """An unknown trajectory selector, or blend weights that are not a valid mixture."""


class ActionError(FingerRLError, ValueError):
    """An action holding NaN or inf, or of the wrong shape."""


class ConfigError(FingerRLError, ValueError):
    """A training configuration with unknown keys or bad values."""


class CheckpointError(FingerRLError, ValueError):
    """A missing, corrupt or incompatible checkpoint or run directory."""


class OutputError(FingerRLError, OSError):
    """An output path that cannot be written."""


class ExportError(FingerRLError, ValueError):
    """An unknown export format, a missing exporter, or an export that disagrees with torch."""


class BudgetExceeded(FingerRLError):
    """A training passed its wall-time budget; nothing was written."""
