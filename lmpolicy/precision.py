"""One answer to "is bf16 fast here?", and every dtype setting resolved from it.

Every precision choice of the product (``model.dtype``, ``sft.base_dtype``,
``sft.mixed_precision``, ``grpo.mixed_precision``, the rollout workers' model, the SFT note
refresh, the demo's evaluation) defaults to ``auto`` and is resolved here, so that one
machine fact decides them all and an explicit ``bfloat16`` / ``float32`` always wins.

Why this matters: on a CPU without bf16 instructions (AVX2 only: most AMD EPYC before Zen 4,
older Intel, laptops, many cloud VMs) torch runs a bf16 matmul through a slow emulated path;
measured on an AMD EPYC (AVX2), one thread, 512x576 @ 576x1536: fp32 11.5 ms, bf16 763 ms
(66x slower), and ``sft=cpu`` with a bf16 base took 125-230 s per step instead of 3-4 s.
On a CPU with AMX the opposite holds (bf16 prefill ~3x faster than fp32).

How it decides: from the CPU's feature flags, not from a micro-benchmark. The flags that
give bf16 matmuls in hardware are ``amx_bf16`` (Intel Sapphire Rapids and later) and
``avx512_bf16`` (Intel Cooper Lake, AMD Zen 4 and later); oneDNN, which torch uses for CPU
bf16 GEMMs, has kernels for both. A flag read is free, deterministic and cannot be fooled
by a busy machine (on a loaded 2-core box a timing of a few milliseconds can flip either
way), and it needs no cache file that goes stale when a disk image moves to another CPU.
``bench/precision_bench.py`` (``make bench``) times both paths beside the decision, so a
wrong answer on some CPU shows up as a measured ratio, not as a guess.

``NARROWPASS_CPU_BF16=0`` / ``=1`` forces the answer (to measure the fp32 path on a machine
with AMX, or to override a CPU whose flags mislead); any other value is an error.
"""

from __future__ import annotations

import os
import sys
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any

import torch

from geomjax.errors import UserError

ENV_OVERRIDE = "NARROWPASS_CPU_BF16"
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")


class PrecisionError(UserError):
    """A dtype or precision setting is unusable; the message names the setting."""


@dataclass(frozen=True)
class CpuBf16:
    """The CPU's answer and where it came from (written into every run's config.json)."""

    fast: bool
    reason: str


def _cpu_flags() -> set[str] | None:
    """The CPU feature flags of /proc/cpuinfo, or None where there is no such file."""
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        return None
    return set()


@lru_cache(maxsize=1)
def cpu_bf16() -> CpuBf16:
    """Whether bf16 matmuls run in hardware on this CPU (cached for the process)."""
    forced = os.environ.get(ENV_OVERRIDE)
    if forced is not None and forced.strip() != "":
        value = forced.strip().lower()
        if value not in ("0", "1", "true", "false", "yes", "no"):
            raise PrecisionError(f"{ENV_OVERRIDE}={forced!r}: expected 0 or 1 (unset: decide from the CPU)")
        fast = value in ("1", "true", "yes")
        return CpuBf16(fast, f"{ENV_OVERRIDE}={forced.strip()}")
    flags = _cpu_flags()
    if flags is None:  # not Linux: torch's own view of the CPU's vector unit
        capability = str(torch.backends.cpu.get_cpu_capability())
        fast = "AMX" in capability.upper()
        return CpuBf16(fast, f"torch cpu capability {capability}")
    found = [f for f in BF16_CPU_FLAGS if f in flags]
    if found:
        return CpuBf16(True, f"cpu flag {found[0]}")
    return CpuBf16(False, f"no {' / '.join(BF16_CPU_FLAGS)} in the cpu flags "
                          f"(torch: {torch.backends.cpu.get_cpu_capability()})")


def bf16_fast(device: torch.device | str | None = None) -> bool:
    """Is bf16 fast on ``device`` (default: the CPU)? A GPU answers for itself."""
    dev = torch.device(device) if device is not None else torch.device("cpu")
    if dev.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if dev.type == "cpu":
        return cpu_bf16().fast
    return False  # mps and others: no measured bf16 path here


_DTYPES = {"float32": torch.float32, "fp32": torch.float32, "bfloat16": torch.bfloat16,
           "bf16": torch.bfloat16, "float16": torch.float16, "fp16": torch.float16}


def storage_dtype(name: str | None, device: torch.device, setting: str = "model.dtype") -> torch.dtype:
    """A weights' dtype: ``auto`` -> bf16 where it is fast (GPU with bf16, CPU with bf16
    instructions), fp16 on an older GPU, else fp32; an explicit name wins."""
    name = "auto" if name is None else str(name)
    if name == "auto":
        if device.type == "cuda":
            return torch.bfloat16 if bf16_fast(device) else torch.float16
        return torch.bfloat16 if bf16_fast(device) else torch.float32
    if name not in _DTYPES:
        raise PrecisionError(f"{setting}={name}: expected auto, float32, bfloat16 or float16")
    if _DTYPES[name] is torch.float16 and device.type == "cpu":
        raise PrecisionError(f"{setting}=float16: not on the CPU (use float32 or bfloat16)")
    return _DTYPES[name]


def mixed_precision(name: str | bool | None, device: torch.device, setting: str) -> str:
    """Accelerate's ``mixed_precision``: ``auto`` -> bf16 where it is fast, fp16 on a GPU
    without bf16, else ``no``; ``no`` (YAML's bare ``no`` reads as false), bf16, fp16 as named."""
    name = "no" if name is False else ("auto" if name is None else str(name))
    if name == "auto":
        if device.type == "cuda":
            return "bf16" if bf16_fast(device) else "fp16"
        return "bf16" if bf16_fast(device) else "no"
    if name not in ("no", "bf16", "fp16"):
        raise PrecisionError(f"{setting}={name}: expected auto, no, bf16 or fp16")
    if name == "fp16" and device.type != "cuda":
        raise PrecisionError(f"{setting}=fp16: only on a GPU (use bf16 on the CPU)")
    return name


def dtype_name(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def report(device: torch.device, **resolved: Any) -> dict:
    """The resolved precision of a run: the hardware answer plus every setting's value,
    as written to config.json (``precision``) and printed once at start."""
    info = cpu_bf16()
    out = {"device": str(device), "bf16_fast": bf16_fast(device),
           "cpu_bf16": asdict(info)}
    out.update({k: dtype_name(v) if isinstance(v, torch.dtype) else v for k, v in resolved.items()})
    return out


def announce(command: str, precision: dict) -> None:
    """The one start-up line that says which precision this run took, and why."""
    settings = ", ".join(f"{k}={v}" for k, v in precision.items()
                         if k not in ("device", "bf16_fast", "cpu_bf16"))
    print(f"{command}: precision on {precision['device']}: {settings} "
          f"(bf16 fast: {'yes' if precision['bf16_fast'] else 'no'}; "
          f"{precision['cpu_bf16']['reason']})", file=sys.stderr, flush=True)


__all__ = ["BF16_CPU_FLAGS", "CpuBf16", "ENV_OVERRIDE", "PrecisionError", "announce", "bf16_fast",
           "cpu_bf16", "dtype_name", "mixed_precision", "report", "storage_dtype"]
