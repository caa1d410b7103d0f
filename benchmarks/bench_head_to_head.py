"""NetAdapt against width scaling at equal measured latency: the curves, the points, and the verdict.

From a finished NetAdapt run, every network below gets the same long-term fine-tune (the run's `netadapt.long_term`
recipe with `--steps` steps, distillation as the run configures it unless `--distill`) from the reference's weights
(baselines) or from its iteration checkpoint (NetAdapt), is scored on a test split of `--test-samples` scenes,
predicted by the run's latency table, and finally timed end to end in ONNX Runtime, all interleaved in one sitting
on a quiet machine:

- uniform width scaling at each `--uniform` factor, and one-shot global L2 pruning at each `--keep` ratio (curves);
- the published pruned FastDepth shape, when the run prunes that model;
- NetAdapt's final network and its networks after the `--intermediate` iterations (seed 0 of the final network is
  the run's own final.pt when `--steps` and `--distill` give the run's long-term recipe);
- the networks that decide the verdict, with `--seeds` seeds each: NetAdapt's final (or its network after the
  `--decide-at` iteration: the verdict at an intermediate depth of the same run), and the uniform and global L2
  networks whose table-predicted latency matches it;
- with `--reference-control`, the unpruned reference given the same fine-tune (one seed): what the fine-tune alone
  is worth, so that the metric lost by pruning is also read at equal training.

Every fine-tuned network is written to WORK/NAME-stepsN-seedS.pt (`--work`) as it finishes, the networks that
decide the verdict first, so a killed benchmark resumes where it stopped; timing happens once all are there.
Writes a JSON of every row and one figure (test metric against measured latency, the seeds' spread as error
bars). `--deciding-only` reports the reference and the verdict's networks alone, from what is there; `--families`
picks which networks get fine-tuned (of the verdict's, or of the curves' beside the verdict's), so that the curves
can be built a few networks per call and joined later with `--reuse-scores`.

    python benchmarks/bench_head_to_head.py runs/fastdepth --steps 1000 --work runs/head-to-head \
        --out benchmarks/results/head-to-head
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import statistics
import time
from pathlib import Path

import torch

from netadapt.app.plots import load_run_models
from netadapt.io import write_json_atomic
from netadapt.latency.fingerprint import device_fingerprint
from netadapt.latency.quiet import wait_until_quiet
from netadapt.oracles import create_oracle
from netadapt.oracles.latency import LatencyOracle
from netadapt.plugins.tasks import create_task
from netadapt.pruning.baselines import global_l2_pruned, largest_fitting
from netadapt.pruning.comparison import FINAL_NAME, Candidate, fine_tuned, netadapt_name, netadapt_network
from netadapt.pruning.groups import channel_groups, pruned_to_widths
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.config import load_config
from netadapt.runs.rundir import read_rows

PAPER_PRUNED = "experiments/fastdepth-paper-pruned.yaml"
FINAL = FINAL_NAME  # the row of the run's last iteration


def paper_widths(model, example) -> dict[str, int] | None:
    """The published pruned FastDepth widths as group widths, if the run prunes the same FastDepth shape."""
    if not Path(PAPER_PRUNED).is_file() or getattr(model, "width_layers", None) is None:
        return None
    widths = load_config(PAPER_PRUNED).model.widths
    labels = [label for label, _ in model.width_layers()]
    if len(labels) != len(widths):
        return None
    by_label = dict(zip(labels, widths))
    return {g.name: by_label[g.name.split("+")[0]] for g in channel_groups(model, example)}


def last_iteration(run_dir: Path) -> int:
    return len(read_rows(Path(run_dir) / "history.csv")) - 1


def deciding_iteration(run_dir: Path, decide_at: int | None) -> tuple[int, str]:
    """The iteration whose NetAdapt network decides the verdict, and that network's row name: "NetAdapt final"
    for the run's last iteration (the default), "NetAdapt iter N" for an earlier one."""
    last = last_iteration(run_dir)
    decide = last if decide_at is None else decide_at
    if not 0 <= decide <= last:
        raise SystemExit(f"--decide-at {decide_at}: the run has iterations 0-{last}")
    return decide, netadapt_name(decide, last)


def intermediate_iterations(requested: list[int], last: int, decide: int) -> list[int]:
    """The requested iterations the run has, less the deciding one: the final among them when an earlier iteration
    decides."""
    return [it for it in requested if it <= last and it != decide]


def candidates(run_dir: Path, cfg, reference, args) -> list[Candidate]:
    na = cfg.netadapt
    example = torch.zeros(1, 3, *cfg.input_size)
    table = create_oracle(cfg, "lut") if cfg.resource.table else create_oracle(cfg)
    last = last_iteration(run_dir)
    decide, decided_by = deciding_iteration(run_dir, args.decide_at)
    final = netadapt_network(run_dir, reference, decide, example)
    target = table.resource(final)
    out = [Candidate("reference", "reference", None, 1, reference)]

    def uniform(s):
        return uniformly_pruned(reference, example, s, na.granularity, na.min_channels)

    def global_l2(k):
        return global_l2_pruned(reference, example, k, na.granularity, na.min_channels)

    # The networks that decide the verdict first, so that a benchmark stopped early has them; the baselines before
    # NetAdapt's own seeds, whose spread has been the smaller.
    s, model = largest_fitting(uniform, table.resource, target, 0.05, 1.0)
    out.append(Candidate(f"uniform x{s:.3f} (at NetAdapt's latency)", "uniform", s, args.seeds, model))
    k, model = largest_fitting(global_l2, table.resource, target, 0.05, 1.0)
    out.append(Candidate(f"global L2 keep {k:.1%} (at NetAdapt's latency)", "global_l2", k, args.seeds, model))
    out.append(Candidate(decided_by, "netadapt", float(decide), args.netadapt_seeds or args.seeds, final))
    if args.reference_control:
        out.append(Candidate("reference, same fine-tune", "reference_ft", None, 1, reference))
    if args.deciding_only:  # the curves' networks are not built: the last checkpoint alone is needed
        return out
    for it in intermediate_iterations(args.intermediate, last, decide):
        out.append(Candidate(f"NetAdapt iter {it}", "netadapt", float(it), 1,
                             netadapt_network(run_dir, reference, it, example)))
    for s in args.uniform:
        out.append(Candidate(f"uniform x{s:.2f}", "uniform", s, 1, uniform(s)))
    for k in args.keep:
        out.append(Candidate(f"global L2 keep {k:.0%}", "global_l2", k, 1, global_l2(k)))
    paper = paper_widths(reference, example)
    if paper is not None:
        published = pruned_to_widths(reference, example, paper)
        out.append(Candidate("published pruned shape", "published", None, 1, published))
    return out


def _same_network(c: Candidate, widths: list[int], row: dict, reference, example, na) -> bool:
    """Whether an earlier row's network has the candidate's `widths`: a baseline rebuilt from its knob, NetAdapt's,
    the published shape's and the reference's by their recorded widths (the caller has checked that the row is of
    this run, or of this reference). NetAdapt's rows match by widths alone, whatever their name: a run's iterations
    all differ in widths, and its final is "NetAdapt iter N" in a JSON decided at an earlier iteration."""
    if row["family"] != c.family or row["name"] != c.name and c.family not in ("uniform", "global_l2", "netadapt"):
        return False
    if c.family in ("netadapt", "reference_ft", "published"):
        return widths == list(row["widths"].values())
    if c.family not in ("uniform", "global_l2") or row["knob"] is None:
        return False
    if c.family == "uniform":
        other = uniformly_pruned(reference, example, row["knob"], na.granularity, na.min_channels)
    else:
        other = global_l2_pruned(reference, example, row["knob"], na.granularity, na.min_channels)
    return widths == [g.width for g in channel_groups(other, example)]


def _earlier_rows(paths: list[str], steps: int, test_samples: int, distill: float) -> list[tuple[str, dict, dict]]:
    """(path, json, row) for every row of earlier head-to-head JSONs made with the same steps, distillation and test
    split (JSONs from before the distillation was recorded used the run's own, which `distill` is unless
    overridden)."""
    out = []
    for path in paths:
        data = json.loads(Path(path).read_text())
        if data.get("distill", distill) != distill:
            raise SystemExit(f"--reuse-scores {path}: fine-tuned with distill {data['distill']}, not {distill}")
        if data["steps"] != steps or data["test_samples"] != test_samples:
            raise SystemExit(f"--reuse-scores {path}: made with {data['steps']} steps and {data['test_samples']} "
                             f"test scenes, not {steps} and {test_samples}")
        out += [(path, data, row) for row in data["rows"]]
    return out


def _check_same_reference(earlier: list[tuple[str, dict, dict]], reference_row: dict, metric: str) -> None:
    """Refuses an earlier JSON whose reference scores otherwise than this one: its networks came from another."""
    for path, _, row in earlier:
        if row["family"] == "reference" and abs(row[f"test_{metric}"] - reference_row[f"test_{metric}"]) > 1e-6:
            raise SystemExit(f"--reuse-scores {path}: its reference scores test {metric} {row[f'test_{metric}']:.6f}, "
                             f"this one {reference_row[f'test_{metric}']:.6f}: another reference; leave it out")


def _same_run(a: str | Path, b: str | Path) -> bool:
    """Whether two recorded run directories are one: NetAdapt's networks start from that run's checkpoints."""
    return Path(a).resolve() == Path(b).resolve()


def _reusable(c: Candidate, earlier: list[tuple[str, dict, dict]], run_dir: Path, reference, example,
              na) -> tuple[str | None, list[dict]]:
    """The earlier JSON with the most seeds of this very network, and those seeds' test scores. NetAdapt's networks
    are reused only from JSONs of the same run (their weights start from its checkpoints)."""
    best: tuple[str | None, list[dict]] = (None, [])
    if c.family == "reference":  # scored afresh: the check that every JSON is of this reference
        return best
    widths = [g.width for g in channel_groups(c.start, example)]
    for path, data, row in earlier:
        if c.family == "netadapt" and not _same_run(data["run_dir"], run_dir):
            continue
        if not _same_network(c, widths, row, reference, example, na):
            continue
        keys = [k[5:-6] for k in row if k.startswith("test_") and k.endswith("_seeds")]
        scores = [{k: row[f"test_{k}_seeds"][i] for k in keys} for i in range(len(row[f"test_{keys[0]}_seeds"]))]
        if len(scores) > len(best[1]):
            best = (path, scores)
    return best


def axis_ms(row: dict, rows: list[dict]) -> float:
    """Where a network sits on the measured-latency axis. Timed in several sittings (`--retime`), at the
    reference's median ms divided by the network's median speedup within a sitting: a ratio within one sitting
    holds while the host's speed moves between sittings, and a network's median ms over sittings mixes fast and
    slow ones. Timed in one sitting, its own median ms."""
    speedups = row.get("speedup_sittings")
    if not speedups:
        return row["latency_ms"]
    reference = next(r for r in rows if r["family"] == "reference")
    return reference["latency_ms"] / statistics.median(speedups)


def curve_axis(rows: list[dict]) -> str:
    """Which axis the curves are read on (`axis_ms`): recorded in the verdict."""
    if all(r.get("speedup_sittings") for r in rows):
        return "the reference's median ms over each network's median speedup within a sitting"
    return "each network's median measured ms"


def curve_at(rows: list[dict], family: str, latency_ms: float, metric: str) -> float | None:
    """A baseline family's test metric at `latency_ms` on the measured-latency axis (`axis_ms`): linear between its
    two nearest points (its networks at NetAdapt's latency included), None outside its range."""
    points = sorted((axis_ms(r, rows), r[f"test_{metric}"]) for r in rows if r["family"] == family)
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        if x0 <= latency_ms <= x1:
            return y0 if x1 == x0 else y0 + (y1 - y0) * (latency_ms - x0) / (x1 - x0)
    return None


def _check_lines(checks: dict[str, bool]) -> list[str]:
    return [f"  {name}: {'met' if ok else 'MISSED'}" for name, ok in checks.items()]


def is_deciding(c: Candidate, decided_by: str = FINAL) -> bool:
    """Whether the candidate is one of the networks that decide the verdict."""
    return c.name == decided_by or c.name.endswith("(at NetAdapt's latency)")


def verdict(rows: list[dict], metric: str, decided_by: str = FINAL) -> dict:
    """The targets, each met or missed: speedup and metric lost against the reference, and the margin
    over the best baseline at NetAdapt's latency against twice the larger seed spread. The margin is taken two
    ways: against the baseline networks brought to NetAdapt's table-predicted latency (they measure a little
    faster or slower), and against each baseline curve read at NetAdapt's measured latency."""
    by_name = {r["name"]: r for r in rows}
    if decided_by not in by_name:  # --families without netadapt: the scores alone, for a later call to join
        return {"checks": {}, "lines": [f"no verdict: {decided_by} is not among these networks"]}
    ref, final = by_name["reference"], by_name[decided_by]
    at_latency = [r for r in rows if r["name"].endswith("(at NetAdapt's latency)")]
    speedup = ref["latency_ms"] / axis_ms(final, rows)
    lost = ref[f"test_{metric}"] - final[f"test_{metric}"]
    checks = {"speedup >= 2.0": speedup >= 2.0, "lost <= 0.01": lost <= 0.01}
    if not at_latency:  # --families without a baseline: the targets against the reference alone
        lines = [f"speedup {speedup:.2f}x, {metric} lost {lost:+.4f}; no baseline at NetAdapt's latency"]
        return {"speedup": speedup, "lost": lost, "checks": checks, "lines": lines + _check_lines(checks)}
    best = max(at_latency, key=lambda r: r[f"test_{metric}"])
    margin = final[f"test_{metric}"] - best[f"test_{metric}"]
    spread = max(final[f"test_{metric}_sd"], best[f"test_{metric}_sd"])
    curves, curve_margin = read_curves(rows, final, metric)
    checks.update({"margin >= 0.01": margin >= 0.01, "margin > 2 x spread": margin > 2 * spread})
    lines = [f"speedup {speedup:.2f}x, {metric} lost {lost:+.4f}; best baseline at NetAdapt's latency: {best['name']} "
             f"({axis_ms(best, rows):.2f} ms), margin {margin:+.4f}, larger seed spread {spread:.4f}"]
    lines += _check_lines(checks)
    control = next((r for r in rows if r["family"] == "reference_ft"), None)
    lost_at_equal_training = None if control is None else control[f"test_{metric}"] - final[f"test_{metric}"]
    if control is not None:
        lines.append(f"the reference given the same fine-tune: {metric} {control[f'test_{metric}']:.4f} "
                     f"({control[f'test_{metric}'] - ref[f'test_{metric}']:+.4f}); NetAdapt's loss at equal training "
                     f"{lost_at_equal_training:+.4f}")
    if curve_margin is not None:
        lines.append(f"at NetAdapt's measured {axis_ms(final, rows):.2f} ms the curves read "
                     + _reading(curves, curve_margin))
    others = against_curves(rows, metric, decided_by)
    for name, o in others.items():
        lines.append(f"{name} at {o['latency_ms']:.2f} ms: "
                     + (_reading(o["curves"], o["margin"]) if o["margin"] is not None else "outside both curves"))
    return {"speedup": speedup, "lost": lost, "lost_at_equal_training": lost_at_equal_training,
            "best_baseline": best["name"], "margin": margin, "spread": spread,
            "curves_at_measured_latency": curves, "curve_margin": curve_margin, "others_against_curves": others,
            "curve_axis": curve_axis(rows), "checks": checks, "lines": lines}


def against_curves(rows: list[dict], metric: str, decided_by: str = FINAL) -> dict[str, dict]:
    """NetAdapt's intermediate networks and the published shape, each against the baseline curves read at its own
    measured latency: where along the way the search's networks stand."""
    out = {}
    for r in rows:
        if r["family"] not in ("netadapt", "published") or r["name"] == decided_by:
            continue
        curves, margin = read_curves(rows, r, metric)
        out[r["name"]] = {"latency_ms": axis_ms(r, rows), "curves": curves, "margin": margin}
    return out


def read_curves(rows: list[dict], network: dict, metric: str) -> tuple[dict, float | None]:
    """Each baseline curve read at the network's measured latency (`axis_ms`; None outside it), and the network's
    margin over the best reading (None where neither curve reaches)."""
    at = axis_ms(network, rows)
    curves = {family: curve_at(rows, family, at, metric) for family in ("uniform", "global_l2")}
    read = [v for v in curves.values() if v is not None]
    return curves, (network[f"test_{metric}"] - max(read) if read else None)


def _reading(curves: dict, margin: float) -> str:
    """'uniform 0.8648, global_l2 0.8636: margin -0.0023 over the best': the curves that reach, and the margin."""
    read = ", ".join(f"{f} {v:.4f}" for f, v in curves.items() if v is not None)
    return f"{read}: margin {margin:+.4f} over the best"


def plot(rows: list[dict], metric: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = {"uniform": ("o-", "C1", "uniform width scaling"), "global_l2": ("s-", "C2", "global L2, one shot"),
              "netadapt": ("D-", "C0", "NetAdapt (iterations)"), "published": ("*", "C3", "published pruned shape"),
              "random": ("x", "C4", "random width profiles"),
              "reference": ("^", "k", "reference"), "reference_ft": ("v", "0.4", "reference, same fine-tune")}
    for family, (marker, colour, label) in styles.items():
        points = sorted((r for r in rows if r["family"] == family), key=lambda r: axis_ms(r, rows))
        if not points:
            continue
        ax.errorbar([axis_ms(r, rows) for r in points], [r[f"test_{metric}"] for r in points],
                    yerr=[r[f"test_{metric}_sd"] for r in points], fmt=marker, color=colour, label=label,
                    capsize=3, markersize=6 if marker != "*" else 12)
    ax.set_xlabel("measured latency [ms] (ONNX Runtime, this CPU)" if "within" not in curve_axis(rows) else
                  "measured latency [ms]: the reference's median over the median speedup within a sitting")
    ax.set_ylabel(f"test {metric}")
    ax.grid(alpha=0.3)
    ax.legend(frameon=False, fontsize=8)
    ax.set_title("Equal fine-tune for every network; error bars: spread over seeds", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir")
    parser.add_argument("--steps", type=int, default=1000,
                        help="long-term fine-tune steps, the same for all (0: BatchNorm re-estimated only)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds of the networks that decide the verdict")
    parser.add_argument("--netadapt-seeds", type=int, default=None,
                        help="seeds of NetAdapt's final network, if not --seeds")
    parser.add_argument("--distill", type=float, default=None,
                        help="weight of the distillation term in the common fine-tune, if not the run's "
                             "(0: the ground truth alone)")
    parser.add_argument("--test-samples", type=int, default=1000)
    parser.add_argument("--uniform", type=float, nargs="*", default=[0.9, 0.8, 0.7, 0.6, 0.5],
                        help="width factors of the uniform curve (none: no curve)")
    parser.add_argument("--keep", type=float, nargs="*", default=[0.9, 0.8, 0.7, 0.6, 0.5],
                        help="keep ratios of the global L2 curve (none: no curve)")
    parser.add_argument("--intermediate", type=int, nargs="*", default=[9, 19, 29])
    parser.add_argument("--decide-at", type=int, default=None, metavar="ITER",
                        help="NetAdapt's network after this iteration decides the verdict, with the baselines at its "
                             "table latency (default: the final)")
    parser.add_argument("--repeats", type=int, default=100, help="timed ONNX Runtime calls per model, over all rounds")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--max-wait", type=float, default=1800.0, help="seconds to wait for a quiet machine")
    parser.add_argument("--reference-control", action="store_true",
                        help="also give the unpruned reference the same fine-tune (one seed): the metric lost by "
                             "pruning at equal training")
    parser.add_argument("--deciding-only", action="store_true",
                        help="only the reference and the networks that decide the verdict (no curves): "
                             "writes head-to-head-deciding.json")
    parser.add_argument("--families", nargs="+", default=["netadapt", "uniform", "global_l2", "published"],
                        choices=["netadapt", "uniform", "global_l2", "published"],
                        help="which networks to fine-tune and report: with --deciding-only, of the verdict's; "
                             "else of the curves' (netadapt: the intermediate iterations; the verdict's networks "
                             "are always in)")
    parser.add_argument("--reuse-scores", nargs="+", default=None, metavar="JSON",
                        help="take test scores from earlier head-to-head JSONs of the same reference, steps and test "
                             "split instead of fine-tuning again: per network (matched by its widths; NetAdapt's "
                             "only from the same run) the JSON with the most seeds, all of them kept; only the "
                             "seeds short of --seeds are fine-tuned; every network is still rebuilt and timed")
    parser.add_argument("--retime", default=None, metavar="JSON",
                        help="fine-tune nothing: rebuild the networks of an earlier head-to-head JSON from their "
                             "recorded widths, time them again in --sittings interleaved sittings, keep their scores, "
                             "and give the verdict on the median latency over sittings (writes NAME-retimed.json)")
    parser.add_argument("--sittings", type=int, default=5, help="with --retime: how many timing sittings")
    parser.add_argument("--rescore", default=None, metavar="JSON",
                        help="fine-tune and time nothing: give each row of an earlier head-to-head JSON (retimed or "
                             "not) the test scores of the --reuse-scores JSON holding more seeds of the same network "
                             "(the same family and widths; NetAdapt's only from the same run), keep its timings, and "
                             "give the verdict again (writes NAME-rescored.json)")
    parser.add_argument("--reverdict", default=None, metavar="JSON",
                        help="fine-tune and time nothing: give an earlier head-to-head JSON's verdict again from its "
                             "rows, as this version reads the curves (writes JSON's name under --out, its figure "
                             "beside it)")
    parser.add_argument("--work", default="runs/head-to-head",
                        help="folder for the fine-tuned networks: a second call reads the finished ones back and "
                             "continues an unfinished one from its state, saved every 500 steps")
    parser.add_argument("--out", default="benchmarks/results/head-to-head", help="folder for the JSON and figure")
    args = parser.parse_args()
    run_dir, work, out = Path(args.run_dir), Path(args.work), Path(args.out)
    if args.rescore:
        out.mkdir(parents=True, exist_ok=True)
        rescore(args.rescore, args.reuse_scores, out)
        return
    if args.reverdict:
        out.mkdir(parents=True, exist_ok=True)
        reverdict(args.reverdict, out)
        return
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    cfg, _, reference, _ = load_run_models(run_dir)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, test_samples=args.test_samples))
    task = create_task(cfg)
    recipe = dataclasses.replace(cfg.netadapt.long_term, steps=args.steps)
    if args.distill is not None:
        recipe = dataclasses.replace(recipe, distill=args.distill)
    table = create_oracle(cfg, "lut") if cfg.resource.table else None
    metric = cfg.task.metric
    example = torch.zeros(1, 3, *cfg.input_size)

    if args.retime:
        retime(args, reference, example, metric, cfg.resource.threads, out)
        return
    rows, models = [], []
    decided_by = deciding_iteration(run_dir, args.decide_at)[1]
    todo = candidates(run_dir, cfg, reference, args)
    if args.deciding_only:
        todo = [c for c in todo if c.family in ("reference", "reference_ft")
                or (is_deciding(c, decided_by) and c.family in args.families)]
    else:
        todo = [c for c in todo if c.family in ("reference", "reference_ft") or is_deciding(c, decided_by)
                or c.family in args.families]
    earlier = _earlier_rows(args.reuse_scores or [], args.steps, args.test_samples, recipe.distill)
    for c in todo:
        reused_from, scores = _reusable(c, earlier, run_dir, reference, example, cfg.netadapt)
        n_reused = len(scores)
        model = copy.deepcopy(c.start).eval()  # the same network, for timing, when every seed's score is reused
        if scores:
            print(f"{c.name}: {len(scores)} seeds' test scores reused from {reused_from}")
        for seed in range(len(scores), c.seeds):
            model = fine_tuned(work, c, seed, cfg, task, reference, recipe, run_dir).eval()
            scores.append(task.evaluate(model, "test"))
        if c.family == "reference":
            _check_same_reference(earlier, {f"test_{k}": v for k, v in scores[0].items()}, metric)
        models.append(model)
        keys = scores[0].keys()
        row = {"name": c.name, "family": c.family, "knob": c.knob, "seeds": len(scores),
               "scores_reused_from": reused_from, "seeds_reused": n_reused,
               "predicted_ms": table.resource(model) if table is not None else None,
               "widths": {g.name: g.width for g in channel_groups(model, example)}}
        for k in keys:
            values = [s[k] for s in scores]
            row[f"test_{k}"] = statistics.fmean(values)
            row[f"test_{k}_sd"] = statistics.stdev(values) if len(values) > 1 else 0.0
            row[f"test_{k}_seeds"] = values
        rows.append(row)
        print(f"{c.name:<44} test {metric} {row[f'test_{metric}']:.4f} +- {row[f'test_{metric}_sd']:.4f}")

    waited = wait_until_quiet(max_wait=args.max_wait)
    timer = LatencyOracle(tuple(cfg.input_size), threads=cfg.resource.threads, repeats=args.repeats,
                          rounds=args.rounds)
    for row, timing in zip(rows, timer.measure_many([copy.deepcopy(m).cpu() for m in models])):
        row.update(latency_ms=timing.median_ms, latency_p10_ms=timing.p10_ms, latency_p90_ms=timing.p90_ms)

    base = rows[0]
    print(f"\n{'network':<44}{'measured ms':>12}{'table ms':>10}{'speedup':>9}{metric:>9}{'sd':>8}")
    for r in rows:
        predicted = f"{r['predicted_ms']:.2f}" if r["predicted_ms"] is not None else "-"
        print(f"{r['name']:<44}{r['latency_ms']:>12.2f}{predicted:>10}{base['latency_ms'] / r['latency_ms']:>8.2f}x"
              f"{r[f'test_{metric}']:>9.4f}{r[f'test_{metric}_sd']:>8.4f}")
    groups = list(rows[0]["widths"])
    print("\nchannel group widths")
    print(f"{'group':<22}" + "".join(f"{r['name'][:14]:>16}" for r in rows))
    for g in groups:
        print(f"{g:<22}" + "".join(f"{r['widths'].get(g, '-'):>16}" for r in rows))
    result = verdict(rows, metric, decided_by)
    for line in result["lines"]:
        print(line)
    name = "head-to-head-deciding" if args.deciding_only else "head-to-head"
    write_json_atomic(out / f"{name}.json", {
        "benchmark": "head_to_head", "run_dir": str(run_dir), "config": cfg.name, "steps": args.steps,
        "distill": recipe.distill, "decided_by": decided_by,
        "test_samples": args.test_samples, "metric": metric, "waited_for_quiet_s": waited,
        "date": time.strftime("%Y-%m-%d"), "deciding_only": args.deciding_only, "rows": rows, "verdict": result})
    plot(rows, metric, out / f"{name}.png")


def retime(args, reference, example, metric: str, threads: int, out: Path) -> None:
    """The networks of an earlier head-to-head, timed again in several sittings: latency is where the verdict
    is most sensitive (a few percent between sittings moves a baseline along its curve)."""
    with open(args.retime, encoding="utf-8") as fh:
        earlier = json.load(fh)
    rows = earlier["rows"]
    models = [pruned_to_widths(reference, example, r["widths"]).eval() for r in rows]
    waited = wait_until_quiet(max_wait=args.max_wait)
    sittings = []
    for sitting in range(args.sittings):  # each sitting: fresh sessions, all networks interleaved
        timer = LatencyOracle(tuple(example.shape[2:]), threads=threads, repeats=args.repeats, rounds=args.rounds)
        sittings.append([t.median_ms for t in timer.measure_many(models)])
        print(f"sitting {sitting + 1}/{args.sittings}: " + ", ".join(
            f"{r['name'][:24]} {sittings[-1][0] / ms:.3f}x" for r, ms in zip(rows, sittings[-1])
            if r["family"] != "reference"))
    for i, row in enumerate(rows):
        row["latency_sittings_ms"] = [s[i] for s in sittings]
        row["latency_ms"] = statistics.median(row["latency_sittings_ms"])
        row["speedup_sittings"] = [s[0] / s[i] for s in sittings]
    result = verdict(rows, metric, earlier.get("decided_by", FINAL))
    for line in result["lines"]:
        print(line)
    name = Path(args.retime).stem + "-retimed"
    host = device_fingerprint("onnxruntime", "cpu", threads)
    write_json_atomic(out / f"{name}.json", {**earlier, "retimed_from": args.retime, "sittings": args.sittings,
                                             "host": host.describe(), "host_key": host.key,
                                             "rounds": args.rounds, "repeats": args.repeats,
                                             "waited_for_quiet_s": waited, "date": time.strftime("%Y-%m-%d"),
                                             "rows": rows, "verdict": result})
    plot(rows, metric, out / f"{name}.png")


def rescored_rows(data: dict, earlier: list[tuple[str, dict, dict]]) -> list[dict]:
    """The rows of a head-to-head JSON, each with the test scores of the earlier row that holds the most seeds of
    the same network, if more than its own: the same family and widths (the reference's check has been made), and
    for NetAdapt's networks the same run, since their weights start from its checkpoints. Timings are untouched."""
    rows = []
    for row in data["rows"]:
        best = None
        for path, other_data, other in earlier:
            if (row["family"] == "reference" or other["family"] != row["family"]
                    or other.get("widths") is None or other.get("widths") != row.get("widths")):
                continue
            if row["family"] == "netadapt" and not _same_run(other_data["run_dir"], data["run_dir"]):
                continue
            if other["seeds"] > (best[1]["seeds"] if best else row["seeds"]):
                best = (path, other)
        if best is None:
            rows.append(row)
            continue
        path, other = best
        scores = {k: v for k, v in other.items() if k.startswith("test_")}
        rows.append({**{k: v for k, v in row.items() if not k.startswith("test_")}, **scores,
                     "seeds": other["seeds"], "scores_reused_from": path, "seeds_reused": other["seeds"]})
        print(f"{row['name']}: {row['seeds']} -> {other['seeds']} seeds' test scores, from {path}")
    return rows


def head_to_head_json(path: str, flag: str) -> dict:
    """An earlier head-to-head JSON, or the refusal naming what it is instead."""
    data = json.loads(Path(path).read_text())
    if data.get("benchmark") != "head_to_head":
        raise SystemExit(f"{flag} {path}: not a head-to-head JSON (benchmark: {data.get('benchmark')!r})")
    return data


def reverdict(path: str, out: Path) -> None:
    """An earlier head-to-head JSON's verdict given again from its rows, scores and timings untouched: what a
    change to how the verdict reads them (`axis_ms`) makes of results already recorded."""
    data = head_to_head_json(path, "--reverdict")
    result = verdict(data["rows"], data["metric"], data.get("decided_by", FINAL))
    for line in result["lines"]:
        print(line)
    name = Path(path).stem
    write_json_atomic(out / f"{name}.json", {**data, "verdict": result})
    plot(data["rows"], data["metric"], out / f"{name}.png")
    print(f"wrote {out / f'{name}.json'}")


def rescore(path: str, reuse: list[str] | None, out: Path) -> None:
    """An earlier head-to-head JSON given the scores of later seeds of its networks, its timings kept: the seeds
    change no network's widths, so its sittings still time the same networks."""
    if not reuse:
        raise SystemExit("--rescore needs --reuse-scores: the JSONs whose seeds the rows should take")
    data = head_to_head_json(path, "--rescore")
    metric = data["metric"]
    earlier = _earlier_rows(reuse, data["steps"], data["test_samples"], data.get("distill", 0.0))
    _check_same_reference(earlier, next(r for r in data["rows"] if r["family"] == "reference"), metric)
    rows = rescored_rows(data, earlier)
    result = verdict(rows, metric, data.get("decided_by", FINAL))
    for line in result["lines"]:
        print(line)
    name = Path(path).stem + "-rescored"
    write_json_atomic(out / f"{name}.json", {**data, "rescored_from": path, "rows": rows, "verdict": result})
    plot(rows, metric, out / f"{name}.png")
    print(f"wrote {out / f'{name}.json'}")


if __name__ == "__main__":
    main()
