"""Networks compared at equal training: a candidate (NetAdapt's network, a baseline, the reference), the common
long-term fine-tune every candidate gets (resumable, kept in a work folder), and a run's iteration network rebuilt
from its checkpoint. The head-to-head benchmark and the studies built on it share these."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import torch
from torch import nn

from netadapt.errors import RunError
from netadapt.pruning.batchnorm import reestimate_batchnorm, train_batches
from netadapt.pruning.checkpointed import checkpointed_finetune
from netadapt.pruning.restore import restore_pruned
from netadapt.runs.checkpoint import read_checkpoint

__all__ = ["BN_ONLY_BATCHES", "Candidate", "FINAL_NAME", "batchnorm_only", "fine_tuned", "iteration_network",
           "netadapt_name", "netadapt_network"]

BN_ONLY_BATCHES = 32  # train batches a network given no fine-tune (0 steps) re-estimates its BatchNorm on
FINAL_NAME = "NetAdapt final"  # the candidate of a run's last iteration


@dataclasses.dataclass(frozen=True)
class Candidate:
    """A network to fine-tune and score: `start` is its weights before the common fine-tune."""

    name: str
    family: str  # reference | reference_ft | netadapt | uniform | global_l2 | published | random
    knob: float | None  # the width factor, keep ratio or iteration
    seeds: int
    start: nn.Module = dataclasses.field(repr=False)


def iteration_network(checkpoints: Path, reference: nn.Module, iteration: int, example: torch.Tensor) -> nn.Module:
    """The network of CHECKPOINTS/iter-NNNN.pt (a run's, or one rebuilt by replaying its iterations); a float16
    copy is cast to the reference's float32 by load_state_dict."""
    payload = read_checkpoint(Path(checkpoints) / f"iter-{iteration:04d}.pt")
    model = restore_pruned(reference, payload["extra"]["prune_history"], example)
    model.load_state_dict(payload["state_dict"])
    return model


def netadapt_name(iteration: int, last: int) -> str:
    """The candidate name of a run's network after `iteration`, when it decides a comparison: FINAL_NAME for the
    run's `last` iteration, "NetAdapt iter N" for an earlier one."""
    return FINAL_NAME if iteration == last else f"NetAdapt iter {iteration}"


def netadapt_network(run_dir: Path, reference: nn.Module, iteration: int, example: torch.Tensor) -> nn.Module:
    """The pruned network after `iteration` of a run, with its short-term-fine-tuned weights, before any long-term
    one."""
    return iteration_network(Path(run_dir) / "checkpoints", reference, iteration, example)


def batchnorm_only(model: nn.Module, task: Any, batch_size: int, seed: int) -> nn.Module:
    """`model` with its BatchNorm statistics re-estimated on BN_ONLY_BATCHES train batches drawn with `seed`, its
    weights untouched: a fine-tune budget of 0 steps."""
    reestimate_batchnorm(model, train_batches(task, batch_size, BN_ONLY_BATCHES, seed))
    return model


def fine_tuned(work: Path, c: Candidate, seed: int, cfg: Any, task: Any, reference: nn.Module, recipe: Any,
               run_dir: Path | None = None) -> nn.Module:
    """The candidate after the common long-term fine-tune `recipe` with `seed`, from WORK if an earlier call made
    it. NetAdapt's final network with seed 0 under the run's own long-term recipe is the run's final.pt: the run
    fine-tuned the same network with the same recipe and seed. A recipe of 0 steps re-estimates BatchNorm alone
    (`batchnorm_only`), which takes seconds and is not kept."""
    model = copy.deepcopy(c.start)
    if c.family == "reference":
        return model
    if recipe.steps == 0:
        return batchnorm_only(model, task, recipe.batch_size, cfg.seed + 1 + 1000 * seed)
    if (c.name == FINAL_NAME and seed == 0 and recipe == cfg.netadapt.long_term and run_dir is not None
            and (Path(run_dir) / "final.pt").is_file()):
        model.load_state_dict(read_checkpoint(Path(run_dir) / "final.pt")["state_dict"])
        print(f"{c.name} s0: the run's own long-term fine-tune ({recipe.steps} steps, the same recipe and seed), "
              f"from {Path(run_dir) / 'final.pt'}")
        return model
    # A distillation weight other than the run's gets its own file; the run's keeps the name it always had.
    tag = "" if recipe.distill == cfg.netadapt.long_term.distill else f"-distill{recipe.distill:g}"
    path = Path(work) / f"{c.name.replace(' ', '_').replace('%', 'pct')}-steps{recipe.steps}{tag}-seed{seed}.pt"
    if path.is_file():
        payload = read_checkpoint(path)
        if payload["extra"].get("steps") != recipe.steps:
            raise RunError(f"{path}: fine-tuned for {payload['extra'].get('steps')} steps, not {recipe.steps}; "
                           "delete it or use another work folder")
        made = payload["extra"].get("distill", cfg.netadapt.long_term.distill)
        if made != recipe.distill:
            raise RunError(f"{path}: fine-tuned with distill {made}, not {recipe.distill}; "
                           "delete it or use another work folder")
        model.load_state_dict(payload["state_dict"])
        return model
    # Its state is saved every few hundred steps beside `path`: a killed benchmark continues the fine-tune.
    started = checkpointed_finetune(model, task, recipe, path, cfg.model, seed=cfg.seed + 1 + 1000 * seed,
                                    extra={"candidate": c.name, "seed": seed, "steps": recipe.steps,
                                           "distill": recipe.distill},
                                    progress=True, desc=f"{c.name[:24]} s{seed}", teacher=reference)
    if started:
        print(f"{c.name} s{seed}: continued from step {started}")
    return model
