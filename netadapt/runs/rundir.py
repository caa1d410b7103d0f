"""The run directory: resolved config, history and proposal tables, checkpoints; every file written atomically.

Layout (DESIGN.md): config.yaml, env.json, history.csv, proposals.csv, checkpoints/reference.pt,
checkpoints/iter-NNNN.pt, final.pt, final.onnx, widths.json, channels.png, trajectory.png; run.lock while a run
holds the directory. The CSV tables carry checksum sidecars (history.csv.sha256, ...) and are checked on load, as
checkpoints check their own; see docs/long-runs.md.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
import re
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

from netadapt.errors import ConfigError
from netadapt.io import (
    IntegrityError,
    checksum_path,
    read_bytes_checked,
    remove_stale_temp_files,
    write_bytes_checked,
    write_json_atomic,
    write_text_atomic,
)
from netadapt.runs.config import config_from_dict
from netadapt.runs.lock import LOCK_NAME, check_unlocked
from netadapt.schema import to_dict

__all__ = ["RunDir", "read_rows", "write_rows", "environment", "same_config", "HISTORY_COLUMNS", "PROPOSAL_COLUMNS"]

# Column types of the tables the engine reads back; metric columns (val_*) follow, typed by their values.
HISTORY_COLUMNS = {"iteration": int, "group": str, "width": int, "widths": str, "resource": float,
                   "target": float, "score": float, "seconds": float}
PROPOSAL_COLUMNS = {"iteration": int, "parent": str, "group": str, "width": int, "resource": float,
                    "status": str, "score": float, "seconds": float, "error": str}
HISTORY_FIELDS = tuple(HISTORY_COLUMNS)
PROPOSAL_FIELDS = tuple(PROPOSAL_COLUMNS)
_OUTPUTS = ("final.pt", "final.onnx", "widths.json", "summary.json", "budget_checks.json")
_TEMP_NAME = re.compile(r"^\..+\.tmp$")


def write_rows(path: Path, fields: tuple[str, ...], rows: list[dict]) -> None:
    """Write rows as CSV (atomically, with a checksum sidecar); extra keys (metrics) become columns after
    `fields`, in first-seen order."""
    columns = list(fields)
    for row in rows:
        columns += [k for k in row if k not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row.get(k, "") for k in columns})
    write_bytes_checked(path, buf.getvalue().encode("utf-8"))


def read_rows(path: Path, columns: dict[str, type] | None = None) -> list[dict]:
    """Rows of a CSV written by `write_rows`, with numbers parsed back; [] if the file does not exist.

    The file must match its checksum sidecar (if it has one), have every column of `columns` and that many
    fields on every line, and hold values of the declared types (str columns stay text even when they look
    like numbers); anything else is an IntegrityError naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        return []
    columns = columns or {}
    try:
        text = read_bytes_checked(path).decode("utf-8")
        reader = csv.reader(io.StringIO(text, newline=""))
        header = next(reader, None)
        if header is None:
            raise IntegrityError(f"{path}: empty file (no header line); {_FIX}")
        missing = [c for c in columns if c not in header]
        if missing:
            raise IntegrityError(f"{path}: missing columns {missing} (found {header}); {_FIX}")
        rows = []
        for line, fields in enumerate(reader, start=2):
            if len(fields) != len(header):
                raise IntegrityError(f"{path}:{line}: {len(fields)} fields where the header has {len(header)}; "
                                     f"{_FIX}")
            rows.append({name: _typed(path, line, name, value, columns.get(name))
                         for name, value in zip(header, fields)})
    except UnicodeDecodeError:
        raise IntegrityError(f"{path}: not UTF-8 text; {_FIX}") from None
    except csv.Error as err:
        raise IntegrityError(f"{path}: unreadable CSV ({err}); {_FIX}") from None
    return rows


_FIX = "the file is damaged: restore it, or rewind the run (docs/long-runs.md)"


def _typed(path: Path, line: int, name: str, text: str, kind: type | None):
    if text == "":
        return None
    if kind is str:
        return text
    value = _parse(text)
    if kind is int and not isinstance(value, int):
        raise IntegrityError(f"{path}:{line}: column {name!r} should be an integer, found {text!r}; {_FIX}")
    if kind is float and not isinstance(value, (int, float)):
        raise IntegrityError(f"{path}:{line}: column {name!r} should be a number, found {text!r}; {_FIX}")
    return value


def _parse(text):
    if text is None or text == "":
        return None
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def environment(threads: int | None = None, device: dict | None = None) -> dict:
    """Versions, device and threads, for env.json; `device`: the fingerprint of the device timed here."""
    import numpy
    import torch_pruning

    env = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "numpy": numpy.__version__,
        "torch_pruning": getattr(torch_pruning, "__version__", "unknown"),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
    try:
        import onnxruntime

        env["onnxruntime"] = onnxruntime.__version__
    except ImportError:
        env["onnxruntime"] = None
    try:
        from importlib.metadata import version

        env["openvino"] = version("openvino")
    except Exception:  # PackageNotFoundError: the openvino extra is not installed
        env["openvino"] = None
    if threads is not None:
        env["resource_threads"] = threads
    from netadapt.version import __version__

    env["netadapt"] = __version__
    if device is not None:
        env["device"] = device
    return env


@dataclass(frozen=True)
class RunDir:
    path: Path

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    def file(self, name: str) -> Path:
        return self.path / name

    def iteration_checkpoint(self, iteration: int) -> Path:
        return self.checkpoints / f"iter-{iteration:04d}.pt"

    def best_proposal_checkpoint(self, iteration: int) -> Path:
        return self.checkpoints / f"iter-{iteration:04d}-best.pt"

    def refined_proposal_checkpoint(self, iteration: int) -> Path:
        """The best proposal of the iteration in progress after `netadapt.refine`'s longer fine-tune."""
        return self.checkpoints / f"iter-{iteration:04d}-refined.pt"

    @property
    def reference_checkpoint(self) -> Path:
        return self.checkpoints / "reference.pt"

    def prepare(self, resume: bool, force: bool, config_text: str) -> None:
        """Create the directory; refuse an existing run unless resuming (same config) or forced.

        A directory another live process holds (run.lock) is refused; temp files that killed writes left behind
        are removed.
        """
        config_path = self.file("config.yaml")
        if self.path.is_dir():
            check_unlocked(self.path)
        if self._has_run():
            if resume:
                if not config_path.is_file():
                    raise ConfigError(f"{self.path}: --resume needs a run directory, but it has no config.yaml")
                if not same_config(config_path.read_text(encoding="utf-8"), config_text):
                    raise ConfigError(f"{self.path}: the config differs from the one this run started with; "
                                      f"resume with the same config and --set values, or start a new --out")
                self._remove_temp_files()
                return
            if not force:
                raise ConfigError(f"{self.path}: run directory exists; use --resume to continue it or --force "
                                  f"to start over")
            for child in ("history.csv", "proposals.csv", "baseline.csv", *_OUTPUTS):
                for path in (self.file(child), checksum_path(self.file(child))):
                    path.unlink(missing_ok=True)
            if self.checkpoints.exists():
                for ckpt in self.checkpoints.glob("*.pt"):
                    ckpt.unlink()
            self._remove_temp_files()
        elif resume:
            raise ConfigError(f"{self.path}: nothing to resume (no such run directory)")
        write_text_atomic(config_path, config_text)  # first: a directory with a config.yaml is a run to resume
        self.checkpoints.mkdir(parents=True, exist_ok=True)

    def _has_run(self) -> bool:
        """True if the directory holds anything but a lock file, temp files and an empty checkpoints folder
        (a run killed before it wrote its config.yaml left nothing to resume)."""
        if not self.path.is_dir():
            return False
        for child in self.path.iterdir():
            if child.name == LOCK_NAME or _TEMP_NAME.match(child.name):
                continue
            if child == self.checkpoints and child.is_dir() and not any(child.iterdir()):
                continue
            return True
        return False

    def _remove_temp_files(self) -> None:
        remove_stale_temp_files(self.path)
        remove_stale_temp_files(self.checkpoints)

    def rewind(self, iteration: int) -> None:
        """Forget iteration `iteration` and everything after it, so that a resume redoes them.

        The way past a damaged file: history and proposal rows from `iteration` on, their checkpoints and the
        final outputs are removed; iteration `iteration - 1`'s checkpoint must be intact.
        """
        from netadapt.runs.checkpoint import read_checkpoint

        history = self.history()
        if not 0 <= iteration <= len(history):
            raise ConfigError(f"{self.path}: cannot rewind to iteration {iteration}: the history has "
                              f"{len(history)} iterations (0..{len(history)})")
        if iteration > 0:
            read_checkpoint(self.iteration_checkpoint(iteration - 1))  # raises if that one is damaged too
        check_unlocked(self.path)
        self.write_history([r for r in history if r["iteration"] < iteration])
        self.write_proposals([r for r in self.proposals() if r["iteration"] < iteration])
        for ckpt in self.checkpoints.glob("iter-*.pt"):
            number = ckpt.stem.split("-")[1]
            if number.isdigit() and int(number) >= iteration:
                ckpt.unlink()
        for name in _OUTPUTS:
            self.file(name).unlink(missing_ok=True)

    def write_env(self, threads: int | None, device: dict | None = None) -> None:
        write_json_atomic(self.file("env.json"), environment(threads, device))

    def history(self) -> list[dict]:
        return read_rows(self.file("history.csv"), HISTORY_COLUMNS)

    def proposals(self) -> list[dict]:
        return read_rows(self.file("proposals.csv"), PROPOSAL_COLUMNS)

    def write_history(self, rows: list[dict]) -> None:
        write_rows(self.file("history.csv"), HISTORY_FIELDS, rows)

    def write_proposals(self, rows: list[dict]) -> None:
        write_rows(self.file("proposals.csv"), PROPOSAL_FIELDS, rows)

    def write_widths(self, widths: dict) -> None:
        write_json_atomic(self.file("widths.json"), widths)

    def read_json(self, name: str) -> dict | None:
        path = self.file(name)
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise IntegrityError(f"{path}: unreadable JSON ({err}); delete it and resume to write it again"
                                 ) from None
        if not isinstance(data, dict):
            raise IntegrityError(f"{path}: expected a JSON object, found {type(data).__name__}; delete it and "
                                 f"resume to write it again")
        return data


def same_config(saved_text: str, config_text: str) -> bool:
    """Whether a run or training started with `saved_text` (its config.yaml) may continue under `config_text`."""
    return _as_compared(saved_text) == _as_compared(config_text)


def _as_compared(config_text: str) -> object:
    """A run's config as compared on resume. Keys added to the config since the run started take their defaults,
    which keep the earlier behaviour; where the proposals run (`executor:`) may change between sessions, e.g. a run
    started on one machine continues on a Ray cluster; everything that decides the result may not."""
    raw = yaml.safe_load(config_text)
    try:
        compared = to_dict(config_from_dict(raw))
    except ConfigError:
        compared = raw  # not a config this version reads: compared as written, so it differs from any it reads
    if isinstance(compared, dict):
        compared.pop("executor", None)
    return compared
