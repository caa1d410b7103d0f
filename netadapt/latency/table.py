"""The latency lookup table (`LatencyTable`): per-layer-signature times for one target device and runtime.

A table is `NAME.csv` (one row per layer signature: the signature's fields, then median, p10, p90 in ms and the
number of timed calls) with `NAME.json` beside it (schema version, backend and version, device, threads, input
size, date, how it was measured or estimated, and the calibration). Signatures between measured grid points
are interpolated (linearly in channels; bilinearly in input x output channels for a dense conv); a signature
outside the grid, or of a family the table lacks, is an error naming it and the fix, never 0 ms.

Prediction is `intercept + sum over kinds of scale[kind] * sum of that kind's table times + reorder_ms *
reorder load`: the calibration, fitted on whole-network measurements, turns isolated kernel times into what the
whole network costs. The reorder load prices what no one-kernel model shows: ONNX Runtime runs convolutions in a
blocked layout (`align` channels per block), and a dense conv with fewer input channels than a block reads its
input through a layout reorder (measured in docs/latency.md, "What the table's error was").
"""

from __future__ import annotations

import bisect
import csv
import dataclasses
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from netadapt.errors import ConfigError
from netadapt.io import write_json_atomic, write_text_atomic
from netadapt.latency.signatures import SIGNATURE_FIELDS, LayerSignature

__all__ = ["SCHEMA_VERSION", "KINDS", "MEMORY_KINDS", "TableEntry", "Calibration", "TableMeta", "LatencyTable",
           "signature_kind", "kind_sums", "reorder_load", "table_paths"]

SCHEMA_VERSION = 1
TIMING_FIELDS = ("median_ms", "p10_ms", "p90_ms", "repeats")
KINDS = ("conv", "dwconv", "deconv", "resize", "add", "mul", "concat", "act", "maxpool")
MEMORY_KINDS = ("resize", "add", "mul", "concat", "act", "maxpool")  # memory-bound: one calibration scale


def signature_kind(sig: LayerSignature) -> str:
    """The calibration kind of a signature: dense or depthwise conv, or the op (deconv, resize, add, ...)."""
    if sig.op == "conv":
        return "dwconv" if sig.depthwise else "conv"
    return sig.op


@dataclass(frozen=True)
class TableEntry:
    """One measured (or estimated) signature."""

    signature: LayerSignature
    median_ms: float
    p10_ms: float
    p90_ms: float
    repeats: int


def reorder_load(signatures: Iterable[LayerSignature], block: int) -> float:
    """Million elements read through a layout reorder: for each dense conv with fewer input channels than a
    `block`, its input padded to one block. A constant one (the stem reading the image) ends in the intercept."""
    return sum(block * s.height * s.width for s in signatures
               if s.op == "conv" and s.groups == 1 and s.in_channels < block) / 1e6


@dataclass(frozen=True)
class Calibration:
    """Whole-network latency = intercept_ms + sum_k scale[k] * (sum of table times of kind k)
    + reorder_ms * (the reorder load, million elements)."""

    intercept_ms: float = 0.0
    scale: dict[str, float] = field(default_factory=lambda: {k: 1.0 for k in KINDS})
    fitted_on: int = 0
    fit_mape: float | None = None
    reorder_ms: float = 0.0

    def terms(self, sums: dict[str, float], reorder: float = 0.0) -> dict[str, float]:
        """The prediction's terms (ms): each kind's scaled table sum, the reorder term and the intercept."""
        scaled = {k: self.scale.get(k, 1.0) * v for k, v in sums.items()}
        return {**scaled, "reorder": self.reorder_ms * reorder, "intercept": self.intercept_ms}

    def apply(self, sums: dict[str, float], reorder: float = 0.0) -> float:
        return sum(self.terms(sums, reorder).values())


@dataclass(frozen=True)
class TableMeta:
    """What a table was built for and how; `check` compares it with a run config."""

    name: str
    backend: str
    backend_version: str
    device: str
    threads: int
    input_size: tuple[int, int]
    batch: int = 1
    granularity: int = 8
    align: int = 16
    method: str = "measured"
    how: str = ""
    date: str = ""
    machine: str = ""
    model: str = ""
    build_seconds: float | None = None
    measurement: dict[str, Any] = field(default_factory=dict)
    calibration: Calibration = field(default_factory=Calibration)
    # What a row's time is: "wall" (session.run of the one-kernel model) or "kernel" (ONNX Runtime profiler
    # kernel time, layout reorders excluded). Tables written before this key existed are wall time.
    signature_clock: str = "wall"
    # The device fingerprint of the machine that measured it (netadapt.latency.fingerprint), {} where none was
    # recorded (tables built before it existed, estimated tables).
    fingerprint: dict[str, Any] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION

    def target(self) -> str:
        """The device and runtime the table prices, in words: what a run on this table prunes for."""
        how = [self.backend if not self.backend_version or self.backend_version == "n/a"
               else f"{self.backend} {self.backend_version}"]
        if self.threads:
            how.append(f"{self.threads} thread{'s' if self.threads != 1 else ''}")
        method = "estimated" if self.method == "estimated" else "measured"
        if method not in self.backend:
            how.append(method)
        return f"{self.device}: {', '.join(how)}"

    def to_json(self) -> dict:
        out = dataclasses.asdict(self)
        out["input_size"] = list(self.input_size)
        return out

    @classmethod
    def from_json(cls, raw: dict, source: str) -> "TableMeta":
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: expected a JSON object of table metadata, found {type(raw).__name__}; "
                              f"rebuild the table with netadapt build-lut")
        if raw.get("schema_version") != SCHEMA_VERSION:
            raise ConfigError(f"{source}: schema_version: expected {SCHEMA_VERSION}, found "
                              f"{raw.get('schema_version')!r}; rebuild the table with netadapt build-lut")
        known = {f.name for f in dataclasses.fields(cls)}
        missing = [k for k in ("name", "backend", "backend_version", "device", "threads", "input_size")
                   if k not in raw]
        if missing:
            raise ConfigError(f"{source}: missing metadata keys {missing}; rebuild the table with netadapt build-lut")
        _check_meta(raw, source)
        values = {k: v for k, v in raw.items() if k in known}
        values["input_size"] = tuple(int(v) for v in raw["input_size"])
        values["calibration"] = Calibration(**raw.get("calibration") or {})
        if values.get("signature_clock", "wall") not in ("wall", "kernel"):
            raise ConfigError(f"{source}: signature_clock: expected 'wall' or 'kernel', found "
                              f"{values['signature_clock']!r}; rebuild the table with netadapt build-lut")
        return cls(**values)


# Load-time checks. Tables are not checksummed: a hand-edited table (a row re-measured, a calibration refitted)
# is legitimate as long as it is valid data, and these checks make anything else an error naming file and line.
_META_TYPES = {"name": str, "backend": str, "backend_version": str, "device": str, "threads": int, "batch": int,
               "granularity": int, "align": int, "method": str, "how": str, "date": str, "machine": str,
               "model": str, "build_seconds": float, "measurement": dict, "signature_clock": str,
               "fingerprint": dict}
_POSITIVE = ("batch", "granularity", "align")  # threads may be 0: a GPU table has no thread count
_CALIBRATION_KEYS = {"intercept_ms", "scale", "fitted_on", "fit_mape", "reorder_ms"}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_meta(raw: dict, source: str) -> None:
    def bad(key: str, wanted: str) -> ConfigError:
        return ConfigError(f"{source}: {key}: expected {wanted}, found {raw_get(key)!r}; fix the value or rebuild "
                           f"the table with netadapt build-lut")

    def raw_get(key: str) -> Any:
        node: Any = raw
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        return node

    for key, kind in _META_TYPES.items():
        if key not in raw or (raw[key] is None and kind is float):
            continue
        value = raw[key]
        if kind is int and (not isinstance(value, int) or isinstance(value, bool)):
            raise bad(key, "an integer")
        if kind is float and not _is_number(value):
            raise bad(key, "a number or null")
        if kind in (str, dict) and not isinstance(value, kind):
            raise bad(key, "a string" if kind is str else "a JSON object")
        if key in _POSITIVE and value < 1:
            raise bad(key, "an integer of at least 1")
        if key == "threads" and value < 0:
            raise bad(key, "a non-negative integer")
    size = raw["input_size"]
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in size)):
        raise bad("input_size", "[H, W], two positive integers")
    calibration = raw.get("calibration")
    if calibration is None:
        return
    if not isinstance(calibration, dict):
        raise bad("calibration", "a JSON object")
    unknown = sorted(set(calibration) - _CALIBRATION_KEYS)
    if unknown:
        raise ConfigError(f"{source}: calibration.{unknown[0]}: unknown key (allowed: "
                          f"{', '.join(sorted(_CALIBRATION_KEYS))}); fix it or rebuild the table with netadapt "
                          f"build-lut")
    for key in ("intercept_ms", "reorder_ms"):
        if key in calibration and not _is_number(calibration[key]):
            raise bad(f"calibration.{key}", "a number")
    scale = calibration.get("scale", {})
    if not isinstance(scale, dict) or not all(isinstance(k, str) and _is_number(v) for k, v in scale.items()):
        raise bad("calibration.scale", "an object of kind: number")
    fitted_on = calibration.get("fitted_on", 0)
    if not isinstance(fitted_on, int) or isinstance(fitted_on, bool) or fitted_on < 0:
        raise bad("calibration.fitted_on", "a non-negative integer")
    if calibration.get("fit_mape") is not None and not _is_number(calibration["fit_mape"]):
        raise bad("calibration.fit_mape", "a number or null")


def _entry_from_row(row: dict, where: str) -> TableEntry:
    """One CSV row as a TableEntry; a value of the wrong type or range is a ConfigError naming the line."""
    if None in row:
        raise ConfigError(f"{where}: malformed row (more fields than the header)")
    try:
        entry = TableEntry(LayerSignature.from_row(row), float(row["median_ms"]), float(row["p10_ms"]),
                           float(row["p90_ms"]), int(row["repeats"]))
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where}: malformed row ({err})") from None
    sig = entry.signature
    small = [f for f in SIGNATURE_FIELDS if f not in ("op", "fused") and getattr(sig, f) < 1]
    if small:
        raise ConfigError(f"{where}: malformed row ({small[0]} must be at least 1, found {getattr(sig, small[0])})")
    if not sig.op:
        raise ConfigError(f"{where}: malformed row (empty op)")
    times = (entry.p10_ms, entry.median_ms, entry.p90_ms)
    if not all(math.isfinite(t) and t >= 0 for t in times):
        raise ConfigError(f"{where}: malformed row (times must be finite and non-negative, found p10 "
                          f"{entry.p10_ms}, median {entry.median_ms}, p90 {entry.p90_ms})")
    if not entry.p10_ms <= entry.median_ms <= entry.p90_ms:
        raise ConfigError(f"{where}: malformed row (expected p10 <= median <= p90, found {entry.p10_ms}, "
                          f"{entry.median_ms}, {entry.p90_ms})")
    if entry.repeats < 0:
        raise ConfigError(f"{where}: malformed row (repeats must be at least 0, found {entry.repeats})")
    return entry


def table_paths(path: str | Path) -> tuple[Path, Path]:
    """(NAME.csv, NAME.json) for a table given as either file or as the bare NAME."""
    path = Path(path)
    base = path.with_suffix("") if path.suffix in (".csv", ".json") else path
    return base.with_name(base.name + ".csv"), base.with_name(base.name + ".json")


def kind_sums(times: Iterable[tuple[LayerSignature, float]]) -> dict[str, float]:
    sums = {k: 0.0 for k in KINDS}
    for sig, ms in times:
        sums[signature_kind(sig)] += ms
    return sums


class _FamilyGrid:
    """The measured points of one signature family: a dense (in x out) grid (convs, and concat over its two
    inputs), or a line for cin == cout kinds.

    Interpolation stays within a residue class of `align` where the class has points on both sides: ONNX Runtime
    pads channels to its vector block (16 floats with AVX-512), so 56 channels cost what 64 do, and a line
    through 48 and 64 would miss that step.
    """

    def __init__(self, entries: list[TableEntry], align: int):
        sig = entries[0].signature
        self.line = sig.is_line
        self.align = align
        self.values: dict[tuple[int, int], float] = {}
        for e in entries:
            self.values[(e.signature.in_channels, e.signature.out_channels)] = e.median_ms
        self.cins = sorted({k[0] for k in self.values})
        self.couts = sorted({k[1] for k in self.values})

    def _bracket(self, axis: list[int], value: int) -> tuple[int, int, float] | None:
        if value < axis[0] or value > axis[-1]:
            return None
        i = bisect.bisect_left(axis, value)
        if axis[i] == value:
            return value, value, 0.0
        same = [a for a in axis if a % self.align == value % self.align]
        if len(same) >= 2 and same[0] <= value <= same[-1]:
            axis = same
            i = bisect.bisect_left(axis, value)
        lo, hi = axis[i - 1], axis[i]
        return lo, hi, (value - lo) / (hi - lo)

    def lookup(self, cin: int, cout: int) -> float | None:
        if self.line:
            if cin != cout:
                return None
            b = self._bracket(self.cins, cin)
            if b is None:
                return None
            lo, hi, t = b
            return (1 - t) * self.values[(lo, lo)] + t * self.values[(hi, hi)]
        bi, bo = self._bracket(self.cins, cin), self._bracket(self.couts, cout)
        if bi is None or bo is None:
            return None
        (i0, i1, ti), (o0, o1, to) = bi, bo
        corners = [self.values.get(k) for k in ((i0, o0), (i0, o1), (i1, o0), (i1, o1))]
        if any(c is None for c in corners):
            return None
        v00, v01, v10, v11 = corners
        return (1 - ti) * ((1 - to) * v00 + to * v01) + ti * ((1 - to) * v10 + to * v11)


class LatencyTable:
    """Per-signature latencies with metadata; predicts a network's latency from its signatures."""

    def __init__(self, meta: TableMeta, entries: Iterable[TableEntry], source: str = "<memory>"):
        self.meta = meta
        self.source = source
        # keyed by the canonical spelling, so rows written as "bn" price today's "bias" (the same kernel)
        self.entries: dict[LayerSignature, TableEntry] = {e.signature.canonical(): e for e in entries}
        families: dict[tuple, list[TableEntry]] = {}
        for e in self.entries.values():
            families.setdefault(e.signature.family(), []).append(e)
        self._grids = {key: _FamilyGrid(group, meta.align) for key, group in families.items()}
        self._cache: dict[LayerSignature, float] = {}

    def __len__(self) -> int:
        return len(self.entries)

    # ---- reading and writing -------------------------------------------------------------------------------
    def write(self, path: str | Path) -> tuple[Path, Path]:
        """Write NAME.csv and NAME.json atomically."""
        csv_path, json_path = table_paths(path)
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\n")
        writer.writerow(SIGNATURE_FIELDS + TIMING_FIELDS)
        for e in sorted(self.entries.values(), key=lambda e: tuple(str(v).zfill(8) for v in e.signature.family())
                        + (e.signature.in_channels, e.signature.out_channels)):
            s = e.signature
            writer.writerow([getattr(s, f) for f in SIGNATURE_FIELDS]
                            + [f"{e.median_ms:.6f}", f"{e.p10_ms:.6f}", f"{e.p90_ms:.6f}", e.repeats])
        write_text_atomic(csv_path, buffer.getvalue())
        meta = dataclasses.replace(self.meta, name=csv_path.stem)
        write_json_atomic(json_path, {**meta.to_json(), "csv": csv_path.name})
        return csv_path, json_path

    @classmethod
    def read(cls, path: str | Path) -> "LatencyTable":
        csv_path, json_path = table_paths(path)
        for p in (csv_path, json_path):
            if not p.is_file():
                raise ConfigError(f"resource.table: {p} not found; build it with netadapt build-lut CONFIG "
                                  f"--out {csv_path}")
        try:
            raw = json.loads(json_path.read_text(encoding="utf-8"))
        except (ValueError, RecursionError) as err:  # JSONDecodeError, UnicodeDecodeError, nesting too deep
            raise ConfigError(f"{json_path}: malformed JSON ({err})") from None
        meta = TableMeta.from_json(raw, str(json_path))
        try:
            text = csv_path.read_bytes().decode("utf-8")
        except UnicodeDecodeError:
            raise ConfigError(f"{csv_path}: not UTF-8 text; rebuild the table with netadapt build-lut") from None
        entries, lines = [], {}
        try:
            reader = csv.DictReader(io.StringIO(text, newline=""))
            wanted = set(SIGNATURE_FIELDS + TIMING_FIELDS)
            if reader.fieldnames is None or not wanted <= set(reader.fieldnames):
                raise ConfigError(f"{csv_path}: expected columns {list(SIGNATURE_FIELDS + TIMING_FIELDS)}, found "
                                  f"{reader.fieldnames}")
            for row in reader:
                line = reader.line_num
                entry = _entry_from_row(row, f"{csv_path}:{line}")
                if entry.signature in lines:
                    raise ConfigError(f"{csv_path}:{line}: {entry.signature.label()} is already on line "
                                      f"{lines[entry.signature]}; keep one of the two rows")
                lines[entry.signature] = line
                entries.append(entry)
        except csv.Error as err:
            raise ConfigError(f"{csv_path}: unreadable CSV ({err}); rebuild the table with netadapt build-lut"
                              ) from None
        if not entries:
            raise ConfigError(f"{csv_path}: the table has no rows; rebuild it with netadapt build-lut")
        return cls(meta, entries, source=str(csv_path))

    # ---- checking --------------------------------------------------------------------------------------------
    def check(self, *, backend: str | None = None, device: str | None = None, threads: int | None = None,
              input_size: tuple[int, int] | None = None) -> None:
        """Raise ConfigError when the table was built for another backend, device, thread count or input size.

        For measuring on this machine against the table (its fidelity). A run that prices networks with the table
        checks only the input size (`check_for_run`): the table describes its target, not this machine.
        """
        wanted = {"backend": backend, "device": device, "threads": threads,
                  "input_size": tuple(input_size) if input_size is not None else None}
        for key, value in wanted.items():
            found = getattr(self.meta, key)
            if value is not None and found != value:
                config_key = "input_size" if key == "input_size" else f"resource.{key}"
                raise ConfigError(f"{self.source}: table built for {key}={_show(found)}, but {config_key} is "
                                  f"{_show(value)}; rebuild with netadapt build-lut CONFIG (or set "
                                  f"{config_key}={_show(found)})")

    def check_for_run(self, input_size: tuple[int, int]) -> None:
        """Raise ConfigError when the table cannot price this run's networks: another input size.

        Backend, device and threads are not compared with `resource.*`: those configure timing on this machine
        (the latency oracle, the end-of-run measurement), while the table prices its own target, which may be
        another device (a TX2, a phone) or an estimate of one.
        """
        if tuple(self.meta.input_size) != tuple(input_size):
            raise ConfigError(f"{self.source}: table built for input_size={_show(self.meta.input_size)} on "
                              f"{self.meta.target()}, but input_size is {_show(tuple(input_size))}; a table prices "
                              f"only the input size it was built for: rebuild it with netadapt build-lut CONFIG "
                              f"on the target (or set input_size={_show(self.meta.input_size)})")

    # ---- prediction ------------------------------------------------------------------------------------------
    def layer_ms(self, sig: LayerSignature) -> float:
        """The table time of one signature (interpolated between grid points); an error when it is outside."""
        cached = self._cache.get(sig)
        if cached is not None:
            return cached
        entry = self.entries.get(sig.canonical())
        if entry is not None:
            value = entry.median_ms
        else:
            grid = self._grids.get(sig.family())
            value = grid.lookup(sig.in_channels, sig.out_channels) if grid is not None else None
            if value is None:
                raise ConfigError(self._missing_message(sig, grid))
        self._cache[sig] = value
        return value

    def _missing_message(self, sig: LayerSignature, grid: _FamilyGrid | None) -> str:
        if grid is None:
            reason = "no signature of this family (op, kernel, stride, groups, input size, batch, fused ops)"
        else:
            reason = (f"channels outside the measured grid (in {grid.cins[0]}..{grid.cins[-1]}, "
                      f"out {grid.couts[0]}..{grid.couts[-1]})")
        return (f"{self.source}: no latency for {sig.label()}: {reason}; rebuild the table for this model "
                f"with netadapt build-lut CONFIG")

    def raw_sum(self, signatures: Iterable[LayerSignature], kinds: Iterable[str] = KINDS) -> float:
        """The naive prediction: the sum of the table times of the signatures of the given kinds."""
        chosen = set(kinds)
        return sum(self.layer_ms(s) for s in signatures if signature_kind(s) in chosen)

    def predict(self, signatures: Iterable[LayerSignature], calibrated: bool = True) -> float:
        """Predicted whole-network latency in ms."""
        sigs = list(signatures)
        sums = kind_sums((s, self.layer_ms(s)) for s in sigs)
        if not calibrated:
            return sum(sums.values())
        return self.meta.calibration.apply(sums, reorder_load(sigs, self.meta.align))

    def parts(self, signatures: Iterable[LayerSignature]) -> dict[str, float]:
        """The calibrated prediction split by what it prices (ms): dense convs (and transposed), depthwise convs,
        the memory-bound kinds, the reorder term and the intercept; they sum to `predict`."""
        sigs = list(signatures)
        sums = kind_sums((s, self.layer_ms(s)) for s in sigs)
        terms = self.meta.calibration.terms(sums, reorder_load(sigs, self.meta.align))
        return {"conv": terms["conv"] + terms["deconv"], "dwconv": terms["dwconv"],
                "memory": sum(terms[k] for k in MEMORY_KINDS), "reorder": terms["reorder"],
                "intercept": terms["intercept"]}

    def breakdown(self, signatures: Iterable[LayerSignature]) -> dict[str, float]:
        """Calibrated time per signature (the intercept left out), keyed by position and label."""
        scale = self.meta.calibration.scale
        return {f"{i:03d} {s.label()}": scale.get(signature_kind(s), 1.0) * self.layer_ms(s)
                for i, s in enumerate(signatures)}

    def with_calibration(self, calibration: Calibration) -> "LatencyTable":
        meta = dataclasses.replace(self.meta, calibration=calibration)
        return LatencyTable(meta, self.entries.values(), self.source)


def _show(value: Any) -> str:
    return str(list(value)) if isinstance(value, tuple) else str(value)


