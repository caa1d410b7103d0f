"""Depth metrics as FastDepth / sparse-to-dense define them, on hand-computable inputs and one real NYU image."""

import math
import os

import numpy as np
import pytest
import torch

from netadapt.tasks.depth import depth_metrics, masked_l1_loss

SAMPLE = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "fastdepth-sample")


def test_metrics_on_a_hand_computed_image():
    pred = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    target = torch.tensor([[1.0, 1.0], [4.0, 0.0]])  # the 0 is an invalid pixel and is ignored
    m = depth_metrics(pred, target)
    assert m["mae"] == pytest.approx(2 / 3)
    assert m["rmse"] == pytest.approx(math.sqrt(2 / 3))
    assert m["absrel"] == pytest.approx((0 + 1 + 0.25) / 3)
    assert m["lg10"] == pytest.approx((0 + math.log10(2) + abs(math.log10(0.75))) / 3)
    # ratios max(p/t, t/p): 1, 2, 4/3 against 1.25, 1.5625, 1.953125
    assert m["delta1"] == pytest.approx(1 / 3)
    assert m["delta2"] == pytest.approx(2 / 3)
    assert m["delta3"] == pytest.approx(2 / 3)


def test_perfect_prediction():
    depth = np.linspace(0.5, 8.0, 64, dtype=np.float32).reshape(8, 8)
    m = depth_metrics(depth, depth)
    assert m["rmse"] == 0 and m["absrel"] == 0 and m["lg10"] == 0
    assert m["delta1"] == m["delta2"] == m["delta3"] == 1


def test_accepts_batched_shapes_and_arrays():
    pred = np.full((1, 1, 4, 4), 2.0)
    target = torch.full((1, 4, 4), 1.0)
    m = depth_metrics(pred, target)
    assert m["mae"] == pytest.approx(1.0) and m["delta3"] == 0.0


def test_zero_prediction_is_finite_and_bad():
    m = depth_metrics(torch.zeros(4, 4), torch.ones(4, 4))
    assert all(math.isfinite(v) for v in m.values())
    assert m["delta1"] == 0


def test_no_valid_pixel_gives_nan():
    assert math.isnan(depth_metrics(torch.ones(2, 2), torch.zeros(2, 2))["rmse"])


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match=r"prediction \(2, 2\) and target \(3, 3\) differ"):
        depth_metrics(torch.ones(2, 2), torch.ones(3, 3))


def test_masked_l1_ignores_invalid_pixels():
    out = torch.tensor([[[[1.0, 5.0]]]])
    target = torch.tensor([[[[2.0, 0.0]]]])
    assert float(masked_l1_loss(out, target)) == pytest.approx(1.0)


@pytest.mark.skipif(not os.path.isdir(SAMPLE), reason="../shared/data/fastdepth-sample is not present")
def test_published_prediction_on_the_real_nyu_sample():
    pred = np.load(os.path.join(SAMPLE, "pred.npy"))
    depth = np.load(os.path.join(SAMPLE, "depth.npy"))
    m = depth_metrics(pred, depth)
    # Independent float64 reference over the valid pixels.
    p, t = pred[0, 0].astype(np.float64), depth.astype(np.float64)
    valid = t > 0
    p, t = p[valid], t[valid]
    ratio = np.maximum(p / t, t / p)
    assert m["rmse"] == pytest.approx(np.sqrt(np.mean((p - t) ** 2)))
    assert m["absrel"] == pytest.approx(np.mean(np.abs(p - t) / t))
    assert m["delta1"] == pytest.approx(np.mean(ratio < 1.25))
    # Metres, not millimetres: a depth network on NYU is off by tenths of a metre, not hundreds.
    assert 0.05 < m["rmse"] < 2.0
    assert 0.3 < m["delta1"] <= 1.0
    assert m["delta1"] <= m["delta2"] <= m["delta3"]
    # Pinned: the published model on this image (the paper reports delta1 0.771 averaged over the test split).
    assert m["delta1"] == pytest.approx(0.77726, abs=1e-4)
    assert m["rmse"] == pytest.approx(0.61800, abs=1e-4)
