"""FastDepth's NYU Depth v2 input transforms, in numpy and torch (no scipy, whose imresize is gone).

They follow sparse-to-dense / FastDepth: validation resizes the 480x640 frame to 250x333, crops the
central 228x304 and resizes that to the output size, all nearest-neighbour; training adds a random
rotation, scale and horizontal flip to the geometry and colour jitter to the rgb.

Layout: rgb is uint8, either (3, H, W) as stored in the h5 files or (H, W, 3); depth is (H, W) metres.
Outputs are torch float32 tensors: rgb [3, h, w] in [0, 1] and depth [1, h, w] in metres (0 = no data).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from netadapt.errors import DataError

__all__ = [
    "CROP_SIZE",
    "OUTPUT_SIZE",
    "RESIZE_HEIGHT",
    "center_crop",
    "color_jitter",
    "horizontal_flip",
    "resize_nearest",
    "rotate_nearest",
    "train_transform",
    "val_transform",
]

RESIZE_HEIGHT = 250  # first step: the 480x640 frame becomes 250x333
CROP_SIZE = (228, 304)
OUTPUT_SIZE = (224, 224)
MAX_SCALE = 1.5
MAX_ROTATION_DEG = 5.0
JITTER = 0.4  # brightness, contrast and saturation factors are drawn from [1 - JITTER, 1 + JITTER]
# ITU-R 601 luma weights, as PIL's convert("L") uses for grey levels.
LUMA = np.array([0.299, 0.587, 0.114], np.float32)


def resize_nearest(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """image (H, W, ...) resized to size (h, w) by nearest neighbour, sampling at pixel centres like PIL."""
    in_h, in_w = image.shape[:2]
    out_h, out_w = size
    # floor((i + 0.5) * in / out), in integers so no rounding can shift a row.
    rows = ((2 * np.arange(out_h) + 1) * in_h) // (2 * out_h)
    cols = ((2 * np.arange(out_w) + 1) * in_w) // (2 * out_w)
    return image.take(rows, axis=0).take(cols, axis=1)  # two 1D takes are much faster than one 2D index


def scaled_size(shape: tuple[int, ...], factor: float) -> tuple[int, int]:
    """(H, W) times factor, truncated, as scipy's imresize did for a float size."""
    return int(shape[0] * factor), int(shape[1] * factor)


def rotate_nearest(image: np.ndarray, angle_deg: float) -> np.ndarray:
    """image (H, W, ...) rotated counter-clockwise by angle_deg about its centre; uncovered pixels are 0."""
    h, w = image.shape[:2]
    cy, cx = (h - 1) / 2, (w - 1) / 2
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    y = cy - np.arange(h, dtype=np.float64)[:, None]  # up is positive
    x = np.arange(w, dtype=np.float64)[None, :] - cx
    # Each output pixel takes the input pixel nearest to it rotated back by -angle.
    src_col = np.floor(cx + c * x + s * y + 0.5).astype(np.int64)
    src_row = np.floor(cy - (c * y - s * x) + 0.5).astype(np.int64)
    inside = (src_row >= 0) & (src_row < h) & (src_col >= 0) & (src_col < w)
    out = image[np.clip(src_row, 0, h - 1), np.clip(src_col, 0, w - 1)]
    out[~inside] = 0
    return out


def center_crop(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The central size (h, w) window of image (H, W, ...); offsets rounded as sparse-to-dense does."""
    h, w = image.shape[:2]
    top, left = round((h - size[0]) / 2), round((w - size[1]) / 2)
    if top < 0 or left < 0:
        raise DataError(
            f"cannot crop {size} from an image of size {(h, w)}; the image must be at least that big"
        )
    return image[top : top + size[0], left : left + size[1]]


def horizontal_flip(image: np.ndarray) -> np.ndarray:
    """image (H, W, ...) mirrored left to right."""
    return image[:, ::-1]


def grey(rgb: np.ndarray) -> np.ndarray:
    """Luma (H, W, 1) of rgb (H, W, 3)."""
    return (rgb @ LUMA)[..., None]


def color_jitter(rgb: np.ndarray, rng: np.random.Generator, strength: float = JITTER) -> np.ndarray:
    """rgb (H, W, 3) float in [0, 1] with random brightness, contrast and saturation, applied in random order.

    Each factor is uniform in [1 - strength, 1 + strength]; like PIL's ImageEnhance, brightness blends with
    black, contrast with the mean grey level and saturation with the grey image; results are clipped to [0, 1].
    """
    factors = rng.uniform(max(0.0, 1 - strength), 1 + strength, size=3)
    out = rgb.astype(np.float32)
    for op in rng.permutation(3):
        f = np.float32(factors[op])
        if op == 0:
            out = out * f
        elif op == 1:
            mean = np.float32(grey(out).mean())
            out = mean + f * (out - mean)
        else:
            g = grey(out)
            out = g + f * (out - g)
        out = np.clip(out, 0, 1)
    return out


def as_hwc(rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """rgb as (H, W, 3) uint8, accepting (3, H, W) or (H, W, 3) where (H, W) is depth's shape."""
    rgb, depth = np.asarray(rgb), np.asarray(depth)
    if depth.ndim != 2:
        raise DataError(f"depth has shape {depth.shape}, expected (H, W); pass one depth map in metres")
    if rgb.dtype != np.uint8:
        raise DataError(
            f"rgb has dtype {rgb.dtype}, expected uint8; pass the 8-bit image as stored in the h5 file"
        )
    if rgb.shape == (3, *depth.shape):
        return rgb.transpose(1, 2, 0)
    if rgb.shape == (*depth.shape, 3):
        return rgb
    raise DataError(
        f"rgb has shape {rgb.shape} and depth {depth.shape}; expected rgb (3, H, W) or (H, W, 3) with depth (H, W)"
    )


def to_tensors(rgb01: np.ndarray, depth: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """(H, W, 3) float rgb and (H, W) depth as contiguous float32 tensors [3, H, W] and [1, H, W]."""
    rgb_chw = np.ascontiguousarray(rgb01.transpose(2, 0, 1), dtype=np.float32)
    depth_1hw = np.ascontiguousarray(depth[None], dtype=np.float32)
    return torch.from_numpy(rgb_chw), torch.from_numpy(depth_1hw)


def val_transform(
    rgb: np.ndarray, depth: np.ndarray, out_size: tuple[int, int] = OUTPUT_SIZE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Resize to height 250, centre-crop 228x304, resize to out_size (all nearest); rgb / 255."""
    image = as_hwc(rgb, depth)
    depth = np.asarray(depth, np.float32)
    first = scaled_size(depth.shape, RESIZE_HEIGHT / depth.shape[0])
    outputs = []
    for array in (image, depth):
        array = resize_nearest(array, first)
        array = center_crop(array, CROP_SIZE)
        outputs.append(resize_nearest(array, out_size))
    return to_tensors(outputs[0].astype(np.float32) / np.float32(255), outputs[1])


def train_transform(
    rgb: np.ndarray, depth: np.ndarray, out_size: tuple[int, int], rng: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """FastDepth's training augmentation: resize to height 250, rotate, scale by s, centre-crop, flip, resize.

    Draws s ~ U[1, 1.5] (depth is divided by s: a nearer-looking scene), angle ~ U[-5, 5] degrees and a
    flip with p = 0.5, in that order, then colour jitter for the rgb only.
    """
    image = as_hwc(rgb, depth)
    scale = rng.uniform(1.0, MAX_SCALE)
    angle = rng.uniform(-MAX_ROTATION_DEG, MAX_ROTATION_DEG)
    flip = rng.uniform(0.0, 1.0) < 0.5
    depth = np.asarray(depth, np.float32) / np.float32(scale)
    first = scaled_size(depth.shape, RESIZE_HEIGHT / depth.shape[0])
    outputs = []
    for array in (image, depth):
        array = resize_nearest(array, first)
        array = rotate_nearest(array, angle)
        array = resize_nearest(array, scaled_size(array.shape, scale))
        array = center_crop(array, CROP_SIZE)
        if flip:
            array = horizontal_flip(array)
        outputs.append(resize_nearest(array, out_size))
    rgb01 = color_jitter(outputs[0].astype(np.float32) / np.float32(255), rng)
    return to_tensors(rgb01, outputs[1])
