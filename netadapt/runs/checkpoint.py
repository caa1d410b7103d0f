"""Checkpoints: a format tag, the model config, the widths manifest and a state_dict; nothing pickled.

Always written atomically and read with `torch.load(..., weights_only=True)`. Each checkpoint carries
`checksum`: "sha256:HEX" over its whole content (tensors by dtype, shape and bytes; everything else by type and
value), checked on every read, so a truncated, damaged or edited file is a ModelError naming it. A file holding
pickled Python objects (a saved nn.Module, a custom class) is refused, never unpickled. Checkpoints written before
checksums existed have none and load as before, unverified.
"""

from __future__ import annotations

import hashlib
import io
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

from netadapt.errors import ModelError
from netadapt.io import write_bytes_atomic
from netadapt.plugins.models import build_model
from netadapt.schema import to_dict

__all__ = ["CHECKPOINT_FORMAT", "save_checkpoint", "read_checkpoint", "load_checkpoint_into", "model_widths",
           "payload_checksum", "create_model"]

CHECKPOINT_FORMAT = "netadapt-checkpoint/1"
_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")
_FIX = "restore it from a copy (in a run directory, docs/long-runs.md says how to rewind past it)"


def _feed(digest: "hashlib._Hash", obj: Any) -> None:
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        digest.update(f"T{t.dtype}{list(t.shape)}:".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().data)
    elif isinstance(obj, dict):
        digest.update(b"{%d:" % len(obj))
        for key, value in obj.items():
            _feed(digest, key)
            _feed(digest, value)
        digest.update(b"}")
    elif isinstance(obj, (list, tuple)):
        digest.update(b"[%d:" % len(obj))
        for value in obj:
            _feed(digest, value)
        digest.update(b"]")
    elif obj is None or isinstance(obj, (bool, int, float, str)):
        digest.update(f"{type(obj).__name__}:{obj!r};".encode())
    else:
        raise ModelError(f"checkpoint: cannot store a {type(obj).__name__} ({obj!r:.60}); checkpoints hold only "
                         f"tensors, numbers, strings, lists and dicts")


def payload_checksum(payload: dict) -> str:
    """"sha256:HEX" of a checkpoint's content, its `checksum` entry left out."""
    digest = hashlib.sha256()
    _feed(digest, {k: v for k, v in payload.items() if k != "checksum"})
    return "sha256:" + digest.hexdigest()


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
    payload["checksum"] = payload_checksum(payload)
    buffer = io.BytesIO()
    torch.save(payload, buffer)  # in memory first, so a full disk is an OSError from our writer, not torch's
    write_bytes_atomic(path, buffer.getvalue())


def read_checkpoint(path: str | Path) -> dict:
    """Load and check a checkpoint file; anything that is not an intact netadapt checkpoint is a ModelError."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for truncated, corrupt or pickled files
        found = _GLOBAL.search(str(err)) if isinstance(err, pickle.UnpicklingError) else None
        if found:
            raise ModelError(f"{path}: refused: the file holds a pickled {found.group(1)} object, and netadapt never "
                             f"unpickles code from a file (only tensors, numbers, strings, lists and dicts); save the "
                             f"model's state_dict with netadapt.runs.checkpoint.save_checkpoint from a Python session "
                             f"you trust") from None
        raise ModelError(f"{path}: not a loadable netadapt checkpoint: truncated, damaged or not a checkpoint at all "
                         f"({_reason(err, path)}); {_FIX}") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ModelError(f"{path}: not a netadapt checkpoint (expected format tag {CHECKPOINT_FORMAT!r})")
    for key in ("model", "state_dict"):
        if key not in payload:
            raise ModelError(f"{path}: checkpoint lacks its {key!r} entry")
    stored = payload.get("checksum")
    if stored is not None and stored != payload_checksum(payload):
        raise ModelError(f"{path}: checksum mismatch: the checkpoint was changed or damaged after it was written; "
                         f"{_FIX}")
    return payload


def _reason(err: Exception, path: Path) -> str:
    if isinstance(err, EOFError):
        return "empty file" if path.stat().st_size == 0 else "unexpected end of file"
    if not zipfile.is_zipfile(path):
        return f"not a complete zip archive, {path.stat().st_size} bytes"
    text = str(err).strip()
    first = re.split(r"(?<=[.:])\s", text, maxsplit=1)[0] if text else type(err).__name__
    return first[:160].rstrip(".:")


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


def create_model(cfg: Any) -> nn.Module:
    """Build the model a run config (or its `model` section) describes, loading `model.checkpoint` if set.

    Fresh weights are drawn from torch's generator seeded with the run's `seed` (0 for a bare model section), so
    one config gives one network in every process; the caller's generator state is left as it was.

        >>> cfg = netadapt.load_config("experiments/unet-seg-quick.yaml")
        >>> model = netadapt.create_model(cfg)        # a registered model, or model.factory's
    """
    model = build_model(cfg)
    model_cfg = getattr(cfg, "model", cfg)
    if model_cfg.checkpoint:
        load_checkpoint_into(model, model_cfg.checkpoint, model_cfg)
    return model
