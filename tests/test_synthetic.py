"""The synthetic scene data set: determinism, disjoint splits, array contracts, cache and errors."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from netadapt.data import synthetic
from netadapt.data.synthetic import CLASS_NAMES, SyntheticScenes, render_split_sample, scene_seed
from netadapt.errors import DataError

REPO = Path(__file__).resolve().parents[1]
H, W = 48, 64


def digest(sample) -> str:
    """Hash of every byte of a sample's three arrays."""
    h = hashlib.sha256()
    for array in (sample.rgb, sample.depth, sample.classes):
        h.update(
            str(array.dtype).encode() + str(array.shape).encode() + np.ascontiguousarray(array).tobytes()
        )
    return h.hexdigest()


def test_sample_is_bit_identical_in_another_process(tmp_path):
    out = tmp_path / "other.npz"
    code = (
        "import sys, numpy as np;"
        "from netadapt.data.synthetic import render_split_sample;"
        "s = render_split_sample(7, 'val', 5, 48, 64);"
        "np.savez(sys.argv[1], rgb=s.rgb, depth=s.depth, classes=s.classes)"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    subprocess.run([sys.executable, "-c", code, str(out)], check=True, env=env, cwd=REPO, timeout=120)
    with np.load(out, allow_pickle=False) as other:
        theirs = synthetic.SceneSample(other["rgb"], other["depth"], other["classes"])
    assert digest(theirs) == digest(render_split_sample(7, "val", 5, H, W))


def test_rendering_twice_in_process_is_identical():
    assert digest(render_split_sample(0, "train", 3, H, W)) == digest(
        render_split_sample(0, "train", 3, H, W)
    )


def test_splits_and_seeds_give_different_scenes():
    seeds = {scene_seed(0, split, 0) for split in ("train", "val", "test")}
    assert len(seeds) == 3
    digests = {digest(render_split_sample(0, split, 0, H, W)) for split in ("train", "val", "test")}
    digests.add(digest(render_split_sample(1, "train", 0, H, W)))
    digests.add(digest(render_split_sample(0, "train", 1, H, W)))
    assert len(digests) == 5


def test_dataset_shapes_dtypes_and_ranges():
    data = SyntheticScenes("train", (H, W), num_samples=6)
    assert len(data) == 6
    for index in range(len(data)):
        rgb, depth = data[index]
        assert rgb.shape == (3, H, W) and rgb.dtype == torch.float32
        assert depth.shape == (1, H, W) and depth.dtype == torch.float32
        assert torch.isfinite(rgb).all() and torch.isfinite(depth).all()
        assert 0 <= rgb.min() and rgb.max() <= 1
        assert 0.1 < depth.min() and depth.max() < 15


def test_class_targets_are_in_range_with_floor_and_wall_in_a_typical_sample():
    data = SyntheticScenes("train", (96, 128), num_samples=1, return_classes=True)
    rgb, classes = data[0]
    assert rgb.shape == (3, 96, 128)
    assert classes.shape == (96, 128) and classes.dtype == torch.int64
    assert 0 <= classes.min() and classes.max() < len(CLASS_NAMES)
    present = set(classes.unique().tolist())
    assert {CLASS_NAMES.index("floor"), CLASS_NAMES.index("wall")} <= present
    assert present & {CLASS_NAMES.index(name) for name in ("box", "cylinder", "sphere")}


def test_depth_is_z_along_the_optical_axis_not_ray_length():
    # An empty room seen level and square-on: the far wall is one plane of constant z-depth.
    room = synthetic.Room(width=4.0, height=3.0, depth=6.0)
    paint = synthetic.Texture("solid", (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), 1.0, False, 0.5, (0.0, 0.0))
    camera = synthetic.Camera(position=(0.0, 1.5, 1.0), yaw=0.0, pitch=0.0)
    lamp = synthetic.Light((0.0, 2.5, 3.0), 0.5)
    scene = synthetic.Scene(room, (paint,) * 6, (), (lamp,), 0.3, camera)
    sample = synthetic.render(scene, 60, 80)
    far_wall = sample.depth[0, 20:40, 25:55]  # the centre of the view, well inside the far wall
    assert np.all(far_wall == np.float32(5.0))
    assert (sample.classes[20:40, 25:55] == CLASS_NAMES.index("wall")).all()


def test_cache_round_trip_is_identical(tmp_path):
    cached = SyntheticScenes(
        "val", (H, W), num_samples=2, seed=3, return_classes=True, cache_dir=str(tmp_path)
    )
    first = cached[1]
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == [f"synthetic-v{synthetic.RENDERER_VERSION}-seed3-val-{H}x{W}-0000001.npz"]
    again = SyntheticScenes(  # read back from the file
        "val", (H, W), num_samples=2, seed=3, return_classes=True, cache_dir=str(tmp_path)
    )[1]
    fresh = SyntheticScenes("val", (H, W), num_samples=2, seed=3, return_classes=True)[1]
    for a, b, c in zip(first, again, fresh):
        assert torch.equal(a, b) and torch.equal(a, c)
    depth_view = SyntheticScenes("val", (H, W), num_samples=2, seed=3, cache_dir=str(tmp_path))[1]
    assert torch.equal(depth_view[1], torch.from_numpy(render_split_sample(3, "val", 1, H, W).depth))


def test_held_out_items_are_rendered_once_and_train_items_every_time(monkeypatch):
    calls = []

    def counted(seed, split, index, height, width):
        calls.append((split, index))
        return render_split_sample(seed, split, index, height, width)

    monkeypatch.setattr(synthetic, "render_split_sample", counted)
    val = SyntheticScenes("val", (H, W), num_samples=2)
    first, again = val[1], val[1]
    assert calls == [("val", 1)]
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    again[0].zero_()  # an item handed out is the caller's own
    assert torch.equal(val[1][0], first[0])
    train = SyntheticScenes("train", (H, W), num_samples=2)
    train[0], train[0]
    assert calls == [("val", 1), ("train", 0), ("train", 0)]


def test_held_out_items_beyond_the_memory_limit_are_rendered_each_time(monkeypatch):
    calls = []

    def counted(seed, split, index, height, width):
        calls.append(index)
        return render_split_sample(seed, split, index, height, width)

    monkeypatch.setattr(synthetic, "render_split_sample", counted)
    one_item = 3 * H * W * 4 + H * W * 4  # rgb and depth, float32
    monkeypatch.setattr(synthetic, "HELD_OUT_MEMORY_BYTES", one_item)
    test = SyntheticScenes("test", (H, W), num_samples=2)
    for _ in range(2):
        test[0], test[1]
    assert calls == [0, 1, 1]


def test_corrupt_cache_file_is_a_data_error(tmp_path):
    data = SyntheticScenes("test", (H, W), num_samples=1, cache_dir=str(tmp_path))
    Path(data.cache_path(0)).write_bytes(b"not an npz file")
    with pytest.raises(DataError, match="is unreadable .*; delete it to render it again"):
        data[0]


def test_bad_split_message():
    with pytest.raises(DataError) as error:
        SyntheticScenes("training", (H, W), num_samples=1)
    assert (
        str(error.value)
        == "synthetic split 'training' is not one of 'train', 'val', 'test'; use one of those"
    )


def test_index_out_of_range():
    data = SyntheticScenes("train", (H, W), num_samples=2)
    with pytest.raises(IndexError):
        data[2]
    with pytest.raises(IndexError):
        data[-1]


def test_bad_size_message():
    with pytest.raises(DataError) as error:
        SyntheticScenes("train", (224,), num_samples=1)
    assert str(error.value) == (
        "synthetic size (224,) is not (height, width) in positive ints; use e.g. (224, 224)"
    )
