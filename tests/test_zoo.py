"""The engine's analysis is not FastDepth-specific: groups, surgery and counting over a small model zoo."""

import pytest
import torch
from torch import nn

from netadapt import channel_groups, create_model, prune_group
from netadapt.complexity import count_complexity
from netadapt.oracles.macs import MacsOracle
from netadapt.pruning.groups import UnsupportedOpError
from netadapt.runs.config import config_from_dict

SIZE = (64, 64)


class SqueezeExcite(nn.Module):
    """A squeeze-and-excitation block: the input's channels times a per-channel gate computed from them."""

    def __init__(self, channels: int, hidden: int):
        super().__init__()
        self.reduce = nn.Conv2d(channels, hidden, 1)
        self.expand = nn.Conv2d(hidden, channels, 1)

    def forward(self, x):
        gate = torch.sigmoid(self.expand(torch.relu(self.reduce(x.mean(dim=(2, 3), keepdim=True)))))
        return x * gate


class SENet(nn.Module):
    """conv -> SE -> conv -> upsample -> 1x1 head: an encoder-decoder with a channel multiply."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Sequential(nn.Conv2d(3, 32, 3, 2, 1), nn.BatchNorm2d(32), nn.ReLU())
        self.se = SqueezeExcite(32, 16)
        self.conv2 = nn.Sequential(nn.Conv2d(32, 24, 3, 1, 1), nn.BatchNorm2d(24), nn.ReLU())
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.head = nn.Conv2d(24, 1, 1)

    def forward(self, x):
        return self.head(self.up(self.conv2(self.se(self.conv1(x)))))


def _fastdepth(skip, **extra):
    return lambda: create_model(config_from_dict({"input_size": list(SIZE),
                                                  "model": {"skip": skip, **extra}}))


ZOO = {
    "fastdepth-add": _fastdepth("add"),
    "fastdepth-concat": _fastdepth("concat"),
    "fastdepth-none": _fastdepth("none"),
    "fastdepth-resnet18": _fastdepth("none", encoder="resnet18", decoder="upconv", depthwise=False),
    "unet": lambda: create_model(config_from_dict({"input_size": list(SIZE), "model": {"name": "unet",
                                                                                        "base_width": 16}})),
    "se-block": SENet,
}


@pytest.mark.parametrize("name", sorted(ZOO))
def test_every_group_prunes_to_the_minimum_and_the_model_still_runs(name):
    model = ZOO[name]().eval()
    x = torch.randn(1, 3, *SIZE)
    with torch.no_grad():
        shape = model(x).shape
    oracle = MacsOracle(SIZE)
    groups = channel_groups(model, x)
    assert groups, f"{name}: no prunable groups found"
    for group in groups:
        if group.width <= 8:
            continue
        before = oracle.resource(model)
        current = {g.name: g for g in channel_groups(model, x)}[group.name]
        prune_group(model, current, 8)
        with torch.no_grad():
            assert model(x).shape == shape, f"{name}: output shape changed after pruning {group.name}"
        after = oracle.resource(model)
        assert after < before, f"{name}: pruning {group.name} to 8 channels saved no MACs"
        assert after == count_complexity(model, SIZE).macs
    assert all(g.width <= 8 for g in channel_groups(model, x))


def test_the_se_gate_is_coupled_to_the_channels_it_scales():
    groups = {g.name: g for g in channel_groups(SENet(), torch.randn(1, 3, *SIZE))}
    gated = next(g for g in groups.values() if "conv1.0" in g.layers)
    assert {"conv1.0", "conv1.1", "se.expand", "se.reduce", "conv2.0"} <= set(gated.layers)
    assert gated.width == 32


def test_unet_groups_couple_the_residual_adds_and_the_concatenations():
    model = ZOO["unet"]()
    groups = {g.name: g for g in channel_groups(model, torch.randn(1, 3, *SIZE))}
    assert sorted(groups) == sorted(["stem", "enc0", "down1+res1.out", "res1.hidden", "down2", "enc2",
                                     "down3+res3.out", "res3.hidden", "up2", "up1", "up0"])
    # enc0's output goes both down the encoder and, concatenated, into the last decoder conv
    assert {"enc0.conv", "down1.conv", "up0.conv"} <= set(groups["enc0"].layers)
    assert {"down1.conv", "res1.conv2.conv", "res1.conv1.conv", "down2.conv", "up1.conv"} <= set(
        groups["down1+res1.out"].layers)


class Reshaper(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 16, 3, padding=1)
        self.head = nn.Conv2d(4, 1, 1)

    def forward(self, x):
        n, c, h, w = x.shape
        y = self.conv(x).reshape(n, 4, 4, h, w).sum(dim=2)
        return self.head(y)


def test_a_reshape_across_channels_is_refused_with_how_to_register_a_rule():
    with pytest.raises(UnsupportedOpError) as err:
        channel_groups(Reshaper(), torch.randn(1, 3, 16, 16))
    message = str(err.value)
    assert message.startswith("channel groups: op ")
    assert "register_channel_rule(" in message
