"""`netadapt export`: a checkpoint or model to an ONNX file that ONNX Runtime runs (batch 1, static shapes)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from torch import nn

from netadapt.io import atomic_path
from netadapt.runtimes.onnx import export_onnx

__all__ = ["export_onnx_file"]


def export_onnx_file(model: nn.Module, input_size: tuple[int, int], path: str | Path) -> Path:
    """Write `model` as ONNX to `path` atomically and return the path."""
    data = export_onnx(model, input_size)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def export_checkpoint(checkpoint: str | Path, onnx_path: str | Path) -> Path:
    """Rebuild the network a checkpoint describes and export it to ONNX.

    A model with a widths manifest is rebuilt at its widths; one without (a `model.factory` model, say) is
    rebuilt unpruned and pruned again by the checkpoint's pruning history.
    """
    import torch

    from netadapt.checkpoint import read_checkpoint
    from netadapt.config import config_from_dict
    from netadapt.engine import restore_pruned
    from netadapt.models import create_model
    from netadapt.reference import model_config_of_checkpoint

    payload = read_checkpoint(checkpoint)
    extra = payload.get("extra", {})
    input_size = list(extra.get("input_size", [224, 224]))
    cfg = model_config_of_checkpoint(config_from_dict({"input_size": input_size}), checkpoint)
    history = extra.get("prune_history") or []
    if payload.get("widths") is not None or not history:
        return export_onnx_file(create_model(cfg), tuple(input_size), onnx_path)
    unpruned = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, checkpoint=None))
    model = restore_pruned(create_model(unpruned), history, torch.zeros(1, 3, *input_size))
    model.load_state_dict(payload["state_dict"])
    return export_onnx_file(model, tuple(input_size), onnx_path)
