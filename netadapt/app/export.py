"""`netadapt export`: a checkpoint or model to an ONNX file that ONNX Runtime runs (batch 1, static shapes)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from netadapt.latency.runtimes.onnx import export_onnx_file

__all__ = ["export_onnx_file", "export_checkpoint", "checkpoint_model"]


def checkpoint_model(checkpoint: str | Path):
    """The network a checkpoint describes, rebuilt with its weights, and its input size (H, W).

    A model with a widths manifest is rebuilt at its widths; one without (a `model.factory` model, say) is
    rebuilt unpruned and pruned again by the checkpoint's pruning history.
    """
    import torch

    from netadapt.app.reference import model_config_of_checkpoint
    from netadapt.pruning.engine import restore_pruned
    from netadapt.runs.checkpoint import create_model, read_checkpoint
    from netadapt.runs.config import config_from_dict

    payload = read_checkpoint(checkpoint)
    extra = payload.get("extra", {})
    input_size = tuple(extra.get("input_size", [224, 224]))
    cfg = model_config_of_checkpoint(config_from_dict({"input_size": list(input_size)}), checkpoint)
    history = extra.get("prune_history") or []
    if payload.get("widths") is not None or not history:
        return create_model(cfg), input_size
    unpruned = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, checkpoint=None))
    model = restore_pruned(create_model(unpruned), history, torch.zeros(1, 3, *input_size))
    model.load_state_dict(payload["state_dict"])
    return model, input_size


def export_checkpoint(checkpoint: str | Path, onnx_path: str | Path) -> Path:
    """Rebuild the network a checkpoint describes (`checkpoint_model`) and export it to ONNX."""
    model, input_size = checkpoint_model(checkpoint)
    return export_onnx_file(model, input_size, onnx_path)
