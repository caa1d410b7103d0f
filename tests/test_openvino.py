"""OpenVINO as a runtime (resource.backend: openvino): timing, the paired block timer, a table built under it,
and a clean refusal where the extra is not installed."""

import pytest
from torch import nn

from netadapt.errors import ConfigError
from netadapt.latency.signatures import LayerSignature
from netadapt.plugins.runtimes import get_runtime, list_runtimes
from netadapt.runs.config import config_from_dict

TINY_WIDTHS = [8, 16, 16, 24, 16, 16, 16, 16, 16, 16, 16, 16, 32, 32, 16, 16, 24, 16, 8]
HINT = ("resource.backend: openvino: the openvino package is not installed; "
        "pip install 'netadapt[openvino]' (or openvino)")


def tiny_config(**resource):
    return config_from_dict({"name": "tiny", "input_size": [64, 64], "resource": resource,
                             "model": {"name": "fastdepth", "widths": TINY_WIDTHS}})


def test_the_three_runtimes_are_registered():
    assert {"onnxruntime", "openvino", "torch"} <= set(list_runtimes())


def test_a_missing_openvino_is_refused_with_the_install_line(monkeypatch):
    from netadapt.latency.runtimes import openvino as ov_runtime
    from netadapt.plugins.oracles import create_oracle

    monkeypatch.setattr(ov_runtime, "openvino_missing", lambda: ov_runtime.INSTALL_HINT)
    with pytest.raises(ConfigError) as err:
        get_runtime("openvino")
    assert str(err.value) == HINT
    with pytest.raises(ConfigError) as err:
        create_oracle(tiny_config(oracle="latency", backend="openvino"))
    assert str(err.value) == HINT


def test_an_unknown_backend_is_refused_naming_the_choices():
    with pytest.raises(ConfigError, match="resource.backend.*tensorrt"):
        tiny_config(oracle="latency", backend="tensorrt")


def test_openvino_refuses_a_cuda_device():
    pytest.importorskip("openvino")
    from netadapt.latency.runtimes.onnx import signature_onnx
    from netadapt.latency.runtimes.openvino import time_openvino_models

    sig = LayerSignature("conv", 16, 16, 1, 1, 1, 14, 14, 1, "bn+relu")
    with pytest.raises(ConfigError, match="resource.device: cuda: the openvino backend times this machine's CPU"):
        time_openvino_models([signature_onnx(sig)], threads=1, device="cuda", repeats=1, rounds=1)


def test_openvino_times_networks_and_signatures_on_both_clocks():
    pytest.importorskip("openvino")
    runtime = get_runtime("openvino")
    assert runtime.version().split(" ")[0][:4].isdigit() and runtime.version().endswith(")")
    small, large = nn.Conv2d(3, 8, 3, padding=1), nn.Sequential(nn.Conv2d(3, 64, 3, padding=1),
                                                                 nn.Conv2d(64, 64, 3, padding=1))
    timings = runtime.time_networks([small, large], (64, 64), 1, "cpu", 2, 12, 3)
    assert [t.repeats for t in timings] == [12, 12]
    assert all(0 < t.p10_ms <= t.median_ms <= t.p90_ms for t in timings)
    assert timings[1].median_ms > timings[0].median_ms
    samples = runtime.network_samples([small], (64, 64), 1, "cpu", 1, 6, 3)
    assert [len(block) for block in samples[0]] == [2, 2, 2]
    sigs = [LayerSignature("conv", 32, 32, 1, 1, 1, 28, 28, 1, "bn+relu"),
            LayerSignature("conv", 32, 32, 3, 1, 32, 28, 28, 1, "bn+relu6")]
    for clock in ("wall", "kernel"):
        sig_timings = runtime.time_signatures(sigs, 1, "cpu", 2, 6, 2, clock)
        assert [t.repeats for t in sig_timings] == [6, 6]
        assert all(t.median_ms > 0 for t in sig_timings)


def test_the_measured_oracle_and_its_block_timer_run_under_openvino():
    pytest.importorskip("openvino")
    from netadapt.plugins.oracles import create_oracle

    cfg = tiny_config(oracle="latency", backend="openvino", threads=1, warmup=2, repeats=6)
    oracle = create_oracle(cfg)
    model = nn.Sequential(nn.Conv2d(3, 16, 3, padding=1), nn.ReLU()).eval()
    assert oracle.resource(model) > 0
    block = oracle.block_timer(model)
    assert block(3) > 0
    assert "openvino" in oracle.target


@pytest.mark.slow  # builds a whole table under OpenVINO: 10-18 s
def test_a_table_built_under_openvino_records_the_runtime_and_prices_the_model(tmp_path):
    pytest.importorskip("openvino")
    from netadapt import create_model
    from netadapt.latency.build_lut import BuildOptions, build_table
    from netadapt.oracles.lut import LutOracle

    cfg = tiny_config(oracle="lut", backend="openvino", threads=1)
    opts = BuildOptions(backend="openvino", threads=1, grid_points=2, warmup=1, repeats=3, rounds=1,
                        calibration_networks=3, calibration_rounds=2)
    table, report = build_table(cfg, opts, tmp_path / "tiny-ov.csv")
    assert table.meta.backend == "openvino" and table.meta.signature_clock == "kernel"
    assert table.meta.backend_version == get_runtime("openvino").version()
    assert report.measured == report.signatures > 0
    oracle = LutOracle(table, (64, 64))
    assert oracle.resource(create_model(cfg).eval()) > 0
    assert oracle.target.startswith("cpu: openvino")
