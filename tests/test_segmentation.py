"""The segmentation task and the U-Net: metrics checked by hand, configs, and the concat latency signature."""

import pytest
import torch
from toys import shipped_reference_configs

from netadapt import create_model
from netadapt.errors import ConfigError, ModelError
from netadapt.latency.onnx_graph import trace_signatures
from netadapt.runs.config import config_from_dict
from netadapt.tasks import create_task
from netadapt.tasks.segmentation import confusion_matrix, segmentation_metrics


def test_confusion_matrix_and_iou_by_hand():
    target = torch.tensor([[0, 0, 1], [1, 2, 2]])
    pred = torch.tensor([[0, 1, 1], [1, 2, 0]])
    counts = confusion_matrix(pred, target, 4)
    assert counts.tolist() == [[1, 1, 0, 0], [0, 2, 0, 0], [1, 0, 1, 0], [0, 0, 0, 0]]
    metrics = segmentation_metrics(counts)
    # IoU: class 0: 1/(2+2-1)=1/3; class 1: 2/(2+3-2)=2/3; class 2: 1/(2+1-1)=1/2; class 3 absent, left out
    assert metrics["miou"] == pytest.approx((1 / 3 + 2 / 3 + 1 / 2) / 3)
    assert metrics["pixel_acc"] == pytest.approx(4 / 6)


def test_a_perfect_prediction_scores_one():
    target = torch.randint(0, 6, (8, 8))
    assert segmentation_metrics(confusion_matrix(target, target, 6)) == {"miou": 1.0, "pixel_acc": 1.0}


def _unet_cfg(**model):
    return config_from_dict({"input_size": [32, 32], "model": {"name": "unet", "base_width": 8, **model},
                             "task": {"name": "segmentation", "metric": "miou"},
                             "data": {"train_samples": 4, "val_samples": 2, "test_samples": 2}})


def test_segmentation_task_scores_a_unet_on_class_maps():
    cfg = _unet_cfg()
    task, model = create_task(cfg), create_model(cfg)
    rgb, classes = task.dataset("val")[0]
    assert rgb.shape == (3, 32, 32) and classes.shape == (32, 32) and classes.dtype == torch.int64
    out = model(rgb[None])
    assert out.shape == (1, 6, 32, 32)
    assert task.loss(out, classes[None]).item() > 0
    metrics = task.evaluate(model, "val")
    assert set(metrics) == {"miou", "pixel_acc"} and 0 <= metrics["miou"] <= 1


def test_a_model_with_the_wrong_class_count_is_named():
    cfg = _unet_cfg(num_classes=3)
    task, model = create_task(cfg), create_model(cfg)
    rgb, classes = task.dataset("val")[0]
    with pytest.raises(ModelError, match=r"expected \[N, 6, H, W\] logits"):
        task.loss(model(rgb[None]), classes[None])


def test_segmentation_metric_names_are_checked():
    with pytest.raises(ConfigError, match="task.metric: unknown metric 'delta1' for task segmentation "
                                          r"\(allowed: miou, pixel_acc\)"):
        config_from_dict({"task": {"name": "segmentation", "metric": "delta1"}})


@pytest.mark.parametrize("widths,message", [
    ([8] * 12, "model.widths: expected 13 widths"),
    ([8, 8, 16, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8], "so widths[2] and widths[4] must be equal, got 16 and 8"),
])
def test_bad_unet_widths_are_named(widths, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _unet_cfg(widths=widths)


def test_unet_widths_round_trip():
    model = create_model(_unet_cfg())
    widths = list(model.widths)
    widths[3] = 4
    assert create_model(_unet_cfg(widths=widths)).widths == tuple(widths)


def test_unet_traces_into_tabulated_signatures_with_channel_concats():
    sigs = trace_signatures(create_model(_unet_cfg()), (32, 32))
    concats = [s for s in sigs if s.op == "concat"]
    assert [(s.in_channels, s.out_channels, s.height) for s in concats] == [(64, 32, 8), (32, 16, 16), (16, 8, 32)]
    assert [s.label() for s in concats][0] == "concat 64+32 @8x8 b1"


REFERENCE = "experiments/references/unet-seg.pt"
REFERENCE_SHA256 = "f2ccca6aec20b483a04e0a6b84ec0300b3e57a39519d4d312aa8e9d062e71a20"  # docs/training.md


def test_the_experiments_load_and_start_from_the_shipped_reference():
    for cfg in shipped_reference_configs(REFERENCE, REFERENCE_SHA256, ("unet-seg", "unet-seg-quick")):
        assert cfg.model.name == "unet" and cfg.task.name == "segmentation" and cfg.resource.oracle == "lut"
        create_model(cfg)  # loads: widths and keys fit
