"""The run directory: resolved config, history and proposal tables, checkpoints; every file written atomically.

Layout (DESIGN.md): config.yaml, env.json, history.csv, proposals.csv, checkpoints/reference.pt,
checkpoints/iter-NNNN.pt, final.pt, final.onnx, widths.json, channels.png, trajectory.png.
"""

from __future__ import annotations

import csv
import io
import json
import os
import platform
from dataclasses import dataclass
from pathlib import Path

import torch

from netadapt.errors import ConfigError, RunError
from netadapt.io import write_json_atomic, write_text_atomic

__all__ = ["RunDir", "read_rows", "write_rows", "environment"]

HISTORY_FIELDS = ("iteration", "group", "width", "widths", "resource", "target", "score", "seconds")
PROPOSAL_FIELDS = ("iteration", "parent", "group", "width", "resource", "status", "score", "seconds", "error")


def write_rows(path: Path, fields: tuple[str, ...], rows: list[dict]) -> None:
    """Write rows as CSV (atomically); extra keys (metrics) become columns after `fields`, in first-seen order."""
    columns = list(fields)
    for row in rows:
        columns += [k for k in row if k not in columns]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row.get(k, "") for k in columns})
    write_text_atomic(path, buf.getvalue())


def read_rows(path: Path) -> list[dict]:
    """Rows of a CSV written by `write_rows`, with numbers parsed back; a malformed file is a RunError."""
    if not path.is_file():
        return []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except (csv.Error, UnicodeDecodeError) as err:
        raise RunError(f"{path}: unreadable CSV ({err}); restore it or start a new run") from None
    return [{k: _parse(v) for k, v in row.items()} for row in rows]


def _parse(text):
    if text is None or text == "":
        return None
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def environment(threads: int | None = None) -> dict:
    """Versions, device and threads, for env.json."""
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
    if threads is not None:
        env["resource_threads"] = threads
    from netadapt import __version__

    env["netadapt"] = __version__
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

    @property
    def reference_checkpoint(self) -> Path:
        return self.checkpoints / "reference.pt"

    def prepare(self, resume: bool, force: bool, config_text: str) -> None:
        """Create the directory; refuse an existing run unless resuming (same config) or forced."""
        config_path = self.file("config.yaml")
        if self.path.exists() and any(self.path.iterdir()):
            if resume:
                if not config_path.is_file():
                    raise ConfigError(f"{self.path}: --resume needs a run directory, but it has no config.yaml")
                if config_path.read_text(encoding="utf-8") != config_text:
                    raise ConfigError(f"{self.path}: the config differs from the one this run started with; "
                                      f"resume with the same config and --set values, or start a new --out")
                return
            if not force:
                raise ConfigError(f"{self.path}: run directory exists; use --resume to continue it or --force "
                                  f"to start over")
            for child in ("history.csv", "proposals.csv", "final.pt", "final.onnx", "widths.json",
                          "summary.json", "baseline.csv"):
                if self.file(child).exists():
                    self.file(child).unlink()
            if self.checkpoints.exists():
                for ckpt in self.checkpoints.glob("*.pt"):
                    ckpt.unlink()
        elif resume:
            raise ConfigError(f"{self.path}: nothing to resume (no such run directory)")
        self.checkpoints.mkdir(parents=True, exist_ok=True)
        write_text_atomic(config_path, config_text)

    def write_env(self, threads: int | None) -> None:
        write_json_atomic(self.file("env.json"), environment(threads))

    def history(self) -> list[dict]:
        return read_rows(self.file("history.csv"))

    def proposals(self) -> list[dict]:
        return read_rows(self.file("proposals.csv"))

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
            return json.loads(path.read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise RunError(f"{path}: unreadable JSON ({err})") from None
