"""`netadapt build-lut`: enumerate the layer signatures pruning can reach, time them, calibrate, write a table.

Steps: (1) trace the configured model once into a widths template; (2) for every signature family, the channel
counts pruning can reach (multiples of `granularity` up to the configured width) on a grid that is dense along
a line (depthwise, resize, add) and coarse in in x out for dense convs, interpolated in between; (3) time each
signature alone, as a one-kernel ONNX model (or torch module), reusing what an existing table at --out holds;
(4) time a few whole random pruned networks and fit the calibration from isolated kernel times to whole-network
latency. A device that cannot install netadapt gets a bundle (`--bundle DIR`) of the same ONNX models and a
script needing only onnxruntime and numpy; `--import CSV` turns its output into the same table.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from netadapt.errors import ConfigError
from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.settings import DEFAULT_MEASUREMENT, MeasurementSettings, ModelSetup, TableSetup
from netadapt.latency.shapes import ShapeSpace, WidthsTemplate, config_space, space_template
from netadapt.latency.signatures import SIGNATURE_FIELDS, LayerSignature
from netadapt.latency.table import (
    KINDS,
    MEMORY_KINDS,
    Calibration,
    LatencyTable,
    TableEntry,
    TableMeta,
    kind_sums,
    reorder_load,
    signature_kind,
    table_paths,
)
from netadapt.plugins.runtimes import get_runtime

__all__ = ["build_lut", "BuildOptions", "BuildReport", "model_builder", "model_template", "reference_widths",
           "couple_widths", "random_widths", "axis_points", "enumerate_signatures", "fit_calibration", "build_table",
           "write_bundle", "import_measurements", "measure_networks", "network_samples", "signature_clock",
           "calibration_widths", "default_table_path", "model_summary"]


@dataclass(frozen=True)
class BuildOptions:
    """How a table is built; the timing keys default to the config's `resource` section (`from_config`)."""

    backend: str = DEFAULT_MEASUREMENT.backend
    device: str = DEFAULT_MEASUREMENT.device
    threads: int = DEFAULT_MEASUREMENT.threads
    granularity: int = 8
    grid_points: int = 8
    align: int = 0  # channels per block of the runtime's blocked layout; 0: this processor's (16 with AVX-512)
    warmup: int = DEFAULT_MEASUREMENT.warmup
    repeats: int = DEFAULT_MEASUREMENT.repeats
    rounds: int = 3
    # Each signature's `repeats` calls are split over `passes` passes through all the signatures, each pass in
    # another order, and the least of its pass medians kept: a slow spell of a shared host (seconds to minutes)
    # lengthens whatever it overlaps, never shortens it, and seldom overlaps one signature in every pass.
    passes: int = 3
    calibration_networks: int = 24
    calibration_rounds: int = 6
    seed: int = 1234
    signature_clock: str = "kernel"  # ONNX Runtime: profiler kernel time; torch always times wall clock

    def __post_init__(self):
        if self.passes < 1:
            raise ConfigError(f"build options: passes {self.passes}: each signature needs at least one pass")

    @classmethod
    def from_config(cls, setup: TableSetup, **overrides: Any) -> "BuildOptions":
        """The options `setup`'s `resource:` timing keys and `netadapt.granularity` give, with `overrides` (those
        not None) on top; a table's calls per signature are `resource.table_repeats` where it is set."""
        given = {k: v for k, v in overrides.items() if v is not None}
        table_repeats = getattr(setup.resource, "table_repeats", None)
        keys = {"granularity": setup.netadapt.granularity,
                **({"repeats": table_repeats} if table_repeats is not None else {}), **given}
        return cls.from_settings(MeasurementSettings.of(setup.resource), **keys)

    @classmethod
    def from_settings(cls, measurement: MeasurementSettings, **overrides: Any) -> "BuildOptions":
        """The options timing under `measurement`, with `overrides` (those not None) on top."""
        values: dict[str, Any] = dataclasses.asdict(measurement)
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    def resolved(self) -> "BuildOptions":
        """These options with `align` set: the channel block of this processor for a CPU, 16 elsewhere."""
        if self.align:
            return self
        block = device_fingerprint(self.backend, self.device, self.threads).channel_block if self.device == "cpu" \
            else 16
        return dataclasses.replace(self, align=block)


@dataclass(frozen=True)
class BuildReport:
    """What a build did: how many signatures it measured or reused, networks fitted, and how long it took."""

    table_path: str
    signatures: int
    measured: int
    reused: int
    networks: int
    seconds: float
    calibration: Calibration


# ---- the model's widths ------------------------------------------------------------------------------------
def _space(setup: ModelSetup, space: ShapeSpace | None) -> ShapeSpace:
    """`space`, or the config's own (a model whose builder takes widths); an error naming the fix otherwise."""
    found = space if space is not None else config_space(setup)
    if found is None:
        raise ConfigError(f"model: {_model_text(setup)} cannot be rebuilt from model.widths; "
                          f"pass its channel groups as the shape space (netadapt build-lut does: "
                          f"netadapt.pruning.shapes.group_space(model, example))")
    return found


def reference_widths(setup: ModelSetup, space: ShapeSpace | None = None) -> tuple[int, ...] | None:
    """The configured model's widths (the starting point pruning shrinks from), or None if it has none."""
    found = space if space is not None else config_space(setup)
    return found.widths if found is not None else None


def couple_widths(setup: ModelSetup, space: ShapeSpace | None = None) -> Callable[[list[int]], list[int]]:
    """A function making a widths list valid for the model (e.g. equal widths across FastDepth's skip-adds)."""
    return _space(setup, space).couple


def model_builder(setup: ModelSetup, space: ShapeSpace | None = None) -> Callable[[tuple[int, ...]], Any]:
    """A function building the configured model at a widths tuple (untrained), for timing whole networks."""
    return _space(setup, space).build


def model_template(setup: ModelSetup, space: ShapeSpace | None = None) -> WidthsTemplate | None:
    """The configured model's signatures tied to its widths, or None for a model without a shape space."""
    found = space if space is not None else config_space(setup)
    return space_template(found, tuple(setup.input_size)) if found is not None else None


def random_widths(setup: ModelSetup, rng: np.random.Generator, granularity: int = 8,
                  low: float = 0.25, space: ShapeSpace | None = None) -> tuple[int, ...]:
    """A random pruned shape: a global keep ratio in [low, 1] jittered per width, on the granularity grid."""
    found = _space(setup, space)
    level = rng.uniform(low, 1.0)
    out = []
    for w in found.widths:
        keep = min(1.0, level * rng.uniform(0.7, 1.3))
        out.append(int(min(w, max(granularity, granularity * round(w * keep / granularity)))))
    return tuple(found.couple(out))


# ---- which signatures ---------------------------------------------------------------------------------------
def axis_points(max_channels: int, granularity: int, max_points: int, align: int = 16) -> list[int]:
    """Channel counts to measure on [granularity, max]: every multiple when few, else pairs around anchors.

    Coarse anchors are multiples of `align` spaced geometrically (small layers are overhead-bound and bend
    most); each comes with its neighbour one granularity step below, so both residue classes (e.g. 48 and 56)
    are measured across the whole range, ends included.
    """
    if max_channels <= granularity:
        return [max_channels]
    values = list(range(granularity, max_channels + 1, granularity))
    if values[-1] != max_channels:
        values.append(max_channels)
    if len(values) <= 2 * max_points:
        return values
    top = max_channels // align * align
    anchors = np.geomspace(align, top, max_points)
    points = {granularity, max_channels}
    for a in anchors:
        a = int(round(a / align)) * align
        points.update({a, a - granularity})
    return sorted(p for p in points if granularity <= p <= max_channels)


def enumerate_signatures(template: WidthsTemplate, widths: tuple[int, ...], granularity: int = 8,
                         grid_points: int = 8, align: int = 16) -> list[LayerSignature]:
    """Every signature to measure: per family, the grid over the channel counts its layers can reach."""
    families: dict[tuple, dict[str, Any]] = {}
    for sig, (si, so) in zip(template.signatures, template.slots):
        fam = families.setdefault(sig.family(), {"sig": sig, "in": set(), "out": set()})
        line = sig.is_line
        # a dense line (every multiple) where cost is cheap to measure; a coarse grid for in x out convs
        points = 100000 if line else grid_points
        # a count that is a sum of slots (after a concatenation) reaches every multiple up to the sum
        cin = axis_points(sum(widths[k] for k in si), granularity, points, align) if si else [sig.in_channels]
        fam["in"].update(cin)
        if line:
            fam["out"].update(cin)
        else:
            fam["out"].update(axis_points(sum(widths[k] for k in so), granularity, points, align) if so
                              else [sig.out_channels])
    out = []
    for fam in families.values():
        sig = fam["sig"]
        if sig.is_line:
            for c in sorted(fam["in"]):
                groups = c if sig.depthwise else sig.groups
                out.append(dataclasses.replace(sig, in_channels=c, out_channels=c, groups=groups))
        else:
            for cin in sorted(fam["in"]):
                for cout in sorted(fam["out"]):
                    out.append(dataclasses.replace(sig, in_channels=cin, out_channels=cout))
    return out


# ---- measuring ----------------------------------------------------------------------------------------------
def _timing_entries(sigs: list[LayerSignature], opts: BuildOptions, chunk: int = 24,
                    progress: Callable[[str], None] | None = None) -> list[TableEntry]:
    """Each signature timed in `opts.passes` passes (the first in order, the others shuffled), `repeats` calls
    split between them; its entry is the pass with the least median."""
    runtime = get_runtime(opts.backend)
    passes = opts.passes  # what the table's metadata records
    per_pass = -(-opts.repeats // passes)
    rng = np.random.default_rng(opts.seed)
    best: dict[int, TableEntry] = {}
    for p in range(passes):
        order = list(range(len(sigs))) if p == 0 else [int(i) for i in rng.permutation(len(sigs))]
        for start in range(0, len(order), chunk):
            part = order[start:start + chunk]
            timings = runtime.time_signatures([sigs[i] for i in part], opts.threads, opts.device, opts.warmup,
                                              per_pass, opts.rounds, signature_clock(opts))
            for i, t in zip(part, timings):
                if i not in best or t.median_ms < best[i].median_ms:
                    best[i] = TableEntry(sigs[i], t.median_ms, t.p10_ms, t.p90_ms, per_pass * passes)
            if progress is not None:
                where = f" (pass {p + 1}/{passes})" if passes > 1 else ""
                progress(f"signatures {min(start + chunk, len(order))}/{len(order)}{where}")
    return [best[i] for i in range(len(sigs))]


def signature_clock(opts: BuildOptions) -> str:
    """The clock signatures are timed on: kernel time where the runtime reports per-node times (ONNX Runtime,
    OpenVINO), else wall."""
    return opts.signature_clock if opts.signature_clock in get_runtime(opts.backend).clocks else "wall"


def measure_networks(setup: ModelSetup, widths_list: list[tuple[int, ...]], opts: BuildOptions, chunk: int = 12,
                     space: ShapeSpace | None = None) -> list[float]:
    """Median end-to-end latency (ms) of the configured model at each widths, timed interleaved in chunks."""
    build = model_builder(setup, space)
    runtime = get_runtime(opts.backend)
    out: list[float] = []
    for start in range(0, len(widths_list), chunk):
        models = [build(w) for w in widths_list[start:start + chunk]]
        timings = runtime.time_networks(models, tuple(setup.input_size), opts.threads, opts.device, opts.warmup,
                                        opts.repeats, opts.rounds)
        out += [t.median_ms for t in timings]
    return out


# Whole networks are timed in steady state, as a deployment runs them and as the end-of-run and head-to-head
# timings do: a session switched to can run slow for its first calls (caches, idle worker threads), so each
# round runs each network for NETWORK_BLOCK_WARMUP untimed calls before its timed ones.
NETWORK_CALLS_PER_ROUND = 60
NETWORK_BLOCK_WARMUP = 20
# A build's calibration keeps its rounds (what outlasts a slow spell) and times fewer calls in each: the median of
# 180 calls per network fits the calibration as the median of 360 did (docs/latency.md, "How many rounds the
# calibration takes"), in 40% less time.
CALIBRATION_CALLS_PER_ROUND = 30


def network_samples(setup: ModelSetup, widths_list: list[tuple[int, ...]], opts: BuildOptions, rounds: int,
                    calls_per_round: int = NETWORK_CALLS_PER_ROUND, space: ShapeSpace | None = None,
                    block_warmup: int = NETWORK_BLOCK_WARMUP) -> list[list[list[float]]]:
    """Wall-time samples [network][round][call] (ms) of the configured model at each widths, all timed round-robin
    in one set, so a drift of the shared machine touches every network alike. Each round runs each network for
    `block_warmup` untimed calls, then `calls_per_round` timed ones."""
    build = model_builder(setup, space)
    models = [build(w) for w in widths_list]
    per_block = calls_per_round + block_warmup
    samples = get_runtime(opts.backend).network_samples(models, tuple(setup.input_size), opts.threads, opts.device,
                                                        opts.warmup, rounds * per_block, rounds)
    return [[block[block_warmup:] for block in net] for net in samples]


def calibration_widths(setup: ModelSetup, count: int, seed: int, granularity: int, space: ShapeSpace | None = None
                       ) -> list[tuple[int, ...]]:
    """The reference shape plus `count` random pruned shapes (seeded apart from any validation draw)."""
    rng = np.random.default_rng(seed)
    found = _space(setup, space)
    return [found.widths] + [random_widths(setup, rng, granularity, space=found) for _ in range(count)]


def _loo_mape(x: np.ndarray, y: np.ndarray) -> float:
    """Leave-one-out MAPE of a least-squares fit: how well the form predicts a network it was not fitted on."""
    errors = []
    for i in range(len(y)):
        keep = np.arange(len(y)) != i
        coef, *_ = np.linalg.lstsq(x[keep], y[keep], rcond=None)
        errors.append(abs(float(x[i] @ coef) - y[i]) / y[i])
    return float(np.mean(errors))


def fit_calibration(table: LatencyTable, networks: list[tuple[list[LayerSignature], float]]) -> Calibration:
    """Least-squares fit of whole-network latency on per-kind sums of table times (dense and transposed convs
    share a scale, and so do the memory-bound kinds: resize, add, mul, concat, act, maxpool), plus the reorder
    load (`reorder_load`: inputs of convs narrower than a channel block) where it varies between the networks.

    Forms: one scale or a scale per kind, each with an intercept, each with and without the reorder term. With
    at least 8 networks the form with the lowest leave-one-out error among those with positive coefficients is
    kept (on noisy measurements extra terms fit the noise, and leave-one-out says so); with fewer, one scale.
    """
    sums = [kind_sums((s, table.layer_ms(s)) for s in sigs) for sigs, _ in networks]
    reorder = np.array([reorder_load(sigs, table.meta.align) for sigs, _ in networks])
    y = np.array([ms for _, ms in networks])
    per_kind = [np.array([s["conv"] + s["deconv"] for s in sums]), np.array([s["dwconv"] for s in sums]),
                np.array([sum(s[k] for k in MEMORY_KINDS) for s in sums])]
    ones = np.ones(len(y))
    forms = {"single": [np.sum(per_kind, axis=0)], "per_kind": per_kind}
    candidates = []
    for name, columns in forms.items():
        for with_reorder in (False, True):
            if (name == "per_kind" or with_reorder) and len(networks) < 8:
                continue
            if with_reorder and np.ptp(reorder) == 0:
                continue
            x = np.column_stack(columns + ([reorder] if with_reorder else []) + [ones])
            coef, *_ = np.linalg.lstsq(x, y, rcond=None)
            if (name == "single" and not with_reorder) or np.all(coef[:-1] > 0):  # the plain form always stands
                error = _loo_mape(x, y) if len(networks) >= 8 else 0.0
                candidates.append((error, name, with_reorder, coef))
    _, name, with_reorder, coef = min(candidates, key=lambda c: c[0])
    k = coef[:3] if name == "per_kind" else [coef[0]] * 3
    scale = {"conv": k[0], "deconv": k[0], "dwconv": k[1], **{m: k[2] for m in MEMORY_KINDS}}
    calibration = Calibration(float(coef[-1]), {kind: float(scale[kind]) for kind in KINDS}, len(networks),
                              reorder_ms=float(coef[-2]) if with_reorder else 0.0)
    predicted = np.array([calibration.apply(s, r) for s, r in zip(sums, reorder)])
    return dataclasses.replace(calibration, fit_mape=float(np.mean(np.abs(predicted - y) / y)))


# ---- building -----------------------------------------------------------------------------------------------
def default_table_path(setup: ModelSetup, opts: BuildOptions) -> Path:
    h, w = setup.input_size
    return Path("latency_tables") / f"{setup.name}-{opts.backend}-{opts.device}-{opts.threads}t-{h}x{w}.csv"


def _backend_version(backend: str) -> str:
    return get_runtime(backend).version()


def _options_text(setup: ModelSetup) -> str:
    options = setup.model.options
    return ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(options).items()) if options is not None else ""


def _model_text(setup: ModelSetup) -> str:
    """The configured model in words: `fastdepth(encoder=..., ...)`, or the factory that builds it."""
    if setup.model.factory is not None:
        return f"model.factory {setup.model.factory}"
    return f"{setup.model.name}({_options_text(setup)})"


def model_summary(setup: ModelSetup, space: ShapeSpace | None = None) -> str:
    return f"{_model_text(setup)} {_space(setup, space).description}"


def _meta(setup: ModelSetup, opts: BuildOptions, method: str, how: str, space: ShapeSpace | None = None,
          **extra: Any) -> TableMeta:
    here = device_fingerprint(opts.backend, opts.device, opts.threads)
    values = dict(name="", backend=opts.backend, backend_version=_backend_version(opts.backend),
                  device=opts.device, threads=opts.threads, input_size=tuple(setup.input_size),
                  granularity=opts.granularity, align=opts.align, method=method, how=how,
                  date=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                  machine=here.describe(), fingerprint=here.to_json(), model=model_summary(setup, space),
                  measurement={"warmup": opts.warmup, "repeats": opts.repeats, "rounds": opts.rounds,
                               "passes": opts.passes, "grid_points": opts.grid_points,
                               "signature_sessions": _SESSIONS[signature_clock(opts)]},
                  signature_clock=signature_clock(opts))
    values.update(extra)
    return TableMeta(**values)


_HOW_MEASURED = ("each signature timed alone as a one-kernel model (batch 1, interleaved rounds; the least of "
                 "{passes} pass medians, the passes through all signatures in different orders, {repeats} calls "
                 "in all after {warmup} warm-up calls each pass; {clock}); whole-network latency = calibration "
                 "applied to the per-kind sums and the reorder load, fitted on {networks} whole networks measured "
                 "end to end ({protocol})")
_BUILD_PROTOCOL = "round-robin, {rounds} rounds of {block_warmup} untimed and {calls} timed calls each"
_SESSIONS = {"kernel": "one at a time", "wall": "interleaved"}
_CLOCK_WORDS = {"kernel": "the runtime's per-node kernel time, layout reorders excluded, one session at a time",
                "wall": "wall time of the run call"}


def _reusable(path: Path, opts: BuildOptions, input_size: tuple[int, int]
              ) -> dict[LayerSignature, TableEntry]:
    """Entries of an existing table at `path` measured on this very device (fingerprint), under the same runtime,
    threads, size and channel block."""
    opts = opts.resolved()
    csv_path, json_path = table_paths(path)
    if not (csv_path.is_file() and json_path.is_file()):
        return {}
    old = LatencyTable.read(csv_path)
    m = old.meta
    here = device_fingerprint(opts.backend, opts.device, opts.threads)
    same = (m.method == "measured" and m.backend == opts.backend and m.device == opts.device
            and m.fingerprint.get("key") == here.key and m.align == opts.align
            and m.threads == opts.threads and tuple(m.input_size) == tuple(input_size)
            and m.backend_version == _backend_version(opts.backend)
            and m.signature_clock == signature_clock(opts)
            and m.measurement.get("signature_sessions", "interleaved") == _SESSIONS[signature_clock(opts)]
            and m.measurement.get("passes", 1) == opts.passes)
    return dict(old.entries) if same else {}


def build_table(setup: ModelSetup, opts: BuildOptions, out: str | Path | None = None,
                progress: Callable[[str], None] | None = None, space: ShapeSpace | None = None
                ) -> tuple[LatencyTable, BuildReport]:
    """Measure (or reuse) every reachable signature, fit the calibration, write the table; return it.

    `space`: the pruned shapes to cover (default: the config's model.widths; netadapt.pruning.shapes.group_space
    for any other prunable model)."""
    started = time.perf_counter()
    opts = opts.resolved()
    space = _space(setup, space)
    template = _template(setup, space)
    path = Path(out) if out is not None else default_table_path(setup, opts)
    sigs = enumerate_signatures(template, space.widths, opts.granularity, opts.grid_points, opts.align)
    cached = _reusable(path, opts, tuple(setup.input_size))  # only a table measured on this very device
    todo = [s for s in sigs if s not in cached]
    entries = [cached[s] for s in sigs if s in cached] + _timing_entries(todo, opts, progress=progress)
    networks = calibration_widths(setup, opts.calibration_networks, opts.seed, opts.granularity, space)
    if progress is not None:
        progress(f"whole networks for calibration: {len(networks)}")
    # round-robin over all of them: a load drift touches every network alike
    samples = network_samples(setup, networks, opts, opts.calibration_rounds,
                              calls_per_round=CALIBRATION_CALLS_PER_ROUND, space=space)
    measured = [float(np.median([v for block in s for v in block])) for s in samples]
    how = _HOW_MEASURED.format(passes=opts.passes, repeats=opts.repeats, warmup=opts.warmup,
                               networks=len(networks), clock=_CLOCK_WORDS[signature_clock(opts)],
                               protocol=_BUILD_PROTOCOL.format(rounds=opts.calibration_rounds,
                                                               block_warmup=NETWORK_BLOCK_WARMUP,
                                                               calls=CALIBRATION_CALLS_PER_ROUND))
    table = LatencyTable(_meta(setup, opts, "measured", how, space), entries)
    calibration = fit_calibration(table, [(template.signatures_for(w), ms) for w, ms in zip(networks, measured)])
    seconds = time.perf_counter() - started
    table = LatencyTable(dataclasses.replace(table.meta, calibration=calibration, build_seconds=round(seconds, 1)),
                         entries)
    csv_path, _ = table.write(path)
    table = LatencyTable.read(csv_path)
    report = BuildReport(str(csv_path), len(sigs), len(todo), len(sigs) - len(todo), len(networks), seconds,
                         calibration)
    return table, report


def _template(setup: ModelSetup, space: ShapeSpace) -> WidthsTemplate:
    template = space_template(space, tuple(setup.input_size))
    if template is None:
        raise ConfigError(f"model: the signatures of {_model_text(setup)} could not be tied to "
                          f"its {space.slots} (a probe network's channel counts were ambiguous); price this "
                          f"model with resource.oracle=latency")
    return template


def build_lut(setup: TableSetup, out: str | Path | None = None, *, backend: str | None = None,
              device: str | None = None, threads: int | None = None,
              progress: Callable[[str], None] | None = None) -> LatencyTable:
    """`netadapt build-lut` from Python: measure the configured model's layer signatures on this machine.

    Backend, device and threads default to the config's `resource:` section; `out` to
    latency_tables/NAME-BACKEND-DEVICE-Nt-HxW.csv. Returns the table (also written, with its .json, to disk).

        >>> cfg = netadapt.load_config("experiments/unet-seg-quick.yaml")
        >>> table = netadapt.latency.build_lut(cfg, "latency_tables/my-table.csv")   # doctest: +SKIP
    """
    opts = BuildOptions.from_config(setup, backend=backend, device=device, threads=threads)
    table, _ = build_table(setup, opts, out, progress=progress)
    return table


# ---- bundle for devices without the training stack ----------------------------------------------------------
_BUNDLE_README = """netadapt latency bundle for {name} (input {h}x{w}, batch 1)

Needs only python3, numpy and onnxruntime on the device. Run, with the thread count the deployment uses:

    python3 measure.py --threads {threads} --out measured.csv

then copy measured.csv back and run, where netadapt is installed:

    netadapt build-lut CONFIG --import measured.csv --out latency_tables/NAME.csv

blocks/ holds one ONNX model per layer signature; networks/ holds whole pruned networks used to fit the
calibration. manifest.json lists them all.
"""


def write_bundle(setup: ModelSetup, opts: BuildOptions, folder: str | Path, space: ShapeSpace | None = None) -> Path:
    """Write the signature models, whole calibration networks, manifest and measuring script to `folder`."""
    from netadapt.latency.runtimes import ort_timer
    from netadapt.latency.runtimes.onnx import export_onnx, signature_onnx

    if opts.backend != "onnxruntime":
        raise ConfigError("--bundle: a bundle is measured with ONNX Runtime; use --backend onnxruntime")
    opts = dataclasses.replace(opts, align=opts.align or 16)  # the device's block is not known here
    space = _space(setup, space)
    template = _template(setup, space)
    folder = Path(folder)
    (folder / "blocks").mkdir(parents=True, exist_ok=True)
    (folder / "networks").mkdir(parents=True, exist_ok=True)
    entries = []
    for i, sig in enumerate(enumerate_signatures(template, space.widths, opts.granularity,
                                                 opts.grid_points, opts.align)):
        name = f"blocks/{i:05d}.onnx"
        _write_bytes(folder / name, signature_onnx(sig))
        entries.append({"kind": "signature", "file": name, "signature": sig.to_row()})
    for i, widths in enumerate(calibration_widths(setup, opts.calibration_networks, opts.seed, opts.granularity,
                                                  space)):
        name = f"networks/{i:03d}.onnx"
        _write_bytes(folder / name, export_onnx(space.build(widths), tuple(setup.input_size)))
        entries.append({"kind": "network", "file": name, "widths": list(widths)})
    manifest = {"name": setup.name, "input_size": list(setup.input_size), "threads": opts.threads,
                "granularity": opts.granularity, "model": model_summary(setup, space), "entries": entries}
    write_json_atomic(folder / "manifest.json", manifest)
    shutil.copyfile(ort_timer.__file__, folder / "measure.py")
    h, w = setup.input_size
    (folder / "README.txt").write_text(_BUNDLE_README.format(name=setup.name, h=h, w=w, threads=opts.threads))
    return folder


def _write_bytes(path: Path, data: bytes) -> None:
    from netadapt.io import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _read_measured_csv(path: Path) -> tuple[dict, list[dict]]:
    if not path.is_file():
        raise ConfigError(f"--import: {path} not found (the CSV a bundle's measure.py writes)")
    with open(path, newline="", encoding="utf-8") as fh:
        first = fh.readline()
        if not first.startswith("# "):
            raise ConfigError(f"--import {path}: the first line must be the '# {{...}}' header measure.py writes")
        header = json.loads(first[2:])
        rows = list(csv.DictReader(fh))
    if not rows or "kind" not in rows[0]:
        raise ConfigError(f"--import {path}: no measured rows (expected columns kind, file, widths, signature "
                          f"fields and timings)")
    return header, rows


def import_measurements(setup: ModelSetup, csv_path: str | Path, out: str | Path | None = None,
                        opts: BuildOptions | None = None, space: ShapeSpace | None = None
                        ) -> tuple[LatencyTable, BuildReport]:
    """Turn a bundle's measured CSV into a calibrated table; its header's runtime and threads are recorded."""
    started = time.perf_counter()
    csv_path = Path(csv_path)
    header, rows = _read_measured_csv(csv_path)
    opts = dataclasses.replace(opts or BuildOptions(), backend=header["backend"], device=header["device"],
                               threads=int(header["threads"]))
    opts = dataclasses.replace(opts, align=opts.align or 16)  # measured on another device: its block is unknown
    space = _space(setup, space)
    template = _template(setup, space)
    entries, networks = [], []
    for row in rows:
        timing = (float(row["median_ms"]), float(row["p10_ms"]), float(row["p90_ms"]), int(row["repeats"]))
        if row["kind"] == "signature":
            entries.append(TableEntry(LayerSignature.from_row({f: row[f] for f in SIGNATURE_FIELDS}), *timing))
        else:
            widths = tuple(int(v) for v in row["widths"].split())
            networks.append((template.signatures_for(widths), timing[0]))
    clock = header.get("signature_clock", "wall")  # bundles measured before the kernel clock timed wall time
    opts = dataclasses.replace(opts, passes=1)  # a bundle's measure.py times each signature in one pass
    how = ("imported from a measuring bundle run on the device: " + _HOW_MEASURED.format(
        passes=opts.passes, repeats=header.get("repeats", "?"), warmup=header.get("warmup", "?"),
        networks=len(networks),
        clock=_CLOCK_WORDS.get(clock, clock), protocol="as the bundle's measure.py times them"))
    meta = _meta(setup, opts, "measured", how, space, backend_version=header["backend_version"],
                 machine=header.get("machine", ""), date=header.get("date", ""), signature_clock=clock)
    table = LatencyTable(meta, entries)
    calibration = fit_calibration(table, networks) if networks else Calibration()
    table = table.with_calibration(calibration)
    path = Path(out) if out is not None else default_table_path(setup, opts)
    written, _ = table.write(path)
    table = LatencyTable.read(written)
    report = BuildReport(str(written), len(entries), len(entries), 0, len(networks),
                         time.perf_counter() - started, calibration)
    return table, report


def signature_count_by_kind(sigs: list[LayerSignature]) -> dict[str, int]:
    counts = {k: 0 for k in KINDS}
    for s in sigs:
        counts[signature_kind(s)] += 1
    return counts
