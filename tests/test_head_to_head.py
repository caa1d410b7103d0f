"""The head-to-head: its baselines (global L2, a knob brought to a target) on a hand-checked toy, and its verdict,
the baseline curves read at a network's measured latency, by hand-checked rows."""
import importlib.util
from pathlib import Path

import pytest
import torch
from torch import nn

from netadapt.pruning.baselines import global_l2_pruned, global_l2_widths, largest_fitting
from netadapt.pruning.groups import channel_groups

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_head_to_head.py"


@pytest.fixture(scope="module")
def bench():
    """The benchmark script as a module, loaded from its file (nothing added to sys.path)."""
    spec = importlib.util.spec_from_file_location("bench_head_to_head", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Chain(nn.Module):
    """1 -> 4 -> 2 -> 1 channels, 1x1 convs: two groups, `a` (4 channels) and `b` (2)."""

    def __init__(self):
        super().__init__()
        self.a = nn.Conv2d(1, 4, 1, bias=False)
        self.b = nn.Conv2d(4, 2, 1, bias=False)
        self.head = nn.Conv2d(2, 1, 1, bias=False)
        with torch.no_grad():
            self.a.weight.copy_(torch.tensor([1.0, 1.0, 1.0, 5.0]).view(4, 1, 1, 1))  # group a's norms 1 1 1 5
            self.b.weight.zero_()  # so group a's norms are a's rows alone, and group b's are head's columns
            self.head.weight.copy_(torch.tensor([3.0, 2.0]).view(1, 2, 1, 1))  # group b's norms 3 2

    def forward(self, x):
        return self.head(torch.relu(self.b(torch.relu(self.a(x)))))


EXAMPLE = torch.zeros(1, 1, 4, 4)


def test_global_l2_ranks_channels_against_their_own_groups_mean():
    # Divided by their group's mean: a 0.5 0.5 0.5 2.5, b 1.2 0.8. Keeping 3 of 6: a's 2.5, then both of b's, though
    # three of a's channels are smaller in absolute norm than b's.
    assert global_l2_widths(Chain(), EXAMPLE, 0.5, granularity=1, min_channels=1) == {"a": 1, "b": 2}
    assert global_l2_widths(Chain(), EXAMPLE, 5 / 6, granularity=1, min_channels=1) == {"a": 3, "b": 2}


def test_global_l2_keeps_every_group_at_its_floor_and_on_the_grid():
    # One channel kept in all (a's 2.5): b would have none, and is held at min_channels.
    assert global_l2_widths(Chain(), EXAMPLE, 0.01, granularity=1, min_channels=1) == {"a": 1, "b": 1}
    # 4 of 6 kept (a 2, b 2); on a grid of 2 with a floor of 2 both stay at 2.
    assert global_l2_widths(Chain(), EXAMPLE, 4 / 6, granularity=2, min_channels=2) == {"a": 2, "b": 2}
    pruned = global_l2_pruned(Chain(), EXAMPLE, 0.5, granularity=1, min_channels=1)
    assert {g.name: g.width for g in channel_groups(pruned, EXAMPLE)} == {"a": 1, "b": 2}
    assert pruned.a.weight.flatten().tolist() == [5.0]  # the largest channel is the one kept


def test_largest_fitting_finds_the_largest_knob_within_the_target_or_falls_back_to_the_low_end():
    knob, built = largest_fitting(lambda k: ("net", k), lambda net: net[1] ** 2, 0.25, 0.0, 1.0)
    assert built == ("net", knob) and 0.5 - 1 / 2**12 <= knob <= 0.5
    assert largest_fitting(lambda k: k, lambda k: k, -1.0, 0.05, 1.0) == (0.05, 0.05)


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
