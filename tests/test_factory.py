"""`model.factory` / `task.factory`: user code named in a config, and the errors when it does not fit."""

import sys
import textwrap

import pytest
import torch

from netadapt import create_model
from netadapt.errors import ConfigError, ModelError
from netadapt.runs.config import config_from_dict, dump_config, load_config
from netadapt.tasks import create_task


@pytest.fixture
def user_package(tmp_path, monkeypatch):
    (tmp_path / "userpkg.py").write_text(textwrap.dedent("""
        from torch import nn

        class Tiny(nn.Module):
            def __init__(self, classes):
                super().__init__()
                self.conv = nn.Conv2d(3, 8, 3, padding=1)
                self.head = nn.Conv2d(8, classes, 1)

            def forward(self, x):
                return self.head(self.conv(x).relu())

        def build(cfg):
            return Tiny(1)

        def not_a_model(cfg):
            return 42

        class Task:
            metric = "score"
            def __init__(self, cfg): self.cfg = cfg
            def dataset(self, split): return []
            def loss(self, output, target): return (output - target).abs().mean()
            def evaluate(self, model, split, device="cpu", batch_size=8): return {"score": 1.0}

        def build_task(cfg):
            return Task(cfg)

        def half_task(cfg):
            return object()
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "userpkg"
    sys.modules.pop("userpkg", None)


def test_a_factory_model_and_task_are_built(user_package):
    cfg = config_from_dict({"input_size": [32, 32], "model": {"factory": "userpkg:build"},
                            "task": {"factory": "userpkg:build_task", "metric": "score"}})
    model = create_model(cfg)
    assert model(torch.zeros(1, 3, 32, 32)).shape == (1, 1, 32, 32)
    assert cfg.model.name == "build"
    task = create_task(cfg)
    assert task.cfg is cfg and task.metric == "score"


def test_a_factory_config_round_trips(user_package, tmp_path):
    cfg = config_from_dict({"model": {"factory": "userpkg:build", "name": "tiny"}})
    path = tmp_path / "again.yaml"
    path.write_text(dump_config(cfg))
    assert load_config(path) == cfg


@pytest.mark.parametrize("raw,message", [
    ({"model": {"factory": "userpkg"}}, "model.factory: expected \"package.module:function\", got 'userpkg'"),
    ({"model": {"factory": "userpkg:build", "encoder": "mobilenet"}},
     "model.encoder: unknown key with model.factory (allowed: name, factory, checkpoint; the factory's own "
     "settings belong in its code)"),
    ({"task": {"factory": "no module:x"}}, "task.factory: expected \"package.module:function\", got 'no module:x'"),
])
def test_bad_factory_keys_are_named(raw, message):
    with pytest.raises(ConfigError) as err:
        config_from_dict(raw)
    assert str(err.value) == message


def test_factory_targets_that_do_not_exist_or_do_not_fit(user_package):
    with pytest.raises(ConfigError, match="model.factory: cannot import module 'nopkg_xyz'"):
        create_model(config_from_dict({"model": {"factory": "nopkg_xyz:build"}}))
    with pytest.raises(ConfigError, match="model.factory: module 'userpkg' has no attribute 'missing'"):
        create_model(config_from_dict({"model": {"factory": "userpkg:missing"}}))
    with pytest.raises(ModelError, match="model.factory: userpkg:not_a_model returned int, not a torch nn.Module"):
        create_model(config_from_dict({"model": {"factory": "userpkg:not_a_model"}}))
    with pytest.raises(ConfigError, match="task.factory: userpkg:half_task returned object, which lacks the Task "
                                          "method"):
        create_task(config_from_dict({"task": {"factory": "userpkg:half_task"}}))
