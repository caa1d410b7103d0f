"""Data sets: procedurally rendered indoor scenes (the embedded default) and NYU Depth v2."""

from __future__ import annotations

from typing import Any

from torch.utils.data import Dataset

from netadapt.errors import ConfigError

__all__ = ["SPLITS", "create_dataset"]

SPLITS = ("train", "val", "test")


def create_dataset(cfg: Any, split: str, return_classes: bool = False) -> Dataset:
    """The `split` (train|val|test) of the data set a run config names; items are (rgb [3,H,W], target).

    `val` is the held-out split NetAdapt scores proposals on, never the test split. The target is depth
    [1,H,W] in metres, or with `return_classes` (synthetic scenes only) the class map [H,W].
    """
    if split not in SPLITS:
        raise ConfigError(f"split: unknown split {split!r} (allowed: {', '.join(SPLITS)})")
    data = cfg.data
    size = tuple(cfg.input_size)
    if data.name == "synthetic":
        from netadapt.data.synthetic import SyntheticScenes

        count = {"train": data.train_samples, "val": data.val_samples, "test": data.test_samples}[split]
        return SyntheticScenes(split, size, count, seed=data.seed, return_classes=return_classes,
                               cache_dir=data.cache_dir)
    if data.name == "nyu":
        if return_classes:
            raise ConfigError("data.name: nyu has no class maps; segmentation needs data.name=synthetic")
        from netadapt.data.nyu import NYUDepth

        return NYUDepth(data.root, split, size=size, seed=data.seed)
    raise ConfigError(f"data.name: unknown data set {data.name!r} (allowed: synthetic, nyu)")
