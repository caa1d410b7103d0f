"""Does a table's calibration hold in a later sitting? Refit it on networks timed then, and predict others' savings.

    python benchmarks/studies/bench_calibration_refit.py experiments/fastdepth-quick.yaml \
        --table benchmarks/results/tables/epyc-auto-20261224T0054.csv \
        --truth benchmarks/results/table_truth_slow_sitting.json \
        --bracket benchmarks/results/quick-search-seeds/ship_bracket_cap33it15.json

A table turns isolated kernel times into whole-network latency with a calibration fitted on a few whole networks
timed when it was built (netadapt.latency.build_lut.fit_calibration). `--truth` is a `bench_table_truth.py` JSON:
random pruned shapes and the reference, timed end to end in one later sitting. This study fits three forms on
them (a scale per kind with an intercept, one scale with an intercept, one scale), prints each form's
coefficients and leave-one-out error, and then predicts the saving over the reference of every network in
`--bracket` (a `bench_ship_bracket.py` JSON: each run's final network and two uniform networks, timed over several
sittings), beside the saving measured there and the one the table's own calibration gives. Reads the networks'
widths from each run's widths.json and rebuilds the uniform ones from the reference.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np
import torch

from netadapt.app.export import checkpoint_model
from netadapt.latency.build_lut import _loo_mape  # the build's own leave-one-out error
from netadapt.latency.shapes import config_space, space_template
from netadapt.latency.table import MEMORY_KINDS, LatencyTable, kind_sums
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.config import load_config

FORMS = ("per kind + intercept", "one scale + intercept", "one scale")


def design(form: str, kinds: np.ndarray) -> np.ndarray:
    """The regressors of `form` for rows of per-kind sums (dense convs, depthwise convs, memory-bound kinds)."""
    ones = np.ones((len(kinds), 1))
    if form == FORMS[0]:
        return np.hstack([kinds, ones])
    total = kinds.sum(axis=1, keepdims=True)
    return np.hstack([total, ones]) if form == FORMS[1] else total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config")
    parser.add_argument("--table", required=True)
    parser.add_argument("--truth", required=True, help="a bench_table_truth.py JSON of the later sitting")
    parser.add_argument("--bracket", required=True, help="a bench_ship_bracket.py JSON")
    args = parser.parse_args()
    cfg = load_config(args.config)
    space = config_space(cfg)
    template = space_template(space, tuple(cfg.input_size))
    table = LatencyTable.read(args.table)

    def kinds(widths) -> np.ndarray:
        s = kind_sums((sig, table.layer_ms(sig)) for sig in template.signatures_for(tuple(widths)))
        return np.array([s["conv"] + s["deconv"], s["dwconv"], sum(s[k] for k in MEMORY_KINDS)])

    truth = json.loads(Path(args.truth).read_text())
    x = np.array([kinds(w) for w in truth["shapes"]])
    y = np.array(truth["measured_ms"])
    print(f"{len(y)} networks of {args.truth} ({truth['date']}); reference measured {y[0]:.2f} ms")
    print(f"correlation of the kinds over them: dense-depthwise {np.corrcoef(x[:, 0], x[:, 1])[0, 1]:.3f}, "
          f"dense-memory {np.corrcoef(x[:, 0], x[:, 2])[0, 1]:.3f}")
    cal = table.meta.calibration
    print(f"the table's own calibration: intercept {cal.intercept_ms:.3f} ms, scales "
          + ", ".join(f"{k} {cal.scale[k]:.3f}" for k in ("conv", "dwconv", "add")))
    coefs = {}
    for form in FORMS:
        coefs[form], *_ = np.linalg.lstsq(design(form, x), y, rcond=None)
        print(f"refit, {form:22s}: coefficients {np.round(coefs[form], 3).tolist()}, leave-one-out MAPE "
              f"{_loo_mape(design(form, x), y):.1%}")

    bracket = json.loads(Path(args.bracket).read_text())
    reference, size = checkpoint_model(cfg.model.checkpoint)
    example = torch.zeros(1, 3, *size)
    base = kinds(space.widths)[None]
    print(f"\nsaving over the reference: measured (median over {bracket['sittings']} sittings), the table's own "
          f"calibration, and each refit")
    print(f"{'network':36s} {'measured':>8s} {'table':>6s} " + " ".join(f"{f[:14]:>14s}" for f in FORMS))
    for run in bracket["runs"]:
        nets = [("final", json.loads((Path(run["run"]) / "widths.json").read_text())["model_widths"])]
        for u in run["uniform"]:
            model = uniformly_pruned(reference, example, u["scale"], cfg.netadapt.granularity,
                                     cfg.netadapt.min_channels)
            nets.append((f"uniform x{u['scale']:g}", list(model.widths)))
        for i, (name, widths) in enumerate(nets, 1):
            measured = 1 - 1 / statistics.median(ms[0] / ms[i] for ms in run["ms"])
            own = 1 - table.predict(template.signatures_for(tuple(widths))) / table.predict(
                template.signatures_for(space.widths))
            k = kinds(widths)[None]
            refits = [1 - float((design(f, k) @ coefs[f])[0]) / float((design(f, base) @ coefs[f])[0]) for f in FORMS]
            print(f"{Path(run['run']).name + ' ' + name:36s} {measured:8.3f} {own:6.3f} "
                  + " ".join(f"{r:14.3f}" for r in refits))


if __name__ == "__main__":
    main()
