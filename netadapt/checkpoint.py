"""Checkpoints: a format tag, the model config, the widths manifest and a state_dict; nothing pickled.

Always written atomically and read with `torch.load(..., weights_only=True)`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from netadapt.errors import ModelError
from netadapt.io import atomic_path
from netadapt.schema import to_dict

__all__ = ["CHECKPOINT_FORMAT", "save_checkpoint", "read_checkpoint", "load_checkpoint_into", "model_widths"]

CHECKPOINT_FORMAT = "netadapt-checkpoint/1"


def model_widths(model: nn.Module) -> list[int] | None:
    """The model's widths manifest, if the model defines one (`widths` attribute)."""
    widths = getattr(model, "widths", None)
    return list(widths) if widths is not None else None


def save_checkpoint(path: str | Path, model: nn.Module, model_cfg: Any, extra: dict | None = None) -> None:
    """Write `model` with its config and widths; `extra` holds plain metadata (metrics, step...)."""
    model_dict = to_dict(model_cfg)
    model_dict["widths"] = model_widths(model)
    model_dict.pop("checkpoint", None)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "model": model_dict,
        "widths": model_widths(model),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "extra": dict(extra or {}),
    }
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)


def read_checkpoint(path: str | Path) -> dict:
    """Load and check a checkpoint file; anything that is not a netadapt checkpoint is a ModelError."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for corrupt or pickled files
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ModelError(f"{path}: not a loadable netadapt checkpoint ({reason[:200]})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"{path}: not a netadapt checkpoint (expected format tag {CHECKPOINT_FORMAT!r})")
    for key in ("model", "state_dict"):
        if key not in payload:
            raise ModelError(f"{path}: checkpoint lacks its {key!r} entry")
    return payload


def load_checkpoint_into(model: nn.Module, path: str | Path, model_cfg: Any | None = None) -> dict:
    """Load a checkpoint's weights into `model`; widths or keys that do not fit are a ModelError."""
    payload = read_checkpoint(path)
    saved_widths, widths = payload.get("widths"), model_widths(model)
    if saved_widths is not None and widths is not None and list(saved_widths) != widths:
        raise ModelError(
            f"{path}: checkpoint widths {list(saved_widths)} do not match the model's {widths}; "
            f"set model.widths to the checkpoint's widths"
        )
    if model_cfg is not None:
        saved = {k: v for k, v in payload["model"].items() if k not in ("widths", "checkpoint")}
        current = {k: v for k, v in to_dict(model_cfg).items() if k not in ("widths", "checkpoint")}
        diff = [k for k in sorted(set(saved) | set(current)) if saved.get(k) != current.get(k)]
        if diff:
            k = diff[0]
            raise ModelError(f"{path}: checkpoint has model.{k}={saved.get(k)!r} but the config has "
                             f"{current.get(k)!r}; make them agree")
    try:
        result = model.load_state_dict(payload["state_dict"], strict=False)
    except RuntimeError as err:
        detail = next((ln.strip() for ln in str(err).splitlines() if "size mismatch" in ln), str(err)[:200])
        raise ModelError(f"{path}: checkpoint does not fit the model ({detail})") from None
    problems = list(result.missing_keys) + list(result.unexpected_keys)
    if problems:
        raise ModelError(f"{path}: checkpoint does not fit the model (first mismatched key: {problems[0]})")
    return payload
