"""The fine-tune budget as an axis: test metric against long-term fine-tune steps for NetAdapt's final network and
the baselines at its latency, one panel per run (and per `--decide-at` iteration of a run), with NetAdapt's lead over
each baseline in points below it.

Reads head-to-head JSONs (`bench_head_to_head.py --deciding-only --steps N`, one per budget; `--steps 0` gives each
network its BatchNorm re-estimated alone) and joins them per run directory: for each of NetAdapt's final network,
uniform width scaling and global L2 at its table latency, the test metric (mean and spread over seeds) at every
budget measured. Writes one JSON and one figure, and prints a table.

    python benchmarks/bench_head_to_head.py runs/flagship-record --steps 500 --deciding-only --seeds 1 \
        --families netadapt uniform --work runs/h2h-budget --out runs/budget-500
    python benchmarks/bench_fine_tune_budget.py runs/budget-0/head-to-head-deciding.json \
        runs/budget-500/head-to-head-deciding.json ... --out benchmarks/results/fine-tune-budget
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from netadapt.io import atomic_path, write_json_atomic
from netadapt.pruning.comparison import FINAL_NAME

FAMILIES = {"netadapt": ("D-", "C0", "NetAdapt's network (after its path's short-term steps)"),
            "uniform": ("o-", "C1", "uniform width scaling at its table latency"),
            "global_l2": ("s-", "C2", "global L2, one shot, at its table latency")}
SHORT = {"uniform": "uniform width scaling", "global_l2": "global L2"}
LEAD_TICKS = (-10, -5, -2, -1, 0, 1, 2, 5, 10, 20, 50)


def panel_key(run_dir: str, decided_by: str = FINAL_NAME) -> str:
    """A panel is one run directory, named by its last component so that JSONs recorded with another parent
    folder (another machine, a restored copy) join it; `@ITER` for a verdict decided at iteration ITER."""
    name = Path(run_dir).name
    return name if decided_by == FINAL_NAME else f"{name}@{decided_by.split()[-1]}"


def label_keys(labels: dict[str, str]) -> dict[str, str]:
    """`--label RUN_DIR[@ITER] LABEL` pairs keyed as `panel_key` keys panels."""
    keyed = {}
    for given, label in labels.items():
        run_dir, _, iteration = given.partition("@")
        keyed[panel_key(run_dir, f"NetAdapt iter {iteration}" if iteration else FINAL_NAME)] = label
    return keyed


def points(paths: list[str], labels: dict[str, str]) -> dict[str, dict]:
    """run label -> {"run_dir", "reference", family -> [{steps, mean, sd, seeds, latency_ms, name}]}, from the
    deciding rows of every JSON; a network measured at the same steps in two JSONs keeps the one with more seeds."""
    runs: dict[str, dict] = {}
    labels = label_keys(labels)
    for path in paths:
        data = json.loads(Path(path).read_text())
        if data.get("benchmark") != "head_to_head":
            raise SystemExit(f"{path}: not a head-to-head JSON (benchmark: {data.get('benchmark')!r})")
        metric, steps = data["metric"], data["steps"]
        decided_by = data.get("decided_by", FINAL_NAME)
        key = panel_key(data["run_dir"], decided_by)
        label = labels.get(key, key)
        run = runs.setdefault(label, {"run_dir": data["run_dir"], "decided_by": decided_by, "metric": metric,
                                      "families": {}})
        for row in data["rows"]:
            if row["family"] == "reference":
                run["reference"] = row[f"test_{metric}"]
                continue
            if row["family"] not in FAMILIES or not (row["name"] == decided_by or "at NetAdapt" in row["name"]):
                continue
            series = run["families"].setdefault(row["family"], {})
            earlier = series.get(steps)
            if earlier is None or row["seeds"] > earlier["seeds"]:
                series[steps] = {"steps": steps, "name": row["name"], "mean": row[f"test_{metric}"],
                                 "sd": row[f"test_{metric}_sd"], "seeds": row["seeds"],
                                 "latency_ms": row.get("latency_ms"), "from": path}
    for run in runs.values():
        run["families"] = {f: [s[k] for k in sorted(s)] for f, s in run["families"].items()}
    return runs


def margins(run: dict) -> dict[str, list[dict]]:
    """baseline family -> [{steps, points, sd}]: NetAdapt's test metric minus the baseline's, in points (x100), at
    every budget both were measured at; sd combines the two seed spreads."""
    ours = {p["steps"]: p for p in run["families"].get("netadapt", [])}
    out = {}
    for family, series in run["families"].items():
        if family == "netadapt":
            continue
        out[family] = [{"steps": p["steps"], "points": 100 * (ours[p["steps"]]["mean"] - p["mean"]),
                        "sd": 100 * (ours[p["steps"]]["sd"] ** 2 + p["sd"] ** 2) ** 0.5}
                       for p in series if p["steps"] in ours]
    return out


def plot(runs: dict[str, dict], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(runs), figsize=(6.2 * len(runs), 7.4), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 2]})
    for column, (label, run) in enumerate(runs.items()):
        ax, below = axes[0][column], axes[1][column]
        budgets = sorted({p["steps"] for series in run["families"].values() for p in series})
        place = {s: i for i, s in enumerate(budgets)}  # evenly spaced: 0 and 6,000 on one axis
        for family, series in run["families"].items():
            marker, colour, name = FAMILIES[family]
            ax.errorbar([place[p["steps"]] for p in series], [p["mean"] for p in series],
                        yerr=[p["sd"] for p in series], fmt=marker, color=colour, label=name, capsize=3)
        lead = margins(run)
        for family, series in lead.items():
            marker, colour, name = FAMILIES[family]
            below.errorbar([place[p["steps"]] for p in series], [p["points"] for p in series],
                           yerr=[p["sd"] for p in series], fmt=marker, color=colour, capsize=3,
                           label=f"NetAdapt minus {SHORT[family]}")
        if "reference" in run:
            ax.axhline(run["reference"], color="k", lw=0.8, ls=":", label="unpruned reference")
        below.axhline(0, color="k", lw=0.8)
        ticks = [f"{s:,}" if s else "0\n(BN only)" for s in budgets]
        for a in (ax, below):
            a.set_xticks(range(len(budgets)), ticks)
            a.set_xlim(-0.3, len(budgets) - 0.7)
            a.grid(alpha=0.3)
        below.set_xlabel("long-term fine-tune steps (batch 8)")
        ax.set_ylabel(f"test {run['metric']}")
        below.set_ylabel(f"NetAdapt's lead, points of {run['metric']}")
        leads = [p["points"] for series in lead.values() for p in series] or [0.0]
        below.set_yscale("symlog", linthresh=2)  # the BatchNorm-only leads are tens of points, the later ones tenths
        low, high = min(-2.0, 1.5 * min(leads)), max(2.0, 1.5 * max(leads))
        below.set_ylim(low, high)
        ticks_in = [t for t in LEAD_TICKS if low <= t <= high]
        below.set_yticks(ticks_in, [f"{t:+d}" if t else "0" for t in ticks_in])
        below.minorticks_off()
        ax.set_title(label, fontsize=10)
        ax.legend(frameon=False, fontsize=8, loc="lower right")
        below.legend(frameon=False, fontsize=8, loc="upper right")
    fig.suptitle("Each network given the same long-term fine-tune; error bars: spread over seeds", fontsize=9)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("jsons", nargs="+", help="head-to-head JSONs, one per fine-tune budget")
    parser.add_argument("--label", nargs=2, action="append", default=[], metavar=("RUN_DIR", "LABEL"),
                        help="a panel's title for the JSONs of RUN_DIR (matched by the folder's name, wherever the "
                             "JSONs recorded it), or of RUN_DIR@ITER for those made with --decide-at ITER")
    parser.add_argument("--out", default="benchmarks/results/fine-tune-budget", help="folder for the JSON and figure")
    args = parser.parse_args()
    runs = points(args.jsons, dict(args.label))
    leads = {label: margins(run) for label, run in runs.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for label, run in runs.items():
        print(f"\n{label} ({run['run_dir']}), test {run['metric']}; reference {run.get('reference', float('nan')):.4f}")
        for family, series in run["families"].items():
            cells = "  ".join(f"{p['steps']:>5}: {p['mean']:.4f}" + (f" +- {p['sd']:.4f}" if p["seeds"] > 1 else "")
                              for p in series)
            print(f"  {family:<10} {cells}")
        for family, series in leads[label].items():
            print(f"  NetAdapt - {family:<10} " + "  ".join(f"{p['steps']:>5}: {p['points']:+.2f}" for p in series))
    write_json_atomic(out / "fine-tune-budget.json", {"benchmark": "fine_tune_budget", "inputs": args.jsons,
                                                      "runs": runs,
                                                      "margins": leads})
    print(f"\nwrote {plot(runs, out / 'fine-tune-budget.png')} and {out / 'fine-tune-budget.json'}")


if __name__ == "__main__":
    main()
