"""`netadapt export`: a checkpoint or model to an ONNX file that ONNX Runtime runs (batch 1, static shapes)."""

from __future__ import annotations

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
    """Rebuild the network a checkpoint describes (its model config and widths) and export it to ONNX."""
    from netadapt.checkpoint import read_checkpoint
    from netadapt.config import config_from_dict
    from netadapt.errors import ModelError
    from netadapt.models import create_model
    from netadapt.reference import model_config_of_checkpoint

    payload = read_checkpoint(checkpoint)
    extra = payload.get("extra", {})
    if payload.get("widths") is None and extra.get("prune_history"):
        raise ModelError(f"{checkpoint}: this model has no widths manifest, so its pruned shape cannot be rebuilt "
                         f"from the file alone; export it from Python with netadapt.export.export_onnx_file")
    input_size = list(extra.get("input_size", [224, 224]))
    cfg = model_config_of_checkpoint(config_from_dict({"input_size": input_size}), checkpoint)
    return export_onnx_file(create_model(cfg), tuple(input_size), onnx_path)
