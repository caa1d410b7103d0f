"""Atomic file writes: a temp file in the same folder, then os.replace, so a kill never leaves half a file.

A write that fails (a full disk, a read-only folder) leaves the previous file in place and raises `WriteFailed`
naming the file. A stop signal that arrives during a write is held until the write is done
(`netadapt.interrupt.deferred`). Files a run reads back can carry a checksum sidecar (`NAME.sha256`), so a file
changed or damaged after netadapt wrote it is an `IntegrityError` naming it, never silently used.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO, Iterator

from netadapt.errors import NetadaptError, RunError
from netadapt.interrupt import deferred

__all__ = ["WriteFailed", "IntegrityError", "atomic_path", "write_bytes_atomic", "write_text_atomic",
           "write_json_atomic", "sha256_hex", "checksum_path", "write_bytes_checked", "read_bytes_checked",
           "remove_stale_temp_files"]

_TEMP = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")  # what mkstemp(prefix=".NAME.", suffix=".tmp") makes


class WriteFailed(RunError):
    """A file could not be written (no space, no permission...); its previous version is unchanged."""

    def __init__(self, message: str, errno: int | None = None):
        super().__init__(message)
        self.errno = errno


class IntegrityError(NetadaptError):
    """A file netadapt wrote was truncated, edited or damaged afterwards (exit code 2, like other bad input)."""


def _write_failed(path: Path, err: OSError) -> WriteFailed:
    reason = err.strerror or str(err) or type(err).__name__
    return WriteFailed(f"{path}: could not write it ({reason}); its previous version, if any, is unchanged; "
                       f"free disk space or fix the folder's permissions and try again", err.errno)


def _fsync_folder(folder: Path) -> None:
    """Make the rename itself durable; some filesystems cannot fsync a folder, which is harmless here."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temp path beside `path`; on success it replaces `path`, on error it is removed.

    An OSError while writing becomes `WriteFailed` naming `path`; a stop signal waits until the write is done.
    """
    path = Path(path)
    with deferred():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        except OSError as err:
            raise _write_failed(path, err) from None
        tmp_path = Path(tmp)
        try:
            os.close(fd)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; a run's outputs get the usual permissions
            yield tmp_path
            with open(tmp_path, "rb") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp_path, path)
            _fsync_folder(path.parent)
        except OSError as err:
            raise _write_failed(path, err) from None
        finally:
            try:
                tmp_path.unlink(missing_ok=True)
            except OSError:
                pass


def _write_all(fh: BinaryIO, data: bytes) -> None:
    """Every byte of netadapt's atomic writes goes through here (tests patch it to fill the disk or go slow)."""
    fh.write(data)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            _write_all(fh, data)


def write_text_atomic(path: str | Path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=False) + "\n")


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def checksum_path(path: str | Path) -> Path:
    """The checksum sidecar of `path`: NAME.sha256 beside it."""
    path = Path(path)
    return path.with_name(path.name + ".sha256")


def _accepted_digests(sidecar: Path, path: Path) -> list[str]:
    try:
        raw = json.loads(sidecar.read_text(encoding="utf-8"))
        digests = raw["sha256"]
        if not isinstance(digests, list) or not all(isinstance(d, str) for d in digests):
            raise TypeError
        return digests
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        raise IntegrityError(f"{sidecar}: unreadable checksum file; delete it to accept {path.name} as it is, "
                             f"or restore both from a backup") from None


def write_bytes_checked(path: str | Path, data: bytes) -> None:
    """Write `data` atomically with a checksum sidecar that accepts the new content and the one it replaces.

    The sidecar is written first, so a kill between the two writes leaves an old file that still verifies.
    """
    path = Path(path)
    accepted = [sha256_hex(data)]
    if path.is_file():
        try:
            accepted.append(sha256_hex(path.read_bytes()))
        except OSError:
            pass
    with deferred():  # a stop signal waits for both writes
        write_json_atomic(checksum_path(path), {"file": path.name, "sha256": accepted})
        write_bytes_atomic(path, data)


def read_bytes_checked(path: str | Path) -> bytes:
    """The bytes of `path`, checked against its sidecar if it has one (files written before checksums have none).

    Deleting the sidecar is how a user accepts a file edited on purpose.
    """
    path = Path(path)
    data = path.read_bytes()
    sidecar = checksum_path(path)
    if sidecar.is_file() and sha256_hex(data) not in _accepted_digests(sidecar, path):
        raise IntegrityError(f"{path}: does not match its checksum in {sidecar.name}: the file was changed, truncated "
                             f"or damaged after netadapt wrote it; restore it, or delete {sidecar} to accept it "
                             f"as it is")
    return data


def remove_stale_temp_files(folder: str | Path) -> list[Path]:
    """Delete the temp files interrupted atomic writes left in `folder` (a SIGKILL skips their cleanup).

    Only call it while no other process writes to `folder` (a run holds its directory's lock).
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for child in folder.iterdir():
        if child.is_file() and _TEMP.match(child.name):
            child.unlink(missing_ok=True)
            removed.append(child)
    return removed
