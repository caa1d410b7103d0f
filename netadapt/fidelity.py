"""Fidelity of a latency table: random pruned shapes measured end to end against the table's predictions.

Reports MAPE, the share within +-5% and +-10%, Spearman rank correlation, and the error on predicted
reductions between a network and its one-group-pruned neighbours (what the NetAdapt engine consumes), for the
calibrated table and, side by side from the same measurements, the naive per-layer sum and a conv-only sum
(the original NetAdapt table: no upsampling, no adds, no calibration). The reference network is measured once
in every chunk, so the report also carries the measured oracle's own repeatability.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from netadapt.build_lut import (BuildOptions, couple_widths, measure_networks, model_template, random_widths,
                                reference_widths)
from netadapt.io import atomic_path
from netadapt.oracles.lut import LatencyTable

__all__ = ["FidelityResult", "PREDICTORS", "validate_table", "fidelity_metrics", "one_group_neighbours",
           "format_fidelity", "plot_fidelity", "spearman"]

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

    def metrics(self, predictor: str = "lut") -> dict[str, float]:
        return fidelity_metrics(self, predictor)

    def summary(self) -> dict[str, Any]:
        """The `--json` object: the table's metrics at top level, baselines and repeatability beside them."""
        out: dict[str, Any] = dict(self.metrics("lut"))
        out["baselines"] = {p: self.metrics(p) for p in PREDICTORS if p != "lut"}
        out["repeatability"] = repeatability(self.reference_repeats)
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


def fidelity_metrics(result: FidelityResult, predictor: str) -> dict[str, float]:
    measured = np.asarray(result.measured)
    predicted = np.asarray(result.predicted[predictor])
    rel = np.abs(predicted - measured) / measured
    parents = np.asarray(result.neighbour_parent, dtype=int)
    meas_red = measured[parents] - np.asarray(result.neighbour_measured)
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


def one_group_neighbours(cfg: Any, widths: tuple[int, ...], rng: np.random.Generator, count: int,
                         granularity: int = 8, fraction: float = 0.25) -> list[tuple[int, ...]]:
    """`count` shapes that each prune one channel group of `widths` by about `fraction` (a NetAdapt step)."""
    couple = couple_widths(cfg)
    free = [i for i in range(len(widths)) if widths[i] > granularity
            and tuple(couple([w - granularity if j == i else w for j, w in enumerate(widths)])) != tuple(widths)]
    out = []
    for i in rng.choice(free, size=min(count, len(free)), replace=False):
        step = max(granularity, granularity * round(widths[i] * fraction / granularity))
        changed = [max(granularity, w - step) if j == i else w for j, w in enumerate(widths)]
        out.append(tuple(couple(changed)))
    return out


def validate_table(cfg: Any, table: LatencyTable, n: int, opts: BuildOptions, neighbours: int = 2,
                   seed: int = VALIDATION_SEED, chunk_parents: int = 3,
                   progress: Callable[[str], None] | None = None) -> FidelityResult:
    """Draw n random pruned shapes, measure each (and its neighbours) end to end, and predict each."""
    rng = np.random.default_rng(seed)
    template = model_template(cfg)
    reference = reference_widths(cfg)
    parents = [random_widths(cfg, rng, opts.granularity) for _ in range(n)]
    kids = [one_group_neighbours(cfg, w, rng, neighbours, opts.granularity) for w in parents]
    measured, kid_parent, kid_measured, repeats = [], [], [], []
    for start in range(0, n, chunk_parents):
        batch = list(range(start, min(n, start + chunk_parents)))
        shapes = [reference]
        for i in batch:
            shapes += [parents[i]] + kids[i]
        times = iter(measure_networks(cfg, shapes, opts, chunk=len(shapes)))
        repeats.append(next(times))
        for i in batch:
            measured.append(next(times))
            for _ in kids[i]:
                kid_parent.append(i)
                kid_measured.append(next(times))
        if progress is not None:
            progress(f"validation networks {batch[-1] + 1}/{n}")
    kid_widths = [w for ks in kids for w in ks]

    def predict_all(shapes: list[tuple[int, ...]]) -> dict[str, list[float]]:
        sigs = [template.signatures_for(w) for w in shapes]
        return {"lut": [table.predict(s) for s in sigs],
                "naive_sum": [table.predict(s, calibrated=False) for s in sigs],
                "conv_only": [table.raw_sum(s, kinds=("conv", "dwconv")) for s in sigs]}

    return FidelityResult(parents, measured, predict_all(parents), kid_parent, kid_measured,
                          predict_all(kid_widths), repeats)


def format_fidelity(result: FidelityResult) -> str:
    """A side-by-side text table of the three predictors."""
    rows = [("predictor", "MAPE", "within 5%", "within 10%", "Spearman", "reduction MAPE")]
    for p in PREDICTORS:
        m = result.metrics(p)
        rows.append((p, f"{m['mape']:.1%}", f"{m['within_5']:.0%}", f"{m['within_10']:.0%}",
                     f"{m['spearman']:.3f}", f"{m['reduction_mape']:.1%}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    rep = repeatability(result.reference_repeats)
    m = result.metrics("lut")
    lines.append(f"n={m['n']} networks, {len(result.neighbour_measured)} one-group neighbours "
                 f"({m['reductions_resolved']} with a measured reduction >= {MIN_RESOLVED_REDUCTION:.0%})")
    if rep.get("n", 0) >= 2:
        lines.append(f"measured oracle repeatability (reference network, {rep['n']} interleaved chunks): "
                     f"cv {rep['cv']:.1%}, range {rep['range']:.1%} of {rep['median_ms']:.2f} ms")
    return "\n".join(lines)


def plot_fidelity(result: FidelityResult, path: str | Path, title: str = "") -> Path:
    """Predicted against measured latency for each predictor, with the +-10% band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 5))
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
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path


def result_to_json(result: FidelityResult) -> dict:
    return {**dataclasses.asdict(result), "summary": result.summary()}
