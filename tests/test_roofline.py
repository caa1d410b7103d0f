"""The TX2 estimate: the analytical model reproduces its two calibration rows and only those are fitted."""

import json

import pytest

from netadapt.latency.roofline import (
    CALIBRATION_ROWS,
    PAPER_TX2_TVM_MS,
    TX2_CPU,
    TX2_GPU,
    calibrate,
    network_signatures,
    tx2_report,
)


@pytest.fixture(scope="module")
def report():
    return tx2_report()


@pytest.mark.parametrize("unit", ["gpu", "cpu"])
def test_calibration_rows_are_reproduced(report, unit):
    for row in CALIBRATION_ROWS:
        entry = report[unit]["rows"][row]
        assert entry["calibration"] is True
        assert entry["predicted_ms"] == pytest.approx(PAPER_TX2_TVM_MS[row][unit], rel=1e-6)


@pytest.mark.parametrize("unit", ["gpu", "cpu"])
def test_skip_add_and_pruned_rows_are_predictions_not_fits(report, unit):
    for row in ("depthwise_skip_add", "pruned"):
        entry = report[unit]["rows"][row]
        assert entry["calibration"] is False
        assert entry["error"] == pytest.approx(entry["predicted_ms"] / entry["paper_ms"] - 1, abs=1e-3)


def test_calibration_solves_efficiencies_between_zero_and_one():
    for base, unit in ((TX2_GPU, "gpu"), (TX2_CPU, "cpu")):
        model = calibrate(base, {r: PAPER_TX2_TVM_MS[r][unit] for r in CALIBRATION_ROWS})
        assert 0 < model.depthwise_efficiency < model.dense_efficiency <= 1


def test_pruned_model_is_predicted_faster_than_unpruned(report):
    for unit in ("gpu", "cpu"):
        rows = report[unit]["rows"]
        assert rows["pruned"]["predicted_ms"] < rows["depthwise_skip_add"]["predicted_ms"]


def test_standard_decoder_traces_dense_5x5_convs():
    sigs = network_signatures("standard_decoder")
    assert any(s.op == "conv" and s.kernel == 5 and s.groups == 1 for s in sigs)


@pytest.mark.parametrize("unit", ["gpu", "cpu"])
def test_shipped_tx2_tables_are_labelled_estimates(repo_root, unit):
    with open(f"{repo_root}/latency_tables/tx2-{unit}-estimated.json") as fh:
        meta = json.load(fh)
    assert meta["method"] == "estimated"
    assert "ESTIMATE" in meta["how"]
    assert meta["device"] == f"tx2-{unit}"
