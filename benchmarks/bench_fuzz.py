"""Fuzz the config loader, the latency table reader, the run-table reader and the checkpoint reader at length.

    python benchmarks/bench_fuzz.py --cases 2000 --seed 0

Runs the targets tests/test_fuzz.py runs a few hundred times (the same generators and seeds: the shipped
experiments/fastdepth*.yaml, the shipped latency table, a small history.csv and checkpoint) on `--cases`
generated inputs each and counts the outcomes: a valid object, netadapt's own clean error, or anything else (a
crash: the figure that must be 0). Prints a table; writes benchmarks/results/fuzz.json.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import torch
import yaml
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from netadapt.errors import ConfigError, ModelError
from netadapt.io import IntegrityError, checksum_path, write_bytes_checked
from netadapt.latency.table import LatencyTable
from netadapt.runs.checkpoint import read_checkpoint, save_checkpoint
from netadapt.runs.config import RunConfig, config_from_dict, load_config
from netadapt.runs.rundir import HISTORY_COLUMNS, read_rows

ROOT = Path(__file__).resolve().parents[1]  # the seeds: the repository's experiments and latency table
RESULTS = Path(__file__).resolve().parent / "results" / "fuzz.json"
WORK = Path(tempfile.gettempdir()) / "netadapt-bench-fuzz"  # the targets' scratch files, made by main()

# Characters that mean something to YAML, CSV or JSON, and a few that break naive decoders.
SPECIAL = list(":-[]{},\"'\n #&*!|>%@`\t.e9n~=") + ["\x00", "\ufeff", "\u2028", "\x85", "\\", "1e999", "nan", "-1"]
fragments = st.lists(st.one_of(st.sampled_from(SPECIAL), st.text(max_size=4)), max_size=4).map("".join)
mutations = st.lists(st.tuples(st.sampled_from(["delete", "insert", "replace", "duplicate", "truncate", "swap"]),
                               st.floats(0, 1), st.floats(0, 1), fragments), min_size=1, max_size=4)
KEYS = ["name", "seed", "device", "input_size", "model", "encoder", "decoder", "widths", "depthwise", "skip",
        "data", "train_samples", "resource", "oracle", "budget", "table", "task", "metric", "pretrain", "steps",
        "lr", "netadapt", "granularity", "decay", "short_term", "executor", "factory", "checkpoint", "unknown"]
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=12), st.sampled_from(["mobilenet", "nnconv5", "add", "0.5", "5 ms", "auto"]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.sampled_from(KEYS), inner, max_size=5)),
                      max_leaves=20)
ORIGINAL_HISTORY = ("iteration,group,width,widths,resource,target,score,seconds,val_score\n"
                    "0,enc1.0,8,8 16,10.0,11.0,0.5,1.0,0.5\n1,enc2.0,24,8 24,9.0,9.5,0.4,1.2,0.4\n")


def mutate(text: str, ops: list[tuple[str, float, float, str]]) -> str:
    """Apply edits at relative positions: what a truncated download, a bad merge or a careless hand edit does."""
    for op, a, b, piece in ops:
        n = len(text)
        i, j = sorted((int(a * n), int(b * n)))
        j = min(j, i + 64)
        if op == "delete":
            text = text[:i] + text[j:]
        elif op == "insert":
            text = text[:i] + piece + text[i:]
        elif op == "replace":
            text = text[:i] + piece + text[j:]
        elif op == "duplicate":
            text = text[:j] + text[i:j] + text[j:]
        elif op == "truncate":
            text = text[:i]
        else:
            lines = text.splitlines(keepends=True)
            if len(lines) > 1:
                x, y = int(a * (len(lines) - 1)), int(b * (len(lines) - 1))
                lines[x], lines[y] = lines[y], lines[x]
            text = "".join(lines)
    return text


def leaf_paths(node, prefix=()):
    if isinstance(node, dict) and node:
        return [q for k, v in node.items() for q in leaf_paths(v, prefix + (k,))]
    return [prefix]


def replaced(raw: dict, path: tuple, value) -> dict:
    """A copy of `raw` with the value at `path` replaced (or, for path (), `raw` itself left alone)."""
    out = json.loads(json.dumps(raw))
    node = out
    for key in path[:-1]:
        node = node[key]
    if path:
        node[path[-1]] = value
    return out


# ----- targets: each returns "valid" or "error" and lets any other exception through -----------------------------
def config_outcome(text: str, overrides: list[str] | None = None) -> str:
    path = WORK / "config.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        cfg = load_config(path, overrides)
    except ConfigError:
        return "error"
    assert isinstance(cfg, RunConfig)
    return "valid"


def table_outcome(csv_text: str, json_text: str) -> str:
    (WORK / "t.csv").write_text(csv_text, encoding="utf-8", errors="surrogatepass")
    (WORK / "t.json").write_text(json_text, encoding="utf-8", errors="surrogatepass")
    try:
        table = LatencyTable.read(WORK / "t.csv")
    except ConfigError:
        return "error"
    assert len(table) > 0 and all(math.isfinite(e.median_ms) and e.median_ms >= 0 for e in table.entries.values())
    return "valid"


def rows_outcome(text: str, with_sidecar: bool) -> str:
    path = WORK / "history.csv"
    if with_sidecar:
        write_bytes_checked(path, ORIGINAL_HISTORY.encode())
    else:
        checksum_path(path).unlink(missing_ok=True)
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        rows = read_rows(path, HISTORY_COLUMNS)
    except IntegrityError:
        return "error"
    assert all(isinstance(r["iteration"], int) for r in rows if r.get("iteration") is not None)
    return "valid"


def checkpoint_outcome(data: bytes) -> str:
    path = WORK / "c.pt"
    path.write_bytes(data)
    try:
        payload = read_checkpoint(path)
    except ModelError:
        return "error"
    assert isinstance(payload["state_dict"], dict)
    return "valid"


def small_checkpoint() -> bytes:
    path = WORK / "seed.pt"
    save_checkpoint(path, torch.nn.Conv2d(3, 4, 1), config_from_dict({}).model, extra={"prune_history": []})
    return path.read_bytes()


def targets() -> dict:
    """name -> (strategy of argument tuples, function returning "valid" or "error")."""
    configs = [p.read_text() for p in sorted((ROOT / "experiments").glob("fastdepth*.yaml"))]
    parsed = [yaml.safe_load(text) for text in configs]
    config_paths = st.sampled_from([(i, p) for i, raw in enumerate(parsed) for p in leaf_paths(raw)])
    table = ROOT / "latency_tables" / "fastdepth-ort-cpu-2t"
    table_csv = "".join(table.with_suffix(".csv").read_text().splitlines(keepends=True)[:40])
    table_json = table.with_suffix(".json").read_text()
    seed_checkpoint = small_checkpoint()
    meta_keys = sorted(json.loads(table_json))

    def replaced_meta(key, value):
        meta = json.loads(table_json)
        meta[key] = value
        return table_outcome(table_csv, json.dumps(meta, allow_nan=True))

    def checkpoint(edits, keep):
        data = bytearray(seed_checkpoint)
        for where, piece in edits:
            i = int(where * (len(data) - len(piece)))
            data[i:i + len(piece)] = piece
        return checkpoint_outcome(bytes(data[: max(1, int(keep * len(data)))]))

    override = st.tuples(st.sampled_from(KEYS + ["model.encoder", "netadapt.short_term.steps", "a..b", ""]),
                         fragments)
    return {
        "config: random text": (st.tuples(st.text(max_size=300)), config_outcome),
        "config: random YAML structures": (st.tuples(st.dictionaries(st.sampled_from(KEYS), values,
                                                                     max_size=8).map(yaml.safe_dump)),
                                           config_outcome),
        "config: mutated experiments/*.yaml": (
            st.tuples(st.sampled_from(range(len(configs))), mutations).map(
                lambda a: (mutate(configs[a[0]], a[1]),)), config_outcome),
        "config: one value replaced": (
            st.tuples(config_paths, values).map(
                lambda a: (yaml.safe_dump(replaced(parsed[a[0][0]], a[0][1], a[1])),)), config_outcome),
        "config: random --set overrides": (
            st.tuples(st.lists(override, max_size=3)).map(
                lambda a: (configs[0], [f"{k}={v}" for k, v in a[0]])), config_outcome),
        "table: mutated CSV": (mutations.map(lambda ops: (mutate(table_csv, ops), table_json)),
                               table_outcome),
        "table: mutated JSON text": (mutations.map(lambda ops: (table_csv, mutate(table_json, ops))),
                                     table_outcome),
        "table: JSON value replaced": (st.tuples(st.sampled_from(meta_keys), values), replaced_meta),
        "run table: mutated history.csv": (st.tuples(mutations, st.booleans()).map(
            lambda a: (mutate(ORIGINAL_HISTORY, a[0]), a[1])), rows_outcome),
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
    WORK.mkdir(exist_ok=True)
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
