"""A latency table for this machine, built on first use and cached per device (`resource.table: auto`).

A table describes the device that measured it: on another processor (another ISA, another channel block, another
runtime version) its times are another machine's. `resource.table: auto` asks for a table of this machine: the
cached one when a table for this model, input size and device fingerprint exists, else a new one built with
`netadapt build-lut`'s procedure and written (atomically) to the cache. The cache is per fingerprint, and the
fingerprint holds the runtime's version, so a runtime upgrade builds anew.

The cache lives in `$NETADAPT_CACHE`, else `$XDG_CACHE_HOME/netadapt`, else `~/.cache/netadapt`, as
`tables/<fingerprint key>/<model>-<HxW>-<backend>-<threads>t.csv` (with its .json).
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from netadapt.errors import ConfigError
from netadapt.latency.build_lut import BuildOptions, build_table, model_summary
from netadapt.latency.fingerprint import device_fingerprint, fingerprint_from_json
from netadapt.latency.settings import ModelSetup, TableSetup
from netadapt.latency.table import LatencyTable, table_paths

__all__ = ["AUTO", "MachineTable", "cache_root", "machine_table_path", "table_for_this_machine",
           "foreign_table_note", "same_device"]

AUTO = "auto"  # the resource.table value that asks for this machine's table


@dataclass(frozen=True)
class MachineTable:
    """This machine's table, where it came from (`built` or `cached`) and what building it cost."""

    table: LatencyTable
    path: Path
    origin: str  # "built" or "cached"
    seconds: float  # build time (this time, or when the cached one was built)

    def describe(self) -> str:
        device = self.table.meta.fingerprint.get("description", "this machine")
        if self.origin == "built":
            return f"built a latency table for this machine in {self.seconds:.0f} s: {self.path} ({device})"
        return (f"latency table for this machine, cached: {self.path} ({device}; it took {self.seconds:.0f} s to "
                f"build)")


def cache_root() -> Path:
    """Where netadapt caches what it measures on this machine."""
    for variable, sub in (("NETADAPT_CACHE", ""), ("XDG_CACHE_HOME", "netadapt")):
        value = os.environ.get(variable)
        if value:
            return Path(value).expanduser() / sub if sub else Path(value).expanduser()
    return Path.home() / ".cache" / "netadapt"


def _model_key(setup: TableSetup) -> str:
    return hashlib.sha256(f"{model_summary(setup)} g{setup.netadapt.granularity}".encode()).hexdigest()[:10]


def machine_table_path(setup: TableSetup, opts: BuildOptions) -> Path:
    """The cache path of this machine's table for the configured model, input size, runtime and threads."""
    key = device_fingerprint(opts.backend, opts.device, opts.threads).key
    h, w = setup.input_size
    name = f"{setup.model.name}-{_model_key(setup)}-{h}x{w}-{opts.backend}-{opts.device}-{opts.threads}t.csv"
    return cache_root() / "tables" / key / name


def _cached(path: Path, opts: BuildOptions, setup: ModelSetup) -> LatencyTable | None:
    """The table at `path` if it is one of this device for this model; None where it must be built."""
    csv_path, json_path = table_paths(path)
    if not (csv_path.is_file() and json_path.is_file()):
        return None
    try:
        table = LatencyTable.read(csv_path)
    except ConfigError:
        return None  # unreadable (a kill during a write cannot leave one; a hand edit can): built again
    here = device_fingerprint(opts.backend, opts.device, opts.threads)
    meta = table.meta
    if (meta.fingerprint.get("key") != here.key or meta.model != model_summary(setup)
            or tuple(meta.input_size) != tuple(setup.input_size) or meta.granularity != opts.granularity
            or meta.measurement.get("passes", 1) != opts.passes):  # a table of fewer passes is built again
        return None
    return table


def table_for_this_machine(setup: TableSetup, progress: Callable[[str], None] | None = None,
                           opts: BuildOptions | None = None) -> MachineTable:
    """This machine's table for `setup`: from the cache, or built now (printed through `progress`) and cached."""
    opts = (opts or BuildOptions.from_config(setup)).resolved()
    path = machine_table_path(setup, opts)
    table = _cached(path, opts, setup)
    if table is not None:
        return MachineTable(table, table_paths(path)[0], "cached", float(table.meta.build_seconds or 0.0))
    if progress is not None:
        progress(f"resource.table: auto: no latency table for this machine yet; building one "
                 f"({device_fingerprint(opts.backend, opts.device, opts.threads).describe()})")
    path.parent.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    table, _ = build_table(setup, opts, path, progress=progress)
    return MachineTable(table, table_paths(path)[0], "built", time.perf_counter() - started)


def same_device(table: LatencyTable, backend: str, device: str, threads: int) -> bool | None:
    """Whether `table` was measured on the device this machine's timing runs on; None when it prices another
    kind of target by design (an estimate, another runtime or device: a TX2, a GPU)."""
    meta = table.meta
    if meta.method != "measured" or meta.backend != backend or meta.device != device:
        return None
    return meta.fingerprint.get("key") == device_fingerprint(backend, device, threads).key


def foreign_table_note(table: LatencyTable, backend: str, device: str, threads: int) -> str | None:
    """One line when `table` was measured on another device than this machine's timing (`backend` on `device`
    with `threads`), naming both devices and the fix; None when it was measured here, or when it prices another
    kind of target by design (a TX2 estimate, a GPU)."""
    if same_device(table, backend, device, threads) is not False:
        return None
    meta = table.meta
    here = device_fingerprint(backend, device, threads)
    stored = fingerprint_from_json(meta.fingerprint)
    built = meta.date[:10] or "on an unknown date"
    theirs = (stored.describe() if stored is not None
              else f"an unrecorded device ({meta.machine or 'unknown'}, built {built})")
    what = "; ".join(here.differences(stored)[:3]) if stored is not None else ""
    return (f"latency table {table.source} was measured on {theirs}, not on this machine ({here.describe()})"
            f"{': ' + what if what else ''}; its times describe that device. To prune for this machine, set "
            f"resource.table: auto (a table built here on first use, then cached) or run netadapt build-lut CONFIG")
