"""A long fine-tune that survives a kill: its state is saved every so many steps, and a later call continues it.

The long-term fine-tune of a run and the head-to-head's fine-tunes take most of an hour on a CPU; a kill near
their end used to cost all of it. `checkpointed_finetune` trains in stages of `every` steps, writes the network
with its optimizer's and schedule's state after each stage, and on the next call continues from the last stage on
the batches the uninterrupted fine-tune would have seen (`finetune`'s resume). The finished network goes to its
own file and the state file is removed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from torch import nn

from netadapt.errors import ConfigError
from netadapt.pruning.finetune import TrainState, finetune
from netadapt.runs.checkpoint import read_checkpoint, save_checkpoint

__all__ = ["CHECKPOINT_EVERY", "LONG_TERM_STATE", "checkpointed_finetune", "state_path_for"]

CHECKPOINT_EVERY = 500  # steps between saved states: a few seconds of writing against minutes of training
LONG_TERM_STATE = "long-term.state.pt"  # a run's unfinished long-term fine-tune, in its checkpoints/ folder


def state_path_for(out_path: str | Path) -> Path:
    """Where the unfinished fine-tune of `out_path` keeps its state: `NAME.state.pt` beside it."""
    out_path = Path(out_path)
    return out_path.with_name(f"{out_path.stem}.state.pt")


def checkpointed_finetune(model: nn.Module, task: Any, cfg: Any, out_path: str | Path, model_cfg: Any, *,
                          seed: int, extra: dict | None = None, state_path: str | Path | None = None,
                          every: int = CHECKPOINT_EVERY, **finetune_kwargs: Any) -> int:
    """Fine-tune `model` in place for `cfg.steps` steps and save it to `out_path` with `extra`.

    Every `every` steps the network and the training state go to `state_path` (by default
    `state_path_for(out_path)`). A call that finds that file continues from it, if it was written for the same
    recipe, seed and `extra`; one written for another is an error that names it. Returns the step this call
    started from (0 for a fresh fine-tune). `finetune_kwargs` go to `finetune` (device, workers, progress, desc,
    teacher).
    """
    if every < 1:
        raise ConfigError(f"checkpointed_finetune: every must be at least 1 step, got {every}")
    state_path = Path(state_path) if state_path is not None else state_path_for(out_path)
    key = {"recipe": dataclasses.asdict(cfg), "seed": seed, "extra": dict(extra or {})}
    state = _read_state(state_path, model, key) if state_path.is_file() else None
    started = step = state.step if state is not None else 0
    while step < cfg.steps:
        stop = min(cfg.steps, (step // every + 1) * every)
        state = finetune(model, task, cfg, seed=seed, resume=state, stop_at=stop, **finetune_kwargs).state
        step = state.step
        if step < cfg.steps:
            save_checkpoint(state_path, model, model_cfg, extra={**key, "train_state": {
                "step": step, "optimizer": state.optimizer, "scheduler": state.scheduler}})
    save_checkpoint(out_path, model, model_cfg, extra=dict(extra or {}))
    state_path.unlink(missing_ok=True)
    return started


def _read_state(path: Path, model: nn.Module, key: dict) -> TrainState:
    payload = read_checkpoint(path)
    saved = payload["extra"]
    if {k: saved.get(k) for k in key} != key:
        raise ConfigError(f"{path}: an unfinished fine-tune of another network, recipe or seed; delete it to start "
                          f"this one afresh")
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as err:
        raise ConfigError(f"{path}: its network does not fit this one ({str(err).splitlines()[0]}); delete it to "
                          f"start this fine-tune afresh") from None
    raw = saved["train_state"]
    return TrainState(step=int(raw["step"]), optimizer=raw["optimizer"], scheduler=raw["scheduler"])
