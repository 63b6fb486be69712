"""Process-wide JAX settings, set in one place: float64 (x64) and the compilation cache.

``jax_enable_x64`` is global to a process, so it is switched on here and only here, the
first time anything asks for float64 (the verifier, the densifier, the expert all call
:func:`require_dtype`). The persistent compilation cache is on by default: the verifier
and densifier compile dozens of XLA programs (about a minute on two cores, 45 s before
the first verdict in the ``record`` GUI); with the cache a second process loads them in
seconds. ``runtime.compile_cache=null`` turns it off, ``auto`` puts it under the user's
cache folder ($XDG_CACHE_HOME or ~/.cache, then narrowpass/jax), anything else is a path.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

DTYPES = ("float32", "float64")


def require_dtype(dtype: str) -> str:
    """Check ``dtype`` and, for float64, switch JAX's x64 mode on (once, process-wide)."""
    if dtype not in DTYPES:
        raise ValueError(f"verifier.dtype must be float32 or float64, got {dtype!r}")
    if dtype == "float64":
        import jax

        if not jax.config.jax_enable_x64:
            jax.config.update("jax_enable_x64", True)
    return dtype


def resolve_cache_dir(value) -> str | None:
    """``auto``: $XDG_CACHE_HOME (or ~/.cache)/narrowpass/jax; null/empty: off; else a path."""
    if value is None or str(value).strip() in ("", "null", "none", "None"):
        return None
    if str(value) == "auto":
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        return os.path.join(base, "narrowpass", "jax")
    return str(Path(str(value)).expanduser())


def use_compilation_cache(cache_dir: str | None) -> None:
    """Point JAX's persistent compilation cache at ``cache_dir`` (None: leave it off)."""
    if not cache_dir:
        return
    import jax

    Path(cache_dir).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(cache_dir))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def configure(cfg: Mapping | None) -> str | None:
    """Apply a composed command config: its ``runtime`` group and ``verifier.dtype``.

    Returns the compilation-cache folder in use (None when off). Every command calls it
    right after composing its config (:func:`narrowpass.compose.compose_command`).
    """
    runtime = (cfg or {}).get("runtime") or {}
    cache_dir = resolve_cache_dir(runtime.get("compile_cache", "auto"))
    use_compilation_cache(cache_dir)
    verifier = (cfg or {}).get("verifier") or {}
    if "dtype" in verifier:
        require_dtype(str(verifier["dtype"]))
    return cache_dir
