"""Latency tables: lookup and interpolation on small tables written here, metadata checks, calibration."""

import dataclasses
import json

import pytest

from netadapt import create_model
from netadapt.errors import ConfigError
from netadapt.latency.build_lut import (
    axis_points,
    couple_widths,
    enumerate_signatures,
    fit_calibration,
    model_template,
    random_widths,
    reference_widths,
)
from netadapt.latency.onnx_graph import trace_signatures
from netadapt.latency.signatures import LayerSignature
from netadapt.latency.table import Calibration, LatencyTable, TableEntry, TableMeta
from netadapt.oracles.lut import LutOracle
from netadapt.runs.config import config_from_dict

TINY_WIDTHS = [8, 16, 16, 24, 16, 16, 16, 16, 16, 16, 16, 16, 32, 32, 16, 16, 24, 16, 8]


def tiny_config(**resource):
    return config_from_dict({"name": "tiny", "input_size": [64, 64], "resource": resource,
                             "model": {"name": "fastdepth", "widths": TINY_WIDTHS}})


def meta(**changes):
    base = TableMeta(name="t", backend="onnxruntime", backend_version="1.0", device="cpu", threads=2,
                     input_size=(64, 64))
    return dataclasses.replace(base, **changes)


def pw(cin, cout):
    return LayerSignature("conv", cin, cout, 1, 1, 1, 14, 14, 1, "bn+relu")


def dw(c):
    return LayerSignature("conv", c, c, 3, 1, c, 14, 14, 1, "bn+relu6")


def entry(sig, ms):
    return TableEntry(sig, ms, ms * 0.9, ms * 1.1, 10)


def test_exact_entry_is_returned_as_measured():
    table = LatencyTable(meta(), [entry(pw(16, 16), 0.25)])
    assert table.layer_ms(pw(16, 16)) == 0.25


def test_line_family_interpolates_linearly_between_neighbours():
    table = LatencyTable(meta(), [entry(dw(16), 1.0), entry(dw(48), 3.0)])
    assert table.layer_ms(dw(32)) == pytest.approx(2.0)


def test_dense_conv_interpolates_bilinearly_in_channels():
    points = {(16, 16): 1.0, (16, 48): 3.0, (48, 16): 2.0, (48, 48): 6.0}
    table = LatencyTable(meta(), [entry(pw(i, o), v) for (i, o), v in points.items()])
    expected = 0.25 * (1.0 + 3.0 + 2.0 + 6.0)
    assert table.layer_ms(pw(32, 32)) == pytest.approx(expected)


def test_interpolation_stays_in_the_channel_residue_class():
    # 56 channels cost what 64 do on a 16-wide vector block; the 40/56 line must be used, not 48/64
    values = {16: 1.0, 32: 2.0, 48: 3.0, 64: 4.0, 8: 1.0, 24: 2.0, 40: 3.0, 56: 4.0}
    table = LatencyTable(meta(align=16), [entry(dw(c), v) for c, v in values.items()])
    grid_only_aligned = LatencyTable(meta(align=16), [entry(dw(c), v) for c, v in values.items() if c % 16 == 0])
    assert table.layer_ms(dw(56)) == 4.0
    assert grid_only_aligned.layer_ms(dw(56)) == pytest.approx(3.5)


def test_signature_outside_the_grid_is_an_error_naming_it_and_the_fix():
    table = LatencyTable(meta(), [entry(dw(16), 1.0), entry(dw(48), 3.0)], source="lt.csv")
    with pytest.raises(ConfigError, match=r"conv\+bn\+relu6 64->64 k3 s1 dw @14x14.*build-lut"):
        table.layer_ms(dw(64))


def test_signature_of_an_unknown_family_is_an_error_not_zero():
    table = LatencyTable(meta(), [entry(dw(16), 1.0)])
    other = LayerSignature("conv", 16, 16, 5, 1, 16, 14, 14, 1, "bn+relu")
    with pytest.raises(ConfigError, match="no signature of this family"):
        table.predict([other])


def test_write_read_round_trip_keeps_entries_and_metadata(tmp_path):
    calibration = Calibration(0.5, {"conv": 0.8, "dwconv": 0.7, "resize": 0.6, "add": 0.6}, 12, 0.02)
    table = LatencyTable(meta(calibration=calibration), [entry(pw(16, 16), 0.25), entry(dw(16), 0.125)])
    csv_path, json_path = table.write(tmp_path / "t.csv")
    back = LatencyTable.read(csv_path)
    assert back.entries == table.entries
    assert back.meta.calibration == calibration
    assert json.loads(json_path.read_text())["schema_version"] == 1
    assert csv_path.read_text().splitlines()[0].startswith("op,in_channels,out_channels,kernel,stride,groups")


def test_calibration_is_applied_per_kind_plus_intercept():
    calibration = Calibration(0.5, {"conv": 0.5, "dwconv": 2.0, "resize": 1.0, "add": 1.0})
    table = LatencyTable(meta(calibration=calibration), [entry(pw(16, 16), 1.0), entry(dw(16), 1.0)])
    assert table.predict([pw(16, 16), dw(16)]) == pytest.approx(0.5 + 0.5 + 2.0)
    assert table.predict([pw(16, 16), dw(16)], calibrated=False) == pytest.approx(2.0)


@pytest.mark.parametrize("key, value, found", [("threads", 4, "2"), ("backend", "torch", "onnxruntime"),
                                                ("input_size", (128, 128), "[64, 64]"), ("device", "cuda", "cpu")])
def test_metadata_mismatch_is_an_error_naming_key_expected_and_found(key, value, found):
    table = LatencyTable(meta(), [entry(dw(16), 1.0)], source="lt.csv")
    with pytest.raises(ConfigError) as err:
        table.check(**{key: value})
    assert "lt.csv" in str(err.value) and key in str(err.value) and found in str(err.value)
    assert "build-lut" in str(err.value)


def test_schema_version_mismatch_is_an_error(tmp_path):
    csv_path, json_path = LatencyTable(meta(), [entry(dw(16), 1.0)]).write(tmp_path / "t.csv")
    raw = json.loads(json_path.read_text())
    raw["schema_version"] = 99
    json_path.write_text(json.dumps(raw))
    with pytest.raises(ConfigError, match="schema_version"):
        LatencyTable.read(csv_path)


def test_missing_table_file_is_an_error_with_the_build_command(tmp_path):
    with pytest.raises(ConfigError, match="build-lut"):
        LatencyTable.read(tmp_path / "nope.csv")


@pytest.mark.parametrize("target", [{"threads": 4}, {"device": "tx2-gpu", "backend": "tvm (estimated)",
                                                 "threads": 0, "method": "estimated"}])
def test_lut_oracle_prices_for_the_table_target_not_this_machine(tmp_path, target):
    LatencyTable(meta(**target), [entry(dw(16), 1.0)]).write(tmp_path / "t.csv")
    from netadapt.oracles import create_oracle

    oracle = create_oracle(tiny_config(oracle="lut", table=str(tmp_path / "t.csv"), threads=2))
    assert oracle.target == meta(**target).target()  # the table's device, not resource.threads=2 of this machine
    assert oracle.target.startswith(target.get("device", "cpu"))


def test_table_target_names_device_runtime_and_method():
    assert meta(threads=4).target() == "cpu: onnxruntime 1.0, 4 threads, measured"
    estimated = meta(device="tx2-gpu", backend="tvm (estimated)", backend_version="n/a", threads=0,
                     method="estimated")
    assert estimated.target() == "tx2-gpu: tvm (estimated)"


def test_lut_oracle_refuses_a_table_built_for_another_input_size(tmp_path):
    LatencyTable(meta(input_size=(128, 128)), [entry(dw(16), 1.0)]).write(tmp_path / "t.csv")
    from netadapt.oracles import create_oracle

    cfg = tiny_config(oracle="lut", table=str(tmp_path / "t.csv"))
    with pytest.raises(ConfigError) as err:
        create_oracle(cfg)
    assert str(err.value) == (
        f"{tmp_path / 't.csv'}: table built for input_size=[128, 128] on cpu: onnxruntime 1.0, 2 threads, measured, "
        f"but input_size is [64, 64]; a table prices only the input size it was built for: rebuild it with "
        f"netadapt build-lut CONFIG on the target (or set input_size=[128, 128])")


def test_widths_template_gives_the_signatures_of_the_rebuilt_model():
    cfg = tiny_config()
    template = model_template(cfg)
    widths = [8, 8, 16, 8, 16, 8, 16, 8, 8, 16, 8, 16, 24, 16, 8, 8, 8, 8, 8]
    widths = tuple(couple_widths(cfg)(widths))
    rebuilt = create_model(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, widths=widths)))
    assert template.signatures_for(widths) == trace_signatures(rebuilt, (64, 64))


def test_tracing_refuses_an_op_without_a_signature():
    from torch import nn

    from netadapt.errors import ModelError

    model = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.Sigmoid())
    with pytest.raises(ModelError, match="Sigmoid.*no latency-table signature"):
        trace_signatures(model, (32, 32))


def test_axis_points_cover_both_ends_and_both_residue_classes():
    points = axis_points(1024, 8, 6)
    assert points[0] == 8 and points[-1] == 1024
    assert {p % 16 for p in points} == {0, 8}
    assert axis_points(64, 8, 6) == [8, 16, 24, 32, 40, 48, 56, 64]


def test_enumerated_grid_predicts_every_reachable_pruned_shape():
    import numpy as np

    cfg = tiny_config()
    template = model_template(cfg)
    sigs = enumerate_signatures(template, reference_widths(cfg), granularity=8, grid_points=2)
    table = LatencyTable(meta(), [entry(s, 0.01 * (1 + s.in_channels + s.out_channels)) for s in sigs])
    oracle = LutOracle(table, (64, 64), template)
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert oracle.predict_widths(random_widths(cfg, rng, 8, low=0.1)) > 0


def tiny_lut_oracle(cfg) -> LutOracle:
    """A lut oracle over the tiny model's reachable signatures, with made-up times growing with the channels."""
    template = model_template(cfg)
    sigs = enumerate_signatures(template, reference_widths(cfg), granularity=8, grid_points=3)
    table = LatencyTable(meta(), [entry(s, 0.001 * s.in_channels * s.out_channels + 0.01) for s in sigs])
    return LutOracle(table, (64, 64), template)


def test_lut_oracle_fast_path_matches_tracing_the_model():
    cfg = tiny_config()
    oracle = tiny_lut_oracle(cfg)
    model = create_model(cfg)
    assert oracle.predict_widths(reference_widths(cfg)) == pytest.approx(oracle.resource(model))


@pytest.mark.slow  # over 10 s; run with -m slow
def test_the_pricer_prices_every_pruned_descendant_as_tracing_does_and_the_search_finds_the_same_widths():
    import torch

    from netadapt.pruning.groups import channel_groups, pruned_copy
    from netadapt.pruning.search import search_width

    cfg = tiny_config()
    oracle = tiny_lut_oracle(cfg)
    model = create_model(cfg)
    price = oracle.pricer_for(model)
    groups = channel_groups(model, torch.zeros(1, 3, 64, 64))
    for group in groups:
        pruned = pruned_copy(model, group, 8)
        assert price(pruned) == oracle.resource(pruned)
    target = oracle.resource(model) * 0.97
    assert [search_width(model, g, target, price, 8, 8) for g in groups] == \
        [search_width(model, g, target, oracle.resource, 8, 8) for g in groups]


def test_the_width_search_prices_its_probes_from_widths_and_finds_what_a_copy_at_every_probe_finds(monkeypatch):
    import torch

    from netadapt.oracles.lut import WidthsPrice
    from netadapt.pruning import search
    from netadapt.pruning.groups import channel_groups

    cfg = tiny_config()
    oracle = tiny_lut_oracle(cfg)
    model = create_model(cfg)
    price = oracle.pricer_for(model)
    assert isinstance(price, WidthsPrice)
    groups = channel_groups(model, torch.zeros(1, 3, 64, 64))
    target = oracle.resource(model) * 0.97
    copies = []
    real = search.pruned_copy
    monkeypatch.setattr(search, "pruned_copy", lambda *args: copies.append(args[2]) or real(*args))
    by_widths = [search.search_width(model, g, target, price, 8, 8) for g in groups]
    pruned = len(copies)
    by_copies = [search.search_width(model, g, target, lambda m: price(m), 8, 8) for g in groups]  # no of_widths
    assert by_widths == by_copies and any(c is not None for c in by_copies)
    assert pruned == sum(c is not None for c in by_widths) < len(copies) - pruned  # only the width found is cut

    class Wrong:  # prices every width as free: the width found is checked on its copy, and the search runs again
        __call__ = staticmethod(price)

        @staticmethod
        def of_widths(widths):
            return 0.0

    assert [search.search_width(model, g, target, Wrong(), 8, 8) for g in groups] == by_copies


def test_the_spread_step_prices_its_probes_from_widths_and_finds_what_a_cut_at_every_probe_finds(monkeypatch):
    import torch

    from netadapt.oracles.lut import WidthsPrice
    from netadapt.pruning import spread
    from netadapt.pruning.floors import WidthFloors
    from netadapt.pruning.groups import channel_groups
    from netadapt.runs.config import NetAdaptConfig

    cfg = tiny_config()
    oracle = tiny_lut_oracle(cfg)
    model = create_model(cfg)
    example = torch.zeros(1, 3, 64, 64)
    price = oracle.pricer_for(model)
    assert isinstance(price, WidthsPrice)
    groups = channel_groups(model, example)
    floors = WidthFloors.of(NetAdaptConfig(min_channels=8), model, example)
    target = oracle.resource(model) * 0.9
    cuts = []
    real = spread.spread_cut
    monkeypatch.setattr(spread, "spread_cut", lambda *args: cuts.append(args[2]) or real(*args))
    by_widths = spread.spread_widths(model, groups, example, price, target, 8, floors)
    cut = len(cuts)
    by_cuts = spread.spread_widths(model, groups, example, lambda m: price(m), target, 8, floors)  # no of_widths
    assert by_widths == by_cuts and by_cuts is not None and by_cuts[1] <= target
    assert cut == 1 < len(cuts) - cut  # only the widths found are cut

    class Wrong:  # prices widths 5% dear: the widths found are checked on their cut, and the search runs again
        __call__ = staticmethod(price)

        @staticmethod
        def of_widths(widths):
            return price.of_widths(widths) * 1.05

    assert spread.spread_widths(model, groups, example, Wrong(), target, 8, floors) == by_cuts


def test_an_iterations_parent_is_checked_against_the_template_once_however_often_it_is_priced(monkeypatch):
    import torch

    from netadapt.pruning.iteration_proposals import OraclePricer

    cfg = tiny_config()
    oracle = tiny_lut_oracle(cfg)
    checks = []
    real = oracle.pricer_for
    monkeypatch.setattr(oracle, "pricer_for", lambda model: checks.append(model) or real(model))
    pricer = OraclePricer(oracle, torch.zeros(1, 3, 64, 64))
    parent, child = create_model(cfg), create_model(cfg)
    assert pricer(parent) is pricer(parent) is not None  # the step, a halved step, the spread step: one export
    assert pricer(child) is not None and pricer(parent) is not None
    assert checks == [parent, child, parent]  # only the last network's price is kept


def test_no_pricer_for_a_model_the_template_does_not_describe():
    from torch import nn

    cfg = tiny_config()
    oracle = LutOracle(LatencyTable(meta(), []), (64, 64), model_template(cfg))
    other = create_model(config_from_dict({"input_size": [64, 64], "model": {
        "name": "fastdepth", "widths": TINY_WIDTHS, "skip": "none"}}))
    assert oracle.pricer_for(other) is None  # same class and widths, other structure: its signatures differ
    assert oracle.pricer_for(nn.Sequential(nn.Conv2d(3, 8, 3))) is None  # no widths
    assert LutOracle(LatencyTable(meta(), []), (64, 64)).pricer_for(create_model(cfg)) is None  # no template


def test_fit_calibration_recovers_known_scales():
    import numpy as np

    table = LatencyTable(meta(), [entry(pw(16, 16), 1.0), entry(dw(16), 1.0),
                                  entry(LayerSignature("add", 16, 16, height=14, width=14), 1.0)])
    rng = np.random.default_rng(0)
    networks = []
    for _ in range(12):
        n_pw, n_dw, n_add = rng.integers(1, 6, size=3)
        sigs = [pw(16, 16)] * n_pw + [dw(16)] * n_dw + [LayerSignature("add", 16, 16, height=14, width=14)] * n_add
        networks.append((sigs, 0.3 + 0.6 * n_pw + 1.5 * n_dw + 0.8 * n_add))
    calibration = fit_calibration(table, networks)
    assert calibration.intercept_ms == pytest.approx(0.3)
    assert calibration.scale["conv"] == pytest.approx(0.6)
    assert calibration.scale["dwconv"] == pytest.approx(1.5)
    assert calibration.scale["add"] == pytest.approx(0.8)
    assert calibration.fit_mape == pytest.approx(0.0, abs=1e-9)


def test_fidelity_metrics_on_known_predictions(tmp_path):
    from netadapt.latency.fidelity import FidelityResult, plot_fidelity

    measured = [10.0, 20.0, 30.0, 40.0]
    lut = [10.4, 19.0, 33.5, 40.0]  # errors 4%, 5%, 11.7%, 0%
    result = FidelityResult(widths=[(8,)] * 4, measured=measured,
                            predicted={"lut": lut, "naive_sum": [2 * m for m in measured], "conv_only": measured},
                            neighbour_parent=[0, 1], neighbour_measured=[9.0, 18.0],
                            neighbour_predicted={"lut": [9.4, 17.0], "naive_sum": [18.0, 36.0],
                                                 "conv_only": [9.0, 18.0]},
                            reference_repeats=[7.0, 7.2, 7.1])
    m = result.metrics("lut")
    assert m["mape"] == pytest.approx((0.04 + 0.05 + 3.5 / 30) / 4)
    assert (m["within_5"], m["within_10"], m["spearman"], m["n"]) == (0.75, 0.75, 1.0, 4)
    assert m["reduction_mape"] == pytest.approx(0.0)  # both neighbours: predicted reduction = measured
    assert result.metrics("naive_sum")["reduction_mape"] == pytest.approx(1.0)
    assert set(result.summary()) >= {"mape", "within_5", "within_10", "spearman", "reduction_mape", "n"}
    assert plot_fidelity(result, tmp_path / "f.png").stat().st_size > 0
    parts = {"conv": [6.0, 12.0, 20.0, 25.0], "dwconv": [2.0, 4.0, 8.0, 9.0], "memory": [1.0, 2.0, 4.5, 5.0],
             "reorder": [0.4, 0.0, 0.0, 0.0], "intercept": [1.0] * 4}
    two_panels = dataclasses.replace(result, parts=parts)
    assert plot_fidelity(two_panels, tmp_path / "g.png").stat().st_size > 0


def test_the_parts_of_a_prediction_sum_to_it():
    narrow = pw(8, 16)
    calibration = Calibration(0.5, {"conv": 0.5, "dwconv": 2.0, "add": 1.5}, reorder_ms=10.0)
    add = LayerSignature("add", 16, 16, height=14, width=14)
    table = LatencyTable(meta(calibration=calibration),
                         [entry(pw(16, 16), 1.0), entry(narrow, 1.0), entry(dw(16), 1.0), entry(add, 0.2)])
    sigs = [pw(16, 16), narrow, dw(16), add]
    parts = table.parts(sigs)
    assert parts == pytest.approx({"conv": 1.0, "dwconv": 2.0, "memory": 0.3, "reorder": 10.0 * 16 * 14 * 14 / 1e6,
                                   "intercept": 0.5})
    assert sum(parts.values()) == pytest.approx(table.predict(sigs))


def test_table_without_signature_clock_reads_as_wall_time_and_kernel_round_trips(tmp_path):
    csv_path, json_path = LatencyTable(meta(signature_clock="kernel"), [entry(dw(16), 1.0)]).write(tmp_path / "t")
    assert LatencyTable.read(csv_path).meta.signature_clock == "kernel"
    raw = json.loads(json_path.read_text())
    del raw["signature_clock"]  # a table written before the key existed timed session.run
    json_path.write_text(json.dumps(raw))
    assert LatencyTable.read(csv_path).meta.signature_clock == "wall"
    raw["signature_clock"] = "cycles"
    json_path.write_text(json.dumps(raw))
    with pytest.raises(ConfigError, match="signature_clock.*'cycles'.*build-lut"):
        LatencyTable.read(csv_path)


def test_rebuild_does_not_reuse_entries_timed_on_another_clock_another_device_or_in_fewer_passes(tmp_path):
    from netadapt.latency.build_lut import BuildOptions, _backend_version, _reusable
    from netadapt.latency.fingerprint import device_fingerprint

    cfg = tiny_config()
    here = device_fingerprint("onnxruntime", "cpu", 2)
    table_meta = meta(backend_version=_backend_version("onnxruntime"), signature_clock="wall",
                      fingerprint=here.to_json(), align=BuildOptions().resolved().align,
                      measurement={"passes": BuildOptions().passes})
    LatencyTable(table_meta, [entry(dw(16), 1.0)]).write(tmp_path / "t.csv")
    assert _reusable(tmp_path / "t.csv", BuildOptions(signature_clock="wall"), tuple(cfg.input_size))
    assert _reusable(tmp_path / "t.csv", BuildOptions(signature_clock="kernel"), tuple(cfg.input_size)) == {}
    one_pass = dataclasses.replace(table_meta, measurement={})  # a table built before passes: one pass each
    LatencyTable(one_pass, [entry(dw(16), 1.0)]).write(tmp_path / "t.csv")
    assert _reusable(tmp_path / "t.csv", BuildOptions(signature_clock="wall"), tuple(cfg.input_size)) == {}
    other = dataclasses.replace(here, cpu_model="another CPU").to_json()  # measured on another machine
    LatencyTable(dataclasses.replace(table_meta, fingerprint=other), [entry(dw(16), 1.0)]).write(tmp_path / "t.csv")
    assert _reusable(tmp_path / "t.csv", BuildOptions(signature_clock="wall"), tuple(cfg.input_size)) == {}


def _profile(runs):
    """Profiler events of runs given as [(op, duration_us), ...], 1000 us apart, in ORT's JSON layout."""
    events, ts = [], 0
    for nodes in runs:
        start = ts
        for op, dur in nodes:
            events.append({"cat": "Node", "name": f"{op}_kernel_time", "ts": ts, "dur": dur,
                           "args": {"op_name": op}})
            ts += dur
        events.append({"cat": "Session", "name": "model_run", "ts": start, "dur": ts - start})
        ts = start + 1000
    return events


def test_kernel_samples_sum_each_runs_kernels_without_layout_reorders():
    from netadapt.latency.runtimes.ort_timer import kernel_samples

    events = _profile([[("ReorderInput", 50), ("Conv", 300), ("ReorderOutput", 40)], [("Conv", 200)],
                       [("Resize", 30), ("Add", 20)]])
    assert kernel_samples(events) == pytest.approx([0.3, 0.2, 0.05])


def test_kernel_clock_reports_only_the_timed_calls():
    from netadapt.latency.runtimes.onnx import signature_onnx, time_onnx_models

    timings = time_onnx_models([signature_onnx(pw(16, 16)), signature_onnx(dw(16))], threads=1, warmup=2,
                               repeats=6, rounds=2, clock="kernel")
    assert [t.repeats for t in timings] == [6, 6]
    assert all(0 < t.p10_ms <= t.median_ms <= t.p90_ms for t in timings)
    with pytest.raises(ValueError, match="clock"):
        time_onnx_models([signature_onnx(dw(16))], threads=1, repeats=1, rounds=1, clock="cpu")


def test_paired_reduction_cancels_drift_between_rounds():
    from netadapt.latency.fidelity import paired_reduction

    parent = [[10.0, 10.2], [15.0, 15.2], [12.0, 12.2]]  # the machine slows down in round 2
    kid = [[9.0, 9.2], [14.0, 14.2], [11.0, 11.2]]
    assert paired_reduction(parent, kid) == pytest.approx(1.0)


def test_reduction_noise_floor_scales_null_noise_by_each_measured_reduction():
    from netadapt.latency.fidelity import FidelityResult, reduction_noise_floor

    result = FidelityResult(widths=[(8,)] * 2, measured=[10.0, 20.0], predicted={"lut": [10.0, 20.0]},
                            neighbour_parent=[0, 1], neighbour_measured=[9.0, 19.9],
                            neighbour_predicted={"lut": [9.0, 19.0]}, neighbour_reduction=[0.5, 0.05],
                            reference_null_reductions=[0.01, -0.03])
    floor = reduction_noise_floor(result)
    # mean |null| = 2% of the network; only the first neighbour (0.5 ms of 10 ms) is resolved: 0.2 / 0.5
    assert floor["null_reduction_mean_abs"] == pytest.approx(0.02)
    assert floor["reduction_mape_floor"] == pytest.approx(0.4)
    assert result.metrics("lut")["reduction_mape"] == pytest.approx(1.0)  # predicted 1.0 ms against paired 0.5


@pytest.mark.slow  # times a fidelity run end to end: 10-18 s
def test_fidelity_json_round_trip_and_rescore_with_another_table():
    from netadapt.latency.fidelity import FidelityResult, rescore, result_from_json, result_to_json

    cfg = tiny_config()
    template = model_template(cfg)
    shapes = [tuple(reference_widths(cfg))] * 2
    table = LatencyTable(meta(), [entry(s, 1.0) for s in template.signatures_for(shapes[0])])
    zeros = {p: [0.0, 0.0] for p in ("lut", "naive_sum", "conv_only")}
    result = FidelityResult(widths=shapes, measured=[5.0, 5.0], predicted=zeros, neighbour_parent=[0],
                            neighbour_measured=[4.0], neighbour_predicted={p: [0.0] for p in zeros},
                            neighbour_widths=shapes[:1])
    back = result_from_json(json.loads(json.dumps(result_to_json(result))))
    assert back == result
    from netadapt.latency.fidelity import format_fidelity
    from netadapt.latency.fingerprint import device_fingerprint

    here = device_fingerprint("onnxruntime", "cpu", 2)
    timed = dataclasses.replace(result, device=here.to_json())
    assert result_from_json(json.loads(json.dumps(result_to_json(timed)))).device["key"] == here.key
    assert format_fidelity(timed).splitlines()[0] == f"timed on {here.describe()}"
    scored = rescore(back, cfg, table)
    assert scored.measured == result.measured
    assert scored.predicted["naive_sum"] == [float(len(template.signatures_for(shapes[0])))] * 2


def test_fit_calibration_keeps_the_form_with_the_lower_leave_one_out_error():
    import numpy as np

    from netadapt.latency.build_lut import _loo_mape

    add = LayerSignature("add", 16, 16, height=14, width=14)
    table = LatencyTable(meta(), [entry(pw(16, 16), 1.0), entry(dw(16), 1.0), entry(add, 1.0)])
    for seed in range(6):
        rng = np.random.default_rng(seed)
        counts = rng.integers(1, 6, size=(10, 3)).astype(float)
        noise = 1.0 + 0.3 * rng.standard_normal(10)  # latency depends on the total only, measured noisily
        y = (0.5 + counts.sum(axis=1)) * noise
        networks = [([pw(16, 16)] * int(a) + [dw(16)] * int(b) + [add] * int(c), ms)
                    for (a, b, c), ms in zip(counts, y)]
        calibration = fit_calibration(table, networks)
        ones = np.ones(10)
        per_kind = _loo_mape(np.column_stack([counts, ones]), y)
        single = _loo_mape(np.column_stack([counts.sum(axis=1), ones]), y)
        coef, *_ = np.linalg.lstsq(np.column_stack([counts, ones]), y, rcond=None)
        kept_per_kind = per_kind <= single and min(coef[:3]) > 0
        assert calibration.scale["conv"] == pytest.approx(coef[0] if kept_per_kind else calibration.scale["dwconv"])
        assert (calibration.scale["conv"] != calibration.scale["dwconv"]) == kept_per_kind


def test_reorder_load_counts_the_padded_input_of_convs_narrower_than_a_block():
    from netadapt.latency.table import reorder_load

    narrow = pw(8, 16)  # 8 input channels: read through a reorder, padded to one block of 16
    assert reorder_load([narrow], 16) == pytest.approx(16 * 14 * 14 / 1e6)
    assert reorder_load([pw(16, 16), pw(24, 16), dw(8)], 16) == 0.0  # a full block, more than one, depthwise
    assert reorder_load([narrow, narrow], 8) == 0.0  # with 8-channel blocks nothing is narrower


def test_fit_calibration_recovers_the_reorder_term_and_the_table_applies_it():
    import numpy as np

    narrow = pw(8, 16)
    table = LatencyTable(meta(), [entry(pw(16, 16), 1.0), entry(dw(16), 1.0), entry(narrow, 1.0)])
    load = 16 * 14 * 14 / 1e6
    rng = np.random.default_rng(0)
    networks = []
    for _ in range(12):
        a, b, c = rng.integers(0, 5, size=3)
        sigs = [pw(16, 16)] * a + [dw(16)] * b + [narrow] * c
        networks.append((sigs, 0.3 + 0.6 * (a + c) + 1.5 * b + 50.0 * load * c))
    calibration = fit_calibration(table, networks)
    assert calibration.reorder_ms == pytest.approx(50.0)
    assert calibration.scale["conv"] == pytest.approx(0.6) and calibration.scale["dwconv"] == pytest.approx(1.5)
    calibrated = table.with_calibration(calibration)
    assert calibrated.predict([narrow, narrow, dw(16)]) == pytest.approx(0.3 + 1.2 + 1.5 + 100.0 * load)
    # without narrow convs the term is absent from the fit: it cannot be told from the intercept
    plain = [[pw(16, 16)] * a + [dw(16)] * b for a, b in rng.integers(0, 5, size=(10, 2))]  # enough for every form
    assert fit_calibration(table, [(s, 0.3 + 0.6 * len(s)) for s in plain]).reorder_ms == 0.0


def test_a_non_numeric_reorder_term_is_refused_naming_the_key(tmp_path):
    csv_path, json_path = LatencyTable(meta(), [entry(dw(16), 1.0)]).write(tmp_path / "t.csv")
    raw = json.loads(json_path.read_text())
    raw["calibration"]["reorder_ms"] = "fast"
    json_path.write_text(json.dumps(raw))
    with pytest.raises(ConfigError, match=r"calibration\.reorder_ms: expected a number, found 'fast'"):
        LatencyTable.read(csv_path)


def test_whole_networks_are_timed_in_steady_blocks(monkeypatch):
    from netadapt.latency import build_lut
    from netadapt.latency.build_lut import NETWORK_BLOCK_WARMUP, BuildOptions, network_samples

    asked = {}

    class Runtime:
        def network_samples(self, models, input_size, threads, device, warmup, repeats, rounds):
            asked.update(models=len(models), repeats=repeats, rounds=rounds)
            per = repeats // rounds  # call k of a block took k ms: the first calls are the slow ones
            return [[[float(k) for k in range(per)] for _ in range(rounds)] for _ in models]

    monkeypatch.setattr(build_lut, "get_runtime", lambda name: Runtime())
    cfg = tiny_config()
    samples = network_samples(cfg, [tuple(TINY_WIDTHS)] * 2, BuildOptions(), rounds=3, calls_per_round=5)
    assert asked == {"models": 2, "repeats": 3 * (5 + NETWORK_BLOCK_WARMUP), "rounds": 3}
    assert samples[0] == [[float(k) for k in range(NETWORK_BLOCK_WARMUP, NETWORK_BLOCK_WARMUP + 5)]] * 3


def test_a_signature_slowed_in_one_pass_keeps_the_time_of_its_quiet_pass(monkeypatch):
    from netadapt.latency import build_lut
    from netadapt.latency.build_lut import BuildOptions, _timing_entries
    from netadapt.latency.runtimes.ort_timer import Timing

    sigs = [dw(c) for c in (16, 24, 32, 40)]
    asked: list[tuple[list[int], int]] = []

    class Runtime:  # the first and last passes run in slow spells of the host: every call twice as long
        clocks = ("wall", "kernel")

        def time_signatures(self, part, threads, device, warmup, repeats, rounds, clock):
            asked.append(([s.in_channels for s in part], repeats))
            slow = 1.0 if len(asked) in (3, 4) else 2.0  # only the second pass (chunks 3 and 4) is quiet
            return [Timing(slow * s.in_channels / 100, 0.0, 9.0, repeats) for s in part]

    monkeypatch.setattr(build_lut, "get_runtime", lambda name: Runtime())
    entries = _timing_entries(sigs, BuildOptions(repeats=60, passes=3), chunk=2)
    assert [e.median_ms for e in entries] == pytest.approx([0.16, 0.24, 0.32, 0.40])
    assert [e.repeats for e in entries] == [60] * 4
    assert len(asked) == 6 and {r for _, r in asked} == {20}  # 3 passes of 2 chunks, 60 calls split between them
    assert asked[0][0] + asked[1][0] == [16, 24, 32, 40]  # the first pass in order, every pass all of them
    assert all(sorted(asked[2 * p][0] + asked[2 * p + 1][0]) == [16, 24, 32, 40] for p in (1, 2))


def test_a_tables_calls_per_signature_are_resource_table_repeats_where_set_else_resource_repeats():
    from netadapt.latency.build_lut import BuildOptions

    plain = config_from_dict({"resource": {"repeats": 200}})
    assert BuildOptions.from_config(plain).repeats == 200
    own = config_from_dict({"resource": {"repeats": 200, "table_repeats": 60}})
    assert own.resource.repeats == 200  # the end-to-end timing keeps its calls
    assert BuildOptions.from_config(own).repeats == 60
    with pytest.raises(ConfigError, match="table_repeats"):
        config_from_dict({"resource": {"table_repeats": 0}})
