"""Fidelity of a latency table: random pruned shapes measured end to end against the table's predictions.

Reports MAPE, the share within +-5% and +-10%, Spearman rank correlation, and the error on predicted
reductions between a network and its one-group-pruned neighbours (what the NetAdapt engine consumes), for the
calibrated table and, side by side from the same measurements, the naive per-layer sum and a conv-only sum
(the original NetAdapt table: no upsampling, no adds, no calibration).

The measured side is the noisy one on a shared machine, so all networks are timed round-robin in one set (each
round runs every network for a block of calls), with several copies of the reference network spread through the
set: their disagreement is the measured oracle's repeatability in the same run. A neighbour's measured reduction
is paired: per round, parent median minus neighbour median (the two run back to back), then the median over
rounds. The same estimator between two reference copies, whose true reduction is zero, gives the noise floor of
the reduction error.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from netadapt.io import atomic_path
from netadapt.latency.build_lut import (
    NETWORK_CALLS_PER_ROUND,
    BuildOptions,
    couple_widths,
    model_template,
    network_samples,
    random_widths,
    reference_widths,
)
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.settings import ModelSetup
from netadapt.latency.shapes import ShapeSpace
from netadapt.latency.table import LatencyTable

__all__ = ["FidelityResult", "PREDICTORS", "validate_table", "fidelity_metrics", "one_group_neighbours",
           "format_fidelity", "plot_fidelity", "spearman", "paired_reduction", "reduction_noise_floor",
           "validation_shapes", "predict_shapes", "prediction_parts", "rescore", "result_from_json", "result_to_json"]

PREDICTORS = ("lut", "naive_sum", "conv_only")
VALIDATION_SEED = 20240  # apart from the calibration draw (BuildOptions.seed)
MIN_RESOLVED_REDUCTION = 0.01  # reductions below 1% of the network are under the oracle's noise


@dataclass(frozen=True)
class FidelityResult:
    """Measured and predicted latency (ms) of N shapes and of their one-group-pruned neighbours."""

    widths: list[tuple[int, ...]]
    measured: list[float]
    predicted: dict[str, list[float]]
    neighbour_parent: list[int]
    neighbour_measured: list[float]
    neighbour_predicted: dict[str, list[float]]
    reference_repeats: list[float] = field(default_factory=list)
    # Paired measured reductions parent -> neighbour (ms); when empty, the difference of the two medians is used.
    neighbour_reduction: list[float] = field(default_factory=list)
    # Paired "reductions" between reference copies, relative to the reference (true value 0): measurement noise.
    reference_null_reductions: list[float] = field(default_factory=list)
    neighbour_widths: list[tuple[int, ...]] = field(default_factory=list)
    # The calibrated table's prediction of each network split by part (LatencyTable.parts), for the residual plot.
    parts: dict[str, list[float]] = field(default_factory=dict)
    # The fingerprint of the machine the networks were timed on (netadapt.latency.fingerprint).
    device: dict[str, Any] = field(default_factory=dict)

    def metrics(self, predictor: str = "lut") -> dict[str, float]:
        return fidelity_metrics(self, predictor)

    def summary(self) -> dict[str, Any]:
        """The `--json` object: the table's metrics at top level, baselines and repeatability beside them."""
        out: dict[str, Any] = dict(self.metrics("lut"))
        out["baselines"] = {p: self.metrics(p) for p in PREDICTORS if p != "lut"}
        out["repeatability"] = repeatability(self.reference_repeats)
        out["reduction_noise_floor"] = reduction_noise_floor(self)
        return out


def spearman(a: list[float], b: list[float]) -> float:
    """Spearman rank correlation (Pearson on ranks; ties are rare for float latencies)."""
    ra = np.argsort(np.argsort(a)).astype(float)
    rb = np.argsort(np.argsort(b)).astype(float)
    if len(a) < 2 or ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def repeatability(samples: list[float]) -> dict[str, float]:
    """How far repeated measurements of one model (interleaved with others) disagree."""
    if len(samples) < 2:
        return {"n": len(samples)}
    values = np.asarray(samples)
    return {"n": int(values.size), "median_ms": float(np.median(values)),
            "cv": float(values.std(ddof=1) / values.mean()),
            "range": float((values.max() - values.min()) / np.median(values))}


def paired_reduction(parent_rounds: list[list[float]], kid_rounds: list[list[float]]) -> float:
    """Median over rounds of (parent's round median - neighbour's round median): drift between rounds cancels."""
    return float(np.median([np.median(p) - np.median(k) for p, k in zip(parent_rounds, kid_rounds)]))


def _measured_reductions(result: FidelityResult) -> np.ndarray:
    if result.neighbour_reduction:
        return np.asarray(result.neighbour_reduction, dtype=float)
    parents = np.asarray(result.neighbour_parent, dtype=int)
    return np.asarray(result.measured)[parents] - np.asarray(result.neighbour_measured)


def reduction_noise_floor(result: FidelityResult) -> dict[str, float]:
    """What the reduction error would be from measurement noise alone, for the resolved neighbours.

    The typical absolute error of a paired reduction is taken from back-to-back reference copies (true reduction 0),
    scaled to each parent's latency, over that neighbour's measured reduction: the reduction MAPE a perfect
    predictor would get from this measured side.
    """
    null = np.abs(np.asarray(result.reference_null_reductions, dtype=float))
    if null.size == 0:
        return {"n_null_pairs": 0}
    measured = np.asarray(result.measured)
    parents = np.asarray(result.neighbour_parent, dtype=int)
    meas_red = _measured_reductions(result)
    resolved = meas_red >= MIN_RESOLVED_REDUCTION * measured[parents]
    noise = float(np.mean(null))
    floor = noise * measured[parents][resolved] / meas_red[resolved]
    return {"n_null_pairs": int(null.size), "null_reduction_mean_abs": noise,
            "null_reduction_max_abs": float(null.max()),
            "reduction_mape_floor": float(floor.mean()) if floor.size else float("nan")}


def fidelity_metrics(result: FidelityResult, predictor: str) -> dict[str, float]:
    measured = np.asarray(result.measured)
    predicted = np.asarray(result.predicted[predictor])
    rel = np.abs(predicted - measured) / measured
    parents = np.asarray(result.neighbour_parent, dtype=int)
    meas_red = _measured_reductions(result)
    pred_red = predicted[parents] - np.asarray(result.neighbour_predicted[predictor])
    resolved = meas_red >= MIN_RESOLVED_REDUCTION * measured[parents]
    red_err = np.abs(pred_red - meas_red)[resolved] / meas_red[resolved]
    return {
        "mape": float(rel.mean()),
        "within_5": float((rel <= 0.05).mean()),
        "within_10": float((rel <= 0.10).mean()),
        "spearman": spearman(list(measured), list(predicted)),
        "reduction_mape": float(red_err.mean()) if red_err.size else float("nan"),
        "reduction_mae_pct_of_network": float((np.abs(pred_red - meas_red) / measured[parents]).mean()),
        "reduction_sign_agreement": float((np.sign(pred_red) == np.sign(meas_red)).mean()),
        "reductions_resolved": int(resolved.sum()),
        "n": int(measured.size),
    }


def one_group_neighbours(setup: ModelSetup, widths: tuple[int, ...], rng: np.random.Generator, count: int,
                         granularity: int = 8, fraction: float = 0.25, space: ShapeSpace | None = None
                         ) -> list[tuple[int, ...]]:
    """`count` shapes that each prune one channel group of `widths` by about `fraction` (a NetAdapt step)."""
    couple = couple_widths(setup, space)
    free = [i for i in range(len(widths)) if widths[i] > granularity
            and tuple(couple([w - granularity if j == i else w for j, w in enumerate(widths)])) != tuple(widths)]
    out = []
    for i in rng.choice(free, size=min(count, len(free)), replace=False):
        step = max(granularity, granularity * round(widths[i] * fraction / granularity))
        changed = [max(granularity, w - step) if j == i else w for j, w in enumerate(widths)]
        out.append(tuple(couple(changed)))
    return out


def validation_shapes(setup: ModelSetup, n: int, granularity: int = 8, neighbours: int = 2, seed: int = VALIDATION_SEED,
                      space: ShapeSpace | None = None
                      ) -> tuple[list[tuple[int, ...]], list[list[tuple[int, ...]]]]:
    """The n random pruned shapes a validation measures and, for each, its one-group-pruned neighbours."""
    rng = np.random.default_rng(seed)
    parents = [random_widths(setup, rng, granularity, space=space) for _ in range(n)]
    return parents, [one_group_neighbours(setup, w, rng, neighbours, granularity, space=space) for w in parents]


def predict_shapes(setup: ModelSetup, table: LatencyTable, widths: list[tuple[int, ...]],
                   space: ShapeSpace | None = None) -> dict[str, list[float]]:
    """Each predictor's latency (ms) for each shape: the calibrated table, the naive sum, the conv-only sum."""
    template = model_template(setup, space)
    sigs = [template.signatures_for(w) for w in widths]
    return {"lut": [table.predict(s) for s in sigs],
            "naive_sum": [table.predict(s, calibrated=False) for s in sigs],
            "conv_only": [table.raw_sum(s, kinds=("conv", "dwconv")) for s in sigs]}


def prediction_parts(setup: ModelSetup, table: LatencyTable, widths: list[tuple[int, ...]],
                     space: ShapeSpace | None = None) -> dict[str, list[float]]:
    """Each shape's calibrated prediction split by part (ms): conv, dwconv, memory, reorder, intercept."""
    template = model_template(setup, space)
    parts = [table.parts(template.signatures_for(w)) for w in widths]
    return {k: [p[k] for p in parts] for k in (parts[0] if parts else {})}


def rescore(result: FidelityResult, setup: ModelSetup, table: LatencyTable, space: ShapeSpace | None = None
            ) -> FidelityResult:
    """The same measurements predicted by another table (compare tables without measuring again)."""
    return dataclasses.replace(result, predicted=predict_shapes(setup, table, result.widths, space),
                               neighbour_predicted=predict_shapes(setup, table, result.neighbour_widths, space),
                               parts=prediction_parts(setup, table, result.widths, space))


def result_from_json(raw: dict) -> FidelityResult:
    """A FidelityResult from its JSON form (`result_to_json`)."""
    names = {f.name for f in dataclasses.fields(FidelityResult)}
    values = {k: v for k, v in raw.items() if k in names}
    values["widths"] = [tuple(w) for w in values["widths"]]
    values["neighbour_widths"] = [tuple(w) for w in values.get("neighbour_widths", [])]
    return FidelityResult(**values)


def validate_table(setup: ModelSetup, table: LatencyTable, n: int, opts: BuildOptions, neighbours: int = 2,
                   seed: int = VALIDATION_SEED, rounds: int = 6, calls_per_round: int = NETWORK_CALLS_PER_ROUND,
                   reference_copies: int = 6, progress: Callable[[str], None] | None = None,
                   space: ShapeSpace | None = None) -> FidelityResult:
    """Draw n random pruned shapes and their neighbours, measure all round-robin end to end, predict each."""
    reference = reference_widths(setup, space)
    parents, kids = validation_shapes(setup, n, opts.granularity, neighbours, seed, space)
    # Order: each parent directly followed by its neighbours; reference copies spread evenly through the set.
    shapes: list[tuple[int, ...]] = []
    roles: list[tuple[str, int]] = []
    every = max(1, n // max(1, reference_copies))
    for i in range(n):
        if i % every == 0 and sum(r == "ref" for r, _ in roles) < 2 * reference_copies:
            # Two copies back to back, as a parent and its neighbours run: their paired difference is pure noise.
            shapes += [reference, reference]
            roles += [("ref", -1), ("ref", -1)]
        shapes.append(parents[i])
        roles.append(("parent", i))
        for k in kids[i]:
            shapes.append(k)
            roles.append(("kid", i))
    if progress is not None:
        progress(f"validation: {len(shapes)} networks round-robin, {rounds} rounds x {calls_per_round} calls")
    samples = network_samples(setup, shapes, opts, rounds, calls_per_round, space=space)
    medians = [float(np.median([v for block in s for v in block])) for s in samples]
    parent_at = {i: j for j, (r, i) in enumerate(roles) if r == "parent"}
    refs = [j for j, (r, _) in enumerate(roles) if r == "ref"]
    measured = [medians[parent_at[i]] for i in range(n)]
    kid_parent, kid_measured, kid_reduction = [], [], []
    for j, (role, i) in enumerate(roles):
        if role == "kid":
            kid_parent.append(i)
            kid_measured.append(medians[j])
            kid_reduction.append(paired_reduction(samples[parent_at[i]], samples[j]))
    ref_median = float(np.median([medians[j] for j in refs])) if refs else float("nan")
    null = [paired_reduction(samples[a], samples[a + 1]) / ref_median for a in refs[::2]]
    kid_widths = [w for ks in kids for w in ks]
    return FidelityResult(parents, measured, predict_shapes(setup, table, parents, space), kid_parent, kid_measured,
                          predict_shapes(setup, table, kid_widths, space), [medians[j] for j in refs], kid_reduction,
                          null, kid_widths, prediction_parts(setup, table, parents, space),
                          device_fingerprint(opts.backend, opts.device, opts.threads).to_json())


def format_fidelity(result: FidelityResult) -> str:
    """A side-by-side text table of the three predictors."""
    rows = [("predictor", "MAPE", "within 5%", "within 10%", "Spearman", "reduction MAPE")]
    for p in PREDICTORS:
        m = result.metrics(p)
        rows.append((p, f"{m['mape']:.1%}", f"{m['within_5']:.0%}", f"{m['within_10']:.0%}",
                     f"{m['spearman']:.3f}", f"{m['reduction_mape']:.1%}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    if result.device:
        lines.insert(0, f"timed on {result.device.get('description', 'an unrecorded device')}")
    rep = repeatability(result.reference_repeats)
    m = result.metrics("lut")
    lines.append(f"n={m['n']} networks, {len(result.neighbour_measured)} one-group neighbours "
                 f"({m['reductions_resolved']} with a measured reduction >= {MIN_RESOLVED_REDUCTION:.0%})")
    if rep.get("n", 0) >= 2:
        lines.append(f"measured oracle repeatability (reference network, {rep['n']} copies in the same run): "
                     f"cv {rep['cv']:.1%}, range {rep['range']:.1%} of {rep['median_ms']:.2f} ms")
    floor = reduction_noise_floor(result)
    if floor.get("n_null_pairs"):
        lines.append(f"reduction noise floor ({floor['n_null_pairs']} back-to-back reference pairs): "
                     f"mean |null reduction| {floor['null_reduction_mean_abs']:.2%} of the network, "
                     f"reduction MAPE of a perfect predictor about {floor['reduction_mape_floor']:.1%}")
    return "\n".join(lines)


PART_LABELS = {"conv": "dense conv", "dwconv": "depthwise conv", "memory": "resize, add, ...",
               "reorder": "layout reorders"}


def plot_fidelity(result: FidelityResult, path: str | Path, title: str = "") -> Path:
    """Left: predicted against measured latency for each predictor, with the +-10% band. Right (where the
    report has the prediction's parts): the calibrated table's residual of each network against each part's
    share of its prediction; a part whose scale were off would show as a slope."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_parts = bool(result.parts)
    fig, axes = plt.subplots(1, 2 if with_parts else 1, figsize=(11 if with_parts else 5.5, 5))
    ax = axes[0] if with_parts else axes
    measured = np.asarray(result.measured)
    top = max(measured.max(), *(max(v) for v in result.predicted.values())) * 1.05
    line = np.array([0, top])
    ax.plot(line, line, color="black", lw=1)
    ax.fill_between(line, line * 0.9, line * 1.1, color="grey", alpha=0.2, label="+-10%")
    for p, marker in zip(PREDICTORS, ("o", "x", "^")):
        m = result.metrics(p)
        ax.scatter(measured, result.predicted[p], s=14, marker=marker,
                   label=f"{p} (MAPE {m['mape']:.1%}, rho {m['spearman']:.2f})")
    ax.set_xlim(0, top)
    ax.set_ylim(0, top)
    ax.set_xlabel("measured whole-network latency [ms]")
    ax.set_ylabel("predicted latency [ms]")
    ax.set_title(title or "latency table fidelity")
    ax.legend(fontsize=8, loc="upper left")
    if with_parts:
        _plot_part_residuals(axes[1], result)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path


def _plot_part_residuals(ax: Any, result: FidelityResult) -> None:
    predicted = np.asarray(result.predicted["lut"])
    residual = 100 * (predicted / np.asarray(result.measured) - 1)
    ax.axhline(0, color="black", lw=1)
    ax.axhspan(-10, 10, color="grey", alpha=0.15)
    for part, label in PART_LABELS.items():
        share = 100 * np.asarray(result.parts.get(part, [0.0] * len(predicted))) / predicted
        if np.ptp(share) == 0:
            continue
        points = ax.scatter(share, residual, s=14, label=label)
        slope, offset = np.polyfit(share, residual, 1)
        xs = np.array([share.min(), share.max()])
        ax.plot(xs, offset + slope * xs, color=points.get_facecolor()[0], lw=1)
    ax.set_xlabel("part's share of the calibrated prediction [%]")
    ax.set_ylabel("residual, predicted / measured - 1 [%]")
    ax.set_title("residuals by part (line: least-squares trend)")
    ax.legend(fontsize=8)


def result_to_json(result: FidelityResult) -> dict:
    return {**dataclasses.asdict(result), "summary": result.summary()}
