"""Config loading: typed dataclasses, exact errors naming the key, --set overrides, YAML round trip."""

import dataclasses

import pytest

from netadapt import load_config
from netadapt.errors import ConfigError
from netadapt.runs.config import config_from_dict, dump_config


def test_defaults_are_the_paper_network(write_yaml):
    cfg = load_config(write_yaml("{}"))
    assert cfg.input_size == (224, 224)
    assert cfg.model.name == "fastdepth"
    assert (cfg.model.options.encoder, cfg.model.options.decoder) == ("mobilenet", "nnconv5")
    assert cfg.model.options.depthwise is True and cfg.model.options.skip == "add"


def test_config_is_frozen(write_yaml):
    cfg = load_config(write_yaml("seed: 3"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 4


def test_experiments_load(repo_root):
    cfg = load_config(f"{repo_root}/experiments/fastdepth-paper-pruned.yaml")
    assert cfg.model.widths[9] == 288


@pytest.mark.parametrize("text,message", [
    ("model:\n  encoder: vgg\n", "model.encoder: unknown value 'vgg' (allowed: mobilenet, resnet18, resnet50)"),
    ("model:\n  decoder: bilinear\n",
     "model.decoder: unknown value 'bilinear' (allowed: nnconv5, upconv, upproj, deconv5)"),
    ("model:\n  name: vgg16\n", "model.name: unknown model 'vgg16' (registered: fastdepth, unet)"),
    ("model:\n  encodr: mobilenet\n",
     "model.encodr: unknown key (allowed under model for fastdepth: name, widths, checkpoint, encoder, decoder, "
     "depthwise, skip)"),
    ("sed: 1\n", "sed: unknown key (allowed under the top level: name, seed, device, input_size, model, data, "
                 "resource, task, pretrain, netadapt, executor)"),
    ("resource:\n  budgett: 0.5\n",
     "resource.budgett: unknown key (allowed under resource: oracle, table, backend, device, threads, budget, "
     "warmup, repeats, table_repeats, confidence, min_rounds, max_rounds, round_calls, confirm, targets)"),
    ("seed: one\n", "seed: must be an integer, got 'one'"),
    ("model:\n  depthwise: 1\n", "model.depthwise: must be true or false, got 1"),
    ("input_size: [224]\n", "input_size: must be a list of 2 values (an integer, an integer), got 1 values"),
    ("input_size: [224, 16]\n", "input_size[1]: must be at least 32, got 16"),
    ("resource:\n  budget: 0\n", "resource.budget: 0.0 is not a fraction in (0, 1]; a budget above 1 would grow the "
                                 "network. For an absolute budget give the unit, e.g. '5 ms' or '0.37 GMACs'"),
    ("resource:\n  budget: 1.5\n", "resource.budget: 1.5 is not a fraction in (0, 1]; a budget above 1 would grow "
                                   "the network. For an absolute budget give the unit, e.g. '5 ms' or '0.37 GMACs'"),
    ("netadapt:\n  granularity: 0\n", "netadapt.granularity: must be at least 1, got 0"),
    ("netadapt:\n  short_term:\n    stepz: 3\n",
     "netadapt.short_term.stepz: unknown key (allowed under netadapt.short_term: steps, batch_size, optimizer, lr, "
     "momentum, weight_decay, schedule, step_every, step_gamma, warmup_steps, channels_last, max_grad_norm, distill)"),
    ("resource:\n  threads: 0\n", "resource.threads: must be at least 1, got 0"),
    ("resource:\n  oracle: flops\n",
     "resource.oracle: unknown oracle 'flops' (registered: latency, lut, macs, params)"),
    ("data:\n  name: nyu\n", "data.root: required with data.name=nyu (the folder holding train/ and val/)"),
    ("data: 3\n", "data: must be a mapping of keys, got 3"),
])
def test_bad_values_name_the_key(write_yaml, text, message):
    path = write_yaml(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value) == f"{path}: {message}"


def test_missing_file():
    with pytest.raises(ConfigError, match=r"^nowhere/x.yaml: config file not found$"):
        load_config("nowhere/x.yaml")


def test_malformed_yaml(write_yaml):
    path = write_yaml("model: [unclosed\n")
    with pytest.raises(ConfigError, match=r"malformed YAML \(.* at line 2, column 1\)"):
        load_config(path)


def test_top_level_must_be_a_mapping(write_yaml):
    path = write_yaml("- a\n- b\n")
    with pytest.raises(ConfigError, match=r"the top level must be a mapping of keys, got list"):
        load_config(path)


def test_overrides_set_nested_keys_with_yaml_values(write_yaml):
    cfg = load_config(write_yaml("model:\n  skip: add\n"),
                      ["model.encoder=resnet18", "model.skip=none", "input_size=[128, 160]", "resource.budget=0.3"])
    assert cfg.model.options.encoder == "resnet18"
    assert cfg.input_size == (128, 160)
    assert cfg.resource.budget == 0.3


def test_override_of_unknown_key_is_an_error(write_yaml):
    with pytest.raises(ConfigError, match=r"model.colour: unknown key"):
        load_config(write_yaml("{}"), ["model.colour=red"])


def test_override_without_equals_sign(write_yaml):
    with pytest.raises(ConfigError, match=r"--set 'model.encoder': expected KEY=VALUE"):
        load_config(write_yaml("{}"), ["model.encoder"])


def test_override_through_a_scalar_is_an_error(write_yaml):
    with pytest.raises(ConfigError, match=r"--set seed.x: seed is not a section"):
        load_config(write_yaml("seed: 1"), ["seed.x=2"])


def test_dump_round_trips(write_yaml, tmp_path):
    cfg = load_config(write_yaml("model:\n  widths: [16, 56, 88, 120, 144, 256, 408, 376, 272, 288, 296, 328, "
                                 "480, 512, 200, 256, 120, 56, 16]\n"), ["seed=7"])
    again = tmp_path / "again.yaml"
    again.write_text(dump_config(cfg))
    assert load_config(again) == cfg
    assert "encoder: mobilenet" in dump_config(cfg)


def test_config_from_dict_defaults():
    assert config_from_dict({}).resource.oracle == "macs"
