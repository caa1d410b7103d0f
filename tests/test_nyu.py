"""NYU Depth v2 loading (sparse-to-dense h5 layout, scene splits, errors) and FastDepth's transforms."""

import h5py
import numpy as np
import pytest
import torch

from netadapt.data import transforms
from netadapt.data.nyu import NYUDepth, held_out_scenes, split_files
from netadapt.data.transforms import horizontal_flip, train_transform, val_transform
from netadapt.errors import DataError

ROWS, COLS = np.mgrid[0:480, 0:640]


def write_h5(path, rgb=None, depth=None, drop=(), **extra):
    """One NYU file; rgb and depth default to a plain grey image at 2 m; keys in drop are left out."""
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {
        "rgb": np.full((3, 480, 640), 128, np.uint8) if rgb is None else rgb,
        "depth": np.full((480, 640), 2.0, np.float32) if depth is None else depth,
        **extra,
    }
    with h5py.File(path, "w") as f:
        for key, value in arrays.items():
            if key not in drop:
                f.create_dataset(key, data=value)


def tiny_root(tmp_path, scenes=10, per_scene=2, test_files=3):
    """A layout whose files are empty placeholders: enough for split assignment, which reads no file."""
    root = tmp_path / "nyu"
    for s in range(scenes):
        for i in range(per_scene):
            path = root / "train" / f"scene_{s:02d}" / f"{i:05d}.h5"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.touch()
    official = root / "val" / "official"
    official.mkdir(parents=True)
    for i in range(test_files):
        (official / f"{i:05d}.h5").touch()
    (official / "notes.txt").touch()
    return root


def scene_of(path):
    return path.parent.name


def test_split_assignment(tmp_path):
    root = tiny_root(tmp_path, scenes=40, per_scene=2, test_files=3)
    test, val, train = (split_files(root, split) for split in ("test", "val", "train"))
    assert [p.name for p in test] == ["00000.h5", "00001.h5", "00002.h5"]
    val_scenes, train_scenes = {scene_of(p) for p in val}, {scene_of(p) for p in train}
    assert len(val_scenes) == 2  # 5% of 40 scenes
    assert not val_scenes & train_scenes
    assert val_scenes | train_scenes == {f"scene_{s:02d}" for s in range(40)}
    assert len(val) + len(train) == 80
    assert split_files(root, "val") == val  # fixed for a seed
    assert {scene_of(p) for p in split_files(root, "val", seed=1)} != val_scenes


def test_val_holds_out_at_least_one_scene_and_leaves_one_for_train():
    assert len(held_out_scenes(["a", "b", "c"], 0.05, seed=0)) == 1
    assert len(held_out_scenes(["a", "b"], 0.9, seed=0)) == 1


def test_val_transform_shapes_and_ranges():
    rgb = np.random.default_rng(0).integers(0, 256, (3, 480, 640)).astype(np.uint8)
    depth = np.random.default_rng(1).uniform(0.5, 9.0, (480, 640)).astype(np.float32)
    out_rgb, out_depth = val_transform(rgb, depth, (224, 224))
    assert out_rgb.shape == (3, 224, 224) and out_rgb.dtype == torch.float32
    assert out_depth.shape == (1, 224, 224) and out_depth.dtype == torch.float32
    assert 0 <= out_rgb.min() and out_rgb.max() <= 1
    assert 0.5 <= out_depth.min() and out_depth.max() <= 9.0


def test_val_transform_is_nearest_resize_crop_resize():
    depth = (ROWS * 1000 + COLS).astype(np.float32)  # each value names its source pixel
    _, out = val_transform(np.zeros((480, 640, 3), np.uint8), depth)
    out = out[0].numpy()
    # 480x640 -> 250x333 -> rows 11..238, cols 14..317 -> 224x224, each nearest at pixel centres.
    assert out[0, 0] == 22 * 1000 + 27
    assert out[223, 223] == 457 * 1000 + 610
    y, x = np.arange(224), np.arange(224)
    rows = ((2 * (11 + (2 * y + 1) * 228 // 448) + 1) * 480) // 500
    cols = ((2 * (14 + (2 * x + 1) * 304 // 448) + 1) * 640) // 666
    np.testing.assert_array_equal(out, depth[rows[:, None], cols[None, :]])


def test_rgb_layouts_give_the_same_result():
    rgb = np.random.default_rng(2).integers(0, 256, (3, 480, 640)).astype(np.uint8)
    depth = np.ones((480, 640), np.float32)
    chw, _ = val_transform(rgb, depth)
    hwc, _ = val_transform(rgb.transpose(1, 2, 0).copy(), depth)
    assert torch.equal(chw, hwc)
    assert torch.equal(chw, val_transform(rgb, depth)[0])


def test_train_transform_divides_depth_by_the_scale():
    d = 4.0
    rgb = np.full((3, 480, 640), 100, np.uint8)
    depth = np.full((480, 640), d, np.float32)
    for seed in range(5):
        _, out = train_transform(rgb, depth, (224, 224), np.random.default_rng(seed))
        valid = out[out > 0]  # rotation leaves 0 (no data) in uncovered corners
        assert valid.numel() > 0.95 * out.numel()
        scale = np.random.default_rng(seed).uniform(1.0, 1.5)  # the first draw is the scale
        assert torch.allclose(valid, torch.tensor(d / scale, dtype=torch.float32))
        assert d / 1.5 <= valid.mean() <= d


def test_horizontal_flip_mirrors_left_to_right():
    image = np.arange(12).reshape(2, 6)
    np.testing.assert_array_equal(horizontal_flip(image), image[:, ::-1])
    rgb = np.arange(36).reshape(2, 6, 3)
    np.testing.assert_array_equal(horizontal_flip(rgb)[:, 0], rgb[:, -1])


def test_rgb_and_depth_flip_together():
    # Grey rgb that brightens to the right as depth grows: jitter keeps that order, a flip reverses both.
    depth = (1.0 + COLS / 160.0).astype(np.float32)
    rgb = np.repeat((COLS * 255 // 639).astype(np.uint8)[None], 3, axis=0)
    trends = []
    for seed in range(12):
        out_rgb, out_depth = train_transform(rgb, depth, (224, 224), np.random.default_rng(seed))
        row_rgb, row_depth = out_rgb[0, 112].numpy(), out_depth[0, 112].numpy()
        keep = row_depth > 0
        assert np.corrcoef(row_rgb[keep], row_depth[keep])[0, 1] > 0.9
        trends.append(np.sign(row_depth[keep][-1] - row_depth[keep][0]))
    assert set(trends) == {-1.0, 1.0}  # some seeds flipped, some did not


def test_color_jitter_keeps_range_and_changes_only_rgb():
    rgb = np.random.default_rng(3).random((20, 30, 3)).astype(np.float32)
    out = transforms.color_jitter(rgb, np.random.default_rng(0))
    assert out.shape == rgb.shape and 0 <= out.min() and out.max() <= 1
    assert not np.array_equal(out, rgb)


def test_dataset_reads_files_with_transforms(tmp_path):
    root = tiny_root(tmp_path, scenes=3, per_scene=0, test_files=0)
    depth = (1.0 + ROWS / 100.0).astype(np.float32)
    for scene in ("scene_00", "scene_01", "scene_02"):
        write_h5(root / "train" / scene / "00000.h5", depth=depth)
    write_h5(root / "val" / "official" / "00000.h5", depth=depth)
    test = NYUDepth(root, "test")
    assert len(test) == 1 and test.augment is False
    rgb, out = test[0]
    assert rgb.shape == (3, 224, 224) and out.shape == (1, 224, 224)
    assert torch.allclose(rgb, torch.tensor(128 / 255))
    train = NYUDepth(root, "train", size=(128, 160))
    assert len(train) == 2 and train.augment is True
    torch.manual_seed(5)
    first = train[1]
    torch.manual_seed(5)
    again = train[1]
    assert first[0].shape == (3, 128, 160) and first[1].shape == (1, 128, 160)
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    with pytest.raises(IndexError):
        test[1]


def test_missing_root_message(tmp_path):
    root = tmp_path / "nowhere"
    with pytest.raises(DataError) as error:
        NYUDepth(root, "test")
    assert str(error.value) == (
        f"NYU root {root} does not exist; expected ROOT/train/<scene>/<id>.h5 and ROOT/val/official/<id>.h5 "
        "(the sparse-to-dense h5 layout)"
    )


def test_missing_split_folder_message(tmp_path):
    root = tmp_path / "nyu"
    (root / "train" / "a").mkdir(parents=True)
    with pytest.raises(DataError) as error:
        NYUDepth(root, "test")
    assert str(error.value) == (
        f"NYU test folder {root}/val/official does not exist; the test split reads {root}/val/official/<id>.h5"
    )


def test_empty_split_message(tmp_path):
    root = tiny_root(tmp_path, scenes=2, per_scene=1, test_files=0)
    with pytest.raises(DataError) as error:
        NYUDepth(root, "test")
    assert str(error.value) == (
        f"NYU test split has no .h5 files under {root}/val/official; expected ROOT/train/<scene>/<id>.h5 and "
        "ROOT/val/official/<id>.h5 (the sparse-to-dense h5 layout)"
    )


def test_bad_split_message(tmp_path):
    with pytest.raises(DataError) as error:
        NYUDepth(tiny_root(tmp_path), "validation")
    assert str(error.value) == "NYU split 'validation' is not one of 'train', 'val', 'test'; use one of those"


def test_missing_key_message(tmp_path):
    root = tiny_root(tmp_path, test_files=0)
    path = root / "val" / "official" / "00000.h5"
    write_h5(path, drop=("depth",), depth_map=np.ones((480, 640), np.float32))
    data = NYUDepth(root, "test")  # construction reads no file
    with pytest.raises(DataError) as error:
        data[0]
    assert str(error.value) == (
        f"NYU file {path} has no 'depth' dataset; expected 'rgb' (3, 480, 640) uint8 and 'depth' (480, 640) float32"
    )


def test_wrong_shape_message(tmp_path):
    root = tiny_root(tmp_path, test_files=0)
    path = root / "val" / "official" / "00000.h5"
    write_h5(path, rgb=np.zeros((480, 640, 3), np.uint8))
    with pytest.raises(DataError) as error:
        NYUDepth(root, "test")[0]
    assert str(error.value) == f"NYU file {path} has rgb of shape (480, 640, 3), expected (3, 480, 640)"


def test_unreadable_file_message(tmp_path):
    root = tiny_root(tmp_path, test_files=1)  # a zero-byte placeholder is not HDF5
    with pytest.raises(DataError, match=r"is not a readable HDF5 file .*; download it again"):
        NYUDepth(root, "test")[0]


def test_create_dataset_reads_nyu_through_the_config(tmp_path):
    from netadapt.data import create_dataset
    from netadapt.runs.config import config_from_dict

    root = tmp_path / "nyu"
    for s in range(3):
        write_h5(root / "train" / f"scene_{s}" / "00000.h5")
    write_h5(root / "val" / "official" / "00000.h5", depth=np.full((480, 640), 3.0, np.float32))
    cfg = config_from_dict({"data": {"name": "nyu", "root": str(root)}, "input_size": [224, 224]})
    test = create_dataset(cfg, "test")
    assert len(test) == 1
    rgb, depth = test[0]
    assert rgb.shape == (3, 224, 224) and depth.shape == (1, 224, 224)
    assert torch.allclose(depth, torch.full_like(depth, 3.0))
    assert len(create_dataset(cfg, "val")) + len(create_dataset(cfg, "train")) == 3
