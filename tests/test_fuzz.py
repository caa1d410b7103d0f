"""Fuzzing the readers of untrusted files: random and mutated YAML configs, latency tables (CSV + JSON), run tables
and checkpoints give a valid object or netadapt's own clean error, never another exception.

Bounded and derandomized so the default suite stays fast and repeatable; benchmarks/bench_fuzz.py runs the same
targets on many more cases and records the counts.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from netadapt.errors import ConfigError, ModelError
from netadapt.io import IntegrityError, checksum_path, write_bytes_checked
from netadapt.latency.table import LatencyTable
from netadapt.runs.checkpoint import read_checkpoint, save_checkpoint
from netadapt.runs.config import RunConfig, load_config
from netadapt.runs.rundir import HISTORY_COLUMNS, read_rows

REPO = Path(__file__).resolve().parent.parent
WORK = Path(tempfile.mkdtemp(prefix="netadapt-fuzz-"))  # one scratch folder; hypothesis reruns share it
FUZZ = settings(max_examples=120, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# Characters that mean something to YAML, CSV or JSON, and a few that break naive decoders.
SPECIAL = list(":-[]{},\"'\n #&*!|>%@`\t.e9n~=") + ["\x00", "\ufeff", "\u2028", "\x85", "\\", "1e999", "nan", "-1"]
fragments = st.lists(st.one_of(st.sampled_from(SPECIAL), st.text(max_size=4)), max_size=4).map("".join)
mutations = st.lists(st.tuples(st.sampled_from(["delete", "insert", "replace", "duplicate", "truncate", "swap"]),
                               st.floats(0, 1), st.floats(0, 1), fragments), min_size=1, max_size=4)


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


# ----- seeds ---------------------------------------------------------------------------------------------------------
CONFIGS = [p.read_text() for p in sorted((REPO / "experiments").glob("fastdepth*.yaml"))]
TABLE = REPO / "latency_tables" / "fastdepth-ort-cpu-2t"
TABLE_CSV = "".join(TABLE.with_suffix(".csv").read_text().splitlines(keepends=True)[:40])
TABLE_JSON = TABLE.with_suffix(".json").read_text()
ORIGINAL_HISTORY = ("iteration,group,width,widths,resource,target,score,seconds,val_score\n"
                    "0,enc1.0,8,8 16,10.0,11.0,0.5,1.0,0.5\n1,enc2.0,24,8 24,9.0,9.5,0.4,1.2,0.4\n")


def small_checkpoint() -> bytes:
    from netadapt.runs.config import config_from_dict

    path = WORK / "seed.pt"
    save_checkpoint(path, torch.nn.Conv2d(3, 4, 1), config_from_dict({}).model, extra={"prune_history": []})
    return path.read_bytes()


KEYS = ["name", "seed", "device", "input_size", "model", "encoder", "decoder", "widths", "depthwise", "skip",
        "data", "train_samples", "resource", "oracle", "budget", "table", "task", "metric", "pretrain", "steps",
        "lr", "netadapt", "granularity", "decay", "short_term", "executor", "factory", "checkpoint", "unknown"]
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                    st.text(max_size=12), st.sampled_from(["mobilenet", "nnconv5", "add", "0.5", "5 ms", "auto"]))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                       st.dictionaries(st.sampled_from(KEYS), inner, max_size=5)),
                      max_leaves=20)


# ----- the config loader -------------------------------------------------------------------------------------
@FUZZ
@given(st.text(max_size=300))
def test_random_text_as_a_config(text):
    config_outcome(text)


@FUZZ
@given(st.dictionaries(st.sampled_from(KEYS), values, max_size=8))
def test_random_yaml_structures_as_a_config(raw):
    config_outcome(yaml.safe_dump(raw))


@FUZZ
@given(st.sampled_from(range(len(CONFIGS))), mutations)
def test_mutated_experiment_configs(index, ops):
    config_outcome(mutate(CONFIGS[index], ops))


@FUZZ
@given(st.lists(st.tuples(st.sampled_from(KEYS + ["model.encoder", "netadapt.short_term.steps", "a..b", ""]),
                          fragments), max_size=3))
def test_random_set_overrides(pairs):
    config_outcome(CONFIGS[0], [f"{k}={v}" for k, v in pairs])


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


PARSED = [yaml.safe_load(text) for text in CONFIGS]
config_paths = st.sampled_from([(i, p) for i, raw in enumerate(PARSED) for p in leaf_paths(raw)])


@FUZZ
@given(config_paths, values)
def test_experiment_configs_with_one_value_replaced(where, value):
    index, path = where
    config_outcome(yaml.safe_dump(replaced(PARSED[index], path, value)))


def test_yaml_that_would_run_code_is_refused(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("name: !!python/object/apply:os.system ['touch pwned']\n")
    with pytest.raises(ConfigError, match=r"malformed YAML \(could not determine a constructor"):
        load_config(path)
    assert not (tmp_path / "pwned").exists()


# ----- the latency table reader -----------------------------------------------------------------------------------
@FUZZ
@given(mutations)
def test_mutated_table_csv(ops):
    table_outcome(mutate(TABLE_CSV, ops), TABLE_JSON)


@FUZZ
@given(mutations)
def test_mutated_table_json_text(ops):
    table_outcome(TABLE_CSV, mutate(TABLE_JSON, ops))


@FUZZ
@given(st.sampled_from(sorted(json.loads(TABLE_JSON))), st.one_of(values, st.sampled_from(["calibration"])))
def test_table_metadata_with_a_value_replaced(key, value):
    meta = json.loads(TABLE_JSON)
    meta[key] = value
    if key == "calibration" and isinstance(value, dict):
        meta[key] = {**json.loads(TABLE_JSON)["calibration"], **{str(k): v for k, v in value.items()}}
    table_outcome(TABLE_CSV, json.dumps(meta, allow_nan=True))


# ----- run tables and checkpoints -----------------------------------------------------------------------------
@FUZZ
@given(mutations, st.booleans())
def test_mutated_history_tables(ops, with_sidecar):
    rows_outcome(mutate(ORIGINAL_HISTORY, ops), with_sidecar)


@settings(FUZZ, max_examples=60)
@given(st.lists(st.tuples(st.floats(0, 1), st.binary(min_size=1, max_size=4)), min_size=1, max_size=3),
       st.floats(0.05, 1))
def test_mutated_checkpoint_bytes(edits, keep):
    data = bytearray(SEED_CHECKPOINT)
    for where, piece in edits:
        i = int(where * (len(data) - len(piece)))
        data[i:i + len(piece)] = piece
    checkpoint_outcome(bytes(data[: max(1, int(keep * len(data)))]))


SEED_CHECKPOINT = small_checkpoint()


def test_the_seeds_themselves_are_valid():
    assert [config_outcome(text) for text in CONFIGS] == ["valid"] * len(CONFIGS)
    assert table_outcome(TABLE_CSV, TABLE_JSON) == "valid"
    assert rows_outcome(ORIGINAL_HISTORY, True) == "valid"
    assert checkpoint_outcome(SEED_CHECKPOINT) == "valid"
