"""C99 literals shared by the writers of the exported C (csource.py, ccontroller.py, residual.py)."""

from __future__ import annotations

import numpy as np


def float_literal(v) -> str:
    """A C float literal that reads back as exactly this float32 (9 significant digits)."""
    if not np.isfinite(v):
        raise ValueError(f"non-finite weight {v}")
    text = f"{float(v):.9g}"
    return (text if any(c in text for c in ".e") else text + ".0") + "f"
