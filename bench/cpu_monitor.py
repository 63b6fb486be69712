"""How busy the rest of the machine was while a benchmark section ran.

Benchmarks on a shared 2-core machine are only comparable when the machine was quiet;
every benchmark records this share next to its figures.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path


def cpu_name() -> str:
    """The CPU's model name (/proc/cpuinfo), recorded beside every benchmark's figures."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


class CpuMonitor:
    """CPU time used by *other* processes during a measurement (a noise indicator).

    From /proc/stat (all CPUs busy time) minus this process's own CPU time; reported as
    a fraction of the machine (1.0 = every core busy with something else).
    """

    def __init__(self):
        self.ok = os.path.exists("/proc/stat")
        self.hz = os.sysconf("SC_CLK_TCK") if self.ok else 100
        self.n = os.cpu_count() or 1

    def _busy(self) -> float:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        # user nice system idle iowait irq softirq steal ...
        return (v[0] + v[1] + v[2] + v[5] + v[6] + (v[7] if len(v) > 7 else 0)) / self.hz

    def start(self):
        if not self.ok:
            return None
        t = os.times()
        return (time.perf_counter(), self._busy(), t.user + t.system)

    def stop(self, snap) -> float | None:
        if snap is None:
            return None
        t = os.times()
        wall = time.perf_counter() - snap[0]
        other = (self._busy() - snap[1]) - (t.user + t.system - snap[2])
        return round(max(0.0, other) / max(wall * self.n, 1e-9), 3)
