"""Validation of a TrainConfig from its field types and their knob() bounds, plus the few
checks no bound can state (finger scales, selectors, passive presets) and the relations
between fields. Every failure is a one-line ConfigError naming the field."""

from __future__ import annotations

import dataclasses
import functools
import math
import typing

from finger_rl.errors import ConfigError, FingerRLError
from finger_rl.model import finger as fg
from finger_rl.tasks import trajectory as tr


@functools.cache
def field_types(cls) -> dict:
    """The fields' types of a config class, read once: get_type_hints evaluates every string
    annotation anew, about 0.3 ms a field, and each config read or validated asks. Read-only."""
    return typing.get_type_hints(cls)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _bounds_text(meta) -> str:
    parts = [
        f"{op} {meta[key]}"
        for key, op in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<="))
        if meta.get(key) is not None
    ]
    return " and ".join(parts)


def _check_number(name, v, kind, meta):
    if kind is int and not (isinstance(v, int) and not isinstance(v, bool)):
        raise ConfigError(
            f"{name} must be an integer{' ' + _bounds_text(meta) if _bounds_text(meta) else ''}, got {v!r}"
        )
    if kind is float and not (_is_number(v) and math.isfinite(v)):
        raise ConfigError(f"{name} must be a finite number, got {v!r}")
    ok = all(
        meta.get(key) is None or test(v, meta[key])
        for key, test in (
            ("gt", lambda a, b: a > b),
            ("ge", lambda a, b: a >= b),
            ("lt", lambda a, b: a < b),
            ("le", lambda a, b: a <= b),
        )
    )
    if not ok:
        raise ConfigError(f"{name} must be {_bounds_text(meta)}, got {v!r}")


def _check_field(name, v, kind, meta):
    if meta.get("choices") is not None and v not in meta["choices"]:
        raise ConfigError(f"{name} must be one of {', '.join(map(str, meta['choices']))}, got {v!r}")
    if kind is bool and not isinstance(v, bool):
        raise ConfigError(f"{name} must be true or false, got {v!r}")
    if kind in (int, float):
        _check_number(name, v, kind, meta)
    elif kind is str and not isinstance(v, str):
        raise ConfigError(f"{name} must be a string, got {v!r}")
    elif kind is tuple:
        if not isinstance(v, tuple):
            raise ConfigError(f"{name} must be a list, got {v!r}")
        if meta.get("length") is not None and len(v) != meta["length"]:
            raise ConfigError(f"{name} must hold {meta['length']} values, got {list(v)!r}")
        if any(meta.get(k) is not None for k in ("gt", "ge", "lt", "le")):
            for x in v:
                _check_number(f"{name} entries", x, float, meta)
    if meta.get("check"):
        try:
            CHECKS[meta["check"]](name, v)
        except ConfigError:
            raise
        except FingerRLError as exc:
            raise ConfigError(f"{name}: {exc}") from None


def _scale(name, v):
    if not _is_number(v):
        raise ConfigError(f"{name} must be a number, got {v!r}")
    fg.validate_scale(v)


def _scale_range(name, v):
    if not v:
        return
    if len(v) != 2:
        raise ConfigError(f"{name} must be (lo, hi) or empty, got {list(v)!r}")
    for x in v:
        _scale(name, x)
    if not v[0] < v[1]:
        raise ConfigError(f"{name} is inverted or empty: lo {v[0]:g} must be below hi {v[1]:g}")


def _eval_scales(name, v):
    for x in v:
        _scale(name, x)
    # results are keyed by f"{scale:g}", so two scales must differ there
    if len({f"{float(x):g}" for x in v}) != len(v):
        raise ConfigError(f"{name} repeats a scale (to 6 digits): {list(v)!r}")


def _selectors(name, v):
    if name == "selectors" and not v:
        raise ConfigError("selectors must name at least one trajectory")
    for s in v:
        tr.selector_weights(s)


def _passive(name, v):
    fg.passive_values(v, name)


def _anthropometry(name, v):
    if not isinstance(v, str):
        raise ConfigError(f"{name} must be the path of a TOML file, got {v!r}")
    if v:
        fg.load_anthropometry(v)  # an AnthropometryError names what is wrong in it


CHECKS = {
    "anthropometry": _anthropometry,
    "scale": _scale,
    "scale_range": _scale_range,
    "eval_scales": _eval_scales,
    "selectors": _selectors,
    "passive": _passive,
}


def validate(config) -> None:
    where = f"config {config.name!r}"
    try:
        for cls_obj, prefix in [(config, "")] + [
            (getattr(config, f.name), f"{f.name}.")
            for f in dataclasses.fields(config)
            if dataclasses.is_dataclass(getattr(config, f.name))
        ]:
            types = field_types(type(cls_obj))
            for f in dataclasses.fields(cls_obj):
                if dataclasses.is_dataclass(types[f.name]):
                    continue
                _check_field(prefix + f.name, getattr(cls_obj, f.name), types[f.name], f.metadata)
        if config.batch_size > config.buffer_size:
            raise ConfigError("batch_size must not exceed buffer_size")
        if config.bc.updates and not config.bc.episodes:
            raise ConfigError("bc.updates needs bc.episodes > 0")
        if config.anthropometry and config.inertia == "paper":
            raise ConfigError(
                'a finger of your own (anthropometry) has no Table 1 inertia: set inertia = "mesh"'
            )
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def coerce(base, key: str, value, where: str):
    """A TOML or checkpoint value as the field `key` holds it (lists to tuples, ints to floats
    for float fields); unknown keys are a ConfigError."""
    head, _, sub = key.partition(".")
    owner = getattr(base, head, None) if sub else base
    name = sub or head
    if (
        owner is None
        or not dataclasses.is_dataclass(owner)
        or name not in {f.name for f in dataclasses.fields(owner)}
    ):
        raise ConfigError(f"{where}: unknown key {key!r}")
    kind = field_types(type(owner))[name]
    if dataclasses.is_dataclass(kind):
        raise ConfigError(f"{where}: {key} must be a table of settings, got {value!r}")
    if isinstance(value, list):
        return tuple(value)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value
