"""Monocular depth: masked L1 loss and the FastDepth / sparse-to-dense metrics, per image then averaged.

Metrics are computed over valid pixels (ground truth > 0), in metres: RMSE, MAE, AbsRel, log10, and
delta1/2/3 (share of pixels with max(pred/gt, gt/pred) below 1.25, 1.25^2, 1.25^3). Predictions are clamped to
at least 1 mm before the log and ratio metrics, so a network that outputs 0 scores badly instead of NaN.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from netadapt.plugins.tasks import register_task
from netadapt.tasks.evaluation import eval_batches

__all__ = ["DEPTH_METRICS", "depth_metrics", "masked_l1_loss", "DepthTask", "HIGHER_IS_BETTER"]

DEPTH_METRICS = ("rmse", "mae", "absrel", "lg10", "delta1", "delta2", "delta3")
HIGHER_IS_BETTER = {"rmse": False, "mae": False, "absrel": False, "lg10": False,
                    "delta1": True, "delta2": True, "delta3": True}
MIN_DEPTH = 1e-3


def _as_image(x: Any) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).detach().double().cpu()
    while t.dim() > 2 and t.shape[0] == 1:
        t = t[0]
    if t.dim() != 2:
        raise ValueError(f"depth_metrics expects one image of shape [H,W], [1,H,W] or [1,1,H,W], got "
                         f"{tuple(torch.as_tensor(x).shape)}")
    return t


def depth_metrics(pred: Any, target: Any) -> dict[str, float]:
    """Metrics of one predicted depth image against its ground truth (metres); NaN if no pixel is valid."""
    pred, target = _as_image(pred), _as_image(target)
    if pred.shape != target.shape:
        raise ValueError(f"depth_metrics: prediction {tuple(pred.shape)} and target {tuple(target.shape)} differ")
    valid = target > 0
    if not bool(valid.any()):
        return {k: math.nan for k in DEPTH_METRICS}
    p, t = pred[valid], target[valid]
    diff = (p - t).abs()
    pc = p.clamp(min=MIN_DEPTH)
    ratio = torch.maximum(pc / t, t / pc)
    return {
        "rmse": float(diff.pow(2).mean().sqrt()),
        "mae": float(diff.mean()),
        "absrel": float((diff / t).mean()),
        "lg10": float((pc.log10() - t.log10()).abs().mean()),
        "delta1": float((ratio < 1.25).double().mean()),
        "delta2": float((ratio < 1.25 ** 2).double().mean()),
        "delta3": float((ratio < 1.25 ** 3).double().mean()),
    }


def masked_l1_loss(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over pixels with valid (positive) ground truth."""
    valid = target > 0
    if not bool(valid.any()):
        return output.sum() * 0.0
    return (output - target).abs()[valid].mean()


class DepthTask:
    """Depth estimation on the configured data set (synthetic scenes or NYU Depth v2)."""

    def __init__(self, cfg: Any):
        self.cfg = cfg
        self.metric = cfg.task.metric
        self.higher_is_better = HIGHER_IS_BETTER
        self._datasets: dict[str, Dataset] = {}

    def dataset(self, split: str) -> Dataset:
        from netadapt.data import create_dataset

        if split not in self._datasets:
            self._datasets[split] = create_dataset(self.cfg, split)
        return self._datasets[split]

    def loss(self, output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return masked_l1_loss(output, target)

    @torch.no_grad()
    def evaluate(self, model: nn.Module, split: str, device: torch.device | str = "cpu",
                 batch_size: int = 8) -> dict[str, float]:
        """Average of per-image metrics over the whole split, in eval mode (restored afterwards)."""
        totals = dict.fromkeys(DEPTH_METRICS, 0.0)
        count = 0
        for rgb, depth in eval_batches(model, self.dataset(split), batch_size, self.cfg.data.workers):
            pred = model(rgb.to(device)).float().cpu()
            for i in range(pred.shape[0]):
                m = depth_metrics(pred[i], depth[i])
                if math.isnan(m["rmse"]):
                    continue
                for k in DEPTH_METRICS:
                    totals[k] += m[k]
                count += 1
        return {k: (v / count if count else math.nan) for k, v in totals.items()}

    def example_image(self, tensor: torch.Tensor, kind: str) -> tuple[np.ndarray, dict]:
        """What `netadapt plot --what examples` draws for a target or an output ([1,H,W] depth in metres)."""
        return tensor[0].clamp(min=0).numpy(), {"cmap": "viridis", "vmin": 0}


@register_task("depth", metrics=DEPTH_METRICS)
def _depth(cfg: Any) -> DepthTask:
    return DepthTask(cfg)
