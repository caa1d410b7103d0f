"""resource.targets: several budgets in one run, each target reported; refusals of bad target lists."""

import json

import pandas as pd
import pytest
import torch
from toys import TinyEncoderDecoder, ToyTask

from netadapt.errors import ConfigError
from netadapt.oracles import create_oracle
from netadapt.pruning.engine import NetAdapt
from netadapt.runs.config import config_from_dict
from netadapt.runs.targets import Target, TargetSet

EXAMPLE = torch.randn(1, 3, 16, 16)


def _config(targets, **netadapt):
    settings = {"granularity": 4, "min_channels": 4, "initial_reduction": 0.1, "decay": 1.0, "max_iterations": 8,
                "short_term": {"steps": 1, "batch_size": 8, "lr": 0.01}, "long_term": {"steps": 1, "batch_size": 8}}
    settings.update(netadapt)
    return config_from_dict({"input_size": [32, 32], "device": "cpu", "pretrain": {"steps": 0},
                             "resource": {"targets": targets}, "netadapt": settings})


@pytest.mark.parametrize("targets, message", [
    ([{"name": "a", "oracle": "macs", "budget": 0.5}, {"name": "a", "oracle": "params", "budget": 0.5}],
     "resource.targets[1].name: 'a' is used twice; give each target its own name"),
    ([{"name": "a", "oracle": "flops", "budget": 0.5}],
     "resource.targets[0].oracle: unknown oracle 'flops' (registered: "),
    ([{"name": "tx2", "oracle": "lut", "budget": 0.5}],
     "resource.targets[0].table: target 'tx2' uses the lut oracle and needs its table"),
    ([{"name": "a", "oracle": "macs", "budget": 2}],
     "resource.targets[0].budget: 2.0 is not a fraction in (0, 1]"),
    ([{"name": "a b", "oracle": "macs", "budget": 0.5}],
     "resource.targets[0].name: 'a b' must be a word"),
])
def test_bad_target_lists_are_refused_in_one_line(targets, message):
    with pytest.raises(ConfigError) as err:
        _config(targets)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_an_unreachable_target_budget_names_the_target():
    cfg = _config([{"name": "macs", "oracle": "macs", "budget": 0.9},
                   {"name": "weights", "oracle": "params", "budget": "10 weights"}])
    engine = NetAdapt(TinyEncoderDecoder(), ToyTask(), create_oracle(cfg), cfg, progress=False,
                      example_inputs=EXAMPLE)
    with pytest.raises(ConfigError, match=r"^resource.targets: not reachable: the smallest network costs .* on "
                                          r"weights, above its budget 10; raise those budgets"):
        engine.run("/tmp/netadapt-unreachable-targets", force=True)


def test_a_run_meets_every_target_and_reports_each(tmp_path):
    cfg = _config([{"name": "macs", "oracle": "macs", "budget": 0.7},
                   {"name": "weights", "oracle": "params", "budget": 0.5}])
    torch.manual_seed(0)
    result = NetAdapt(TinyEncoderDecoder(), ToyTask(), create_oracle(cfg), cfg, progress=False,
                      example_inputs=EXAMPLE).run(tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["budget_met"] is True and summary["unit"] == "x budget" and summary["budget"] == 1.0
    assert [t["name"] for t in summary["targets"]] == ["macs", "weights"]
    assert all(t["met"] and t["after"] <= t["budget"] for t in summary["targets"])
    history = result.history
    assert {"resource_macs", "resource_weights"} <= set(history.columns)
    # The engine's resource is the worst target's share of its budget; the run stopped when it reached 1.
    last = history.iloc[-1]
    budgets = {t["name"]: t["budget"] for t in summary["targets"]}
    assert last["resource"] == pytest.approx(max(last["resource_macs"] / budgets["macs"],
                                                 last["resource_weights"] / budgets["weights"]))
    assert (history["resource"].iloc[:-1] > 1.0).all() and last["resource"] <= 1.0
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    assert proposals["resource_macs"].notna().all() and proposals["resource_weights"].notna().all()


class Perverse:
    """A toy target on which cutting enc2 makes the network dearer (as a runtime's odd kernel choice can)."""

    name, unit = "odd", "ms"

    def resource(self, model):
        enc2 = model.enc2[0].out_channels
        return 100.0 + (64 - enc2) + 0.01 * model.enc1[0].out_channels


def test_a_proposal_that_raises_any_target_is_not_a_proposal(tmp_path):
    from netadapt.oracles.macs import MacsOracle
    from netadapt.runs.budget import parse_budget

    oracle = TargetSet([Target("macs", MacsOracle((32, 32)), parse_budget(0.8)),
                        Target("odd", Perverse(), parse_budget("200 ms"))])
    cfg = _config([{"name": "macs", "oracle": "macs", "budget": 0.8}], max_iterations=3)
    torch.manual_seed(0)
    result = NetAdapt(TinyEncoderDecoder(), ToyTask(), oracle, cfg, progress=False,
                      example_inputs=EXAMPLE).run(tmp_path / "run")
    assert len(result.history) > 0 and "enc2.0" not in set(result.history["group"])
