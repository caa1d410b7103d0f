"""One run, one writer: `RunLock(run_dir)` holds DIR/run.lock for as long as a run writes there.

The lock is an exclusive `flock` on the lock file, which the kernel drops when its holder exits, however it
exits (SIGKILL, a crash, a reboot): a lock left by a dead process is stale and the next run takes it over. The
file names the holder (pid, host, start time, command), so a refused run says who holds the directory. Where
`flock` is a no-op (some network filesystems) the pid is checked as well: a file naming a live process on this
host is held. Without `fcntl` (Windows) the file is created with O_EXCL and a lock whose pid is dead on this
host is stale.
"""

from __future__ import annotations

import errno
import json
import os
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from netadapt.errors import ConfigError, NetadaptError, RunError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None

__all__ = ["LOCK_NAME", "RunLocked", "LockHolder", "RunLock", "check_unlocked", "pid_alive"]

LOCK_NAME = "run.lock"
_HELD: dict[Path, "RunLock"] = {}  # the locks this process holds, by lock-file path


class RunLocked(NetadaptError):
    """The run directory is in use by another live process (exit code 2: the command was refused)."""


@dataclass(frozen=True)
class LockHolder:
    """Who wrote a lock file."""

    pid: int
    host: str
    started: str = ""
    proc_start: int | None = None
    command: str = ""

    @classmethod
    def this_process(cls) -> "LockHolder":
        return cls(pid=os.getpid(), host=socket.gethostname(), started=time.strftime("%Y-%m-%d %H:%M:%S"),
                   proc_start=_proc_start(os.getpid()), command=" ".join(sys.argv)[:500])

    @classmethod
    def parse(cls, text: str) -> "LockHolder | None":
        try:
            raw = json.loads(text)
            return cls(pid=int(raw["pid"]), host=str(raw["host"]), started=str(raw.get("started", "")),
                       proc_start=raw.get("proc_start"), command=str(raw.get("command", "")))
        except (ValueError, KeyError, TypeError):
            return None

    def to_json(self) -> str:
        return json.dumps({"pid": self.pid, "host": self.host, "started": self.started,
                           "proc_start": self.proc_start, "command": self.command}) + "\n"

    def alive(self) -> bool:
        """True if this holder is a running process on this host (a pid reused by another process is not)."""
        if self.host != socket.gethostname() or not pid_alive(self.pid):
            return False
        now = _proc_start(self.pid)
        return self.proc_start is None or now is None or now == self.proc_start

    def describe(self) -> str:
        since = f", since {self.started}" if self.started else ""
        return f"pid {self.pid} on {self.host}{since}"


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    except OSError:
        return False
    return True


def _proc_start(pid: int) -> int | None:
    """The process's start time in clock ticks since boot (Linux), to tell a reused pid from its first owner."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _refusal(run_dir: Path, holder: LockHolder | None) -> RunLocked:
    who = holder.describe() if holder else "a process that has not written its name yet"
    fix = (f"wait for it to finish or stop it (kill {holder.pid}), then resume"
           if holder and holder.host == socket.gethostname() else
           f"wait for it to finish; if it is gone, delete {run_dir / LOCK_NAME}")
    return RunLocked(f"{run_dir}: in use by another netadapt run ({who}); {fix}")


class RunLock:
    """`with RunLock(run_dir):` holds the run directory's lock; a live holder elsewhere is `RunLocked`.

    `taken_over` is the holder of a stale lock this one replaced, else None.
    """

    def __init__(self, run_dir: str | Path):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_NAME
        self.taken_over: LockHolder | None = None
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> "RunLock":
        if self.held:
            return self
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ConfigError(f"{self.run_dir}: cannot create the run directory ({err.strerror}); choose another "
                              f"--out") from None
        me = LockHolder.this_process()
        for _ in range(20):
            fd = self._take_flock() if fcntl is not None else self._take_exclusive()
            if fd is None:
                continue
            try:
                previous = LockHolder.parse(_read_fd(fd))
                if previous is not None and previous.pid != me.pid and previous.alive():
                    raise _refusal(self.run_dir, previous)  # flock did not hold on this filesystem
                os.ftruncate(fd, 0)
                os.pwrite(fd, me.to_json().encode(), 0)
                os.fsync(fd)
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd
            if previous is not None and previous.pid != me.pid:
                self.taken_over = previous
            _HELD[self.path.resolve()] = self
            return self
        raise RunError(f"{self.path}: could not take the run directory's lock (it kept changing under us); "
                       f"try again")

    def _take_flock(self) -> int | None:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise RunError(f"{self.path}: cannot create the lock file ({err.strerror}); check the folder's "
                           f"permissions") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            text = _read_fd(fd)
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise _refusal(self.run_dir, LockHolder.parse(text)) from None
            raise RunError(f"{self.path}: cannot lock it ({err.strerror})") from None
        # The file may have been released and deleted between open and flock: then lock the new one.
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(self.path))
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            return None
        return fd

    def _take_exclusive(self) -> int | None:  # pragma: no cover - platforms without fcntl
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            pass
        holder = LockHolder.parse(self.path.read_text(encoding="utf-8", errors="replace"))
        if holder is not None and (holder.alive() or holder.host != socket.gethostname()):
            raise _refusal(self.run_dir, holder)
        if holder is None and time.time() - self.path.stat().st_mtime < 10:
            raise _refusal(self.run_dir, None)  # being written just now
        self.path.unlink(missing_ok=True)
        self.taken_over = holder
        return None

    def release(self) -> None:
        if self._fd is None:
            return
        _HELD.pop(self.path.resolve(), None)
        try:
            self.path.unlink(missing_ok=True)  # before unlocking, so a waiting process sees the file gone
        finally:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_fd(fd: int) -> str:
    try:
        return os.pread(fd, 4096, 0).decode("utf-8", errors="replace")
    except OSError:
        return ""


def check_unlocked(run_dir: str | Path) -> None:
    """Refuse a run directory that another live process holds; one this process holds is fine.

    For code that writes to a run directory without taking its lock (the engine called from Python).
    """
    path = Path(run_dir) / LOCK_NAME
    if not path.is_file() or path.resolve() in _HELD:
        return
    with RunLock(run_dir):  # refused if held; a stale file is taken over and removed on release
        pass
