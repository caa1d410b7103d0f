"""netadapt.spread: one more proposal per iteration, the step spread over every channel group by one factor, on the
toy encoder-decoder: its widths by hand, its record in the run directory, resume, restore and replay."""

import dataclasses
import json

import pandas as pd
import pytest
import torch
from test_engine import EXAMPLE, Kill, engine, toy_config
from toys import TinyEncoderDecoder, ToyTask

import netadapt.pruning.engine
from netadapt.errors import ConfigError
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import channel_groups, group_widths
from netadapt.pruning.replay import replay_iterations
from netadapt.pruning.restore import restore_pruned
from netadapt.pruning.spread import SPREAD, spread_cut, spread_widths
from netadapt.runs.config import NetAdaptConfig


def channels(model):
    """32 + 64 + 32 + 1 = 129 conv output channels at width 32: the skip group counts twice, enc2 once."""
    return float(sum(m.out_channels for m in model.modules() if isinstance(m, torch.nn.Conv2d)))


def test_the_spread_step_scales_every_group_by_the_largest_factor_that_meets_the_target():
    model = TinyEncoderDecoder(width=32)
    groups = channel_groups(model, EXAMPLE)
    floors = WidthFloors.of(NetAdaptConfig(min_channels=4), model, EXAMPLE)
    # 2 a + b + 1 <= 109 on a grid of 4: a factor just below 0.84375 gives a 28 and b 52 (109); at 0.84375 b rounds
    # to 56 (113).
    widths, cost = spread_widths(model, groups, EXAMPLE, channels, 109.0, 4, floors)
    assert widths == {"enc1.0+dec1.0": 28, "enc2.0": 52} and cost == 109.0
    cut, cuts = spread_cut(model, EXAMPLE, widths)
    assert group_widths(cut, EXAMPLE) == widths and [c[:2] for c in cuts] == [["enc1.0+dec1.0", 28], ["enc2.0", 52]]
    # No more than 10% of a group per iteration: the skip group cannot move off 32 on its grid, enc2 no lower than
    # 60, so 109 is out of reach.
    capped = WidthFloors.of(NetAdaptConfig(min_channels=4, max_cut=0.1), model, EXAMPLE)
    assert spread_widths(model, groups, EXAMPLE, channels, 109.0, 4, capped) is None


def favouring_spread(original):
    """evaluate_proposal with the spread step's val score raised by 1: it is kept at every iteration."""

    def evaluate(job, context):
        outcome = original(job, context)
        if job.proposal.group == SPREAD:
            outcome.metrics["score"] += 1.0
        return outcome

    return evaluate


def test_a_kept_spread_step_is_recorded_resumed_restored_and_replayed(tmp_path, monkeypatch):
    cfg = toy_config(max_iterations=2, spread=True)
    original = netadapt.pruning.engine.evaluate_proposal
    monkeypatch.setattr(netadapt.pruning.engine, "evaluate_proposal", favouring_spread(original))
    clean = engine(cfg).run(tmp_path / "clean")
    history = pd.read_csv(tmp_path / "clean" / "history.csv")
    assert list(history["group"]) == [SPREAD, SPREAD] and list(history["width"]) == [0, 0]
    proposals = pd.read_csv(tmp_path / "clean" / "proposals.csv")
    assert (proposals["group"] == SPREAD).groupby(proposals["iteration"]).sum().tolist() == [1, 1]
    assert (proposals["resource"] <= proposals["iteration"].map(history.set_index("iteration")["target"])).all()
    prune_history = json.loads((tmp_path / "clean" / "widths.json").read_text())["prune_history"]
    assert [entry[:2] for entry in prune_history] == [[SPREAD, 0], [SPREAD, 0]]
    assert {cut[0] for cut in prune_history[0][2]} == {"enc1.0+dec1.0", "enc2.0"}  # both groups, one step

    calls = [0]

    def dying(job, context):
        calls[0] += 1
        if calls[0] == 4:  # in the second iteration, after one of its proposals finished
            raise Kill()
        return favouring_spread(original)(job, context)

    with monkeypatch.context() as patch:
        patch.setattr(netadapt.pruning.engine, "evaluate_proposal", dying)
        with pytest.raises(Kill):
            engine(cfg).run(tmp_path / "killed")
    assert len(pd.read_csv(tmp_path / "killed" / "history.csv")) == 1
    resumed = engine(cfg).run(tmp_path / "killed", resume=True)
    assert resumed.widths == clean.widths
    pd.testing.assert_frame_equal(history.drop(columns="seconds"),
                                  pd.read_csv(tmp_path / "killed" / "history.csv").drop(columns="seconds"))

    torch.manual_seed(0)
    reference = TinyEncoderDecoder()
    assert group_widths(restore_pruned(reference, prune_history, EXAMPLE), EXAMPLE) == clean.widths
    # The replay keeps the run's channels at each spread step (its val scores lack the raise: a wide tolerance).
    rows = history.to_dict("records")
    replayed = list(replay_iterations(reference, cfg, ToyTask(), rows, prune_history, EXAMPLE, 1, tolerance=2.0))
    assert group_widths(replayed[-1].model, EXAMPLE) == clean.widths


def test_spread_is_refused_where_every_step_is_measured():
    cfg = toy_config(spread=True)
    cfg = dataclasses.replace(cfg, resource=dataclasses.replace(cfg.resource, confirm=True))
    with pytest.raises(ConfigError, match=r"^netadapt.spread: a spread step is priced by the oracle's table or count; "
                                          r"with resource.confirm: true every step is measured one group at a time\. "
                                          r"Use resource.oracle: lut or macs \(resource.confirm: stop measures the "
                                          r"stop alone\), or spread: false$"):
        engine(cfg)


def test_the_spread_step_competes_at_the_step_the_groups_make_after_halving(tmp_path):
    # 30% of the network in one step, no group cut by more than a quarter at once: the step is halved (to 15%). The
    # spread step is proposed at the halved target, not the whole step it alone could make.
    settings = {"max_iterations": 1, "initial_reduction": 0.3, "max_cut": 0.25}
    engine(toy_config(**settings)).run(tmp_path / "plain")
    engine(toy_config(**settings, spread=True)).run(tmp_path / "spread")
    plain = pd.read_csv(tmp_path / "plain" / "history.csv")
    spread = pd.read_csv(tmp_path / "spread" / "history.csv")
    proposals = pd.read_csv(tmp_path / "spread" / "proposals.csv")
    initial = json.loads((tmp_path / "plain" / "summary.json").read_text())["resource_before"]
    assert plain["target"][0] == pytest.approx(initial * 0.85)  # halved
    assert spread["target"][0] == plain["target"][0]
    row = proposals[proposals["group"] == SPREAD].iloc[0]
    assert row["resource"] <= spread["target"][0]
