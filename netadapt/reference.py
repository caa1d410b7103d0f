"""The reference network: trained once (`netadapt train`, or first step of a run without model.checkpoint),
then evaluated (`netadapt eval`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from netadapt.checkpoint import read_checkpoint, save_checkpoint
from netadapt.config import RunConfig, dump_config
from netadapt.io import write_json_atomic, write_text_atomic
from netadapt.models import create_model
from netadapt.tasks import create_task
from netadapt.train import finetune, resolve_device

__all__ = ["train_reference", "evaluate_checkpoint", "model_config_of_checkpoint"]


def train_reference(cfg: RunConfig, out_dir: str | Path, progress: bool = True) -> dict:
    """Train the configured model with `pretrain:` settings; write model.pt, config.yaml and metrics.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg.device)
    model = create_model(cfg)
    task = create_task(cfg)
    write_text_atomic(out_dir / "config.yaml", dump_config(cfg))
    result = finetune(model, task, cfg.pretrain, device=device, seed=cfg.seed, workers=cfg.data.workers,
                      progress=progress, desc="pretrain")
    metrics = task.evaluate(model, "val", device=device)
    summary = {"steps": result.steps, "seconds": round(result.seconds, 2),
               "images_per_s": round(result.images_per_s, 2), "final_loss": result.final_loss,
               "val": metrics}
    save_checkpoint(out_dir / "model.pt", model, cfg.model, extra={"val": metrics, "steps": result.steps,
                                                                   "input_size": list(cfg.input_size)})
    write_json_atomic(out_dir / "metrics.json", summary)
    return summary


def model_config_of_checkpoint(cfg: RunConfig, path: str | Path):
    """The run config with its model section taken from the checkpoint (its widths included)."""
    from netadapt.config import _model_from_dict

    payload = read_checkpoint(path)
    model_cfg = _model_from_dict({k: v for k, v in payload["model"].items() if v is not None})
    return dataclasses.replace(cfg, model=dataclasses.replace(model_cfg, checkpoint=str(path)))


def evaluate_checkpoint(cfg: RunConfig, path: str | Path, split: str = "test") -> dict[str, Any]:
    """Metrics of the network stored in `path` on `split` of the configured task."""
    cfg = model_config_of_checkpoint(cfg, path)
    device = resolve_device(cfg.device)
    model = create_model(cfg).to(device)
    with torch.no_grad():
        return create_task(cfg).evaluate(model, split, device=device)
