"""The NetAdapt loop: schedule, width search, selection, budgets, failures, resume, the run directory."""

import dataclasses
import functools
import json
import math

import pandas as pd
import pytest
import torch
import yaml
from toys import TinyEncoderDecoder, ToyTask

import netadapt.pruning.engine
from netadapt.errors import ConfigError
from netadapt.oracles.macs import MacsOracle
from netadapt.pruning.engine import NetAdapt, score_proposal
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.schedule import ReductionSchedule
from netadapt.pruning.search import candidate_widths, search_width
from netadapt.runs.config import config_from_dict

EXAMPLE = torch.randn(1, 3, 16, 16)


def toy_config(**netadapt):
    settings = {"granularity": 4, "min_channels": 4, "initial_reduction": 0.1, "decay": 0.9, "max_iterations": 3,
                "short_term": {"steps": 2, "batch_size": 8, "lr": 0.01},
                "long_term": {"steps": 2, "batch_size": 8}}
    settings.update(netadapt)
    return config_from_dict({"input_size": [32, 32], "device": "cpu", "pretrain": {"steps": 0},
                             "resource": {"budget": 0.75}, "netadapt": settings})


def engine(cfg, task=None, seed=0):
    torch.manual_seed(seed)
    model = TinyEncoderDecoder()
    return NetAdapt(model, task or ToyTask(), MacsOracle((16, 16)), cfg, progress=False, example_inputs=EXAMPLE)


def test_schedule_follows_the_authors_formula():
    schedule = ReductionSchedule(1000.0, 0.025, 0.96)
    assert schedule.reduction(0) == pytest.approx(25.0)
    assert schedule.reduction(3) == pytest.approx(25.0 * 0.96 ** 3)
    assert schedule.target(2, 900.0) == pytest.approx(900.0 - 25.0 * 0.96 ** 2)
    assert schedule.total_reduction(10_000) == pytest.approx(1000 * 0.025 / 0.04, rel=1e-6)  # the 62.5% cap


def test_candidate_widths_are_on_the_grid_and_below_the_current_width():
    assert candidate_widths(64, 8, 8) == [56, 48, 40, 32, 24, 16, 8]
    assert candidate_widths(60, 8, 16) == [56, 48, 40, 32, 24, 16]
    assert candidate_widths(8, 8, 8) == []


class ChannelCount:
    """A toy oracle: the resource is the total number of conv output channels."""

    name, unit = "channels", "channels"

    def resource(self, model):
        return float(sum(m.out_channels for m in model.modules() if isinstance(m, torch.nn.Conv2d)))


def test_width_search_finds_the_largest_width_meeting_the_target():
    model = TinyEncoderDecoder(width=32)  # channels 32 + 64 + 32 + 1 = 129
    groups = {g.name: g for g in channel_groups(model, EXAMPLE)}
    skip = groups["enc1.0+dec1.0"]  # pruning it removes 2 channels per width step of 1
    choice = search_width(model, skip, target=129 - 10, resource=ChannelCount().resource, granularity=4,
                          min_channels=4)
    assert choice.width == 24 and choice.resource == 129 - 16  # 28 saves only 8 < 10
    assert choice.evaluations <= 4  # binary search, not a scan of all 7 widths
    assert search_width(model, skip, target=10, resource=ChannelCount().resource, granularity=4,
                        min_channels=4) is None


def test_selection_rules():
    metrics = {"score": 0.8}
    assert score_proposal(metrics, "score", True, "accuracy", 0.9, 100, 90) == 0.8
    assert score_proposal({"rmse": 0.5}, "rmse", False, "accuracy", 0.4, 100, 90) == -0.5
    # accuracy_per_resource: -0.1 over 10 units beats -0.15 over 30 units
    a = score_proposal({"score": 0.8}, "score", True, "accuracy_per_resource", 0.9, 100, 90)
    b = score_proposal({"score": 0.75}, "score", True, "accuracy_per_resource", 0.9, 100, 70)
    assert b > a
    assert score_proposal({"score": 0.9}, "score", True, "accuracy_per_resource", 0.9, 100, 100) == -math.inf


def test_a_run_meets_its_budget_and_writes_the_run_directory(tmp_path):
    result = engine(toy_config()).run(tmp_path / "run")
    s = result.summary
    assert s["resource_after"] <= s["budget"] == pytest.approx(0.75 * s["resource_before"])
    assert s["latency_before_ms"] > 0 and s["latency_after_ms"] > 0  # measured end to end in ONNX Runtime
    for name in ("config.yaml", "env.json", "history.csv", "proposals.csv", "final.pt", "final.onnx",
                 "widths.json", "summary.json", "checkpoints/reference.pt", "checkpoints/iter-0000.pt"):
        assert (tmp_path / "run" / name).is_file(), name
    history = pd.read_csv(tmp_path / "run" / "history.csv")
    assert list(history.columns[:8]) == ["iteration", "group", "width", "widths", "resource", "target", "score",
                                         "seconds"]
    assert (history["resource"] <= history["target"]).all()
    assert history["resource"].is_monotonic_decreasing
    assert isinstance(result.history, pd.DataFrame) and len(result.history) == len(history)
    widths = json.loads((tmp_path / "run" / "widths.json").read_text())
    assert widths["groups"] == result.widths


def test_proposals_table_has_one_row_per_group_per_iteration(tmp_path):
    engine(toy_config(max_iterations=1, initial_reduction=0.05)).run(tmp_path / "run")
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    assert set(proposals["group"]) == {"enc1.0+dec1.0", "enc2.0"}
    assert (proposals["status"] == "done").all()


def test_selection_keeps_the_best_scoring_proposal(tmp_path):
    engine(toy_config(max_iterations=1, initial_reduction=0.05)).run(tmp_path / "run")
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    history = pd.read_csv(tmp_path / "run" / "history.csv")
    best = proposals.loc[proposals["score"].idxmax()]
    assert history.loc[0, "group"] == best["group"] and history.loc[0, "width"] == best["width"]


def test_a_failing_proposal_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    # Fail every fine-tune of a network whose skip group was pruned (its output is built from fewer channels).
    task = ToyTask(fail_when=lambda out: out.requires_grad and _skip_pruned[0])
    cfg = toy_config(max_iterations=1, initial_reduction=0.05)
    eng = engine(cfg, task)
    original = netadapt.pruning.engine.evaluate_proposal

    def evaluate(job, context):
        _skip_pruned[0] = job.proposal.group.startswith("enc1")
        return original(job, context)

    monkeypatch.setattr(netadapt.pruning.engine, "evaluate_proposal", evaluate)
    eng.run(tmp_path / "run")
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv").set_index("group")
    assert proposals.loc["enc1.0+dec1.0", "status"] == "failed"
    assert "injected failure" in proposals.loc["enc1.0+dec1.0", "error"]
    assert pd.read_csv(tmp_path / "run" / "history.csv").loc[0, "group"] == "enc2.0"


_skip_pruned = [False]


class Kill(BaseException):
    """Stands for the process dying: not an Exception, so nothing in the engine catches it."""


# The flagship's settings on the toy: screening to the best proposal, a distilled AdamW short-term fine-tune.
SCREENED_DISTILLED = {"top_k": 1, "bn_batches": 2,
                      "short_term": {"steps": 2, "batch_size": 8, "optimizer": "adamw", "lr": 0.001, "distill": 1.0},
                      "long_term": {"steps": 2, "batch_size": 8, "optimizer": "adamw", "lr": 0.001, "distill": 1.0}}


# Refined: each iteration runs 2 short-term and 2 refining fine-tunes; the 7th call is iteration 1's first refining.
@pytest.mark.parametrize("settings, kill_at",
                         [({}, 4), (SCREENED_DISTILLED, 2), ({"refine": {"top": 2, "steps": 4}}, 7)],
                         ids=["plain", "screened+distilled", "refined"])
def test_resume_after_a_kill_reaches_the_same_widths(tmp_path, monkeypatch, settings, kill_at):
    cfg = toy_config(max_iterations=3, **settings)
    clean = engine(cfg).run(tmp_path / "clean")

    eng = engine(cfg)
    calls = [0]
    original = netadapt.pruning.engine.evaluate_proposal

    def dying(job, context):
        calls[0] += 1
        if calls[0] == kill_at:  # in the second iteration (after its screening, or after one proposal finished)
            raise Kill()
        return original(job, context)

    with monkeypatch.context() as patch:
        patch.setattr(netadapt.pruning.engine, "evaluate_proposal", dying)
        with pytest.raises(Kill):
            eng.run(tmp_path / "killed")
    assert len(pd.read_csv(tmp_path / "killed" / "history.csv")) == 1
    resumed = engine(cfg).run(tmp_path / "killed", resume=True)
    assert resumed.widths == clean.widths
    assert resumed.summary["resource_after"] == clean.summary["resource_after"]
    a = pd.read_csv(tmp_path / "clean" / "history.csv")
    b = pd.read_csv(tmp_path / "killed" / "history.csv")
    pd.testing.assert_frame_equal(a.drop(columns="seconds"), b.drop(columns="seconds"))
    assert resumed.summary["test_after"] == clean.summary["test_after"]


def test_an_existing_run_directory_is_refused_without_resume_or_force(tmp_path):
    engine(toy_config(max_iterations=1)).run(tmp_path / "run")
    with pytest.raises(ConfigError, match=r"run directory exists; use --resume to continue it or --force"):
        engine(toy_config(max_iterations=1)).run(tmp_path / "run")
    engine(toy_config(max_iterations=1)).run(tmp_path / "run", force=True)


def test_resume_with_another_config_is_refused(tmp_path):
    engine(toy_config(max_iterations=1)).run(tmp_path / "run")
    with pytest.raises(ConfigError, match=r"the config differs from the one this run started with"):
        engine(toy_config(max_iterations=2)).run(tmp_path / "run", resume=True)


def test_a_run_started_before_a_config_key_existed_resumes(tmp_path, monkeypatch):
    cfg = toy_config(max_iterations=3)
    clean = engine(cfg).run(tmp_path / "clean")
    original = netadapt.pruning.engine.evaluate_proposal
    calls = [0]

    def dying(job, context):
        calls[0] += 1
        if calls[0] == 4:  # in the second iteration
            raise Kill()
        return original(job, context)

    with monkeypatch.context() as patch:
        patch.setattr(netadapt.pruning.engine, "evaluate_proposal", dying)
        with pytest.raises(Kill):
            engine(cfg).run(tmp_path / "run")
    path = tmp_path / "run" / "config.yaml"  # as a version without netadapt.min_keep wrote it
    raw = yaml.safe_load(path.read_text())
    del raw["netadapt"]["min_keep"]
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    resumed = engine(cfg).run(tmp_path / "run", resume=True)
    assert resumed.widths == clean.widths


def test_unreachable_budget_is_refused_before_any_work(tmp_path):
    cfg = config_from_dict({"resource": {"budget": 0.01}, "pretrain": {"steps": 0},
                            "netadapt": {"initial_reduction": 0.5, "decay": 0.99}})
    with pytest.raises(ConfigError, match=r"resource.budget: not reachable: the smallest network \(every group at "
                                          r"8 channels\) costs"):
        engine(cfg).run(tmp_path / "run")


def test_budget_beyond_the_schedule_cap_is_refused(tmp_path):
    cfg = config_from_dict({"resource": {"budget": 0.3}, "pretrain": {"steps": 0},
                            "netadapt": {"granularity": 4, "min_channels": 4}})
    with pytest.raises(ConfigError, match=r"remove at most 62.5% of the initial resource however many iterations"):
        engine(cfg).run(tmp_path / "run")


def test_absolute_budget_in_the_oracle_unit(tmp_path):
    initial = MacsOracle((16, 16)).resource(TinyEncoderDecoder())
    cfg = toy_config()
    cfg = config_from_dict({**json.loads(json.dumps({"pretrain": {"steps": 0}})),
                            "resource": {"budget": f"{initial * 0.8:.0f} MACs"},
                            "netadapt": {"granularity": 4, "min_channels": 4, "initial_reduction": 0.1,
                                         "short_term": {"steps": 1}, "long_term": {"steps": 0}}})
    result = engine(cfg).run(tmp_path / "run")
    assert result.summary["resource_after"] <= initial * 0.8


def test_budget_in_the_wrong_unit(tmp_path):
    cfg = config_from_dict({"resource": {"budget": "5 ms"}, "pretrain": {"steps": 0}})
    with pytest.raises(ConfigError, match=r"resource.budget: given in ms but the oracle measures MACs"):
        engine(cfg).run(tmp_path / "run")


def test_screening_fine_tunes_only_the_top_k(tmp_path):
    engine(toy_config(max_iterations=1, initial_reduction=0.05, top_k=1)).run(tmp_path / "run")
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    assert sorted(proposals["status"]) == ["done", "screened_out"]
    # Every proposal was screened, and the time it took is on its row (engine overhead is what is left over).
    assert (proposals["screen_seconds"] > 0).all()
    assert (proposals.loc[proposals["status"] == "screened_out", "seconds"] == 0).all()
    # The fine-tuned one was the screening's best, and its screening score stays beside its fine-tuned one.
    kept = proposals[proposals["status"] == "done"].iloc[0]
    assert kept["screen_score"] >= proposals.loc[proposals["status"] == "screened_out", "screen_score"].max()
    out = proposals[proposals["status"] == "screened_out"]
    assert (out["screen_score"] == out["score"]).all()


def test_a_proposal_is_distilled_from_its_parent_network(tmp_path, monkeypatch):
    from netadapt.pruning import proposal as proposal_module
    from netadapt.pruning.engine import state_hash

    teachers = []
    original = proposal_module.finetune

    def recording(model, task, cfg, **kwargs):
        teachers.append((state_hash(kwargs["teacher"]), cfg.distill))
        return original(model, task, cfg, **kwargs)

    monkeypatch.setattr(proposal_module, "finetune", recording)
    engine(toy_config(max_iterations=2, **SCREENED_DISTILLED)).run(tmp_path / "run")
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    done = proposals[proposals["status"] == "done"]
    assert [t for t, _ in teachers] == list(done["parent"]) and {d for _, d in teachers} == {1.0}
    assert done["parent"].nunique() == 2  # the second iteration's teacher is the first one's kept network


def test_restore_rebuilds_a_concatenated_group_with_each_producers_share():
    import copy

    from netadapt import create_model
    from netadapt.pruning.engine import restore_pruned
    from netadapt.pruning.groups import keep_indices, prune_group

    x = torch.randn(1, 3, 64, 64)
    reference = create_model(config_from_dict({"model": {"skip": "concat"}, "input_size": [64, 64]}))
    with torch.no_grad():
        reference.decoder["4"].out_conv.weight.mul_(1e-3)  # the first producer ranks low: the split is uneven
    pruned = copy.deepcopy(reference)
    group = {g.name: g for g in channel_groups(pruned, x)}["encoder.1+decoder.4"]
    kept = keep_indices(pruned, group, 16)
    prune_group(pruned, group, kept)
    restored = restore_pruned(reference, [[group.name, 16, kept]], x)
    restored.load_state_dict(pruned.state_dict())  # same shapes everywhere
    assert restored.decoder["4"].out_conv.out_channels == pruned.decoder["4"].out_conv.out_channels


def test_accuracy_per_resource_selection_runs_and_keeps_the_best_score(tmp_path):
    engine(toy_config(max_iterations=2, initial_reduction=0.05, selection="accuracy_per_resource")).run(tmp_path / "r")
    proposals = pd.read_csv(tmp_path / "r" / "proposals.csv")
    history = pd.read_csv(tmp_path / "r" / "history.csv")
    for it, row in history.iterrows():
        best = proposals[proposals["iteration"] == it].sort_values("score").iloc[-1]
        assert (row["group"], row["width"]) == (best["group"], best["width"])


def test_the_engine_prunes_for_a_tx2_table_and_the_summary_names_it(tmp_path):
    """A table describes its target: an estimated TX2 GPU table prices a model without widths (by channel group)
    from this machine, whose resource.threads and backend it does not have to match."""
    from netadapt.latency.build_lut import enumerate_signatures
    from netadapt.latency.onnx_graph import trace_signatures
    from netadapt.latency.roofline import TX2_GPU
    from netadapt.latency.shapes import space_template
    from netadapt.latency.table import LatencyTable, TableEntry, TableMeta
    from netadapt.oracles.lut import LutOracle
    from netadapt.pruning.shapes import group_space

    torch.manual_seed(0)
    model = TinyEncoderDecoder()
    space = group_space(model, EXAMPLE)
    sigs = enumerate_signatures(space_template(space, (16, 16)), space.widths, granularity=4, grid_points=4)
    meta = TableMeta(name="tx2-toy", backend="tvm (estimated)", backend_version="n/a", device="tx2-gpu", threads=0,
                     input_size=(16, 16), granularity=4, method="estimated")
    table = LatencyTable(meta, [TableEntry(s, t, t, t, 0) for s in sigs for t in [TX2_GPU.layer_ms(s)]])
    oracle = LutOracle(table, (16, 16))
    cfg = toy_config(initial_reduction=0.04, max_iterations=6)
    cfg = dataclasses.replace(cfg, resource=dataclasses.replace(cfg.resource, budget=0.9))  # kernel overheads
    NetAdapt(model, ToyTask(), oracle, cfg, progress=False, example_inputs=EXAMPLE).run(tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["target"] == "tx2-gpu: tvm (estimated)" and summary["unit"] == "ms"
    assert summary["resource_before"] == pytest.approx(table.predict(trace_signatures(TinyEncoderDecoder(), (16, 16))))
    assert summary["resource_after"] <= summary["budget"] < summary["resource_before"]
    assert summary["latency_measured_on"] == "this machine: cpu, onnxruntime, 2 threads"


def test_screen_recovery_and_explore_choose_what_goes_on_to_fine_tuning():
    from netadapt.pruning.proposal import Proposal

    eng = engine(toy_config(top_k=1, screen_recovery=True, explore=1))
    a, b, c = (Proposal(3, name, index, 8, 1.0) for index, name in enumerate(["a", "b", "c"]))
    screened = {a: (0.80, 0.1), b: (0.75, 0.1), c: (0.70, 0.1)}
    # Earlier iterations: fine-tuning "b" once added 0.02, then 0.07; "a" added 0.01; "c" was never fine-tuned.
    rows = [{"iteration": 0, "group": "b", "status": "done", "screen_score": 0.70, "val_score": 0.72},
            {"iteration": 1, "group": "b", "status": "done", "screen_score": 0.70, "val_score": 0.77},
            {"iteration": 1, "group": "a", "status": "done", "screen_score": 0.79, "val_score": 0.80},
            {"iteration": 1, "group": "c", "status": "screened_out", "screen_score": 0.60, "val_score": None},
            {"iteration": 3, "group": "c", "status": "done", "screen_score": 0.1, "val_score": 0.9}]  # this one
    assert eng._recoveries(rows, 3) == pytest.approx({"b": 0.07, "a": 0.01})
    # b: 0.75 + 0.07 beats a: 0.80 + 0.01; c, never fine-tuned before iteration 3, is explored.
    assert eng._to_fine_tune([a, b, c], screened, rows, 3) == {b, c}
    plain = engine(toy_config(top_k=1))
    assert plain._to_fine_tune([a, b, c], screened, rows, 3) == {a}


def test_explore_fine_tunes_a_group_the_screen_would_drop(tmp_path):
    # The same run as test_screening_fine_tunes_only_the_top_k, whose screen drops one of its two proposals:
    # in the first iteration no group has been fine-tuned yet, so exploring fine-tunes the dropped one too.
    engine(toy_config(max_iterations=1, initial_reduction=0.05, top_k=1, explore=1)).run(tmp_path / "run")
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    assert list(proposals["status"]) == ["done", "done"]
    assert proposals["screen_score"].notna().all()  # both were screened first


def test_refine_keeps_the_best_after_the_longer_fine_tune_not_the_short_term_best(tmp_path, monkeypatch):
    # Short-term, enc2.0's cut scores best; after the longer refining fine-tune, the skip-connected group's does.
    # The run must keep the latter every iteration, record both stages, and say how long the kept one trained.
    from netadapt.pruning.proposal import ProposalOutcome

    original = netadapt.pruning.engine.evaluate_proposal
    seen = []

    def scored(job, context):
        outcome = original(job, context)
        seen.append((job.proposal.iteration, job.proposal.group, job.steps))
        skip = job.proposal.group.startswith("enc1.0")
        value = (0.9 if skip else 0.5) if job.steps == 4 else (0.6 if skip else 0.7)
        return ProposalOutcome({"score": value, "mae": 1 - value}, outcome.model, outcome.seconds)

    monkeypatch.setattr(netadapt.pruning.engine, "evaluate_proposal", scored)
    engine(toy_config(max_iterations=2, refine={"top": 2, "steps": 4})).run(tmp_path / "run")
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    history = pd.read_csv(tmp_path / "run" / "history.csv")
    for iteration in range(2):
        mine = proposals[proposals["iteration"] == iteration]
        assert sorted(mine["status"]) == ["done", "done", "refined", "refined"]
        assert sorted(j[2] or 0 for j in seen if j[0] == iteration) == [0, 0, 4, 4]  # the short jobs: steps None
    assert list(history["group"].str.startswith("enc1.0")) == [True, True]
    assert list(history["score"]) == [0.9, 0.9] and list(history["fine_tune_steps"]) == [4, 4]
    assert not list((tmp_path / "run" / "checkpoints").glob("iter-*-refined.pt"))  # removed with the iteration


@pytest.mark.parametrize("refine, message", [
    ({"top": 1}, "netadapt.refine.top: 1 would fine-tune the short-term winner again and keep it whatever it "
                 "scores; set 2 or more to choose among the best, or 0 for none"),
    ({"top": 2, "steps": 2}, "netadapt.refine.steps: 2 is not more than netadapt.short_term.steps (2); the "
                             "refining fine-tune is the longer one: set more steps, or refine.top: 0"),
])
def test_a_refine_that_cannot_choose_is_refused(refine, message):
    with pytest.raises(ConfigError) as err:
        toy_config(refine=refine)
    assert str(err.value) == message


def test_a_step_no_group_can_make_is_halved_and_the_run_reaches_its_budget(tmp_path):
    # A 90% first step: no single group of the toy can save that much (either saves at most 87.5% of the MACs),
    # half of it can; the old rule stopped here, at the full network.
    cfg = toy_config(initial_reduction=0.9, decay=0.9, max_iterations=6)
    result = engine(cfg).run(tmp_path / "run")
    history = result.history
    initial = result.summary["resource_before"]
    assert history.iloc[0]["target"] == pytest.approx(initial * (1 - 0.45))  # the first step, halved once
    assert result.summary["budget_met"] is True and result.summary["stop_reason"] == "budget met"
    assert result.summary["resource_after"] <= result.summary["budget"]


def test_a_run_that_ends_above_its_budget_says_why(tmp_path):
    result = engine(toy_config(max_iterations=1, initial_reduction=0.05)).run(tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["budget_met"] is False and result.summary["budget_met"] is False
    assert summary["stop_reason"] == "netadapt.max_iterations (1) reached"
    assert summary["resource_after"] > summary["budget"]


def test_min_keep_floors_every_group_at_its_share_of_the_reference_width(tmp_path):
    free = engine(toy_config(max_iterations=8)).run(tmp_path / "free")
    assert free.widths == {"enc1.0+dec1.0": 32, "enc2.0": 40}  # enc2.0 is cut to 40 of 64 without a floor
    floored = engine(toy_config(max_iterations=8, min_keep=0.7)).run(tmp_path / "floored")
    # The floors: ceil(0.7 * 64) = 45 -> 48 on the grid of 4 for enc2.0; ceil(0.7 * 32) = 23 -> 24 for enc1.0+dec1.0.
    assert floored.widths == {"enc1.0+dec1.0": 28, "enc2.0": 48}
    assert floored.summary["stop_reason"] == "budget met"
    rows = pd.read_csv(tmp_path / "floored" / "proposals.csv")
    reference = {"enc1.0+dec1.0": 32, "enc2.0": 64}
    assert all(w >= 0.7 * reference[g] for g, w in zip(rows["group"], rows["width"]))
    last = rows[rows["iteration"] == rows["iteration"].max()]
    assert list(last["group"]) == ["enc1.0+dec1.0"]  # enc2.0 is at its floor and sits the iteration out


def test_a_floor_that_leaves_the_budget_out_of_reach_is_refused_naming_it(tmp_path):
    with pytest.raises(ConfigError) as info:
        engine(toy_config(min_keep=0.9)).run(tmp_path / "run")
    assert str(info.value) == (
        "resource.budget: not reachable: the smallest network (every group at 0.9 of its width in the reference, "
        "and at least 4 channels) costs 2.146e+06 MACs, above the budget 1.942e+06; raise the budget or lower "
        "netadapt.min_keep or netadapt.min_channels")


def test_excluded_layers_are_never_pruned(tmp_path):
    result = engine(toy_config(max_iterations=3, exclude=["enc2*"])).run(tmp_path / "run")
    assert len(result.history) > 0 and set(result.history["group"]) == {"enc1.0+dec1.0"}
    assert result.widths["enc2.0"] == 64


def test_a_run_killed_in_its_long_term_finetune_continues_it_on_resume(tmp_path, monkeypatch):
    import netadapt.pruning.checkpointed as checkpointed

    cfg = toy_config(max_iterations=2, long_term={"steps": 5, "batch_size": 8})
    monkeypatch.setattr(netadapt.pruning.engine, "checkpointed_finetune",
                        functools.partial(checkpointed.checkpointed_finetune, every=2))  # stages end at 2 and 4
    clean = engine(cfg).run(tmp_path / "clean")
    real, stops = checkpointed.finetune, []

    def dying(*args, **kwargs):
        stops.append(kwargs["stop_at"])
        if kwargs["stop_at"] == 5:  # after the state at step 4 was saved
            raise Kill()
        return real(*args, **kwargs)

    with monkeypatch.context() as patch:
        patch.setattr(checkpointed, "finetune", dying)
        with pytest.raises(Kill):
            engine(cfg).run(tmp_path / "killed")
    state = tmp_path / "killed" / "checkpoints" / checkpointed.LONG_TERM_STATE
    assert stops == [2, 4, 5] and state.is_file() and not (tmp_path / "killed" / "final.pt").exists()
    with monkeypatch.context() as patch:
        patch.setattr(checkpointed, "finetune", lambda *a, **k: stops.append(k["stop_at"]) or real(*a, **k))
        resumed = engine(cfg).run(tmp_path / "killed", resume=True)
    assert stops == [2, 4, 5, 5]  # the resumed run trained the last stage only
    assert not state.exists()
    assert resumed.widths == clean.widths
    assert resumed.summary["test_after"] == clean.summary["test_after"]


def _parent_widths(history: pd.DataFrame, reference: dict[str, int]) -> dict[int, dict[str, int]]:
    """Each iteration's parent widths: the reference's, then each chosen cut applied in turn."""
    widths, parents = dict(reference), {}
    for _, row in history.iterrows():
        parents[int(row["iteration"])] = dict(widths)
        widths[row["group"]] = int(row["width"])
    return parents


def test_max_cut_caps_what_one_iteration_takes_from_a_group(tmp_path):
    reference = {"enc1.0+dec1.0": 32, "enc2.0": 64}
    free = engine(toy_config(max_iterations=2, initial_reduction=0.25)).run(tmp_path / "free")
    history = pd.read_csv(tmp_path / "free" / "history.csv")
    parents = _parent_widths(history, reference)
    deepest = max(1 - row["width"] / parents[row["iteration"]][row["group"]] for _, row in history.iterrows())
    assert deepest > 0.25  # without a cap a 25% step takes more than a quarter of one group

    engine(toy_config(max_iterations=2, initial_reduction=0.25, max_cut=0.25)).run(tmp_path / "capped")
    history = pd.read_csv(tmp_path / "capped" / "history.csv")
    parents = _parent_widths(history, reference)
    proposals = pd.read_csv(tmp_path / "capped" / "proposals.csv")
    assert len(proposals) > 0
    for _, row in proposals.iterrows():  # every proposal keeps at least 75% of its group, rounded up to the grid
        assert row["width"] >= math.ceil(0.75 * parents[row["iteration"]][row["group"]]), row.to_dict()
    assert free.widths != engine(toy_config(max_iterations=2, initial_reduction=0.25, max_cut=0.25)).run(
        tmp_path / "again").widths


def test_compare_uniform_gives_the_uniform_network_the_same_fine_tune_and_says_which_to_ship(tmp_path, monkeypatch):
    from netadapt.app.run import format_summary
    from netadapt.pruning import engine as engine_module

    recipes = []
    real = engine_module.finetune

    def recording(model, task, recipe, **kw):
        recipes.append((kw.get("desc"), recipe))
        return real(model, task, recipe, **kw)

    monkeypatch.setattr(engine_module, "finetune", recording)
    cfg = toy_config(compare_uniform=True)
    result = engine(cfg).run(tmp_path / "run")
    # as many steps as the final network had: 2 short-term per kept iteration, then its 2 long-term
    total = 2 * result.summary["iterations"] + 2
    assert result.summary["iterations"] >= 1
    assert [r for desc, r in recipes if desc == "uniform"] == [
        dataclasses.replace(cfg.netadapt.long_term, steps=total)]
    ship = json.loads((tmp_path / "run" / "summary.json").read_text())["ship"]
    assert ship["steps"] == {"netadapt_path": total - 2, "netadapt_long_term": 2, "uniform": total}
    assert ship == result.summary["ship"]
    na, uniform = ship["netadapt"], ship["uniform"]
    assert na["test"] == result.summary["test_after"]["score"]
    assert uniform["resource"] <= result.summary["resource_after"]  # the largest factor that fits the final's
    assert 0.05 <= uniform["scale"] < 1
    assert ship["by"] == pytest.approx(abs(na["test"] - uniform["test"]))
    assert ship["better"] == ("netadapt" if na["test"] >= uniform["test"] else "uniform")
    assert na["latency_ms"] > 0 and uniform["latency_ms"] > 0  # timed beside the reference in one sitting
    assert ship["sentence"] in format_summary(result.summary, tmp_path / "run")


def test_the_uniform_counterpart_is_served_the_teachers_outputs_on_the_final_networks_batches(tmp_path, monkeypatch):
    from netadapt.pruning import engine as engine_module
    from netadapt.pruning.teacher_outputs import TeacherOutputs

    kept = []

    class Recorded(TeacherOutputs):
        def __init__(self, teacher):
            super().__init__(teacher)
            kept.append(self)

    monkeypatch.setattr(engine_module, "TeacherOutputs", Recorded)
    cfg = toy_config(compare_uniform=True, long_term={"steps": 3, "batch_size": 8, "distill": 1.0})
    summary = engine(cfg).run(tmp_path / "run").summary
    total = summary["ship"]["steps"]["uniform"]
    # one set of outputs: the final's 3 batches computed, then the uniform's first 3 served and the rest computed
    # (that a served output trains the same weights: tests/test_train.py)
    assert [(k.misses, k.hits) for k in kept] == [(total, 3)]
