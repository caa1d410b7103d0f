"""Wait until the shared machine is quiet before timing: no other process using a noticeable share of the CPUs."""

from __future__ import annotations

import os
import sys
import time

__all__ = ["busy_fraction", "wait_until_quiet"]


def _cpu_times() -> tuple[int, int]:
    with open("/proc/stat", encoding="ascii") as fh:
        fields = [int(v) for v in fh.readline().split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields), idle


def busy_fraction(seconds: float = 2.0) -> float:
    """Share of all CPUs busy over `seconds` (this process sleeps meanwhile, so it is everyone else)."""
    total0, idle0 = _cpu_times()
    time.sleep(seconds)
    total1, idle1 = _cpu_times()
    return 1.0 - (idle1 - idle0) / max(1, total1 - total0)


def wait_until_quiet(threshold: float = 0.15, checks: int = 3, max_wait: float = 1800.0) -> float:
    """Block until `checks` consecutive samples show the CPUs below `threshold` busy; return seconds waited."""
    if not os.path.exists("/proc/stat"):
        return 0.0
    start, calm = time.time(), 0
    while calm < checks:
        busy = busy_fraction()
        calm = calm + 1 if busy < threshold else 0
        if calm == 0:
            print(f"machine busy ({busy:.0%} of CPUs), waiting", file=sys.stderr, flush=True)
        if time.time() - start > max_wait:
            print("machine still busy; measuring anyway", file=sys.stderr, flush=True)
            break
    return time.time() - start
