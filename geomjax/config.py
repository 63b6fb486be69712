"""Frozen config dataclasses from Hydra mappings, with names and types checked.

Every config group (densify, expert, baselines ...) is a frozen dataclass whose field
defaults fix the types; a typo in a YAML file or an override must fail with the setting
named, never pass silently or turn ``"true"`` into ``True`` by accident.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields


def config_from_mapping(cls, cfg: Mapping | None, group: str, error: type[Exception] = ValueError):
    """``cls(**cfg)`` with unknown keys and ill-typed values raising ``error`` naming
    ``group.field``. Types follow each field's default: bool (only a bool), int (an
    integral number, not a bool), float (a number, not a bool), tuple (of floats), None
    (a float or None), anything else converted by the default's type."""
    if cfg is None:
        return cls()
    data = dict(cfg.items())
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise error(f"{group}.{unknown[0]}: unknown setting (known: {', '.join(sorted(known))})")
    typed = {}
    for name, value in data.items():
        default = getattr(cls, name)
        try:
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise TypeError
                typed[name] = value
            elif isinstance(default, tuple):
                if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
                    raise TypeError
                typed[name] = tuple(float(v) for v in value)
            elif isinstance(default, int):
                if isinstance(value, bool) or float(value) != int(value):
                    raise TypeError
                typed[name] = int(value)
            elif isinstance(default, float):
                if isinstance(value, bool):
                    raise TypeError
                typed[name] = float(value)
            elif default is None:
                typed[name] = None if value is None else float(value)
            else:
                typed[name] = type(default)(value)
        except (TypeError, ValueError):
            raise error(f"{group}.{name}: bad value {value!r}") from None
    try:
        return cls(**typed)
    except ValueError as err:
        raise error(str(err)) from None
