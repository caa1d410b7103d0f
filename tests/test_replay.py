"""Replaying a run's kept proposals rebuilds its iteration networks, and a replay off the run's path is refused."""

import json
import re

import pytest
import torch
from test_engine import EXAMPLE, engine, toy_config
from toys import TinyEncoderDecoder, ToyTask

from netadapt.errors import RunError
from netadapt.pruning.replay import replay_iterations
from netadapt.runs.checkpoint import read_checkpoint
from netadapt.runs.rundir import read_rows


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A screened, distilled toy run of three iterations, with every iteration's checkpoint."""
    path = tmp_path_factory.mktemp("replay") / "run"
    cfg = toy_config(top_k=1, initial_reduction=0.05, max_iterations=3,
                     short_term={"steps": 3, "batch_size": 8, "lr": 0.01, "distill": 0.5})
    engine(cfg).run(path)
    return path, cfg


def _inputs(path):
    reference = TinyEncoderDecoder()
    reference.load_state_dict(read_checkpoint(path / "checkpoints" / "reference.pt")["state_dict"])
    history = read_rows(path / "history.csv")
    prune_history = json.loads((path / "widths.json").read_text())["prune_history"]
    return reference, history, prune_history


def test_replay_rebuilds_every_iteration_network_of_the_run(run):
    path, cfg = run
    reference, history, prune_history = _inputs(path)
    steps = list(replay_iterations(reference, cfg, ToyTask(), history, prune_history, EXAMPLE, len(history) - 1))
    assert [s.iteration for s in steps] == list(range(len(history))) and len(steps) >= 2
    for step in steps:
        saved = read_checkpoint(path / "checkpoints" / f"iter-{step.iteration:04d}.pt")["state_dict"]
        replayed = step.model.state_dict()
        assert replayed.keys() == saved.keys()
        for name, tensor in saved.items():
            assert torch.equal(replayed[name], tensor), (step.iteration, name)
        assert step.gap("score") == 0.0


def test_a_replay_whose_score_differs_from_the_run_is_refused(run):
    path, cfg = run
    reference, history, prune_history = _inputs(path)
    history[1]["val_score"] += 0.01
    with pytest.raises(RunError, match=r"^iteration 1: the replayed network scores val score -?\d\.\d{6}, the run "
                                       r"recorded -?\d\.\d{6} \(more than 0\.0001 apart\): the replay has left the "
                                       r"run's path$"):
        list(replay_iterations(reference, cfg, ToyTask(), history, prune_history, EXAMPLE, 1))


def test_a_replay_that_keeps_other_channels_is_refused(run):
    path, cfg = run
    reference, history, prune_history = _inputs(path)
    prune_history[0][2] = list(reversed(range(int(prune_history[0][1]))))
    group, width = history[0]["group"], history[0]["width"]
    with pytest.raises(RunError, match=rf"^iteration 0: cutting {re.escape(group)} to {width} keeps other channels "
                                       rf"than the run did \(widths.json\): the replay has left the run's path$"):
        list(replay_iterations(reference, cfg, ToyTask(), history, prune_history, EXAMPLE, 0))


def test_replaying_past_the_last_iteration_is_refused(run):
    path, cfg = run
    reference, history, prune_history = _inputs(path)
    n = len(history)
    with pytest.raises(RunError, match=rf"^iteration {n}: the run has {n} iterations \(0\.\.{n - 1}\)$"):
        list(replay_iterations(reference, cfg, ToyTask(), history, prune_history, EXAMPLE, n))


def test_replay_of_a_refined_run_fine_tunes_each_kept_proposal_as_long_as_the_run_did(tmp_path):
    # netadapt.refine keeps a proposal fine-tuned for refine.steps, not short_term.steps: history.csv says which.
    cfg = toy_config(initial_reduction=0.05, max_iterations=2, refine={"top": 2, "steps": 5},
                     short_term={"steps": 3, "batch_size": 8, "lr": 0.01, "distill": 0.5})
    engine(cfg).run(tmp_path / "run")
    reference, history, prune_history = _inputs(tmp_path / "run")
    assert [int(r["fine_tune_steps"]) for r in history] == [5, 5]
    for step in replay_iterations(reference, cfg, ToyTask(), history, prune_history, EXAMPLE, len(history) - 1):
        saved = read_checkpoint(tmp_path / "run" / "checkpoints" / f"iter-{step.iteration:04d}.pt")["state_dict"]
        assert all(torch.equal(step.model.state_dict()[name], tensor) for name, tensor in saved.items())
