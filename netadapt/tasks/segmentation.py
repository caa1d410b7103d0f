"""Semantic segmentation: per-pixel cross-entropy, mean IoU and pixel accuracy over a whole split.

The synthetic scenes carry a class map per image (floor, wall, ceiling, box, cylinder, sphere). IoU is
accumulated over the split in one confusion matrix (the usual convention, not a per-image mean); mean IoU
averages the classes that occur in the ground truth or the prediction.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.utils.data import Dataset

from netadapt.data.synthetic import CLASS_NAMES
from netadapt.errors import ModelError
from netadapt.plugins.tasks import register_task
from netadapt.tasks.evaluation import eval_batches

__all__ = ["SEGMENTATION_METRICS", "confusion_matrix", "segmentation_metrics", "SegmentationTask"]

SEGMENTATION_METRICS = ("miou", "pixel_acc")


def confusion_matrix(pred: torch.Tensor, target: torch.Tensor, num_classes: int) -> torch.Tensor:
    """counts[t, p]: pixels of true class t predicted as p (class maps of equal shape, int)."""
    if pred.shape != target.shape:
        raise ValueError(f"confusion_matrix: prediction {tuple(pred.shape)} and target {tuple(target.shape)} differ")
    index = target.reshape(-1).long() * num_classes + pred.reshape(-1).long()
    return torch.bincount(index, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def segmentation_metrics(counts: torch.Tensor) -> dict[str, float]:
    """Mean IoU (over classes present in truth or prediction) and pixel accuracy from a confusion matrix."""
    counts = counts.double()
    tp = counts.diag()
    union = counts.sum(0) + counts.sum(1) - tp
    present = union > 0
    miou = float((tp[present] / union[present]).mean()) if bool(present.any()) else float("nan")
    total = float(counts.sum())
    return {"miou": miou, "pixel_acc": float(tp.sum()) / total if total else float("nan")}


class SegmentationTask:
    """Segmentation of the synthetic scenes' class maps; the model outputs [N, num_classes, H, W] logits."""

    higher_is_better = {"miou": True, "pixel_acc": True}

    def __init__(self, cfg: Any):
        self.cfg = cfg
        self.metric = cfg.task.metric
        self.num_classes = len(CLASS_NAMES)
        self._datasets: dict[str, Dataset] = {}

    def dataset(self, split: str) -> Dataset:
        from netadapt.data import create_dataset

        if split not in self._datasets:
            self._datasets[split] = create_dataset(self.cfg, split, return_classes=True)
        return self._datasets[split]

    def loss(self, output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        if output.dim() != 4 or output.shape[1] != self.num_classes:
            raise ModelError(f"segmentation: the model outputs {tuple(output.shape)}, expected "
                             f"[N, {self.num_classes}, H, W] logits (one channel per class of the data set); "
                             f"set the model's output classes to {self.num_classes}")
        return F.cross_entropy(output, target.long())

    def distill_loss(self, output: torch.Tensor, teacher_output: torch.Tensor) -> torch.Tensor:
        """KL divergence from the teacher's class distribution to the network's, averaged over pixels."""
        return F.kl_div(F.log_softmax(output, 1), F.log_softmax(teacher_output, 1), log_target=True,
                        reduction="none").sum(1).mean()

    @torch.no_grad()
    def evaluate(self, model: nn.Module, split: str, device: torch.device | str = "cpu",
                 batch_size: int = 8) -> dict[str, float]:
        """Metrics over the whole split, in eval mode (restored afterwards)."""
        counts = torch.zeros(self.num_classes, self.num_classes, dtype=torch.long)
        for rgb, classes in eval_batches(model, self.dataset(split), batch_size, self.cfg.data.workers):
            pred = model(rgb.to(device)).argmax(dim=1).cpu()
            counts += confusion_matrix(pred, classes, self.num_classes)
        return segmentation_metrics(counts)

    def example_image(self, tensor: torch.Tensor, kind: str) -> tuple[np.ndarray, dict]:
        """What `netadapt plot --what examples` draws for a target ([H,W] classes) or an output (logits)."""
        classes = tensor if kind == "target" else tensor.argmax(dim=0)
        return classes.numpy(), {"cmap": "tab10", "vmin": 0, "vmax": 9, "interpolation": "nearest"}


@register_task("segmentation", metrics=SEGMENTATION_METRICS)
def _segmentation(cfg: Any) -> SegmentationTask:
    return SegmentationTask(cfg)
