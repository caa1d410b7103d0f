"""Fuzz the config loader, the latency table reader, the run-table reader and the checkpoint reader at length.

Usage: python benchmarks/bench_fuzz.py [--cases 1000] [--seed 0]
Runs the targets of tests/test_fuzz.py on `--cases` generated inputs each and counts the outcomes: a valid object,
netadapt's own clean error, or anything else (a crash: the figure that must be 0). Writes benchmarks/results/fuzz.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
import test_fuzz as fz  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "fuzz.json"


def targets() -> dict:
    """name -> (strategy of argument tuples, function returning "valid" or "error")."""
    meta_keys = sorted(json.loads(fz.TABLE_JSON))

    def replaced_meta(key, value):
        meta = json.loads(fz.TABLE_JSON)
        meta[key] = value
        return fz.table_outcome(fz.TABLE_CSV, json.dumps(meta, allow_nan=True))

    def checkpoint(edits, keep):
        data = bytearray(fz.SEED_CHECKPOINT)
        for where, piece in edits:
            i = int(where * (len(data) - len(piece)))
            data[i:i + len(piece)] = piece
        return fz.checkpoint_outcome(bytes(data[: max(1, int(keep * len(data)))]))

    override = st.tuples(st.sampled_from(fz.KEYS + ["model.encoder", "netadapt.short_term.steps", "a..b", ""]),
                         fz.fragments)
    return {
        "config: random text": (st.tuples(st.text(max_size=300)), fz.config_outcome),
        "config: random YAML structures": (st.tuples(st.dictionaries(st.sampled_from(fz.KEYS), fz.values,
                                                                     max_size=8).map(yaml.safe_dump)),
                                           fz.config_outcome),
        "config: mutated experiments/*.yaml": (
            st.tuples(st.sampled_from(range(len(fz.CONFIGS))), fz.mutations).map(
                lambda a: (fz.mutate(fz.CONFIGS[a[0]], a[1]),)), fz.config_outcome),
        "config: one value replaced": (
            st.tuples(fz.config_paths, fz.values).map(
                lambda a: (yaml.safe_dump(fz.replaced(fz.PARSED[a[0][0]], a[0][1], a[1])),)), fz.config_outcome),
        "config: random --set overrides": (
            st.tuples(st.lists(override, max_size=3)).map(
                lambda a: (fz.CONFIGS[0], [f"{k}={v}" for k, v in a[0]])), fz.config_outcome),
        "table: mutated CSV": (fz.mutations.map(lambda ops: (fz.mutate(fz.TABLE_CSV, ops), fz.TABLE_JSON)),
                               fz.table_outcome),
        "table: mutated JSON text": (fz.mutations.map(lambda ops: (fz.TABLE_CSV, fz.mutate(fz.TABLE_JSON, ops))),
                                     fz.table_outcome),
        "table: JSON value replaced": (st.tuples(st.sampled_from(meta_keys), fz.values), replaced_meta),
        "run table: mutated history.csv": (st.tuples(fz.mutations, st.booleans()).map(
            lambda a: (fz.mutate(fz.ORIGINAL_HISTORY, a[0]), a[1])), fz.rows_outcome),
        "checkpoint: mutated bytes": (st.tuples(st.lists(st.tuples(st.floats(0, 1), st.binary(min_size=1, max_size=4)),
                                                         min_size=1, max_size=3), st.floats(0.05, 1)), checkpoint),
    }


def fuzz(strategy, target, cases: int, seed_value: int) -> tuple[Counter, list[str]]:
    counts: Counter = Counter()
    crashes: list[str] = []

    @seed(seed_value)
    @settings(max_examples=cases, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(strategy)
    def run(args):
        try:
            counts[target(*args)] += 1
        except Exception:  # a crash: record it and go on, so one bug does not hide the rest
            counts["crash"] += 1
            if len(crashes) < 5:
                crashes.append(traceback.format_exc(limit=3)[-800:])

    run()
    return counts, crashes


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=1000, help="generated inputs per target")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    rows = []
    print(f"{'target':<36} {'cases':>6} {'valid':>6} {'error':>6} {'crash':>6} {'s':>6}")
    for name, (strategy, target) in targets().items():
        start = time.perf_counter()
        counts, crashes = fuzz(strategy, target, args.cases, args.seed)
        seconds = time.perf_counter() - start
        total = sum(counts.values())
        rows.append({"target": name, "cases": total, "valid": counts["valid"], "error": counts["error"],
                     "crash": counts["crash"], "seconds": round(seconds, 1), "crashes": crashes})
        print(f"{name:<36} {total:>6} {counts['valid']:>6} {counts['error']:>6} {counts['crash']:>6} {seconds:>6.1f}")
        for crash in crashes:
            print("  " + crash.replace("\n", "\n  "))
    total = {k: sum(r[k] for r in rows) for k in ("cases", "valid", "error", "crash")}
    print(f"{'all':<36} {total['cases']:>6} {total['valid']:>6} {total['error']:>6} {total['crash']:>6}")
    result = {"command": "python benchmarks/bench_fuzz.py " + " ".join(argv or sys.argv[1:]),
              "date": time.strftime("%Y-%m-%d"), "python": platform.python_version(), "seed": args.seed,
              "cases_per_target": args.cases, "total": total, "targets": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
