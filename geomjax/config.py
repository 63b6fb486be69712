"""One typed reader for every config group: frozen dataclasses from Hydra mappings.

Every group (verifier, reward, densify, expert, baselines, eval, record, prompt ...) is a
frozen dataclass whose field annotations fix the types and whose fields are the only place
defaults and their documentation are written: each field is a :func:`setting` (default and
help text). The composer (:mod:`narrowpass.compose`) stores :func:`defaults_node` of each
dataclass in Hydra's ConfigStore as the group's default option, ``--help`` prints
:func:`settings_help`, and the YAML tree keeps only the presets that differ from them. A
typo in a preset or an override fails with ``group.field`` named; a string never turns
into a bool by accident (``"false"`` is rejected for a bool field, not read as ``True``).
"""

from __future__ import annotations

import numbers
import os
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import MISSING, Field, field, fields
from functools import cache
from pathlib import Path
from typing import Any


@cache
def _hints(cls) -> dict[str, object]:
    return typing.get_type_hints(cls)


def _convert(value, hint):
    """``value`` as type ``hint``, or TypeError/ValueError. Understood: bool, int, float,
    str, X | None, tuple[X, ...], Mapping / dict (kept as a plain dict)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg)
            except (TypeError, ValueError) as err:
                errors.append(err)
        raise TypeError(errors[0] if errors else "no type matched")
    if origin is tuple:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise TypeError("expected a list")
        item = typing.get_args(hint)[0]
        return tuple(_convert(v, item) for v in value)
    if origin in (Mapping, dict) or hint in (Mapping, dict) or origin is typing.Mapping:
        if not hasattr(value, "items"):
            raise TypeError("expected a mapping")
        return {str(k): v for k, v in value.items()}
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError("expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or isinstance(value, str):
            raise TypeError("expected an integer")
        if isinstance(value, numbers.Integral):  # exact, however large (a float would round it)
            return int(value)
        if float(value) != int(value):
            raise TypeError("expected an integer")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or isinstance(value, str):
            raise TypeError("expected a number")
        return float(value)
    if hint is str:
        if isinstance(value, (bool, int, float)) or value is None:
            raise TypeError("expected a string")
        return str(value)
    if hint is typing.Any or hint is object:
        return value
    raise TypeError(f"unsupported config type {hint!r}")


def config_from_mapping(cls, cfg: Mapping | None, group: str, error: type[Exception] = ValueError):
    """``cls(**cfg)`` with unknown keys and ill-typed values raising ``error`` naming
    ``group.field``; the dataclass's own ``__post_init__`` checks (ranges) follow and
    their ValueError is re-raised as ``error`` too. An instance of ``cls`` passes through,
    so every ``from_cfg`` accepts a typed config as well as a mapping."""
    if isinstance(cfg, cls):
        return cfg
    if cfg is None:
        return cls()
    data = dict(cfg.items())
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise error(f"{group}.{unknown[0]}: unknown setting (known: {', '.join(sorted(known))})")
    hints = _hints(cls)
    typed = {}
    for name, value in data.items():
        try:
            typed[name] = _convert(value, hints[name])
        except (TypeError, ValueError):
            raise error(f"{group}.{name}: bad value {value!r} (expected {_describe(hints[name])})") from None
    try:
        return cls(**typed)
    except ValueError as err:
        if isinstance(err, error):
            raise
        raise error(str(err)) from None


def _describe(hint) -> str:
    text = str(hint).replace("typing.", "").replace("<class '", "").replace("'>", "")
    return {"bool": "true or false", "int": "an integer", "float": "a number"}.get(text, text)


def check_fields(config, group: str, checks: Iterable[tuple[bool, str, str | None]],
                 error: type[Exception] = ValueError) -> None:
    """Raise ``error`` for the first failed ``(ok, field, what)`` check of a config dataclass,
    naming the setting as the user writes it: ``group.field=value: what`` (``what`` None:
    ``group.field: invalid value value``). The one range check of every config group."""
    for ok, key, what in checks:
        if not ok:
            value = getattr(config, key)
            if what is None:
                raise error(f"{group}.{key}: invalid value {value!r}")
            raise error(f"{group}.{key}={value!r}: {what}")


def setting(default: Any, help: str) -> Any:  # noqa: A002 - the metadata key Hydra users know
    """A config field: its default (a mutable dict or list is copied per instance) and the
    one-line documentation that ``narrowpass CMD --help`` prints for it."""
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata={"help": help})
    return field(default=default, metadata={"help": help})


def _default(f: Field) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return "???"  # required: Hydra's missing value


def plain_config(cfg: Any) -> Any:
    """A composed config (an OmegaConf DictConfig / ListConfig) as plain dicts and lists,
    resolved; anything else as it is. The one conversion of every layer: plain containers
    pickle, compare and go to JSON, where OmegaConf nodes do not all behave the same."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf
    except ImportError:  # pragma: no cover - omegaconf ships with hydra
        return cfg
    if isinstance(cfg, (DictConfig, ListConfig)):
        return OmegaConf.to_container(cfg, resolve=True)
    return cfg


def _plain(value: Any) -> Any:
    """A default as YAML writes it: tuples as lists, mappings as dicts."""
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def defaults_node(cls) -> dict[str, Any]:
    """The dataclass's defaults as a plain dict in field order: the group's default option in
    Hydra's ConfigStore (plain, not a structured node, so that types stay checked, and
    errors worded, by :func:`config_from_mapping` alone)."""
    return {f.name: _plain(_default(f)) for f in fields(cls)}


def settings_help(cls) -> list[tuple[str, Any, str]]:
    """``(name, default, help)`` of every field, in field order."""
    return [(f.name, _plain(_default(f)), f.metadata.get("help", "")) for f in fields(cls)]


# ------------------------------------------------------------------------------------
# the config tree: shipped in the package ``narrowpass_conf`` (the repository's conf/)

CONF_PACKAGE = "narrowpass_conf"


@cache
def conf_dir() -> Path:
    """The config tree's folder: $NARROWPASS_CONF, else the installed package data."""
    override = os.environ.get("NARROWPASS_CONF")
    if override:
        return Path(override).resolve()
    from importlib.resources import files

    return Path(str(files(CONF_PACKAGE))).resolve()


def conf_path(*parts: str) -> Path:
    """A file of the config tree, e.g. ``conf_path("prompt", "default.jinja")``."""
    return conf_dir().joinpath(*parts)


def load_yaml(*parts: str) -> dict:
    """One YAML file of the tree as a plain dict (tests and benchmarks read presets so)."""
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.load(conf_path(*parts)), resolve=True)
