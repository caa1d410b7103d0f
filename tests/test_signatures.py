"""Layer signatures read from the exported ONNX graph: every shipped model prices, one-kernel models read back as
the signature they time, fixed ops fail closed, and a model the config cannot rebuild gets a channel-group space."""

import itertools

import pytest
import torch
from toys import TinyEncoderDecoder

from netadapt.errors import ConfigError, ModelError
from netadapt.latency.build_lut import enumerate_signatures
from netadapt.latency.onnx_graph import _optimised, graph_signatures, trace_signatures
from netadapt.latency.runtimes.onnx import signature_onnx
from netadapt.latency.shapes import config_space, space_template
from netadapt.latency.signatures import LayerSignature
from netadapt.latency.table import LatencyTable, TableEntry, TableMeta
from netadapt.oracles.lut import LutOracle
from netadapt.pruning.groups import channel_groups, pruned_copy
from netadapt.pruning.shapes import group_space
from netadapt.runs.checkpoint import create_model
from netadapt.runs.config import config_from_dict, load_config

SIZE = (32, 32)


def fastdepth(encoder="mobilenet", decoder="nnconv5", skip="add", depthwise=True):
    return config_from_dict({"input_size": list(SIZE), "model": {
        "name": "fastdepth", "encoder": encoder, "decoder": decoder, "skip": skip, "depthwise": depthwise}})


COMBOS = list(itertools.product(["mobilenet", "resnet18", "resnet50"], ["nnconv5", "upconv", "upproj", "deconv5"],
                                ["none", "add", "concat"]))


@pytest.mark.parametrize("encoder,decoder,skip", COMBOS)
def test_every_fastdepth_combination_prices_from_its_onnx_graph(encoder, decoder, skip):
    try:
        cfg = fastdepth(encoder, decoder, skip)
    except ConfigError:
        pytest.skip(f"{encoder} x {decoder} x {skip} is not a FastDepth the config accepts")
    sigs = trace_signatures(create_model(cfg), SIZE)
    ops = {s.op for s in sigs}
    assert "conv" in ops and ops <= {"conv", "deconv", "resize", "add", "mul", "concat", "act", "maxpool"}
    assert ("mul" in ops) == (decoder in ("upconv", "upproj"))  # the unpooling mask
    assert ("deconv" in ops) == (decoder == "deconv5")
    assert ("concat" in ops) == (skip == "concat")
    assert ("maxpool" in ops) == encoder.startswith("resnet")


def test_upconv_prices_although_its_forward_assigns_into_a_tensor():
    # unpool2x writes its mask with item assignment, which torch.fx cannot trace; the exported graph is plain
    sigs = trace_signatures(create_model(fastdepth(decoder="upconv")), SIZE)
    unpool = [s for s in sigs if s.op == "mul"]
    assert [s.fused for s in unpool] == ["bcast"] * 5
    assert [(s.in_channels, s.height) for s in unpool] == [(1024, 2), (512, 4), (256, 8), (128, 16), (64, 32)]


@pytest.mark.parametrize("decoder,encoder", [("upproj", "mobilenet"), ("deconv5", "mobilenet"),
                                             ("upproj", "resnet18")])
def test_each_one_kernel_model_reads_back_as_its_signature(decoder, encoder):
    cfg = fastdepth(encoder, decoder, "none" if encoder != "mobilenet" else "add")
    for sig in set(trace_signatures(create_model(cfg), SIZE)):
        assert graph_signatures(_optimised(signature_onnx(sig))) == [sig], sig.label()


def test_the_flagship_has_every_signature_in_the_shipped_cpu_table_exactly(repo_root):
    cfg = load_config(f"{repo_root}/experiments/fastdepth.yaml", ["model.checkpoint=null"])
    table = LatencyTable.read(f"{repo_root}/latency_tables/fastdepth-ort-cpu-2t.csv")
    sigs = trace_signatures(create_model(cfg), (224, 224))
    assert len(sigs) == 46
    assert [s.label() for s in sigs if s.canonical() not in table.entries] == []


def test_a_row_written_as_bn_prices_the_bias_kernel():
    old = LayerSignature("conv", 16, 16, 1, 1, 1, 14, 14, 1, "bn+relu")
    meta = TableMeta(name="t", backend="onnxruntime", backend_version="1", device="cpu", threads=2,
                     input_size=(14, 14))
    table = LatencyTable(meta, [TableEntry(old, 0.5, 0.4, 0.6, 10)])
    assert table.layer_ms(LayerSignature("conv", 16, 16, 1, 1, 1, 14, 14, 1, "bias+relu")) == 0.5


def test_an_op_without_a_signature_names_the_node_and_the_fix():
    model = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3, padding=1), torch.nn.Sigmoid())
    with pytest.raises(ModelError) as err:
        trace_signatures(model, SIZE)
    message = str(err.value)
    assert message.startswith("latency signatures: node /1/Sigmoid (Sigmoid) has no latency-table signature")
    assert message.endswith("price this model with resource.oracle=latency (measured), or extend "
                            "netadapt.latency.onnx_graph with a signature for it")


def test_a_conv_with_other_padding_is_refused_by_name():
    model = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3, padding=0))
    with pytest.raises(ModelError, match=r"node /0/Conv \(Conv\) .*pads \[0, 0, 0, 0\]"):
        trace_signatures(model, SIZE)


@pytest.mark.slow  # over 10 s; run with -m slow
def test_a_resnet_fastdepth_has_no_config_space_but_a_channel_group_one():
    cfg = fastdepth("resnet18", "upproj", "none")
    assert config_space(cfg) is None
    model = create_model(cfg).eval()
    example = torch.zeros(1, 3, *SIZE)
    space = group_space(model, example)
    template = space_template(space, SIZE)
    assert template is not None and space.slots == "channel groups"
    groups = channel_groups(model, example)
    for group in (groups[0], groups[len(groups) // 2], groups[-1]):
        pruned = pruned_copy(model, group, group.width // 2)
        assert template.signatures_for(space.widths_of(pruned)) == trace_signatures(pruned, SIZE)


def toy_table(model, size, device="cpu", **meta):
    """A table over the toy's reachable signatures (by channel group), with times growing with the channels."""
    space = group_space(model, torch.zeros(1, 3, *size))
    sigs = enumerate_signatures(space_template(space, size), space.widths, granularity=4, grid_points=4)
    values = dict(name="toy", backend="onnxruntime", backend_version="1", device=device, threads=2,
                  input_size=size, granularity=4)
    values.update(meta)
    return LatencyTable(TableMeta(**values), [TableEntry(s, t, t, t, 1) for s in sigs
                                              for t in [0.01 + 1e-4 * s.in_channels * s.out_channels]])


def test_the_lut_pricer_of_a_model_without_widths_matches_its_export():
    model = TinyEncoderDecoder().eval()
    example = torch.zeros(1, 3, 16, 16)
    oracle = LutOracle(toy_table(model, (16, 16)), (16, 16))
    assert oracle.pricer_for(model) is None  # no widths, no config template
    space = group_space(model, example)
    price = oracle.pricer_for(model, space=lambda: space)
    for group in channel_groups(model, example):
        for width in (4, group.width // 2):
            pruned = pruned_copy(model, group, width)
            assert price(pruned) == pytest.approx(oracle.resource(pruned))
