"""Waiting for a quiet shared machine before timing, and how busy other processes kept it meanwhile (Linux,
/proc): a figure measured under load is flagged rather than silently kept."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time

__all__ = ["OtherLoad", "busy_fraction", "cpu_times", "run_watched", "tree_ticks", "wait_until_quiet"]


def cpu_times() -> tuple[int, int]:
    """All CPUs' ticks since boot, in all and idle (/proc/stat)."""
    with open("/proc/stat", encoding="ascii") as fh:
        fields = [int(v) for v in fh.readline().split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields), idle


def busy_fraction(seconds: float = 2.0) -> float:
    """Share of all CPUs busy over `seconds` (this process sleeps meanwhile, so it is everyone else)."""
    total0, idle0 = cpu_times()
    time.sleep(seconds)
    total1, idle1 = cpu_times()
    return 1.0 - (idle1 - idle0) / max(1, total1 - total0)


def wait_until_quiet(threshold: float = 0.15, checks: int = 3, max_wait: float = 1800.0) -> float:
    """Block until `checks` consecutive samples show the CPUs below `threshold` busy; return seconds waited."""
    if not os.path.exists("/proc/stat"):
        return 0.0
    start, calm = time.time(), 0
    while True:
        while calm < checks:
            busy = busy_fraction()
            calm = calm + 1 if busy < threshold else 0
            if calm == 0:
                print(f"machine busy ({busy:.0%} of CPUs), waiting", file=sys.stderr, flush=True)
            if time.time() - start > max_wait:
                print("machine still busy; measuring anyway", file=sys.stderr, flush=True)
                return time.time() - start
        # Others wait the same way: a random pause, then a last look, so two waiters do not start together.
        time.sleep(random.uniform(0.0, 10.0))
        if busy_fraction() < threshold:
            return time.time() - start
        calm = 0


def tree_ticks(root: int) -> int:
    """CPU ticks (user + system, with reaped children) of a process and its live descendants."""
    total = 0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        ppid, ticks = int(fields[1]), sum(int(v) for v in fields[11:15])
        if int(pid) == root or _is_descendant(int(pid), ppid, root):
            total += ticks
    return total


def _is_descendant(pid: int, ppid: int, root: int) -> bool:
    while ppid > 1:
        if ppid == root:
            return True
        try:
            with open(f"/proc/{ppid}/stat", encoding="ascii") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except OSError:
            return False
    return False


class OtherLoad:
    """`with OtherLoad() as load: ...`: afterwards `load.share` is the share of all CPUs that other processes (not
    this one or its children) kept busy meanwhile; 0 where /proc is not there."""

    share: float = 0.0

    def __enter__(self) -> "OtherLoad":
        self._live = os.path.exists("/proc/stat")
        if self._live:
            self._start = (*cpu_times(), tree_ticks(os.getpid()))
        return self

    def __exit__(self, *exc) -> None:
        if not self._live:
            return
        (total0, idle0, mine0), (total1, idle1, mine1) = self._start, (*cpu_times(), tree_ticks(os.getpid()))
        busy = (total1 - total0) - (idle1 - idle0)
        self.share = max(0.0, (busy - (mine1 - mine0)) / max(1, total1 - total0))


def run_watched(command: list[str], interval: float = 5.0) -> tuple[int, dict[str, float]]:
    """Run `command`; sample how busy the CPUs were with other processes while it ran (mean and worst interval)."""
    ncpu = os.cpu_count() or 1
    proc = subprocess.Popen(command)
    shares = []
    total0, idle0 = cpu_times()
    mine0 = tree_ticks(proc.pid)
    while proc.poll() is None:
        time.sleep(interval)
        total1, idle1 = cpu_times()
        mine1 = tree_ticks(proc.pid)
        busy = (total1 - total0) - (idle1 - idle0)
        if total1 > total0 and proc.poll() is None:
            shares.append(max(0.0, (busy - (mine1 - mine0)) / (total1 - total0)))
        total0, idle0, mine0 = total1, idle1, mine1
    stats = {"others_mean": float(sum(shares) / len(shares)) if shares else 0.0,
             "others_max": float(max(shares)) if shares else 0.0, "samples": len(shares), "cpus": ncpu}
    return proc.returncode, stats
