"""Oracles behind one interface: the MAC counts of the paper, the registry, the measured latency oracle."""

import pytest

from netadapt import create_model
from netadapt.errors import ConfigError
from netadapt.latency.roofline import PAPER_PRUNED_WIDTHS
from netadapt.oracles import Oracle, create_oracle, list_oracles
from netadapt.runs.config import config_from_dict


def fastdepth(**model):
    return config_from_dict({"model": {"name": "fastdepth", **model}})


@pytest.mark.parametrize("model, gmacs", [
    ({"depthwise": False, "skip": "none"}, 3.78),   # paper: MobileNet-NNConv5, standard decoder
    ({"depthwise": True, "skip": "none"}, 0.74),    # depthwise decoder
    ({"depthwise": True, "skip": "add"}, 0.74),     # FastDepth before pruning
    ({"widths": list(PAPER_PRUNED_WIDTHS)}, 0.37),  # the published pruned model
])
def test_mac_oracle_matches_the_paper(model, gmacs):
    cfg = fastdepth(**model)
    oracle = create_oracle(cfg, "macs")
    assert oracle.unit == "MACs"
    assert oracle.resource(create_model(cfg)) / 1e9 == pytest.approx(gmacs, abs=0.005)


def test_builtin_oracles_are_registered():
    assert {"macs", "params", "latency", "lut"} <= set(list_oracles())


def test_unknown_oracle_is_an_error_listing_the_registered_ones():
    with pytest.raises(ConfigError, match="registered: .*latency.*lut"):
        create_oracle(fastdepth(), "nope")


def test_lut_oracle_without_a_table_is_an_error_with_the_fix():
    cfg = config_from_dict({"resource": {"oracle": "lut"}})
    with pytest.raises(ConfigError, match="resource.table.*build-lut"):
        create_oracle(cfg)


def test_latency_oracle_measures_a_tiny_model_in_onnxruntime():
    cfg = config_from_dict({"input_size": [32, 32], "resource": {"oracle": "latency", "repeats": 3, "warmup": 1},
                            "model": {"name": "fastdepth", "widths": [8] * 19}})
    oracle = create_oracle(cfg)
    assert isinstance(oracle, Oracle)
    assert (oracle.name, oracle.unit, oracle.repeats) == ("latency", "ms", 3)
    timing = oracle.measure(create_model(cfg))
    assert timing.repeats == 3
    assert 0 < timing.p10_ms <= timing.median_ms <= timing.p90_ms
    assert oracle.breakdown(create_model(cfg)) is None


def test_torch_signature_module_and_onnx_model_compute_the_same_shapes():
    import numpy as np
    import torch

    from netadapt.latency.runtimes.onnx import signature_onnx
    from netadapt.latency.runtimes.ort_timer import make_session, random_feed
    from netadapt.latency.runtimes.torch import signature_module
    from netadapt.latency.signatures import LayerSignature

    for sig in [LayerSignature("conv", 8, 16, 3, 2, 1, 16, 16, 1, "bn+relu6"),
                LayerSignature("conv", 8, 8, 5, 1, 8, 16, 16, 1, "bn+relu"),
                LayerSignature("resize", 8, 8, height=4, width=4), LayerSignature("add", 8, 8, height=4, width=4)]:
        session = make_session(signature_onnx(sig), threads=1)
        out_onnx = session.run(None, random_feed(session))[0]
        inputs = [torch.zeros(1, 8, 16 if sig.op == "conv" else 4, 16 if sig.op == "conv" else 4)]
        if sig.op == "add":
            inputs.append(inputs[0])
        with torch.no_grad():
            out_torch = signature_module(sig)(*inputs)
        assert tuple(out_onnx.shape) == tuple(out_torch.shape), sig.label()
        assert np.isfinite(out_onnx).all()


def test_profile_fills_resource_from_the_chosen_oracle():
    from netadapt.app.profile import profile_config

    report = profile_config(fastdepth(), oracle="params")
    assert report["resource"]["unit"] == "weights"
    assert report["resource"]["params"] == pytest.approx(3.93e6, rel=0.01)
