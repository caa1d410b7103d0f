"""Channel groups from the dependency graph: FastDepth's hand-checked groups, other topologies, surgery."""

import copy

import pytest
import torch
from torch import nn

from netadapt import create_model
from netadapt.errors import ModelError
from netadapt.models.resnet import BasicBlock
from netadapt.pruning.groups import (
    UnsupportedOpError,
    channel_groups,
    channel_importance,
    prune_group,
    pruned_copy,
    pruned_to_widths,
)
from netadapt.runs.config import config_from_dict, load_config

X = torch.randn(1, 3, 64, 64)

# FastDepth with skip-add: 19 widths, 16 groups, since each skip-add pair is one group.
FASTDEPTH_GROUPS = [
    ("encoder.0", 32), ("encoder.1+decoder.4", 64), ("encoder.2", 128), ("encoder.3+decoder.3", 128),
    ("encoder.4", 256), ("encoder.5+decoder.2", 256), ("encoder.6", 512), ("encoder.7", 512), ("encoder.8", 512),
    ("encoder.9", 512), ("encoder.10", 512), ("encoder.11", 512), ("encoder.12", 1024), ("encoder.13", 1024),
    ("decoder.1", 512), ("decoder.5", 32),
]


def fastdepth(**model):
    return create_model(config_from_dict({"model": model, "input_size": [64, 64]}))


def test_fastdepth_skip_add_groups_are_the_hand_checked_list():
    groups = channel_groups(fastdepth(), X)
    assert [(g.name, g.width) for g in groups] == FASTDEPTH_GROUPS


def test_skip_add_group_couples_both_sides_and_the_depthwise_followers():
    group = {g.name: g for g in channel_groups(fastdepth(), X)}["encoder.1+decoder.4"]
    assert set(group.producers) == {"encoder.1.pw.conv", "decoder.4.conv.pw.conv"}
    assert {"encoder.1.pw.bn", "decoder.4.conv.pw.bn", "encoder.2.dw.conv", "encoder.2.dw.bn",
            "encoder.2.pw.conv", "decoder.5.conv.dw.conv", "decoder.5.conv.dw.bn",
            "decoder.5.conv.pw.conv"} <= set(group.layers)


def test_without_skips_every_width_is_its_own_group():
    assert len(channel_groups(fastdepth(skip="none"), X)) == 19


def test_the_output_layer_is_never_a_group():
    assert all("decoder.6" not in g.name for g in channel_groups(fastdepth(), X))


def test_concatenation_consumers_join_the_group():
    # A depthwise conv after a concat couples every concatenated channel to its own output channel.
    groups = {g.name: g for g in channel_groups(fastdepth(skip="concat"), X)}
    group = groups["encoder.1+decoder.4"]
    assert group.width == 64 + 64
    assert "decoder.5.conv.dw.conv" in group.layers


class Residual(nn.Module):
    def __init__(self):
        super().__init__()
        self.stem = nn.Conv2d(3, 16, 3, padding=1)
        self.block = BasicBlock(16, 16)
        self.head = nn.Conv2d(16, 1, 1)

    def forward(self, x):
        return self.head(self.block(self.stem(x)))


def test_residual_add_couples_the_stem_and_the_block_output():
    names = {g.name for g in channel_groups(Residual(), X)}
    assert names == {"stem+block.conv2.conv", "block.conv1.conv"}


class Shuffle(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 16, 3, padding=1)
        self.shuffle = nn.PixelShuffle(2)
        self.head = nn.Conv2d(4, 1, 1)

    def forward(self, x):
        return self.head(self.shuffle(self.conv(x)))


class ChannelMean(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 8, 3, padding=1)
        self.head = nn.Conv2d(1, 1, 1)

    def forward(self, x):
        return self.head(self.conv(x).mean(dim=1, keepdim=True))


@pytest.mark.parametrize("model,op", [(Shuffle(), "PixelShuffleBackward0"), (ChannelMean(), "MeanBackward1")])
def test_channel_mixing_ops_are_refused(model, op):
    with pytest.raises(UnsupportedOpError) as err:
        channel_groups(model, X)
    assert str(err.value).startswith(f"channel groups: op {op} (after layer 'conv') may mix channels")
    assert f"register_channel_rule('{op}', 'elementwise')" in str(err.value)


def test_tracing_keeps_training_mode():
    model = fastdepth().train()
    channel_groups(model, X)
    assert model.training


def _zero_removed_inputs(model, group, kept):
    """Zero what the removed channels feed into, so they contribute nothing outside the group."""
    removed = set(range(group.width)) - set(kept)
    with torch.no_grad():
        for m in group.members:
            if not m.prunes_output:
                module = model.get_submodule(m.module)
                cols = [loc for root, loc in m.index_map if root in removed]
                module.weight[:, cols] = 0


@pytest.mark.parametrize("skip", ["add", "none", "concat"])
@pytest.mark.parametrize("index", [0, 1, 5, 14, -1])
def test_surgery_keeps_what_the_network_computes_on_kept_channels(skip, index):
    torch.manual_seed(0)
    model = fastdepth(skip=skip).eval()
    for bn in model.modules():  # non-trivial BN statistics, so a wrong index would show
        if isinstance(bn, nn.BatchNorm2d):
            bn.running_mean.uniform_(-0.1, 0.1)
            bn.running_var.uniform_(0.5, 1.5)
    group = channel_groups(model, X)[index]
    keep = max(1, group.width // 2 - 3)
    pruned = copy.deepcopy(model)
    kept = prune_group(pruned, group, keep)
    assert len(kept) == keep
    _zero_removed_inputs(model, group, kept)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(pruned(x), model(x), rtol=1e-4, atol=1e-5)


def test_prune_to_explicit_indices_and_widths_follow():
    model = fastdepth()
    group = channel_groups(model, X)[1]
    kept = prune_group(model, group, [0, 3, 5, 7, 9, 11, 13, 15])
    assert kept == [0, 3, 5, 7, 9, 11, 13, 15]
    assert model.widths[1] == 8 and model.widths[17] == 8
    assert model(X).shape == (1, 1, 64, 64)


def test_concatenated_group_keeps_a_channel_of_every_producer():
    model = fastdepth(skip="concat")
    group = {g.name: g for g in channel_groups(model, X)}["encoder.1+decoder.4"]
    with torch.no_grad():
        model.decoder["4"].out_conv.weight.mul_(1e-3)  # decoder.4's channels all rank below encoder.1's
    prune_group(model, group, 8)
    assert model.decoder["4"].out_conv.out_channels >= 1
    assert model(X).shape == (1, 1, 64, 64)


def test_importance_is_the_l2_norm_over_coupled_layers():
    model = fastdepth(skip="none")
    group = channel_groups(model, X)[0]  # encoder.0: its conv, its BN, encoder.1's depthwise conv (out side)
    w0 = model.encoder[0].conv.weight.detach().reshape(32, -1)
    w1 = model.encoder[1].dw.conv.weight.detach().reshape(32, -1)
    w2 = model.encoder[1].pw.conv.weight.detach()[:, :, 0, 0].t()  # encoder.1's pointwise conv reads them
    expected = (w0.pow(2).sum(1) + w1.pow(2).sum(1) + w2.pow(2).sum(1)).sqrt().double()
    torch.testing.assert_close(channel_importance(model, group), expected)


def test_bad_keep_values():
    model = fastdepth()
    group = channel_groups(model, X)[0]
    with pytest.raises(ValueError, match=r"keep=0 is outside 1..32 for group encoder.0"):
        prune_group(model, group, 0)
    with pytest.raises(ValueError, match=r"must lie in 0..31"):
        prune_group(model, group, [40])


class SpatialReshapes(nn.Module):
    """Flattens H x W and back, crops by slicing, pads: every op keeps the batch and channel axes."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 8, 3, padding=1)
        self.head = nn.Conv2d(8, 1, 1)

    def forward(self, x):
        y = self.conv(x)
        n, c, h, w = y.shape
        y = y.flatten(2).view(n, c, h, w)[:, :, 1:-1, 1:-1]
        return self.head(torch.nn.functional.pad(y, (1, 1, 1, 1)))


class ChannelsIntoSpace(nn.Module):
    """A view that moves channels into the spatial axes: it mixes them, and must be refused."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 8, 3, padding=1)
        self.head = nn.Conv2d(2, 1, 1)

    def forward(self, x):
        y = self.conv(x)
        n, c, h, w = y.shape
        return self.head(y.reshape(n, 2, c // 2 * h, w))


def test_views_slices_and_pads_that_keep_the_channel_axis_are_channel_wise():
    model = SpatialReshapes()
    (group,) = channel_groups(model, X)
    assert group.width == 8 and set(group.layers) == {"conv", "head"}
    pruned = pruned_copy(model, group, 4)
    assert pruned(X).shape == model(X).shape and pruned.conv.out_channels == 4 and pruned.head.in_channels == 4


def _cut_one_at_a_time(model, widths):
    """pruned_to_widths as it would be with the groups analysed again after every cut."""
    clone = copy.deepcopy(model)
    for name, width in widths.items():
        prune_group(clone, {g.name: g for g in channel_groups(clone, X)}[name], width)
    return clone


def unet():
    return create_model(load_config("experiments/unet-seg-quick.yaml"))


@pytest.mark.parametrize("make, analyses", [(fastdepth, "once"), (unet, "after every cut")])
def test_pruned_to_widths_analyses_again_only_where_a_cut_moves_another_groups_indices(make, analyses, monkeypatch):
    # FastDepth's groups share no layer's channel axis; the UNet's concatenations do (shares_channel_axes).
    model = make()
    for name, module in model.named_modules():  # unequal filters, so each cut keeps channels by their norms
        if isinstance(module, nn.Conv2d):
            torch.manual_seed(sum(map(ord, name)))
            module.weight.data = torch.randn_like(module.weight)
    groups = channel_groups(model, X)
    widths = {g.name: g.width // 2 for g in groups[1::3]}
    expected = _cut_one_at_a_time(model, widths)
    calls = []
    real = channel_groups

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr("netadapt.pruning.groups.channel_groups", counted)
    pruned = pruned_to_widths(model, X, widths)
    assert len(calls) == (1 if analyses == "once" else 1 + len(widths))
    got, want = pruned.state_dict(), expected.state_dict()
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)


def test_a_view_that_moves_channels_is_refused_naming_the_layer_before_it():
    with pytest.raises(UnsupportedOpError, match=r"^channel groups: op reshape/view \(\w+\) \(after layer 'conv'\)"):
        channel_groups(ChannelsIntoSpace(), X)


def test_pruned_to_widths_cuts_the_named_groups_of_a_copy_and_names_an_unknown_group():
    model = fastdepth()
    pruned = pruned_to_widths(model, X, {"encoder.1+decoder.4": 24, "encoder.13": 2048, "decoder.5": 16})
    widths = {g.name: g.width for g in channel_groups(pruned, X)}
    assert widths["encoder.1+decoder.4"] == 24 and widths["decoder.5"] == 16
    assert widths["encoder.13"] == 1024  # a width above the group's own leaves it as it is
    assert [g.width for g in channel_groups(model, X)] == [w for _, w in FASTDEPTH_GROUPS]  # the original untouched
    assert pruned(X).shape == model(X).shape
    with pytest.raises(ModelError, match=r"^pruned_to_widths: no channel group 'encoder\.99' in this model; "
                                         r"its groups: encoder\.0, encoder\.1\+decoder\.4, "):
        pruned_to_widths(model, X, {"encoder.99": 8})
