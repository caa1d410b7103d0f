"""One Pareto picture: measured speedup over the reference against the test metric, for every network of retimed
head-to-head JSONs given the same long-term fine-tune.

Reads JSONs written by `bench_head_to_head.py --retime` (and random profiles retimed the same way): each row carries
its speedup over the reference in each sitting (`speedup_sittings`), read here as their median, and its test metric
over seeds. NetAdapt's networks are drawn as one path in the order of their iterations, uniform scaling and global
L2 as curves, random profiles and the published pruned shape as points, the reference at 1x. Every JSON must have
the same fine-tune steps, distillation and test split (a Pareto picture compares networks given the same training)
and the same host; the figure's title names the host. Writes the figure and a JSON of its points, and prints them.

    python benchmarks/bench_pareto.py runs/h2h-4x/head-to-head-retimed.json \
        runs/h2h-4x/random-profiles-retimed.json --out benchmarks/results/pareto
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from netadapt.io import atomic_path, write_json_atomic

STYLES = {"netadapt": ("D-", "C0", "NetAdapt's path (iterations, each long-term fine-tuned)"),
          "uniform": ("o-", "C1", "uniform width scaling"),
          "global_l2": ("s-", "C2", "global L2, one shot"),
          "random": ("x", "C4", "random width profiles"),
          "published": ("*", "C3", "published pruned shape (the paper's widths, cut by L2)"),
          "reference": ("^", "k", "reference")}


def _same(jsons: list[tuple[str, dict]], key: str) -> object:
    values = {json.dumps(data.get(key)) for _, data in jsons}
    if len(values) > 1:
        found = ", ".join(f"{path}: {data.get(key)}" for path, data in jsons)
        raise SystemExit(f"the JSONs differ in {key} ({found}); a Pareto picture compares networks given the same "
                         f"fine-tune, timed on one host")
    return jsons[0][1].get(key)


def points(paths: list[str]) -> dict:
    """The picture's points: {"metric", "steps", "host", "points": [{name, family, knob, speedup, speedup_range,
    mean, sd, seeds}]}; a network in two JSONs (by its widths) is kept once, from the JSON with more seeds."""
    jsons = [(p, json.loads(Path(p).read_text())) for p in paths]
    for path, data in jsons:
        if "speedup_sittings" not in (data.get("rows") or [{}])[0]:
            raise SystemExit(f"{path}: not retimed; run bench_head_to_head.py --retime {path} first")
    for key in ("steps", "distill", "test_samples", "metric"):
        _same(jsons, key)
    host = _same(jsons, "host")
    metric = jsons[0][1]["metric"]
    kept: dict[str, dict] = {}
    for path, data in jsons:
        for row in data["rows"]:
            key = json.dumps(row["widths"], sort_keys=True)
            point = {"name": row["name"], "family": row["family"], "knob": row["knob"],
                     "speedup": statistics.median(row["speedup_sittings"]),
                     "speedup_range": [min(row["speedup_sittings"]), max(row["speedup_sittings"])],
                     "mean": row[f"test_{metric}"], "sd": row[f"test_{metric}_sd"], "seeds": row["seeds"],
                     "from": path}
            if key not in kept or point["seeds"] > kept[key]["seeds"]:
                kept[key] = point
    order = sorted(kept.values(), key=lambda p: (p["family"], p["knob"] if p["knob"] is not None else 0))
    return {"metric": metric, "steps": jsons[0][1]["steps"], "host": host, "points": order}


def plot(picture: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for family, (marker, colour, label) in STYLES.items():
        pts = [p for p in picture["points"] if p["family"] == family]
        if not pts:
            continue
        pts.sort(key=lambda p: p["speedup"] if family != "netadapt" else p["knob"])
        ax.errorbar([p["speedup"] for p in pts], [p["mean"] for p in pts], yerr=[p["sd"] for p in pts],
                    fmt=marker, color=colour, label=label, capsize=3, markersize=12 if marker == "*" else 6)
    ax.set_xlabel("measured speedup over the reference (median of interleaved sittings)")
    ax.set_ylabel(f"test {picture['metric']}")
    ax.grid(alpha=0.3)
    ax.legend(frameon=False, fontsize=8)
    ax.set_title(f"Every network given the same {picture['steps']:,} long-term fine-tune steps; error bars: spread "
                 f"over seeds\n{picture['host'] or 'host not recorded'}", fontsize=8)
    fig.tight_layout()
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=130, format="png")
    plt.close(fig)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("jsons", nargs="+", help="retimed head-to-head JSONs")
    parser.add_argument("--out", default="benchmarks/results/pareto", help="folder for the figure and its JSON")
    args = parser.parse_args()
    picture = points(args.jsons)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"{picture['steps']} steps, {picture['host']}")
    print(f"{'network':<48}{'speedup':>9}{'range':>15}{picture['metric']:>9}{'sd':>8}{'seeds':>6}")
    for p in sorted(picture["points"], key=lambda p: p["speedup"]):
        lo, hi = p["speedup_range"]
        print(f"{p['name'][:47]:<48}{p['speedup']:>8.2f}x{f'{lo:.2f}-{hi:.2f}x':>15}{p['mean']:>9.4f}{p['sd']:>8.4f}"
              f"{p['seeds']:>6}")
    write_json_atomic(out / "pareto.json", {"benchmark": "pareto", "inputs": args.jsons, **picture})
    print(f"wrote {plot(picture, out / 'pareto.png')} and {out / 'pareto.json'}")


if __name__ == "__main__":
    main()
