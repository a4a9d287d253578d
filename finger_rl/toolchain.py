"""What builds code on this machine and where it is kept: shared by the C++ control step
(finger_rl.sim.native_step) and the exported C policies and controller (finger_rl.deploy).
"""

from __future__ import annotations

import os
import shlex
import shutil
import tempfile
from pathlib import Path


def find_compiler(variable: str = "CC", default: str = "cc") -> list | None:
    """The compiler command as a list: $variable if set (its first word looked up on PATH, the
    rest kept as flags), else `default` on PATH; None where there is none."""
    words = shlex.split(os.environ.get(variable, "").strip())
    found = shutil.which(words[0] if words else default)
    return [found, *words[1:]] if found else None


def cache_root() -> Path:
    """finger_rl's cache of built code, as an absolute path: $FINGER_RL_CACHE, else
    $XDG_CACHE_HOME/finger_rl, else ~/.cache/finger_rl (a temporary folder's where there is no home)."""
    root = os.environ.get("FINGER_RL_CACHE")
    if not root:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
        root = (
            os.path.join(tempfile.gettempdir(), "finger_rl-cache")
            if base.startswith("~")
            else os.path.join(base, "finger_rl")
        )
    return Path(root).resolve()
