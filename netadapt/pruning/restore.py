"""A run's networks in its run directory, kept so that a stopped run picks up where it was: the reference network
(trained first where no checkpoint was configured) and its metrics, each finished iteration's network and what it
pruned, and the last one's network rebuilt from them."""

from __future__ import annotations

import copy
import hashlib
from typing import Any, Callable

import torch
from torch import nn

from netadapt.errors import RunError
from netadapt.io import write_json_atomic
from netadapt.pruning.groups import channel_groups, prune_group
from netadapt.pruning.spread import is_spread, restore_spread
from netadapt.runs.checkpoint import read_checkpoint, save_checkpoint
from netadapt.runs.config import RunConfig
from netadapt.runs.rundir import RunDir

__all__ = ["state_hash", "restore_pruned", "reference_network", "reference_metrics", "record_iteration",
           "finished_prune_history", "iteration_network"]


def state_hash(model: nn.Module) -> str:
    """A short fingerprint of the weights, to recognise a proposal's parent network on resume."""
    digest = hashlib.sha256()
    for name, tensor in model.state_dict().items():
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def restore_pruned(reference: nn.Module, prune_history: list, example: torch.Tensor) -> nn.Module:
    """The architecture after `prune_history` [[group, width, kept indices], ...] applied to a copy of `reference`.

    The kept indices matter for the shape only where a group spans several producers (a concatenation): they say
    how many channels each producer keeps. A spread step's entry holds its cuts instead
    (`netadapt.pruning.spread`).
    """
    model = copy.deepcopy(reference)
    for step, entry in enumerate(prune_history):
        if is_spread(entry):
            restore_spread(model, entry[2], example, f"pruning step {step} (a spread step)")
            continue
        group_name, width = entry[0], int(entry[1])
        kept = list(entry[2]) if len(entry) > 2 else list(range(width))
        groups = {g.name: g for g in channel_groups(model, example)}
        if group_name not in groups:
            raise RunError(f"cannot restore the pruned network: group {group_name!r} no longer exists")
        prune_group(model, groups[group_name], kept)
    return model


def reference_network(rd: RunDir, model: nn.Module, cfg: RunConfig, task: Any, device: torch.device,
                      train: Callable[..., Any], progress: bool, log: Callable[[str], None]) -> nn.Module:
    """The trained network to prune: `model` with the run's saved reference weights, or, the first time, as given
    or trained now by `train` (netadapt.pruning.finetune.finetune) if no checkpoint was configured."""
    path = rd.reference_checkpoint
    if path.is_file():
        model.load_state_dict(read_checkpoint(path)["state_dict"])
        return model.to(device)
    if not cfg.model.checkpoint and cfg.pretrain.steps > 0:
        log(f"no model.checkpoint: training the reference network ({cfg.pretrain.steps} steps)")
        train(model, task, cfg.pretrain, device=device, seed=cfg.seed, workers=cfg.data.workers, progress=progress,
              desc="pretrain")
    save_checkpoint(path, model, cfg.model, extra={"prune_history": []})
    return model.to(device)


def reference_metrics(rd: RunDir, reference: nn.Module, task: Any, device: torch.device) -> dict:
    """The reference's test and val metrics, measured once per run and kept in reference.json."""
    saved = rd.read_json("reference.json")
    if saved is None:
        saved = {"test": task.evaluate(reference, "test", device=device),
                 "val": task.evaluate(reference, "val", device=device)}
        write_json_atomic(rd.file("reference.json"), saved)
    return saved


def record_iteration(rd: RunDir, history: list[dict], prune_history: list, current: nn.Module, row: dict,
                     kept: list[int], model_cfg: Any) -> None:
    """An iteration's kept network (`row` in history.csv, `kept` its channel indices, or a spread step's cuts)
    checkpointed with the prune history so far, and history.csv written; its proposals' checkpoints go."""
    iteration = row["iteration"]
    history.append(row)
    prune_history.append([row["group"], int(row["width"]), kept])
    save_checkpoint(rd.iteration_checkpoint(iteration), current, model_cfg,
                    extra={"prune_history": prune_history, "iteration": iteration})
    rd.write_history(history)
    for path in (rd.best_proposal_checkpoint(iteration), rd.refined_proposal_checkpoint(iteration)):
        if path.exists():
            path.unlink()


def finished_prune_history(rd: RunDir, iterations: int) -> list:
    """What the finished iterations pruned, as stored in the last iteration's checkpoint."""
    if not iterations:
        return []
    history = read_checkpoint(rd.iteration_checkpoint(iterations - 1))["extra"].get("prune_history")
    if history is None or len(history) != iterations:
        raise RunError(f"{rd.iteration_checkpoint(iterations - 1)}: does not match history.csv "
                       f"({iterations} iterations); restore both or start a new run")
    return [list(entry) for entry in history]


def iteration_network(rd: RunDir, reference: nn.Module, prune_history: list, example: torch.Tensor,
                      device: torch.device) -> nn.Module:
    """The network the last finished iteration kept (a copy of the reference before the first)."""
    if not prune_history:
        return copy.deepcopy(reference)
    payload = read_checkpoint(rd.iteration_checkpoint(len(prune_history) - 1))
    model = restore_pruned(reference, prune_history, example)
    model.load_state_dict(payload["state_dict"])
    return model.to(device)
