"""Which network to ship: the uniform network matched to the final's measured latency, and the verdict's words."""

import pytest
from torch import nn

from netadapt.pruning.ship import EQUAL_LATENCY, FineTuneSteps, UniformCounterpart, measured_match, ship_verdict


def _net(scale: float) -> nn.Module:
    model = nn.Identity()
    model.scale = scale
    return model


def test_measured_match_moves_a_table_matched_factor_to_the_final_networks_measured_latency():
    # This machine runs the uniform networks faster than the table said: the final's latency is reached at x0.70.
    timed = []

    def ratio(model):
        timed.append(model.scale)
        return (model.scale / 0.70) ** 2.2

    start = UniformCounterpart(0.60, 8.75, _net(0.60))
    match = measured_match(_net, ratio, start)
    assert abs(match.resource - 1) <= EQUAL_LATENCY
    assert match.scale == pytest.approx(0.70, abs=0.01)
    assert match.model.scale == pytest.approx(match.scale, abs=1e-4)
    assert timed[0] == 0.60 and len(timed) <= 3


def test_measured_match_keeps_the_nearest_network_when_the_grid_cannot_reach_the_target():
    # Widths on a grid: every factor in [0.6, 0.8) builds the same network, 10% faster than the final one.
    def ratio(model):
        return 0.9 if model.scale < 0.8 else 1.2

    match = measured_match(_net, ratio, UniformCounterpart(0.65, 8.0, _net(0.65)), probes=6)
    assert match.resource == 0.9 and match.scale < 0.8


def test_the_verdict_says_when_the_two_networks_were_not_at_equal_measured_latency():
    verdict = ship_verdict("delta1", True, {"test": 0.7841, "latency_ms": 12.24},
                           {"test": 0.7649, "latency_ms": 10.68, "scale": 0.6874}, FineTuneSteps(95, 200))
    assert verdict["better"] == "netadapt" and not verdict["equal_latency"]
    assert verdict["by"] == pytest.approx(0.0192)
    assert verdict["sentence"] == (
        "ship NetAdapt's network: test delta1 0.7841 (NetAdapt, 12.24 ms) against 0.7649 (uniform x0.6874, 10.68 ms) "
        "after the same 295 fine-tune steps (95 short-term along NetAdapt's path and 200 long-term; 295 long-term for "
        "uniform), 0.0192 in NetAdapt's favour but NetAdapt's network measured 15% slower, so this is not an "
        "equal-latency comparison")
    assert verdict["steps"] == {"netadapt_path": 95, "netadapt_long_term": 200, "uniform": 295}


def test_the_verdict_at_equal_latency_names_the_uniform_network_when_it_wins():
    verdict = ship_verdict("rmse", False, {"test": 0.60, "latency_ms": 10.0},
                           {"test": 0.55, "latency_ms": 10.2, "scale": 0.7}, FineTuneSteps(0, 50))
    assert verdict["better"] == "uniform" and verdict["equal_latency"]
    assert verdict["sentence"].startswith("ship uniform x0.7's network")
    assert verdict["sentence"].endswith("0.0500 in uniform x0.7's favour at equal measured latency (within 3%)")


def test_the_final_networks_steps_are_its_kept_iterations_short_term_or_refining_steps_and_its_long_term_ones():
    from netadapt.runs.config import config_from_dict

    def na(**settings):
        return config_from_dict({"netadapt": {"short_term": {"steps": 5}, "long_term": {"steps": 200},
                                              **settings}}).netadapt

    assert FineTuneSteps.of(na(), 19) == FineTuneSteps(95, 200)
    assert FineTuneSteps.of(na(), 19).total == 295
    assert FineTuneSteps.of(na(), 0).total == 200
    assert FineTuneSteps.of(na(refine={"top": 2, "steps": 40}), 3) == FineTuneSteps(120, 200)  # refined from the parent
