"""The budget check: a budget the floors or the schedule cannot reach is refused before the first iteration, with a
message that names the keys to change; one max_iterations may not reach is noted."""

import dataclasses

import pytest
import torch
from toys import TinyEncoderDecoder

from netadapt.errors import ConfigError
from netadapt.oracles.macs import MacsOracle
from netadapt.pruning.budget_check import check_budget
from netadapt.pruning.floors import WidthFloors
from netadapt.runs.config import NetAdaptConfig

EXAMPLE = torch.randn(1, 3, 16, 16)


def _check(budget, oracle=None, **settings):
    """check_budget of the toy network on MACs; the budget and what it logged."""
    na = NetAdaptConfig(**{"granularity": 4, "min_channels": 4, "initial_reduction": 0.1, "decay": 1.0,
                           "max_iterations": 10, **settings})
    model = TinyEncoderDecoder()
    oracle = oracle or MacsOracle((16, 16))
    log = []
    initial = oracle.resource(model)
    resolved = check_budget(oracle, model, initial, budget, na, WidthFloors.of(na, model, EXAMPLE), EXAMPLE,
                            log.append)
    return resolved / initial, log


def test_a_reachable_budget_is_resolved_against_the_initial_resource_without_a_note():
    assert _check(0.5) == (pytest.approx(0.5), [])


def test_a_budget_the_schedule_cannot_reach_however_many_iterations_run_is_refused():
    with pytest.raises(ConfigError) as err:
        _check(0.5, initial_reduction=0.02, decay=0.9)
    assert str(err.value) == (
        "resource.budget: not reachable with this schedule: initial_reduction=0.02 and decay=0.9 remove at most "
        "20.0% of the initial resource however many iterations run, and the budget needs 50.0%; raise "
        "netadapt.initial_reduction or netadapt.decay")


def test_a_budget_max_iterations_may_not_reach_is_kept_with_a_note():
    share, log = _check(0.5, max_iterations=3)
    assert share == pytest.approx(0.5)
    assert log == ["note: 3 iterations remove at most 30.0%; the run may stop at netadapt.max_iterations before "
                   "the budget"]


def test_a_budget_below_the_smallest_network_names_the_excluded_layers_and_the_floor_keys():
    with pytest.raises(ConfigError, match=r"^resource.budget: not reachable: the smallest network \(every group at "
                                          r"4 channels, but those netadapt.exclude names\) costs .* MACs, above the "
                                          r"budget .*; raise the budget or lower netadapt.min_channels$"):
        _check(0.05, exclude=("enc2.*",))


@dataclasses.dataclass(frozen=True)
class FixedBudget(MacsOracle):
    """An oracle that sets its own budget (as resource.targets does), in its unit."""

    fixed_budget: float = 0.0


def test_an_oracle_s_own_budget_replaces_resource_budget():
    oracle = FixedBudget((16, 16), fixed_budget=MacsOracle((16, 16)).resource(TinyEncoderDecoder()) * 0.6)
    # "5 ms" would be refused against a MAC oracle: the oracle's budget is used, the config's is not read
    assert _check("5 ms", oracle=oracle) == (pytest.approx(0.6), [])
