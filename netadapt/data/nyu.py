"""NYU Depth v2 in the sparse-to-dense / FastDepth h5 layout, split by whole scenes.

Layout: ROOT/train/<scene>/<id>.h5 and ROOT/val/official/<id>.h5, each file holding `rgb` (3, 480, 640)
uint8 and `depth` (480, 640) float32 metres. 'test' is val/official (the 654 images FastDepth reports on);
'val' is a seeded choice of whole training scenes, so no val image shares a room with a train image;
'train' is the other training scenes.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from netadapt.data.transforms import OUTPUT_SIZE, train_transform, val_transform
from netadapt.errors import DataError

__all__ = ["NYU_SHAPES", "NYUDepth", "held_out_scenes", "read_nyu_file", "split_files"]

NYU_SHAPES = {"rgb": (3, 480, 640), "depth": (480, 640)}
SPLITS = ("train", "val", "test")
LAYOUT = "ROOT/train/<scene>/<id>.h5 and ROOT/val/official/<id>.h5 (the sparse-to-dense h5 layout)"


def h5_files(folder: Path) -> list[Path]:
    """The .h5 files directly in folder, sorted by name."""
    return sorted(
        Path(entry.path) for entry in os.scandir(folder) if entry.is_file() and entry.name.endswith(".h5")
    )


def scene_folders(train_dir: Path) -> list[str]:
    """Names of the scene folders under ROOT/train, sorted."""
    return sorted(entry.name for entry in os.scandir(train_dir) if entry.is_dir())


def held_out_scenes(scenes: list[str], fraction: float, seed: int) -> set[str]:
    """The val scenes: round(fraction * n) of the sorted scenes (at least 1, at most n - 1), drawn with seed."""
    count = min(max(1, math.floor(fraction * len(scenes) + 0.5)), len(scenes) - 1)
    chosen = np.random.default_rng(seed).choice(len(scenes), size=count, replace=False)
    return {sorted(scenes)[i] for i in chosen}


def existing_folder(path: Path, split: str, expected: str) -> Path:
    """path, or DataError saying which split needs it and what it should hold."""
    if not path.is_dir():
        raise DataError(f"NYU {split} folder {path} does not exist; the {split} split reads {expected}")
    return path


def split_files(
    root: str | os.PathLike, split: str, val_scenes_fraction: float = 0.05, seed: int = 0
) -> list[Path]:
    """Sorted h5 files of split under root; cheap checks only (the files themselves are read later)."""
    root = Path(root)
    if split not in SPLITS:
        raise DataError(f"NYU split {split!r} is not one of 'train', 'val', 'test'; use one of those")
    if not root.is_dir():
        raise DataError(f"NYU root {root} does not exist; expected {LAYOUT}")
    if split == "test":
        folder = existing_folder(root / "val" / "official", split, f"{root}/val/official/<id>.h5")
        files = h5_files(folder)
    else:
        folder = existing_folder(root / "train", split, f"{root}/train/<scene>/<id>.h5")
        scenes = scene_folders(folder)
        if len(scenes) < 2:
            raise DataError(
                f"NYU train folder {folder} has {len(scenes)} scene folder(s); train and val split it by whole "
                f"scenes, so it needs at least 2"
            )
        if not 0 < val_scenes_fraction < 1:
            raise DataError(
                f"NYU val_scenes_fraction {val_scenes_fraction!r} is not in (0, 1); use e.g. 0.05"
            )
        val = held_out_scenes(scenes, val_scenes_fraction, seed)
        chosen = [s for s in scenes if (s in val) == (split == "val")]
        files = [path for scene in chosen for path in h5_files(folder / scene)]
    if not files:
        raise DataError(f"NYU {split} split has no .h5 files under {folder}; expected {LAYOUT}")
    return files


def read_nyu_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """rgb (3, 480, 640) uint8 and depth (480, 640) float32 of one h5 file, checked."""
    try:
        with h5py.File(path, "r") as f:
            for key, shape in NYU_SHAPES.items():
                if key not in f:
                    raise DataError(
                        f"NYU file {path} has no {key!r} dataset; expected 'rgb' {NYU_SHAPES['rgb']} "
                        f"uint8 and 'depth' {NYU_SHAPES['depth']} float32"
                    )
                if f[key].shape != shape:
                    raise DataError(f"NYU file {path} has {key} of shape {f[key].shape}, expected {shape}")
            if f["rgb"].dtype != np.uint8:
                raise DataError(f"NYU file {path} has rgb of dtype {f['rgb'].dtype}, expected uint8")
            rgb, depth = np.asarray(f["rgb"]), np.asarray(f["depth"], dtype=np.float32)
    except OSError as exc:
        raise DataError(f"NYU file {path} is not a readable HDF5 file ({exc}); download it again") from exc
    return rgb, depth


class NYUDepth(Dataset):
    """NYU Depth v2 pairs (rgb [3,H,W] in [0,1], depth [1,H,W] metres) through FastDepth's transforms.

    Augmentation randomness comes from np.random.default_rng([torch.initial_seed(), index]): DataLoader
    workers (each with its own torch seed) differ, and a run is reproducible under a fixed torch seed.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str,
        size: tuple[int, int] = OUTPUT_SIZE,
        augment: bool | None = None,
        val_scenes_fraction: float = 0.05,
        seed: int = 0,
    ):
        self.root = Path(root)
        self.split = split
        self.files = split_files(root, split, val_scenes_fraction, seed)
        self.size = (int(size[0]), int(size[1]))
        self.augment = split == "train" if augment is None else augment

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor]:
        if not 0 <= index < len(self.files):
            raise IndexError(f"NYU {self.split} index {index} is out of range [0, {len(self.files)})")
        rgb, depth = read_nyu_file(self.files[index])
        if not self.augment:
            return val_transform(rgb, depth, self.size)
        rng = np.random.default_rng([torch.initial_seed(), index])
        return train_transform(rgb, depth, self.size, rng)
