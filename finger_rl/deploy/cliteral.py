"""C99 literals shared by the writers of the exported C (csource.py, ccontroller.py, residual.py,
hwcsource.py)."""

from __future__ import annotations

import numpy as np


def float_literal(v) -> str:
    """A C float literal that reads back as exactly this float32 (9 significant digits)."""
    if not np.isfinite(v):
        raise ValueError(f"non-finite weight {v}")
    text = f"{float(v):.9g}"
    return (text if any(c in text for c in ".e") else text + ".0") + "f"


def double_literal(v) -> str:
    """A C double literal that reads back as exactly this float64 (17 significant digits)."""
    v = float(v)
    if not np.isfinite(v):
        raise ValueError(f"non-finite constant {v}")
    text = f"{v:.17g}"
    return text if any(c in text for c in ".e") else text + ".0"
