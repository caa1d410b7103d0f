"""The head-to-head's verdict: the baseline curves read at a network's measured latency, by hand-checked rows."""
import os

import pytest

BENCHMARKS = os.path.join(os.path.dirname(__file__), "..", "benchmarks")


@pytest.fixture
def bench(monkeypatch):
    monkeypatch.syspath_prepend(BENCHMARKS)
    import bench_head_to_head

    return bench_head_to_head


def row(name, family, ms, delta1, sd=0.0):
    return {"name": name, "family": family, "latency_ms": ms, "test_delta1": delta1, "test_delta1_sd": sd}


ROWS = [
    row("reference", "reference", 14.0, 0.88),
    row("uniform x0.578 (at NetAdapt's latency)", "uniform", 6.0, 0.86, 0.001),
    row("uniform x0.70", "uniform", 8.0, 0.87),
    row("global L2 keep 57% (at NetAdapt's latency)", "global_l2", 6.5, 0.85, 0.002),
    row("global L2 keep 70%", "global_l2", 9.0, 0.875),
    row("NetAdapt final", "netadapt", 7.0, 0.855, 0.001),
    row("NetAdapt iter 19", "netadapt", 8.5, 0.872),
    row("published pruned shape", "published", 10.0, 0.86),
]


def test_curve_at_is_linear_between_the_nearest_points_and_none_outside(bench):
    assert bench.curve_at(ROWS, "uniform", 7.0, "delta1") == pytest.approx(0.865)
    assert bench.curve_at(ROWS, "global_l2", 7.0, "delta1") == pytest.approx(0.855)
    assert bench.curve_at(ROWS, "uniform", 8.5, "delta1") is None


def test_verdict_reads_the_curves_at_the_final_and_at_every_other_searched_network(bench):
    result = bench.verdict(ROWS, "delta1")
    assert result["margin"] == pytest.approx(0.855 - 0.86)  # the best baseline at NetAdapt's latency: uniform's
    assert result["curve_margin"] == pytest.approx(0.855 - 0.865)
    assert result["checks"] == {"speedup >= 2.0": True, "lost <= 0.01": False, "margin >= 0.01": False,
                                "margin > 2 x spread": False}
    others = result["others_against_curves"]
    assert list(others) == ["NetAdapt iter 19", "published pruned shape"]
    iter19 = others["NetAdapt iter 19"]
    assert iter19["curves"]["uniform"] is None  # beyond the uniform curve's widest point
    assert iter19["curves"]["global_l2"] == pytest.approx(0.87)
    assert iter19["margin"] == pytest.approx(0.002)
    assert others["published pruned shape"] == {"latency_ms": 10.0, "curves": {"uniform": None, "global_l2": None},
                                                "margin": None}
    assert "NetAdapt iter 19 at 8.50 ms: global_l2 0.8700: margin +0.0020 over the best" in result["lines"]
    assert "published pruned shape at 10.00 ms: outside both curves" in result["lines"]


def test_the_published_shape_is_reused_by_its_recorded_widths(bench):
    import torch

    published = bench.Candidate("published pruned shape", "published", None, 1, torch.nn.Identity())
    recorded = {"name": "published pruned shape", "family": "published", "knob": None,
                "widths": {"encoder.0": 16, "decoder.5": 16}}
    assert bench._same_network(published, [16, 16], recorded, None, None, None)
    assert not bench._same_network(published, [16, 24], recorded, None, None, None)
    assert not bench._same_network(published, [16, 16], {**recorded, "family": "netadapt"}, None, None, None)
