"""The FastDepth family: the paper's complexity figures, output shapes, widths and checkpoints."""

import itertools
from pathlib import Path

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode
from toys import shipped_reference_configs

from netadapt import create_model, list_models
from netadapt.complexity import count_complexity
from netadapt.errors import ConfigError, ModelError
from netadapt.runs.checkpoint import load_checkpoint_into, save_checkpoint
from netadapt.runs.config import config_from_dict, load_config

PAPER_PRUNED = [16, 56, 88, 120, 144, 256, 408, 376, 272, 288, 296, 328, 480, 512, 200, 256, 120, 56, 16]


def build(input_size=(224, 224), **model):
    cfg = config_from_dict({"model": model, "input_size": list(input_size)})
    return create_model(cfg), cfg


def complexity(**model):
    net, cfg = build(**model)
    return count_complexity(net, cfg.input_size)


# (model keys, part, paper weights [M], paper MACs [G]); rows of the paper's Tables II-V and VII.
PAPER_ROWS = [
    ({"depthwise": True, "skip": "add"}, "total", 3.93, 0.74),
    ({"depthwise": False, "skip": "none"}, "total", 20.6, 3.78),
    ({"depthwise": True, "skip": "concat"}, "total", 3.99, 0.85),
    ({"depthwise": True, "skip": "none"}, "total", 3.93, 0.74),
    ({"encoder": "mobilenet", "depthwise": False, "skip": "none"}, "encoder", 3.19, 0.57),
    ({"encoder": "resnet18", "depthwise": False, "skip": "none"}, "encoder", 11.7, 1.84),
    ({"encoder": "resnet50", "depthwise": False, "skip": "none"}, "encoder", 25.6, 4.19),
    ({"decoder": "upproj", "depthwise": False, "skip": "none"}, "decoder", 38.1, 28.0),
    ({"decoder": "upconv", "depthwise": False, "skip": "none"}, "decoder", 17.5, 12.9),
    ({"decoder": "deconv5", "depthwise": False, "skip": "none"}, "decoder", 17.5, 12.9),
    ({"decoder": "nnconv5", "depthwise": False, "skip": "none"}, "decoder", 17.5, 3.21),
    ({"widths": PAPER_PRUNED}, "total", 1.34, 0.37),
]


@pytest.mark.parametrize("model,part,weights_m,macs_g", PAPER_ROWS,
                         ids=[f"{part}-{'-'.join(map(str, m.values()))[:40]}" for m, part, _, _ in PAPER_ROWS])
def test_complexity_matches_paper_within_one_percent(model, part, weights_m, macs_g):
    cx = complexity(**model)
    counts = {"weights": cx.weights, "macs": cx.macs} if part == "total" else cx.part(part)
    assert counts["weights"] / 1e6 == pytest.approx(weights_m, rel=0.01)
    assert counts["macs"] / 1e9 == pytest.approx(macs_g, rel=0.01)


def test_ordinary_convs_agree_with_torch_flop_counter():
    net, cfg = build(depthwise=False, skip="add")
    with FlopCounterMode(display=False) as counter:
        net.eval()(torch.zeros(1, 3, 224, 224))
    assert counter.get_total_flops() == 2 * count_complexity(net, cfg.input_size).macs


def test_transposed_conv_counted_at_output_resolution():
    # torch counts a transposed conv at its input resolution (4x fewer for stride 2); the paper, at its output.
    net, cfg = build(decoder="deconv5", depthwise=False, skip="none")
    deconv = [layer for layer in count_complexity(net, cfg.input_size).layers if layer.type == "ConvTranspose2d"]
    first = deconv[0]
    assert (first.in_channels, first.out_channels) == (1024, 512)
    assert first.macs == 14 * 14 * 512 * 1024 * 25


VARIANTS = [
    {"encoder": e, "decoder": d, "depthwise": dw, "skip": s}
    for e, d, dw, s in itertools.product(["mobilenet", "resnet18", "resnet50"],
                                         ["nnconv5", "upconv", "upproj", "deconv5"], [True, False],
                                         ["none", "add", "concat"])
    if e == "mobilenet" or s == "none"
]


@pytest.mark.parametrize("model", VARIANTS, ids=["-".join(map(str, v.values())) for v in VARIANTS])
def test_every_variant_returns_one_channel_at_input_resolution(model):
    net, _ = build(**model)
    with torch.no_grad():
        out = net.eval()(torch.rand(1, 3, 224, 224))
    assert out.shape == (1, 1, 224, 224)


def test_registry_lists_fastdepth():
    assert "fastdepth" in list_models()


def test_widths_build_the_pruned_shape():
    net, _ = build(widths=PAPER_PRUNED)
    assert list(net.widths) == PAPER_PRUNED
    assert net.encoder[9].out_conv.out_channels == 288
    assert net.decoder["2"].out_conv.out_channels == 256
    assert net.decoder["6"].in_channels == 16


def test_concat_widens_the_next_decoder_block_input():
    net, _ = build(skip="concat")
    assert net.decoder["3"].conv.dw.conv.in_channels == 256 + 256
    assert net.decoder["4"].conv.dw.conv.in_channels == 128 + 128
    assert net.decoder["5"].conv.dw.conv.in_channels == 64 + 64


def test_other_input_sizes_run():
    net, _ = build(input_size=(128, 160))
    with torch.no_grad():
        assert net.eval()(torch.rand(2, 3, 128, 160)).shape == (2, 1, 128, 160)


def test_input_size_must_be_a_multiple_of_32():
    with pytest.raises(ConfigError, match=r"input_size: FastDepth downsamples by 32"):
        build(input_size=(224, 200))


def test_skip_add_widths_must_agree():
    widths = list(PAPER_PRUNED)
    widths[17] = 64
    with pytest.raises(ConfigError) as err:
        build(widths=widths)
    assert str(err.value) == ("model.widths: skip-add joins encoder block 1 to decoder block 4, so widths[1] and "
                              "widths[17] must be equal, got 56 and 64")


def test_skip_concat_does_not_couple_widths():
    widths = list(PAPER_PRUNED)
    widths[17] = 64
    net, _ = build(widths=widths, skip="concat")
    assert net.widths[17] == 64


def test_widths_list_of_wrong_length():
    with pytest.raises(ConfigError, match=r"^model.widths: expected 19 widths .*got 18$"):
        build(widths=PAPER_PRUNED[:-1])


def test_resnet_refuses_skips():
    with pytest.raises(ConfigError, match="model.skip: skip connections are defined for the mobilenet encoder"):
        build(encoder="resnet18", skip="add")


def test_checkpoint_round_trip(tmp_path):
    net, cfg = build(widths=PAPER_PRUNED)
    torch.nn.init.normal_(net.decoder["1"].out_conv.weight)
    path = tmp_path / "model.pt"
    save_checkpoint(path, net, cfg.model)
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == "netadapt-checkpoint/1"
    assert payload["widths"] == PAPER_PRUNED
    loaded, _ = build(widths=PAPER_PRUNED, checkpoint=str(path))
    x = torch.rand(1, 3, 224, 224)
    with torch.no_grad():
        assert torch.equal(net.eval()(x), loaded.eval()(x))


def test_checkpoint_with_other_widths_is_refused(tmp_path):
    net, cfg = build(widths=PAPER_PRUNED)
    path = tmp_path / "model.pt"
    save_checkpoint(path, net, cfg.model)
    other, _ = build()
    with pytest.raises(ModelError, match=r"checkpoint widths \[16, 56.*do not match the model's \[32, 64"):
        load_checkpoint_into(other, path)


def test_checkpoint_of_another_decoder_is_refused(tmp_path):
    net, cfg = build(decoder="upconv")
    path = tmp_path / "model.pt"
    save_checkpoint(path, net, cfg.model)
    with pytest.raises(ModelError, match=r"checkpoint has model.decoder='upconv' but the config has 'nnconv5'"):
        build(checkpoint=str(path))


def test_a_file_that_is_not_a_checkpoint_is_refused(tmp_path):
    path = tmp_path / "junk.pt"
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(ModelError, match=r"junk.pt: not a loadable netadapt checkpoint"):
        build(checkpoint=str(path))


def test_fresh_weights_follow_the_config_seed_not_the_callers_generator():
    cfg = config_from_dict({"seed": 3, "input_size": [64, 64]})
    torch.manual_seed(123)
    first = create_model(cfg).state_dict()
    state = torch.get_rng_state()
    torch.rand(1000)  # a caller that drew numbers in between gets the same network
    second = create_model(cfg).state_dict()
    assert all(torch.equal(first[k], second[k]) for k in first)
    other = create_model(config_from_dict({"seed": 4, "input_size": [64, 64]})).state_dict()
    assert not torch.equal(first["decoder.6.weight"], other["decoder.6.weight"])
    torch.set_rng_state(state)
    expected = torch.rand(3)
    torch.set_rng_state(state)
    create_model(cfg)  # and the caller's generator is left where it was
    assert torch.equal(torch.rand(3), expected)


REFERENCE = "experiments/references/fastdepth.pt"
REFERENCE_SHA256 = "50c39b679c9fd6753576cdbf42298476d215849d0a96fcc620482498485513cb"  # docs/training.md


def test_the_shipped_reference_is_the_documented_file_and_the_mid_and_quick_experiments_start_from_it():
    mid, _ = shipped_reference_configs(REFERENCE, REFERENCE_SHA256, ("fastdepth-mid", "fastdepth-quick"))
    net = create_model(mid)  # loads: widths and keys fit
    assert sum(p.numel() for p in net.parameters()) == pytest.approx(3.93e6, rel=0.01)


REFERENCE_24K = "experiments/references/fastdepth-24k.pt"
REFERENCE_24K_SHA256 = "644036d03ccccd29aeef0e1b08e90c9a82e871bd41e7eed18ed1a79718c4b368"  # docs/training.md


def test_the_flagship_starts_from_the_24000_step_reference_with_a_floor_per_group():
    flagship, = shipped_reference_configs(REFERENCE_24K, REFERENCE_24K_SHA256, ("fastdepth",))
    assert flagship.netadapt.min_keep == 0.35
    experiment = Path(__file__).parent.parent / "experiments" / "fastdepth.yaml"
    shorter = load_config(experiment, [f"model.checkpoint={REFERENCE}"])
    trained_on = create_model(flagship).state_dict()  # loads: widths and keys fit
    assert not torch.equal(trained_on["decoder.6.weight"], create_model(shorter).state_dict()["decoder.6.weight"])
