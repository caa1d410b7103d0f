"""The fine-tune loop: it learns, it repeats exactly under a seed, it stops on a diverging loss; train/eval CLI."""

import json
import math
import re
import subprocess
import sys

import pytest
import torch
import yaml

from netadapt import create_model
from netadapt.app.cli import main
from netadapt.errors import ConfigError
from netadapt.pruning.checkpointed import checkpointed_finetune, state_path_for
from netadapt.pruning.finetune import TrainingDiverged, finetune, lr_factor
from netadapt.pruning.teacher_outputs import TeacherOutputs
from netadapt.runs.checkpoint import read_checkpoint
from netadapt.runs.config import TrainConfig, config_from_dict
from netadapt.tasks import create_task

SMALL = {
    "input_size": [64, 64],
    "device": "cpu",
    "data": {"train_samples": 64, "val_samples": 8, "test_samples": 8},
}


def small_cfg(**overrides):
    raw = json.loads(json.dumps(SMALL))
    raw.update(overrides)
    return config_from_dict(raw)


def test_a_short_run_lowers_the_loss():
    cfg = small_cfg()
    torch.manual_seed(0)
    model = create_model(cfg)
    result = finetune(model, create_task(cfg), TrainConfig(steps=60, batch_size=4, schedule="constant"),
                      progress=False)
    first, last = sum(result.losses[:10]) / 10, sum(result.losses[-10:]) / 10
    assert last < 0.7 * first


def test_same_seed_same_weights():
    cfg = small_cfg()
    train = TrainConfig(steps=3, batch_size=2)
    models = []
    for _ in range(2):
        torch.manual_seed(1)
        model = create_model(cfg)
        finetune(model, create_task(cfg), train, seed=5, progress=False)
        models.append(model)
    for a, b in zip(models[0].state_dict().values(), models[1].state_dict().values()):
        assert torch.equal(a, b)


class NaNTask:
    metric = "delta1"

    def __init__(self, cfg):
        self.inner = create_task(cfg)

    def dataset(self, split):
        return self.inner.dataset(split)

    def loss(self, output, target):
        return output.mean() * math.nan


def test_diverging_loss_is_an_error_naming_the_step():
    cfg = small_cfg()
    with pytest.raises(TrainingDiverged, match=r"^short: loss became nan at step 0; lower the learning rate$"):
        finetune(create_model(cfg), NaNTask(cfg), TrainConfig(steps=2, batch_size=2), progress=False, desc="short")


def test_lr_schedules():
    cosine = TrainConfig(steps=100, schedule="cosine", warmup_steps=10)
    assert lr_factor(0, cosine) == pytest.approx(0.1)
    assert lr_factor(10, cosine) == pytest.approx(1.0)
    assert lr_factor(55, cosine) == pytest.approx(0.5)
    step = TrainConfig(steps=100, schedule="step", step_every=30, step_gamma=0.2)
    assert lr_factor(29, step) == 1.0 and lr_factor(30, step) == pytest.approx(0.2)


def test_evaluate_returns_every_metric():
    cfg = small_cfg()
    metrics = create_task(cfg).evaluate(create_model(cfg), "val")
    assert set(metrics) == {"rmse", "mae", "absrel", "lg10", "delta1", "delta2", "delta3"}
    assert all(math.isfinite(v) for v in metrics.values())


def test_train_then_eval_cli(write_yaml, tmp_path, capsys):
    path = write_yaml(
        "name: tiny\ninput_size: [64, 64]\ndevice: cpu\n"
        "data: {train_samples: 16, val_samples: 4, test_samples: 4}\n"
        "pretrain: {steps: 3, batch_size: 2}\n"
    )
    out = tmp_path / "ref"
    assert main(["train", path, "--out", str(out)]) == 0
    assert (out / "model.pt").is_file() and (out / "config.yaml").is_file()
    summary = json.loads((out / "metrics.json").read_text())
    assert summary["steps"] == 3 and set(summary["val"]) >= {"delta1", "rmse"}
    capsys.readouterr()
    assert main(["eval", path, "--checkpoint", str(out / "model.pt"), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert 0.0 <= metrics["delta1"] <= 1.0


def test_train_cli_reports_the_tasks_own_metrics(write_yaml, tmp_path, capsys):
    path = write_yaml(
        "name: tiny-seg\ninput_size: [32, 32]\ndevice: cpu\n"
        "model: {name: unet, base_width: 8, num_classes: 6}\n"
        "task: {name: segmentation, metric: miou}\n"
        "data: {train_samples: 8, val_samples: 2, test_samples: 2}\n"
        "pretrain: {steps: 2, batch_size: 2}\n"
    )
    capsys.readouterr()
    assert main(["train", path, "--out", str(tmp_path / "ref")]) == 0
    assert re.search(r"trained 2 steps in .*; val miou \d\.\d{3}, pixel_acc \d\.\d{3}$",
                     capsys.readouterr().out.splitlines()[-2])


@pytest.mark.slow  # over 10 s; run with -m slow
def test_two_processes_train_the_same_reference(write_yaml, tmp_path):
    path = write_yaml(
        "name: tiny\ninput_size: [64, 64]\ndevice: cpu\nseed: 5\n"
        "data: {train_samples: 8, val_samples: 2, test_samples: 2}\n"
        "pretrain: {steps: 2, batch_size: 2}\n"
    )
    states = []
    for name in ("a", "b"):  # separate processes: nothing shared but the config
        out = tmp_path / name
        subprocess.run([sys.executable, "-m", "netadapt.app.cli", "train", path, "--out", str(out)], check=True,
                       capture_output=True)
        states.append(torch.load(out / "model.pt", weights_only=True)["state_dict"])
    assert states[0].keys() == states[1].keys()
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


def test_eval_of_a_missing_checkpoint(write_yaml, capsys):
    path = write_yaml("input_size: [64, 64]\n")
    assert main(["eval", path, "--checkpoint", "nope.pt"]) == 2
    assert capsys.readouterr().err == "netadapt: error: nope.pt: checkpoint not found\n"


def test_unknown_task_metric(write_yaml, capsys):
    path = write_yaml("task: {metric: accuracy}\n")
    assert main(["profile", path]) == 2
    assert "task.metric: unknown metric 'accuracy' for task depth (allowed: rmse, mae, absrel, lg10, delta1" in (
        capsys.readouterr().err)


def _uninterrupted(steps: int):
    """A small depth config, its task, a cosine recipe of `steps` (2 batches an epoch) and the network it gives
    fine-tuned in one go from seed-1 weights, seed 3: what an interrupted fine-tune must end at."""
    cfg = small_cfg(data={"train_samples": 10, "val_samples": 2, "test_samples": 2})
    train = TrainConfig(steps=steps, batch_size=4, schedule="cosine")
    task = create_task(cfg)
    torch.manual_seed(1)
    whole = create_model(cfg)
    finetune(whole, task, train, seed=3, progress=False)
    return cfg, train, task, whole


def _assert_same_weights(a_model, b_model) -> None:
    for a, b in zip(a_model.state_dict().values(), b_model.state_dict().values()):
        assert torch.allclose(a, b, atol=1e-6)


def test_a_finetune_stopped_and_resumed_equals_the_uninterrupted_one():
    cfg, train, task, whole = _uninterrupted(8)  # the stop at 5 falls mid-epoch
    torch.manual_seed(1)
    parts = create_model(cfg)
    first = finetune(parts, task, train, seed=3, progress=False, stop_at=5)
    assert first.steps == 5 and first.state.step == 5
    second = finetune(parts, task, train, seed=3, progress=False, resume=first.state)
    assert second.steps == 3 and second.state.step == 8
    _assert_same_weights(whole, parts)


def test_train_writes_a_learning_curve_and_resumes_after_a_kill(write_yaml, tmp_path, capsys, monkeypatch):
    path = write_yaml(
        "name: tiny\ninput_size: [64, 64]\ndevice: cpu\n"
        "data: {train_samples: 6, val_samples: 2, test_samples: 2}\n"
        "pretrain: {steps: 6, batch_size: 2, eval_every: 2}\n"
    )
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main(["train", path, "--out", str(whole)]) == 0
    curve = (whole / "learning_curve.csv").read_text().splitlines()
    assert curve[0].startswith("step,seconds,train_loss,val_rmse,") and "test_delta1" in curve[0]
    assert [line.split(",")[0] for line in curve[1:]] == ["2", "4", "6"]
    assert set(json.loads((whole / "metrics.json").read_text())["test"]) >= {"delta1", "rmse"}
    assert (whole / "learning_curve.png").stat().st_size > 0 and (whole / "examples.png").stat().st_size > 0
    # A training killed right after its second scored step.
    import netadapt.app.reference as reference

    save_state = reference._save_state

    def save_then_die(out_dir, model, cfg, state):
        save_state(out_dir, model, cfg, state)
        if state.step == 4:
            raise KeyboardInterrupt

    monkeypatch.setattr(reference, "_save_state", save_then_die)
    assert main(["train", path, "--out", str(cut)]) == 130
    monkeypatch.undo()
    assert not (cut / "model.pt").exists()
    capsys.readouterr()
    assert main(["train", path, "--out", str(cut)]) == 2
    assert capsys.readouterr().err == (f"netadapt: error: {cut} holds an unfinished training (state.pt); continue it "
                                       f"with --resume or choose another --out\n")
    # As a version without netadapt.min_keep wrote it: a key added since counts at its default.
    raw = yaml.safe_load((cut / "config.yaml").read_text())
    del raw["netadapt"]["min_keep"]
    (cut / "config.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    capsys.readouterr()
    assert main(["train", path, "--out", str(cut), "--resume", "--set", "pretrain.lr=0.5"]) == 2
    assert capsys.readouterr().err == (f"netadapt: error: {cut}: the config differs from the one this training "
                                       f"started with ({cut / 'config.yaml'}); resume with that config or choose "
                                       f"another --out\n")
    assert main(["train", path, "--out", str(cut), "--resume"]) == 0
    assert [line.split(",")[0] for line in (cut / "learning_curve.csv").read_text().splitlines()[1:]] == ["2", "4", "6"]
    a = torch.load(whole / "model.pt", weights_only=True)["state_dict"]
    b = torch.load(cut / "model.pt", weights_only=True)["state_dict"]
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in a)


class DistillOnlyTask(NaNTask):
    """The depth task's data with a task loss of zero: only the distillation term trains."""

    def loss(self, output, target):
        return output.sum() * 0.0


def test_distillation_pulls_the_network_towards_its_teacher():
    cfg = small_cfg()
    task = DistillOnlyTask(cfg)
    teacher = create_model(config_from_dict({**SMALL, "seed": 7}))
    student = create_model(cfg)
    rgb = torch.stack([task.dataset("val")[i][0] for i in range(4)])

    def gap():
        with torch.no_grad():
            return float((student.eval()(rgb) - teacher.eval()(rgb)).abs().mean())

    before = gap()
    finetune(student, task, TrainConfig(steps=30, batch_size=4, optimizer="adamw", lr=0.003, distill=1.0),
             progress=False, teacher=teacher)
    assert gap() < 0.5 * before
    assert all(p.is_contiguous() for p in teacher.parameters())  # the caller's teacher is left as it was


def test_distillation_without_a_teacher_is_an_error_naming_the_fine_tune():
    cfg = small_cfg()
    with pytest.raises(ConfigError, match=r"^short: distill is 0.5 but this fine-tune has no teacher network"):
        finetune(create_model(cfg), create_task(cfg), TrainConfig(steps=1, batch_size=2, distill=0.5),
                 progress=False, desc="short")
    with pytest.raises(ConfigError, match=r"^pretrain.distill: 0.5, but the reference network trains from scratch"):
        small_cfg(pretrain={"distill": 0.5})


def test_segmentation_distills_by_kl_divergence_of_class_distributions():
    task = create_task(config_from_dict({"input_size": [32, 32], "task": {"name": "segmentation", "metric": "miou"},
                                         "model": {"name": "unet"}}))
    logits = torch.randn(2, task.num_classes, 8, 8)
    assert float(task.distill_loss(logits, logits)) == pytest.approx(0.0, abs=1e-6)
    assert float(task.distill_loss(logits, torch.randn_like(logits))) > 0.1


def test_the_batches_are_those_a_seeded_shuffling_dataloader_gives_and_resume_mid_epoch_continues_them():
    from torch.utils.data import DataLoader, TensorDataset

    from netadapt.pruning.finetune import _batches

    data = TensorDataset(torch.arange(22))
    seed = 3
    expected = []
    for epoch in range(2):  # the definition runs were seeded with before resuming existed
        gen = torch.Generator().manual_seed(seed * 100_003 + epoch)
        expected += [b[0].tolist() for b in DataLoader(data, batch_size=4, shuffle=True, drop_last=True,
                                                       generator=gen)]
    batches = _batches(data, 4, seed, 0)
    assert [next(batches)[0].tolist() for _ in range(10)] == expected
    resumed = _batches(data, 4, seed, 0, start_step=7)
    assert [next(resumed)[0].tolist() for _ in range(3)] == expected[7:]


def _killed_in_stage(monkeypatch, stage: int, calls: list):
    """`finetune` as the checkpointed fine-tune calls it, dying at the start of its `stage`-th stage."""
    import netadapt.pruning.checkpointed as checkpointed

    real = checkpointed.finetune

    def dying(*args, **kwargs):
        calls.append(kwargs["stop_at"])
        if len(calls) == stage:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(checkpointed, "finetune", dying)


def test_a_checkpointed_finetune_killed_between_stages_continues_to_the_uninterrupted_weights(tmp_path, monkeypatch):
    cfg, train, task, whole = _uninterrupted(7)
    torch.manual_seed(1)
    killed = create_model(cfg)
    out = tmp_path / "net.pt"
    calls = []
    with monkeypatch.context() as patch:
        _killed_in_stage(patch, 3, calls)
        with pytest.raises(KeyboardInterrupt):
            checkpointed_finetune(killed, task, train, out, cfg.model, seed=3, extra={"name": "a"}, every=3,
                                  progress=False)
    assert calls == [3, 6, 7]  # stages end at steps 3 and 6; the kill came at the start of the last one
    assert not out.exists() and state_path_for(out) == tmp_path / "net.state.pt"
    assert read_checkpoint(state_path_for(out))["extra"]["train_state"]["step"] == 6
    torch.manual_seed(5)
    restarted = create_model(cfg)  # a new process: other initial weights, all of them restored from the state
    assert checkpointed_finetune(restarted, task, train, out, cfg.model, seed=3, extra={"name": "a"}, every=3,
                                 progress=False) == 6
    assert not state_path_for(out).exists()
    assert read_checkpoint(out)["extra"] == {"name": "a"}
    _assert_same_weights(whole, restarted)


def test_a_checkpointed_finetune_refuses_the_state_of_another_seed(tmp_path, monkeypatch):
    cfg = small_cfg(data={"train_samples": 10, "val_samples": 2, "test_samples": 2})
    train = TrainConfig(steps=4, batch_size=4)
    task = create_task(cfg)
    out = tmp_path / "net.pt"
    with monkeypatch.context() as patch:
        _killed_in_stage(patch, 2, [])
        with pytest.raises(KeyboardInterrupt):
            checkpointed_finetune(create_model(cfg), task, train, out, cfg.model, seed=3, every=2, progress=False)
    with pytest.raises(ConfigError) as err:
        checkpointed_finetune(create_model(cfg), task, train, out, cfg.model, seed=4, every=2, progress=False)
    assert str(err.value) == (f"{tmp_path / 'net.state.pt'}: an unfinished fine-tune of another network, recipe or "
                              f"seed; delete it to start this one afresh")


def test_kept_teacher_outputs_serve_a_second_fine_tune_on_the_same_batches_and_change_no_weight():
    cfg = small_cfg()
    task = create_task(cfg)
    teacher = create_model(config_from_dict({**SMALL, "seed": 7})).eval()
    recipe = TrainConfig(steps=6, batch_size=4, optimizer="adamw", lr=0.003, distill=1.0, channels_last=True)
    outputs = TeacherOutputs(teacher)
    trained = []
    for kept in (None, outputs, outputs):
        torch.manual_seed(3)
        student = create_model(cfg)
        finetune(student, task, recipe, seed=2, progress=False, teacher=teacher, teacher_outputs=kept)
        trained.append(student.state_dict())
    assert (outputs.misses, outputs.hits) == (6, 6)  # the third fine-tune saw the second's six batches
    for state in trained[1:]:
        assert all(torch.equal(state[k], trained[0][k]) for k in state)
    other_seed = create_model(cfg)
    finetune(other_seed, task, recipe, seed=9, progress=False, teacher=teacher, teacher_outputs=outputs)
    assert outputs.misses == 12  # other batches: computed, never served another batch's output
    full = TeacherOutputs(teacher, limit_bytes=0)
    finetune(create_model(cfg), task, recipe, seed=2, progress=False, teacher=teacher, teacher_outputs=full)
    assert (full.bytes, full.hits) == (0, 0)


def test_teacher_outputs_kept_for_another_teacher_are_refused():
    cfg = small_cfg()
    teacher = create_model(cfg)
    with pytest.raises(ValueError, match=r"^long-term: teacher_outputs were kept for another teacher network"):
        finetune(create_model(cfg), create_task(cfg), TrainConfig(steps=1, batch_size=2, distill=1.0),
                 progress=False, desc="long-term", teacher=teacher, teacher_outputs=TeacherOutputs(create_model(cfg)))
