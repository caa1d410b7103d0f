"""The device fingerprint, the one-line note for a table of another device, and this machine's cached table."""

from __future__ import annotations

import dataclasses
import json

import pytest
from test_lut import entry, meta, pw, tiny_config

from netadapt.latency import table_cache
from netadapt.latency.build_lut import BuildOptions, model_summary
from netadapt.latency.fingerprint import (
    DeviceFingerprint,
    channel_block,
    device_fingerprint,
    fingerprint_from_json,
    parse_cpuinfo,
)
from netadapt.latency.table import LatencyTable
from netadapt.latency.table_cache import foreign_table_note, same_device, table_for_this_machine
from netadapt.oracles.lut import LutOracle

X86 = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8480+
stepping\t: 8
physical id\t: 0
core id\t\t: 0
flags\t\t: fpu sse4_2 avx avx2 fma f16c avx512f avx512bw avx512vl avx512_vnni avx512_bf16 amx_tile amx_bf16

processor\t: 1
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8480+
stepping\t: 8
physical id\t: 0
core id\t\t: 0
flags\t\t: fpu sse4_2 avx avx2 fma f16c avx512f avx512bw avx512vl avx512_vnni avx512_bf16 amx_tile amx_bf16
"""

ARM = """processor\t: 0
BogoMIPS\t: 62.50
Features\t: fp asimd evtstrm aes crc32 atomics fphp asimdhp asimddp
CPU implementer\t: 0x41
CPU part\t: 0xd08

processor\t: 1
Features\t: fp asimd evtstrm aes crc32 atomics fphp asimdhp asimddp
CPU implementer\t: 0x41
CPU part\t: 0xd08
"""


def test_the_fingerprint_names_the_processor_its_features_cores_runtime_and_threads():
    fp = device_fingerprint("onnxruntime", "cpu", 2)
    raw = fp.to_json()
    for key in ("cpu_vendor", "cpu_model", "cpu_id", "isa", "physical_cores", "logical_cores", "runtime",
                "runtime_version", "device", "threads", "provider", "gpu", "key", "description"):
        assert key in raw
    assert raw["cpu_model"] and raw["cpu_model"] != "x86_64" or raw["cpu_id"] == ""
    assert raw["runtime"] == "onnxruntime" and raw["threads"] == 2 and raw["provider"] == "CPUExecutionProvider"
    assert raw["logical_cores"] >= raw["physical_cores"] >= 1
    assert fp.describe().endswith("onnxruntime " + raw["runtime_version"] + " on cpu, 2 threads")


def test_the_fingerprint_is_stable_across_calls_and_changes_with_threads_and_runtime():
    a, b = device_fingerprint("onnxruntime", "cpu", 2), device_fingerprint("onnxruntime", "cpu", 2)
    assert a == b and a.key == b.key and len(a.key) == 12
    assert device_fingerprint("onnxruntime", "cpu", 1).key != a.key
    assert dataclasses.replace(a, runtime_version="0.0.1").key != a.key
    assert fingerprint_from_json(json.loads(json.dumps(a.to_json()))) == a
    assert fingerprint_from_json(None) is None and fingerprint_from_json({"isa": 3, "cpu_model": 1}) is None


def test_cpuinfo_of_an_avx512_xeon_and_an_arm_server():
    xeon = parse_cpuinfo(X86, cache_kib=107520)
    assert (xeon.vendor, xeon.model, xeon.cpu_id) == ("GenuineIntel", "Intel(R) Xeon(R) Platinum 8480+", "6/143/8")
    assert xeon.isa == ("avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl", "avx512_vnni",
                        "avx512_bf16", "amx_tile", "amx_bf16")
    assert (xeon.logical_cores, xeon.physical_cores) == (2, 1)  # two hyperthreads of one core
    assert channel_block(xeon.isa) == 16
    arm = parse_cpuinfo(ARM)
    assert arm.cpu_id == "0x41/0xd08" and arm.isa == ("asimd", "asimddp") and arm.logical_cores == 2
    assert channel_block(arm.isa) == 8 and channel_block(("avx", "avx2")) == 8


def _other(fp: DeviceFingerprint) -> DeviceFingerprint:
    return dataclasses.replace(fp, cpu_model="Intel(R) Xeon(R) Platinum 8480+", cpu_id="6/143/8",
                               isa=("avx", "avx2", "avx512f"))


def test_differences_name_what_differs_here_and_there():
    here = device_fingerprint("onnxruntime", "cpu", 2)
    there = _other(here)
    assert here.differences(here) == []
    lines = here.differences(there)
    assert lines[0] == f"cpu model {here.cpu_model} here, Intel(R) Xeon(R) Platinum 8480+ there"
    assert any(line.startswith("isa ") and line.endswith("avx avx2 avx512f there") for line in lines)
    assert here.differences(None) == ["no device recorded"]


def test_a_table_of_another_device_gets_one_line_naming_both_devices_and_the_fix(tmp_path):
    here = device_fingerprint("onnxruntime", "cpu", 2)
    there = _other(here)
    csv_path, _ = LatencyTable(meta(fingerprint=there.to_json(), backend_version=here.runtime_version),
                               [entry(pw(16, 16), 1.0)]).write(tmp_path / "t")
    table = LatencyTable.read(csv_path)
    note = foreign_table_note(table, "onnxruntime", "cpu", 2)
    assert note.count("\n") == 0
    assert note.startswith(f"latency table {csv_path} was measured on {there.describe()}, not on this machine "
                           f"({here.describe()}): cpu model ")
    assert note.endswith("its times describe that device. To prune for this machine, set resource.table: auto "
                         "(a table built here on first use, then cached) or run netadapt build-lut CONFIG")
    assert same_device(table, "onnxruntime", "cpu", 2) is False


def test_a_table_without_a_fingerprint_is_named_as_of_an_unrecorded_device(tmp_path):
    csv_path, _ = LatencyTable(meta(machine="x86_64", date="2026-12-16T20:37:15+0000"),
                               [entry(pw(16, 16), 1.0)]).write(tmp_path / "t")
    note = foreign_table_note(LatencyTable.read(csv_path), "onnxruntime", "cpu", 2)
    assert "was measured on an unrecorded device (x86_64, built 2026-12-16), not on this machine (" in note


def test_no_note_for_a_table_of_this_device_or_of_another_kind_of_target(tmp_path):
    here = device_fingerprint("onnxruntime", "cpu", 2)
    mine = LatencyTable(meta(fingerprint=here.to_json()), [entry(pw(16, 16), 1.0)])
    assert foreign_table_note(mine, "onnxruntime", "cpu", 2) is None and same_device(mine, "onnxruntime", "cpu", 2)
    tx2 = LatencyTable(meta(device="tx2-gpu", method="estimated", backend="tvm (estimated)"),
                       [entry(pw(16, 16), 1.0)])
    assert foreign_table_note(tx2, "onnxruntime", "cpu", 2) is None
    assert same_device(tx2, "onnxruntime", "cpu", 2) is None


def test_the_lut_oracle_reports_its_tables_device(tmp_path):
    here = device_fingerprint("onnxruntime", "cpu", 2)
    table = LatencyTable(meta(fingerprint=_other(here).to_json()), [entry(pw(16, 16), 1.0)], source="t.csv")
    oracle = LutOracle(table, (64, 64), device_note=foreign_table_note(table, "onnxruntime", "cpu", 2),
                       same_device=False, this_machine=here.describe())
    report = oracle.device_report()
    assert report["same_device"] is False and report["this_machine"] == here.describe()
    assert report["measured_on"] == _other(here).describe() and report["note"].startswith("latency table t.csv")


def _fake_build(calls: list):
    """build_table's stand-in: a one-row table with the metadata a real build writes."""

    def build(cfg, opts, path, progress=None):
        fp = table_cache.device_fingerprint(opts.backend, opts.device, opts.threads)
        calls.append(path)
        table = LatencyTable(meta(model=model_summary(cfg), fingerprint=fp.to_json(), build_seconds=12.5,
                                  backend_version=fp.runtime_version, align=opts.align, input_size=(64, 64),
                                  measurement={"passes": opts.passes}),
                             [entry(pw(16, 16), 1.0)])
        csv_path, _ = table.write(path)
        return LatencyTable.read(csv_path), None

    return build


def test_auto_builds_once_per_device_reuses_the_cache_and_rebuilds_for_a_new_runtime(tmp_path, monkeypatch):
    monkeypatch.setenv("NETADAPT_CACHE", str(tmp_path / "cache"))
    calls: list = []
    monkeypatch.setattr(table_cache, "build_table", _fake_build(calls))
    cfg = tiny_config(oracle="lut", table="auto")
    messages: list[str] = []
    first = table_for_this_machine(cfg, progress=messages.append)
    assert first.origin == "built" and len(calls) == 1
    key = device_fingerprint("onnxruntime", "cpu", 2).key
    assert first.path.parent == tmp_path / "cache" / "tables" / key
    assert messages[0].startswith("resource.table: auto: no latency table for this machine yet; building one (")
    again = table_for_this_machine(cfg)
    assert again.origin == "cached" and len(calls) == 1 and again.path == first.path
    assert again.describe() == (f"latency table for this machine, cached: {first.path} "
                                f"({device_fingerprint('onnxruntime', 'cpu', 2).describe()}; it took 12 s to build)")
    newer = dataclasses.replace(device_fingerprint("onnxruntime", "cpu", 2), runtime_version="99.0")
    monkeypatch.setattr(table_cache, "device_fingerprint", lambda *a: newer)
    rebuilt = table_for_this_machine(cfg)
    assert rebuilt.origin == "built" and len(calls) == 2 and rebuilt.path.parent.name == newer.key


@pytest.mark.parametrize("key, value", [("model", "another model"),
                                        ("measurement", {})])  # built before signatures were timed in passes
def test_auto_rebuilds_a_cached_table_of_another_model_or_timed_in_fewer_passes(tmp_path, monkeypatch, key, value):
    monkeypatch.setenv("NETADAPT_CACHE", str(tmp_path / "cache"))
    calls: list = []
    monkeypatch.setattr(table_cache, "build_table", _fake_build(calls))
    cfg = tiny_config(oracle="lut", table="auto")
    path = table_for_this_machine(cfg).path
    raw = json.loads(path.with_suffix(".json").read_text())
    raw[key] = value
    path.with_suffix(".json").write_text(json.dumps(raw))
    assert table_for_this_machine(cfg).origin == "built" and len(calls) == 2


def test_a_build_resolves_the_channel_block_of_this_processor():
    opts = BuildOptions().resolved()
    assert opts.align == device_fingerprint("onnxruntime", "cpu", 2).channel_block
    assert BuildOptions(align=16).resolved().align == 16
    assert BuildOptions(device="cuda").resolved().align == 16


@pytest.mark.parametrize("where", ["XDG_CACHE_HOME", "NETADAPT_CACHE"])
def test_the_cache_root_follows_the_environment(tmp_path, monkeypatch, where):
    monkeypatch.delenv("NETADAPT_CACHE", raising=False)
    monkeypatch.setenv(where, str(tmp_path))
    expected = tmp_path / "netadapt" if where == "XDG_CACHE_HOME" else tmp_path
    assert table_cache.cache_root() == expected


def test_a_run_on_a_table_of_another_device_names_it_once_in_the_terminal_summary_and_report(tmp_path, capsys):
    import torch
    from test_engine import EXAMPLE, toy_config
    from toys import TinyEncoderDecoder, ToyTask

    from netadapt.app.report import write_report
    from netadapt.oracles.macs import MacsOracle
    from netadapt.pruning.engine import NetAdapt

    here = device_fingerprint("onnxruntime", "cpu", 2)
    table = LatencyTable(meta(fingerprint=_other(here).to_json()), [entry(pw(16, 16), 1.0)], source="t.csv")
    note = foreign_table_note(table, "onnxruntime", "cpu", 2)
    foreign = LutOracle(table, (16, 16), device_note=note, same_device=False, this_machine=here.describe())

    class PricedByCount(MacsOracle):  # the toy's resource, reported as a table of another device
        device_report = foreign.device_report

    torch.manual_seed(0)
    NetAdapt(TinyEncoderDecoder(), ToyTask(), PricedByCount((16, 16)), toy_config(max_iterations=1), progress=True,
             example_inputs=EXAMPLE).run(tmp_path / "run")
    printed = capsys.readouterr()
    assert (printed.out + printed.err).count(note) == 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["table_device"]["note"] == note and summary["table_device"]["same_device"] is False
    page = write_report(tmp_path / "run").read_text()
    assert note.replace("'", "&#x27;") in page or note in page
