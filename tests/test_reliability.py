"""Long runs: clean stops on SIGINT/SIGTERM, SIGKILL at any moment then --resume, the run directory's lock,
checksums and load-time checks, a full disk, pickled checkpoints refused.

The process-level tests drive `netadapt run` in a subprocess: a wrapper script registers a toy model and task
and installs test hooks (slow or failing writes, event log, a pause) from environment variables, so production
code has no test knobs. benchmarks/bench_kills.py reuses these helpers for longer kill campaigns.
"""

from __future__ import annotations

import errno
import json
import math
import os
import random
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from toys import TinyEncoderDecoder, ToyTask

from netadapt import interrupt
from netadapt.app.cli import BUDGET_NOT_MET
from netadapt.errors import ConfigError, ModelError
from netadapt.interrupt import Interrupted, deferred, handle_signals
from netadapt.io import (
    IntegrityError,
    WriteFailed,
    checksum_path,
    read_bytes_checked,
    remove_stale_temp_files,
    write_bytes_atomic,
    write_bytes_checked,
    write_text_atomic,
)
from netadapt.latency.table import LatencyTable
from netadapt.oracles.macs import MacsOracle
from netadapt.pruning.engine import NetAdapt
from netadapt.runs.checkpoint import payload_checksum, read_checkpoint, save_checkpoint
from netadapt.runs.config import config_from_dict
from netadapt.runs.lock import LOCK_NAME, LockHolder, RunLock, RunLocked
from netadapt.runs.rundir import HISTORY_COLUMNS, PROPOSAL_COLUMNS, RunDir, read_rows, write_rows

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
HOST = socket.gethostname()


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """One torch thread: on a loaded 2-core machine, two threads make these tiny models 5-20x slower."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def temp_files(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*.tmp"))


# ----- signals -----------------------------------------------------------------------------------------------
def test_a_signal_outside_a_deferred_section_raises_at_once():
    reached = []
    with pytest.raises(Interrupted) as info:
        with handle_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            reached.append("after")
    assert info.value.signum == signal.SIGTERM and info.value.signal_name == "SIGTERM"
    assert reached == [] and interrupt.exit_code(info.value) == 143


def test_a_signal_inside_a_deferred_section_waits_for_its_end():
    reached = []
    with handle_signals():
        with pytest.raises(Interrupted) as info:
            with deferred():
                os.kill(os.getpid(), signal.SIGINT)
                reached.append("rest of the section")
            reached.append("after the section")
    assert info.value.signum == signal.SIGINT and interrupt.exit_code(info.value) == 130
    assert reached == ["rest of the section"]


def test_handle_signals_restores_the_previous_handlers():
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with handle_signals():
        assert signal.getsignal(signal.SIGTERM) is not before[0]
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


def test_a_signal_during_an_atomic_write_lets_the_write_finish(tmp_path, monkeypatch):
    import netadapt.io

    target = tmp_path / "file.bin"
    target.write_bytes(b"old")
    original = netadapt.io._write_all

    def signalled(fh, data):
        original(fh, data[:2])
        os.kill(os.getpid(), signal.SIGTERM)
        original(fh, data[2:])

    monkeypatch.setattr(netadapt.io, "_write_all", signalled)
    with handle_signals(), pytest.raises(Interrupted):
        write_bytes_atomic(target, b"new content")
    assert target.read_bytes() == b"new content" and temp_files(tmp_path) == []


# ----- atomic writes, full disk, checksum sidecars --------------------------------------------------------------
def enospc(fh, data):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_a_full_disk_keeps_the_previous_file_and_names_the_one_that_failed(tmp_path, monkeypatch):
    import netadapt.io

    target = tmp_path / "history.csv"
    write_text_atomic(target, "previous\n")
    monkeypatch.setattr(netadapt.io, "_write_all", enospc)
    with pytest.raises(WriteFailed) as info:
        write_text_atomic(target, "next\n")
    assert str(info.value) == (f"{target}: could not write it (No space left on device); its previous version, if "
                               f"any, is unchanged; free disk space or fix the folder's permissions and try again")
    assert info.value.errno == errno.ENOSPC and info.value.exit_code == 1
    assert target.read_text() == "previous\n" and temp_files(tmp_path) == []


def test_stale_temp_files_of_killed_writes_are_removed_and_nothing_else(tmp_path):
    for name in (".iter-0001.pt.abcd_123.tmp", "history.csv", "notes.tmp", ".x.short.tmp"):
        (tmp_path / name).write_text("x")
    assert [p.name for p in remove_stale_temp_files(tmp_path)] == [".iter-0001.pt.abcd_123.tmp"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".x.short.tmp", "history.csv", "notes.tmp"]


def test_a_checked_file_edited_afterwards_is_refused_until_its_sidecar_is_deleted(tmp_path):
    path = tmp_path / "history.csv"
    write_bytes_checked(path, b"a,b\n1,2\n")
    assert read_bytes_checked(path) == b"a,b\n1,2\n"
    path.write_bytes(b"a,b\n1,3\n")
    with pytest.raises(IntegrityError) as info:
        read_bytes_checked(path)
    sidecar = checksum_path(path)
    assert str(info.value) == (f"{path}: does not match its checksum in history.csv.sha256: the file was changed, "
                               f"truncated or damaged after netadapt wrote it; restore it, or delete {sidecar} to "
                               f"accept it as it is")
    sidecar.unlink()
    assert read_bytes_checked(path) == b"a,b\n1,3\n"


def test_a_kill_between_the_sidecar_and_the_file_leaves_an_old_file_that_still_verifies(tmp_path, monkeypatch):
    import netadapt.io

    path = tmp_path / "proposals.csv"
    write_bytes_checked(path, b"v1\n")
    calls = []
    original = netadapt.io.write_bytes_atomic

    def dies_on_the_data_write(target, data):
        calls.append(Path(target).name)
        if Path(target) == path:
            raise KeyboardInterrupt  # the process dies after the sidecar, before the file
        original(target, data)

    monkeypatch.setattr(netadapt.io, "write_bytes_atomic", dies_on_the_data_write)
    with pytest.raises(KeyboardInterrupt):
        write_bytes_checked(path, b"v2\n")
    monkeypatch.setattr(netadapt.io, "write_bytes_atomic", original)
    assert calls == ["proposals.csv.sha256", "proposals.csv"]
    assert read_bytes_checked(path) == b"v1\n"
    write_bytes_checked(path, b"v2\n")
    assert read_bytes_checked(path) == b"v2\n"


# ----- run tables --------------------------------------------------------------------------------------------------
ROW = {"iteration": 0, "group": "enc1.0", "width": 8, "widths": "8 16", "resource": 10.0, "target": 11.0,
       "score": 0.5, "seconds": 1.0, "val_score": 0.5}


def test_history_edited_by_hand_is_an_error_naming_the_file(tmp_path):
    rd = RunDir(tmp_path)
    rd.write_history([ROW])
    path = tmp_path / "history.csv"
    path.write_text(path.read_text().replace("10.0", "9.0"))
    with pytest.raises(IntegrityError, match=rf"^{path}: does not match its checksum in history.csv.sha256"):
        rd.history()


@pytest.mark.parametrize("edit,message", [
    (lambda t: t[: t.rindex(",")], "{path}:2: 8 fields where the header has 9"),
    (lambda t: t.replace("0,enc1.0,8", "zero,enc1.0,8"), "{path}:2: column 'iteration' should be an integer, "
                                                          "found 'zero'"),
    (lambda t: t.replace(",10.0,", ",ten,"), "{path}:2: column 'resource' should be a number, found 'ten'"),
    (lambda t: t.replace("iteration,", "iter,"), "{path}: missing columns ['iteration'] (found ['iter', 'group', "
                                                 "'width', 'widths', 'resource', 'target', 'score', 'seconds', "
                                                 "'val_score'])"),
    (lambda t: "", "{path}: empty file (no header line)"),
])
def test_a_damaged_table_without_its_sidecar_is_caught_by_the_schema_check(tmp_path, edit, message):
    rd = RunDir(tmp_path)
    rd.write_history([ROW])
    path = tmp_path / "history.csv"
    checksum_path(path).unlink()
    path.write_text(edit(path.read_text()))
    fix = "the file is damaged: restore it, or rewind the run (docs/long-runs.md)"
    with pytest.raises(IntegrityError) as info:
        rd.history()
    assert str(info.value) == message.format(path=path) + "; " + fix


def test_text_columns_stay_text_even_when_they_look_like_numbers(tmp_path):
    row = {"iteration": 1, "parent": "1234e56789012345", "group": "0", "width": 8, "resource": 1.0,
           "status": "done", "score": 0.25, "seconds": 0.5, "error": ""}
    write_rows(tmp_path / "p.csv", tuple(PROPOSAL_COLUMNS), [row])
    [back] = read_rows(tmp_path / "p.csv", PROPOSAL_COLUMNS)
    assert back["parent"] == "1234e56789012345" and back["group"] == "0" and back["error"] is None
    assert back["iteration"] == 1 and back["score"] == 0.25
    assert read_rows(tmp_path / "missing.csv", HISTORY_COLUMNS) == []


# ----- checkpoints ---------------------------------------------------------------------------------------------
def model_cfg():
    return config_from_dict({}).model


class Opaque:
    """A class a checkpoint must never be allowed to carry."""


def test_a_checkpoint_round_trips_with_its_checksum(tmp_path):
    path = tmp_path / "c.pt"
    save_checkpoint(path, TinyEncoderDecoder(8), model_cfg(), extra={"prune_history": [["enc1.0", 4, [0, 2]]]})
    payload = read_checkpoint(path)
    assert payload["checksum"] == payload_checksum(payload) and payload["checksum"].startswith("sha256:")
    assert payload["extra"] == {"prune_history": [["enc1.0", 4, [0, 2]]]}
    assert torch.load(path, weights_only=True)["format"] == "netadapt-checkpoint/1"


def test_a_checkpoint_whose_tensor_bytes_changed_is_a_checksum_error(tmp_path):
    path = tmp_path / "c.pt"
    save_checkpoint(path, TinyEncoderDecoder(8), model_cfg())
    payload = torch.load(path, weights_only=True)
    payload["state_dict"]["head.bias"] += 1.0  # an edit that torch loads without a word
    torch.save(payload, path)
    with pytest.raises(ModelError) as info:
        read_checkpoint(path)
    assert str(info.value) == (f"{path}: checksum mismatch: the checkpoint was changed or damaged after it was "
                               f"written; restore it from a copy (in a run directory, docs/long-runs.md says how "
                               f"to rewind past it)")


def test_a_truncated_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "c.pt"
    save_checkpoint(path, TinyEncoderDecoder(8), model_cfg())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError) as info:
        read_checkpoint(path)
    assert str(info.value) == (f"{path}: not a loadable netadapt checkpoint: truncated, damaged or not a checkpoint "
                               f"at all (not a complete zip archive, {len(data) // 2} bytes); restore it from a copy "
                               f"(in a run directory, docs/long-runs.md says how to rewind past it)")
    path.write_bytes(b"")
    with pytest.raises(ModelError, match=r"not a checkpoint at all \(empty file\)"):
        read_checkpoint(path)


@pytest.mark.parametrize("obj,what", [
    ({"format": "netadapt-checkpoint/1", "model": {}, "state_dict": {}, "extra": {"x": Opaque()}},
     "a pickled test_reliability.Opaque object"),
    (torch.nn.Linear(2, 2), "a pickled torch.nn.modules.linear.Linear object"),
])
def test_a_checkpoint_holding_pickled_objects_is_refused(tmp_path, obj, what):
    path = tmp_path / "evil.pt"
    torch.save(obj, path)
    with pytest.raises(ModelError) as info:
        read_checkpoint(path)
    assert str(info.value) == (f"{path}: refused: the file holds {what}, and netadapt never unpickles code from a "
                               f"file (only tensors, numbers, strings, lists and dicts); save the model's "
                               f"state_dict with netadapt.runs.checkpoint.save_checkpoint from a Python session you "
                               f"trust")


def test_a_checkpoint_written_before_checksums_loads_unverified(tmp_path):
    path = tmp_path / "old.pt"
    model = TinyEncoderDecoder(8)
    torch.save({"format": "netadapt-checkpoint/1", "model": {"name": "fastdepth"}, "widths": None,
                "state_dict": model.state_dict(), "extra": {}}, path)
    assert "checksum" not in read_checkpoint(path)


def test_saving_a_checkpoint_with_a_non_plain_value_is_refused(tmp_path):
    with pytest.raises(ModelError) as info:
        save_checkpoint(tmp_path / "c.pt", TinyEncoderDecoder(8), model_cfg(), extra={"obj": Opaque()})
    assert str(info.value).startswith("checkpoint: cannot store a Opaque (<test_reliability.Opaque object")
    assert not (tmp_path / "c.pt").exists()


# ----- latency tables ------------------------------------------------------------------------------------------
TABLE = REPO / "latency_tables" / "fastdepth-ort-cpu-2t"


def table_copy(tmp_path, csv_edit=None, json_edit=None) -> Path:
    text = TABLE.with_suffix(".csv").read_text()
    meta = json.loads(TABLE.with_suffix(".json").read_text())
    (tmp_path / "t.csv").write_text(csv_edit(text) if csv_edit else text)
    (tmp_path / "t.json").write_text(json.dumps(json_edit(meta) if json_edit else meta))
    return tmp_path / "t.csv"


def second_line(text: str) -> str:
    return text.splitlines()[1]


@pytest.mark.parametrize("csv_edit,json_edit,message", [
    (lambda t: t.replace(second_line(t), second_line(t).rsplit(",", 4)[0] + ",nan,0.1,0.2,60", 1), None,
     "{csv}:2: malformed row (times must be finite and non-negative, found p10 0.1, median nan, p90 0.2)"),
    (lambda t: t + second_line(t) + "\n", None, "{csv}:2970: {label} is already on line 2; keep one of the two "
                                                "rows"),
    (lambda t: t.splitlines()[0] + "\n", None, "{csv}: the table has no rows; rebuild it with netadapt build-lut"),
    (lambda t: t.replace(second_line(t), second_line(t) + ",extra", 1), None,
     "{csv}:2: malformed row (more fields than the header)"),
    (None, lambda m: [m], "{json}: expected a JSON object of table metadata, found list; rebuild the table with "
                          "netadapt build-lut"),
    (None, lambda m: {**m, "input_size": "224x224"}, "{json}: input_size: expected [H, W], two positive integers, "
                                                     "found '224x224'; fix the value or rebuild the table with "
                                                     "netadapt build-lut"),
    (None, lambda m: {**m, "align": 0}, "{json}: align: expected an integer of at least 1, found 0; fix the value "
                                        "or rebuild the table with netadapt build-lut"),
    (None, lambda m: {**m, "calibration": {**m["calibration"], "slope": 2}},
     "{json}: calibration.slope: unknown key (allowed: fit_mape, fitted_on, intercept_ms, reorder_ms, scale); "
     "fix it or rebuild the table with netadapt build-lut"),
])
def test_a_damaged_latency_table_is_an_error_naming_file_and_line(tmp_path, csv_edit, json_edit, message):
    path = table_copy(tmp_path, csv_edit, json_edit)
    first = LatencyTable.read(TABLE.with_suffix(".csv")).entries
    label = next(iter(first)).label()
    with pytest.raises(ConfigError) as info:
        LatencyTable.read(path)
    assert str(info.value) == message.format(csv=path, json=path.with_suffix(".json"), label=label)


def test_a_table_edited_by_hand_into_other_valid_data_is_accepted(tmp_path):
    def faster(text):
        fields = second_line(text).split(",")
        fields[-4:-1] = ["0.010000", "0.010000", "0.010000"]
        return text.replace(second_line(text), ",".join(fields), 1)

    first = next(iter(LatencyTable.read(TABLE.with_suffix(".csv")).entries))
    edited = LatencyTable.read(table_copy(tmp_path, faster))
    assert edited.entries[first].median_ms == 0.01 and len(edited) == 2968


# ----- the lock --------------------------------------------------------------------------------------------------
def hold_lock_in_a_subprocess(run_dir: Path) -> subprocess.Popen:
    code = ("import sys; from netadapt.runs.lock import RunLock; RunLock(sys.argv[1]).acquire(); print('held', "
            "flush=True); sys.stdin.read()")
    proc = subprocess.Popen([sys.executable, "-c", code, str(run_dir)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "held\n"
    return proc


def test_a_directory_held_by_a_live_process_is_refused_with_its_pid(tmp_path):
    holder = hold_lock_in_a_subprocess(tmp_path)
    try:
        started = json.loads((tmp_path / LOCK_NAME).read_text())["started"]
        with pytest.raises(RunLocked) as info:
            RunLock(tmp_path).acquire()
        assert str(info.value) == (f"{tmp_path}: in use by another netadapt run (pid {holder.pid} on {HOST}, since "
                                   f"{started}); wait for it to finish or stop it (kill {holder.pid}), then resume")
        assert info.value.exit_code == 2
    finally:
        holder.kill()
        holder.wait()


def test_the_lock_of_a_killed_process_is_taken_over(tmp_path):
    holder = hold_lock_in_a_subprocess(tmp_path)
    holder.kill()
    holder.wait()
    lock = RunLock(tmp_path).acquire()
    try:
        assert lock.taken_over is not None and lock.taken_over.pid == holder.pid
        assert LockHolder.parse((tmp_path / LOCK_NAME).read_text()).pid == os.getpid()
    finally:
        lock.release()
    assert not (tmp_path / LOCK_NAME).exists()


def test_a_lock_file_naming_a_live_process_is_held_even_where_flock_does_not_work(tmp_path):
    parent = LockHolder(pid=os.getppid(), host=HOST, started="then", proc_start=None)
    (tmp_path / LOCK_NAME).write_text(parent.to_json())  # no flock on it: as on a filesystem without flock
    with pytest.raises(RunLocked, match=rf"\(pid {os.getppid()} on {HOST}, since then\)"):
        RunLock(tmp_path).acquire()
    reused = LockHolder(pid=os.getppid(), host=HOST, started="then", proc_start=-1)  # that pid, another process
    (tmp_path / LOCK_NAME).write_text(reused.to_json())
    with RunLock(tmp_path) as lock:
        assert lock.taken_over == reused


def test_prepare_ignores_the_lock_file_and_refuses_a_held_directory(tmp_path):
    with RunLock(tmp_path / "run"):
        RunDir(tmp_path / "run").prepare(resume=False, force=False, config_text="a: 1\n")  # only run.lock there
    holder = hold_lock_in_a_subprocess(tmp_path / "run")
    try:
        with pytest.raises(RunLocked, match=rf"in use by another netadapt run \(pid {holder.pid} on"):
            RunDir(tmp_path / "run").prepare(resume=True, force=False, config_text="a: 1\n")
    finally:
        holder.kill()
        holder.wait()


# ----- the engine in this process: full disk, rewind ----------------------------------------------------------------
def toy_config(**netadapt):
    settings = {"granularity": 2, "min_channels": 2, "initial_reduction": 0.1, "decay": 0.9, "max_iterations": 3,
                "short_term": {"steps": 2, "batch_size": 8, "lr": 0.01}, "long_term": {"steps": 2, "batch_size": 8}}
    settings.update(netadapt)
    return config_from_dict({"input_size": [32, 32], "device": "cpu", "pretrain": {"steps": 0},
                             "resource": {"budget": 0.5, "warmup": 0, "repeats": 2}, "netadapt": settings})


def toy_engine(cfg):
    torch.manual_seed(0)
    return NetAdapt(TinyEncoderDecoder(16), ToyTask(), MacsOracle((16, 16)), cfg, progress=False,
                    example_inputs=torch.randn(1, 3, 16, 16))


def comparable(run_dir: Path) -> dict:
    history = [{k: v for k, v in row.items() if k != "seconds"} for row in RunDir(run_dir).history()]
    widths = json.loads((run_dir / "widths.json").read_text())["groups"]
    return {"widths": widths, "history": history}


@pytest.fixture(scope="module")
def clean_engine_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean-engine") / "run"
    toy_engine(toy_config()).run(out)
    assert len(RunDir(out).history()) == 3
    return comparable(out)


def fill_the_disk_at_the_second_history_write(monkeypatch) -> None:
    """The second write of history.csv fails as on a full disk (`monkeypatch.undo()` frees the disk again)."""
    import netadapt.io

    original = netadapt.io._write_all
    writes = []

    def disk_fills_at_the_second_history_write(fh, data):
        if re.match(r"^\.history\.csv\.[A-Za-z0-9_]{8}\.tmp$", Path(fh.name).name):
            writes.append(len(data))
            if len(writes) == 2:
                enospc(fh, data)
        original(fh, data)

    monkeypatch.setattr(netadapt.io, "_write_all", disk_fills_at_the_second_history_write)


def test_a_full_disk_mid_run_stops_it_and_keeps_the_last_good_files(tmp_path, monkeypatch, clean_engine_run):
    fill_the_disk_at_the_second_history_write(monkeypatch)
    out = tmp_path / "run"
    with pytest.raises(WriteFailed, match=rf"^{out / 'history.csv'}: could not write it \(No space left on device\)"):
        toy_engine(toy_config()).run(out)
    monkeypatch.undo()
    assert [r["iteration"] for r in RunDir(out).history()] == [0]  # the previous good file, and it verifies
    assert temp_files(out) == []
    toy_engine(toy_config()).run(out, resume=True)
    assert comparable(out) == clean_engine_run


def test_a_capped_run_stopped_mid_run_resumes_to_the_uninterrupted_widths_within_the_cap(tmp_path, monkeypatch):
    capped = toy_config(max_cut=0.25, initial_reduction=0.2, compare_uniform=True)
    toy_engine(capped).run(tmp_path / "clean")
    clean = comparable(tmp_path / "clean")
    fill_the_disk_at_the_second_history_write(monkeypatch)
    out = tmp_path / "stopped"
    with pytest.raises(WriteFailed):
        toy_engine(capped).run(out)
    monkeypatch.undo()
    assert len(RunDir(out).history()) == 1
    toy_engine(capped).run(out, resume=True)
    assert comparable(out) == clean
    widths = {"enc1.0+dec1.0": 16, "enc2.0": 32}  # TinyEncoderDecoder(16)'s groups before the first cut
    assert set(clean["widths"]) == set(widths)
    for row in clean["history"]:  # no cut took more than a quarter of its group, rounded up to the grid
        assert int(row["width"]) >= math.ceil(0.75 * widths[row["group"]]), row
        widths[row["group"]] = int(row["width"])
    assert "ship" in json.loads((out / "summary.json").read_text())


def test_rewind_forgets_the_later_iterations_and_a_resume_redoes_them(tmp_path, clean_engine_run):
    out = tmp_path / "run"
    toy_engine(toy_config()).run(out)
    rd = RunDir(out)
    (out / "checkpoints" / "iter-0002.pt").write_bytes(b"damaged")
    rd.rewind(2)
    assert [r["iteration"] for r in rd.history()] == [0, 1]
    assert {r["iteration"] for r in rd.proposals()} == {0, 1}
    assert sorted(p.name for p in (out / "checkpoints").glob("iter-*.pt")) == ["iter-0000.pt", "iter-0001.pt"]
    assert not (out / "final.pt").exists()
    toy_engine(toy_config()).run(out, resume=True)
    assert comparable(out) == clean_engine_run
    with pytest.raises(ConfigError, match=r"cannot rewind to iteration 7: the history has 3 iterations \(0\.\.3\)"):
        rd.rewind(7)


# ----- `netadapt run` in a subprocess: SIGKILL, SIGTERM, SIGINT, the lock, a full disk ---------------------------
WRAPPER = r'''
"""`netadapt` with a toy model and task registered, and test hooks set by environment variables."""
import errno, os, re, sys, time
from dataclasses import dataclass

sys.path.insert(0, os.environ["KILLTEST_TESTS"])
import torch
from toys import TinyEncoderDecoder, ToyTask

import netadapt.pruning.engine
import netadapt.io
from netadapt.models import register_model
from netadapt.tasks import register_task

LOG = os.environ.get("KILLTEST_LOG")


def event(text):
    if LOG:
        with open(LOG, "a") as fh:
            fh.write(f"{os.getpid()} {time.time():.3f} {text}\n")


@dataclass(frozen=True)
class ToyOptions:
    width: int = 16


@register_model("toy", options=ToyOptions)
def build(options, widths, input_size):
    torch.manual_seed(0)
    return TinyEncoderDecoder(options.width)


class PlotToyTask(ToyTask):
    def example_image(self, tensor, kind):
        return tensor[0].numpy(), {"cmap": "viridis"}


@register_task("toy", metrics=("score", "mae"))
def task(cfg):
    return PlotToyTask()


hooks = {"slow": os.environ.get("KILLTEST_SLOW_WRITE"), "full": os.environ.get("KILLTEST_ENOSPC"),
         "skip": int(os.environ.get("KILLTEST_ENOSPC_SKIP", "0"))}
write_all = netadapt.io._write_all


def hooked_write_all(fh, data):
    name = re.sub(r"^\.(.+)\.[A-Za-z0-9_]{8}\.tmp$", r"\1", os.path.basename(fh.name))
    if hooks["full"] and re.search(hooks["full"], name):
        if hooks["skip"] == 0:
            event(f"enospc {name}")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        hooks["skip"] -= 1
    if hooks["slow"] and re.search(hooks["slow"], name):
        hooks["slow"] = None
        write_all(fh, data[: len(data) // 2])
        fh.flush()
        event(f"slow-write {name}")
        time.sleep(float(os.environ.get("KILLTEST_SLOW_SECONDS", "2")))
        write_all(fh, data[len(data) // 2:])
    else:
        write_all(fh, data)
    event(f"wrote {name}")


netadapt.io._write_all = hooked_write_all
finetune = netadapt.pruning.engine.finetune


def hooked_finetune(*args, **kwargs):
    desc = kwargs.get("desc", "")
    event(f"finetune {desc}")
    if os.environ.get("KILLTEST_PAUSE_AT") == desc:
        event("paused")
        end = time.time() + 60
        while time.time() < end:
            time.sleep(0.05)
    slow = None
    if os.environ.get("KILLTEST_SLOW_FINETUNE") == desc:  # a few ms a step: a kill "during" it lands in it
        slow = args[0].register_forward_pre_hook(lambda module, inputs: time.sleep(0.005))
    try:
        result = finetune(*args, **kwargs)
    finally:
        if slow is not None:
            slow.remove()
    event(f"finetuned {desc}")
    return result


netadapt.pruning.engine.finetune = hooked_finetune
netadapt.pruning.checkpointed.finetune = hooked_finetune  # the long-term fine-tune's stages
from netadapt.app.cli import main  # noqa: E402

event("start")
sys.exit(main(sys.argv[1:]))
'''

TOY_CONFIG = """\
name: toy
seed: 0
device: cpu
input_size: [32, 32]
model: {name: toy}
task: {name: toy, metric: score}
resource: {oracle: macs, budget: 0.5, warmup: 0, repeats: 2}
pretrain: {steps: 4, batch_size: 8}
# Three iterations of 10% do not reach the 0.5 budget, on purpose (short): a finished run exits 3, BUDGET_NOT_MET.
netadapt:
  granularity: 2
  min_channels: 2
  initial_reduction: 0.1
  decay: 0.9
  max_iterations: 3
  short_term: {steps: 2, batch_size: 8, lr: 0.01}
  long_term: {steps: 300, batch_size: 8}
"""


class ToyCli:
    """Runs `netadapt run` on the toy config in subprocesses, in `folder`; the event log tells what each did."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.wrapper = self.folder / "toy_netadapt.py"
        self.wrapper.write_text(WRAPPER)
        self.config = self.folder / "toy.yaml"
        self.config.write_text(TOY_CONFIG)
        self.log = self.folder / "events.log"
        self.count = 0

    def start(self, out: Path, *flags: str, **hooks: str) -> subprocess.Popen:
        self.count += 1
        env = {**os.environ, "KILLTEST_TESTS": str(TESTS), "KILLTEST_LOG": str(self.log), "OMP_NUM_THREADS": "1",
               "PYTHONWARNINGS": "ignore", **{f"KILLTEST_{k.upper()}": str(v) for k, v in hooks.items()}}
        stdout = open(self.folder / f"proc-{self.count}.out", "w")
        stderr = open(self.folder / f"proc-{self.count}.err", "w")
        proc = subprocess.Popen([sys.executable, str(self.wrapper), "run", str(self.config), "--out", str(out),
                                 *flags], env=env, stdout=stdout, stderr=stderr, cwd=self.folder)
        stdout.close()
        stderr.close()
        proc.err_path = self.folder / f"proc-{self.count}.err"
        return proc

    def events(self, proc: subprocess.Popen) -> list[str]:
        if not self.log.is_file():
            return []
        mine = [line.split(" ", 2) for line in self.log.read_text().splitlines()]
        return [text for pid, _, text in mine if pid == str(proc.pid)]

    def wait_for(self, proc: subprocess.Popen, predicate, timeout: float = 120.0) -> bool:
        """Wait until an event of `proc` satisfies `predicate` (True) or the process ends first (False)."""
        end = time.time() + timeout
        while time.time() < end:
            if any(predicate(e) for e in self.events(proc)):
                return True
            if proc.poll() is not None:
                return any(predicate(e) for e in self.events(proc))
            time.sleep(0.02)
        raise AssertionError(f"timed out waiting for an event of pid {proc.pid}: {self.events(proc)[-5:]}")

    def finish(self, proc: subprocess.Popen, timeout: float = 300.0) -> tuple[int, str]:
        rc = proc.wait(timeout=timeout)
        return rc, proc.err_path.read_text()

    def run(self, out: Path, *flags: str) -> tuple[int, str]:
        return self.finish(self.start(out, *flags))

    def kill_chain(self, out: Path, plan: list[str], rng: random.Random, max_delay: float = 2.0) -> list[dict]:
        """SIGKILL successive runs of `out` (the first new, then --resume) at the moments `plan` names:
        "random" (a random delay after the process started), "checkpoint-write" (half-way through writing an
        iteration checkpoint) or "long-term" (during the long-term fine-tune). Returns one record per attempt; the
        chain ends early if a process ends before its moment came."""
        kills = []
        for moment in plan:
            flags = ("--resume",) if (out / "config.yaml").exists() else ()
            if moment == "checkpoint-write":
                proc = self.start(out, *flags, slow_write=r"^iter-\d{4}\.pt$", slow_seconds=3)
                landed = self.wait_for(proc, lambda e: e.startswith("slow-write"))
            elif moment == "long-term":
                proc = self.start(out, *flags, slow_finetune="long-term")
                landed = self.wait_for(proc, lambda e: e == "finetune long-term")
                time.sleep(rng.uniform(0.05, 0.5))
            else:
                proc = self.start(out, *flags)
                landed = self.wait_for(proc, lambda e: e == "start")
                time.sleep(rng.uniform(0.1, max_delay))
            landed = landed and proc.poll() is None
            if landed:
                proc.kill()
            rc, err = self.finish(proc)
            events = self.events(proc)
            kills.append({"moment": moment, "landed": landed, "rc": rc, "last_event": events[-1] if events else "",
                          "temp_files": temp_files(out) if out.exists() else []})
            if not landed:
                break  # the run finished (or failed) before this moment came: nothing left to kill
        return kills


def outcome(out: Path) -> dict:
    result = comparable(out)
    result["test_after"] = json.loads((out / "summary.json").read_text())["test_after"]
    return result


FINISHED = BUDGET_NOT_MET  # the toy config's finished run: every output written, above its budget by design


@pytest.fixture(scope="module")
def toy_cli(tmp_path_factory):
    return ToyCli(tmp_path_factory.mktemp("toy-cli"))


@pytest.fixture(scope="module")
def clean_cli_run(toy_cli):
    out = toy_cli.folder / "clean"
    rc, err = toy_cli.run(out)
    assert rc == FINISHED, err
    return outcome(out)


@pytest.mark.slow  # over 10 s; run with -m slow
def test_sigkill_at_five_moments_then_resume_reaches_the_uninterrupted_widths(toy_cli, clean_cli_run):
    out = toy_cli.folder / "killed"
    plan = ["random", "checkpoint-write", "long-term", "random", "random"]
    kills = toy_cli.kill_chain(out, plan, random.Random(8))
    assert [k["landed"] for k in kills] == [True] * 5, kills
    assert all(k["rc"] == -signal.SIGKILL for k in kills)
    assert kills[1]["last_event"].startswith("slow-write iter-") and kills[1]["temp_files"]  # a half-written file
    assert kills[2]["last_event"] == "finetune long-term"
    rc, err = toy_cli.run(out, "--resume")
    assert rc == FINISHED, err
    assert "netadapt: note: took over the lock of pid " in err
    assert outcome(out) == clean_cli_run
    assert temp_files(out) == [] and not (out / LOCK_NAME).exists()


@pytest.mark.slow  # over 10 s; run with -m slow
def test_sigterm_stops_cleanly_the_lock_refuses_a_second_run_and_resume_matches(toy_cli, clean_cli_run):
    out = toy_cli.folder / "sigterm"
    proc = toy_cli.start(out, pause_at="long-term")
    assert toy_cli.wait_for(proc, lambda e: e == "paused")
    started = json.loads((out / LOCK_NAME).read_text())["started"]
    rc, err = toy_cli.run(out, "--resume")
    assert rc == 2
    assert err == (f"netadapt: error: {out}: in use by another netadapt run (pid {proc.pid} on {HOST}, since "
                   f"{started}); wait for it to finish or stop it (kill {proc.pid}), then resume\n")
    proc.send_signal(signal.SIGTERM)
    rc, err = toy_cli.finish(proc)
    assert rc == 143
    assert err.splitlines()[-1] == (f"netadapt: interrupted by SIGTERM; the run stopped cleanly, resume it with: "
                                    f"netadapt run {toy_cli.config} --out {out} --resume")
    assert not (out / LOCK_NAME).exists() and not (out / "final.pt").exists() and temp_files(out) == []
    rc, err = toy_cli.run(out, "--resume")
    assert rc == FINISHED, err
    assert outcome(out) == clean_cli_run


def test_sigint_during_pretraining_stops_with_exit_130_and_the_resume_command(toy_cli):
    out = toy_cli.folder / "sigint"
    proc = toy_cli.start(out, pause_at="pretrain")
    assert toy_cli.wait_for(proc, lambda e: e == "paused")
    proc.send_signal(signal.SIGINT)
    rc, err = toy_cli.finish(proc)
    assert rc == 130
    assert err.splitlines()[-1] == (f"netadapt: interrupted by SIGINT; the run stopped cleanly, resume it with: "
                                    f"netadapt run {toy_cli.config} --out {out} --resume")
    assert not (out / "checkpoints" / "reference.pt").exists()


def test_sigterm_during_a_checkpoint_write_lets_it_finish_then_stops(toy_cli):
    out = toy_cli.folder / "sigterm-write"
    proc = toy_cli.start(out, slow_write=r"^iter-0000\.pt$", slow_seconds=1.5)
    assert toy_cli.wait_for(proc, lambda e: e.startswith("slow-write"))
    proc.send_signal(signal.SIGTERM)
    rc, err = toy_cli.finish(proc)
    assert rc == 143, err
    assert toy_cli.events(proc)[-1] == "wrote iter-0000.pt"  # the write finished; nothing was written after it
    assert read_checkpoint(out / "checkpoints" / "iter-0000.pt")["extra"]["iteration"] == 0
    assert temp_files(out) == []


def test_a_full_disk_stops_the_run_with_exit_1_and_keeps_the_previous_history(toy_cli):
    out = toy_cli.folder / "full-disk"
    rc, err = toy_cli.finish(toy_cli.start(out, enospc=r"^history\.csv$", enospc_skip=1))
    assert rc == 1
    assert err.splitlines()[-1] == (
        f"netadapt: error: {out / 'history.csv'}: could not write it (No space left on device); its previous "
        f"version, if any, is unchanged; free disk space or fix the folder's permissions and try again (resume "
        f"with: netadapt run {toy_cli.config} --out {out} --resume)")
    assert [r["iteration"] for r in RunDir(out).history()] == [0]
    assert temp_files(out) == [] and not (out / LOCK_NAME).exists()


@pytest.mark.slow
def test_sigkill_at_many_random_moments(toy_cli, clean_cli_run):
    rng = random.Random(2024)
    for chain in range(3):
        out = toy_cli.folder / f"slow-chain-{chain}"
        plan = [rng.choice(["random", "random", "checkpoint-write", "long-term"]) for _ in range(6)]
        kills = toy_cli.kill_chain(out, plan, rng, max_delay=4.0)
        rc, err = toy_cli.run(out, *(("--resume",) if (out / "config.yaml").exists() else ()))
        assert rc == FINISHED, (kills, err)
        assert outcome(out) == clean_cli_run, kills
