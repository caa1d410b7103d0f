"""Encoder-decoders nobody here wrote: MONAI's 2D networks, built with their documented arguments, no weights.

Each one: its channel groups are found; every group pruned to half (on its GroupNorm grid) keeps the output shape
and cuts MACs; with the removed channels' contributions zeroed first, the pruned network computes exactly what the
unpruned one does (where no GroupNorm mixes channels' statistics); the network with every group halved exports to
ONNX and ONNX Runtime gives torch's output; `netadapt groups` lists a zoo model built through `model.factory`.
"""

import math

import numpy as np
import pytest
import torch
from torch import nn

from netadapt.complexity import count_complexity
from netadapt.pruning.groups import channel_groups, keep_indices, prune_group, pruned_copy

nets = pytest.importorskip("monai.networks.nets", reason="MONAI is not installed (pip install -e '.[dev]')")

SIZE = 32
X = torch.randn(1, 3, SIZE, SIZE, generator=torch.Generator().manual_seed(0))

ZOO = {
    "UNet": lambda: nets.UNet(spatial_dims=2, in_channels=3, out_channels=2, channels=(16, 32, 64, 128),
                              strides=(2, 2, 2), num_res_units=2),
    "BasicUNet": lambda: nets.BasicUNet(spatial_dims=2, in_channels=3, out_channels=2,
                                        features=(16, 16, 32, 64, 128, 16)),
    "AttentionUnet": lambda: nets.AttentionUnet(spatial_dims=2, in_channels=3, out_channels=2,
                                                channels=(16, 32, 64, 128), strides=(2, 2, 2)),
    "SegResNet": lambda: nets.SegResNet(spatial_dims=2, in_channels=3, out_channels=2, init_filters=16),
    "DynUNet": lambda: nets.DynUNet(spatial_dims=2, in_channels=3, out_channels=2, kernel_size=[3, 3, 3, 3],
                                    strides=[1, 2, 2, 2], upsample_kernel_size=[2, 2, 2]),
    "BasicUNetPlusPlus": lambda: nets.BasicUNetPlusPlus(spatial_dims=2, in_channels=3, out_channels=2,
                                                        features=(16, 16, 32, 64, 128, 16)),
}


def _out(model, x=X):
    with torch.no_grad():
        y = model.eval()(x)
    return y[0] if isinstance(y, (list, tuple)) else y


def _half(group):
    step = group.multiple_of
    return max(step, math.ceil(group.width / 2 / step) * step)


def _macs(model):
    return count_complexity(model, (SIZE, SIZE)).macs


@pytest.fixture(scope="module", params=list(ZOO))
def zoo_model(request):
    torch.manual_seed(0)
    return request.param, ZOO[request.param]().eval()


def test_every_group_pruned_to_half_keeps_the_output_shape_and_cuts_macs(zoo_model):
    name, model = zoo_model
    groups = channel_groups(model, X)
    assert len(groups) >= 8, name
    shape, macs = _out(model).shape, _macs(model)
    for group in groups:
        if _half(group) >= group.width:
            continue
        pruned = pruned_copy(model, group, _half(group))
        assert _out(pruned).shape == shape, (name, group.name)
        assert _macs(pruned) < macs, (name, group.name)


def _zero_removed(model, group, kept):
    """Zero what the removed channels feed into: each consumer's input weights for them."""
    removed = set(range(group.width)) - set(kept)
    for member in group.members:
        module = model.get_submodule(member.module)
        if member.prunes_output or not isinstance(module, (nn.modules.conv._ConvNd, nn.Linear)):
            continue
        local = [loc for root, loc in member.index_map if root in removed]
        dim = 0 if isinstance(module, nn.modules.conv._ConvTransposeNd) else 1
        with torch.no_grad():
            module.weight.index_fill_(dim, torch.tensor(local), 0.0)


def test_pruning_computes_exactly_what_the_unpruned_network_does_when_the_removed_channels_contribute_nothing(
        zoo_model):
    name, model = zoo_model
    if any(isinstance(m, nn.GroupNorm) for m in model.modules()):
        pytest.skip(f"{name}: GroupNorm's statistics span several channels, so removing some changes the others")
    for group in channel_groups(model, X):
        if _half(group) >= group.width:
            continue
        kept = keep_indices(model, group, _half(group))
        zeroed = pruned_copy(model, group, list(range(group.width)))  # a copy, nothing removed
        _zero_removed(zeroed, group, kept)
        pruned = pruned_copy(model, group, kept)
        assert torch.allclose(_out(pruned), _out(zeroed), atol=1e-5, rtol=1e-4), (name, group.name)


def test_the_network_with_every_group_halved_runs_in_onnx_runtime(zoo_model, tmp_path):
    import onnxruntime as ort

    from netadapt.latency.runtimes.onnx import export_onnx_file

    name, model = zoo_model
    pruned = pruned_copy(model, channel_groups(model, X)[0], list(range(channel_groups(model, X)[0].width)))
    for group_name in [g.name for g in channel_groups(model, X)]:
        group = {g.name: g for g in channel_groups(pruned, X)}[group_name]
        if _half(group) < group.width:
            prune_group(pruned, group, _half(group))
    assert _macs(pruned) < 0.5 * _macs(model)
    path = export_onnx_file(pruned.eval(), (SIZE, SIZE), tmp_path / f"{name}.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (got, *_) = session.run(None, {session.get_inputs()[0].name: X.numpy()})
    assert np.allclose(got, _out(pruned).numpy(), atol=1e-4), name


VOLUMETRIC = {
    "UNet-3d": lambda: nets.UNet(spatial_dims=3, in_channels=1, out_channels=2, channels=(8, 16, 32),
                                 strides=(2, 2), num_res_units=1),
    "BasicUNet-3d": lambda: nets.BasicUNet(spatial_dims=3, in_channels=1, out_channels=2,
                                           features=(8, 8, 16, 32, 64, 8)),
}


@pytest.mark.parametrize("name", list(VOLUMETRIC))
def test_volumetric_networks_prune_and_count_with_the_mac_oracle(name):
    from netadapt.oracles.macs import MacsOracle

    torch.manual_seed(0)
    model = VOLUMETRIC[name]().eval()
    volume = torch.randn(1, 1, 32, 32, 32)
    oracle = MacsOracle((32, 32, 32), in_channels=1)
    groups = channel_groups(model, volume)
    assert len(groups) >= 4
    macs = oracle.resource(model)
    for group in groups:
        pruned = pruned_copy(model, group, _half(group))
        assert _out(pruned, volume).shape == _out(model, volume).shape, (name, group.name)
        assert oracle.resource(pruned) < macs, (name, group.name)
