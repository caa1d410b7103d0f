"""Does the target matter? Networks pruned for one target, timed under each CPU runtime and priced by each table.

    python benchmarks/bench_cross_runtime.py RUN_DIR [RUN_DIR ...] --rounds 15 --repeats 300 \
        --out benchmarks/results/cross_runtime

Every RUN_DIR is a finished run (its config.yaml and final.pt) of the same model; the first run's reference is
the common baseline. Each runtime (ONNX Runtime and OpenVINO by default) times the reference and every run's
final network interleaved in one process of its own (two runtimes' thread pools never share a process), so each
speedup is a ratio within one sitting. Every run's table (its resource.table, or each target's) also prices every
network. Writes NAME.json (the cross table), NAME.md (the same as a Markdown table) and NAME.png (the channel
profiles side by side).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from netadapt.io import atomic_path, write_json_atomic, write_text_atomic
from netadapt.latency.quiet import busy_fraction, wait_until_quiet

RESULTS = Path(os.path.dirname(os.path.abspath(__file__))) / "results"


def _networks(run_dirs: list[Path]):
    """[(label, model)]: the first run's reference, then every run's final network."""
    from netadapt.app.plots import load_run_models

    out = []
    for i, run in enumerate(run_dirs):
        cfg, _, reference, final = load_run_models(run)
        if i == 0:
            out.append(("reference", reference, cfg))
        out.append((run.name, final, cfg))
    return out


def _tables(run_dirs: list[Path]) -> list[str]:
    """Every run's lut table(s), each once, first seen first."""
    from netadapt.runs.config import load_config

    found: list[str] = []
    for run in run_dirs:
        cfg = load_config(run / "config.yaml")
        targets = getattr(cfg.resource, "targets", ()) or ()
        paths = [t.table for t in targets if getattr(t, "table", None)] or (
            [cfg.resource.table] if cfg.resource.oracle == "lut" else [])
        found += [path for path in paths if path not in found]
    return found


def _measure(runtime: str, run_dirs: list[Path], rounds: int, repeats: int, out: Path) -> None:
    """One runtime's sitting (called in a child process): every network timed interleaved, medians to `out`."""
    from netadapt.oracles.latency import LatencyOracle

    nets = _networks(run_dirs)
    cfg = nets[0][2]
    timer = LatencyOracle(tuple(cfg.input_size), backend=runtime, threads=cfg.resource.threads, warmup=20,
                          repeats=repeats, rounds=rounds)
    timings = timer.measure_many([m for _, m, _ in nets])
    write_json_atomic(out, {label: {"median_ms": t.median_ms, "p10_ms": t.p10_ms, "p90_ms": t.p90_ms}
                            for (label, _, _), t in zip(nets, timings)})


def _price(tables: list[str], nets) -> dict[str, dict[str, float]]:
    """{table: {network: predicted ms}}."""
    from netadapt.latency.table import LatencyTable
    from netadapt.oracles.lut import LutOracle

    out = {}
    for path in tables:
        oracle = LutOracle(LatencyTable.read(path), tuple(nets[0][2].input_size))
        out[path] = {label: oracle.resource(m) for label, m, _ in nets}
    return out


def _reference_widths(nets) -> dict[str, int]:
    """{channel group: width} of the common reference network (the first of `nets`)."""
    import torch

    from netadapt.pruning.groups import channel_groups

    _, reference, cfg = nets[0]
    return {g.name: g.width for g in channel_groups(reference, torch.zeros(1, 3, *cfg.input_size))}


def _profiles(run_dirs: list[Path]) -> dict[str, dict[str, int]]:
    profiles = {}
    for run in run_dirs:
        widths = json.loads((run / "widths.json").read_text())["groups"]
        profiles[run.name] = widths
    return profiles


def _plot(profiles: dict[str, dict[str, int]], reference: dict[str, int], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = list(reference)
    x = np.arange(len(groups))
    width = 0.8 / max(1, len(profiles))
    fig, ax = plt.subplots(figsize=(max(8, len(groups) * 0.7), 4.2))
    ax.bar(x, [reference[g] for g in groups], 0.9, color="0.88", label="reference")
    for i, (name, widths) in enumerate(profiles.items()):
        ax.bar(x - 0.4 + width * (i + 0.5), [widths.get(g, 0) for g in groups], width, label=name)
    ax.set_xticks(x, groups, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("channels")
    ax.set_yscale("log", base=2)
    ax.set_title("channel profile of each run's final network")
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def _markdown(result: dict) -> str:
    runtimes, tables = result["runtimes"], list(result["tables"])
    head = (["network"] + [f"{r} ms (speedup)" for r in runtimes]
            + [f"{Path(t).stem} ms (speedup)" for t in tables])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label in result["networks"]:
        cells = [label]
        for r in runtimes:
            ms, base = result["measured"][r][label]["median_ms"], result["measured"][r]["reference"]["median_ms"]
            cells.append(f"{ms:.2f} ({base / ms:.2f}x)")
        for t in tables:
            ms, base = result["tables"][t][label], result["tables"][t]["reference"]
            cells.append(f"{ms:.2f} ({base / ms:.2f}x)")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--runtimes", nargs="+", default=["onnxruntime", "openvino"])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--repeats", type=int, default=300, help="timed calls per network, over all rounds")
    parser.add_argument("--out", type=Path, default=RESULTS / "cross_runtime")
    parser.add_argument("--measure", default=None, help=argparse.SUPPRESS)  # child: one runtime's sitting
    parser.add_argument("--to", type=Path, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        _measure(args.measure, args.runs, args.rounds, args.repeats, args.to)
        return 0
    measured, busy = {}, {}
    with tempfile.TemporaryDirectory(prefix="netadapt-cross-") as folder:
        for runtime in args.runtimes:
            waited = wait_until_quiet()
            to = Path(folder) / f"{runtime}.json"
            command = [sys.executable, os.path.abspath(__file__), *map(str, args.runs), "--measure", runtime,
                       "--to", str(to), "--rounds", str(args.rounds), "--repeats", str(args.repeats)]
            print(f"{runtime}: timing (waited {waited:.0f} s for a quiet machine)", file=sys.stderr, flush=True)
            subprocess.run(command, check=True)
            measured[runtime] = json.loads(to.read_text())
            busy[runtime] = round(busy_fraction(1.0), 3)
    nets = _networks(args.runs)
    tables = _price(_tables(args.runs), nets)
    labels = list(next(iter(measured.values())))
    result = {"runs": [str(r) for r in args.runs], "networks": labels, "runtimes": args.runtimes,
              "rounds": args.rounds, "repeats": args.repeats, "measured": measured, "tables": tables,
              "busy_after": busy, "profiles": _profiles(args.runs)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out.with_suffix(".json"), result)
    text = _markdown(result)
    write_text_atomic(args.out.with_suffix(".md"), text)
    _plot(result["profiles"], _reference_widths(nets), args.out.with_suffix(".png"))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
