"""The reference network: trained once (`netadapt train`, or first step of a run without model.checkpoint),
then evaluated (`netadapt eval`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from netadapt.app.plots import draw_examples, plot_learning_curve
from netadapt.errors import ConfigError
from netadapt.io import write_json_atomic, write_text_atomic
from netadapt.pruning.finetune import TrainState, finetune, resolve_device
from netadapt.runs.checkpoint import create_model, load_checkpoint_into, read_checkpoint, save_checkpoint
from netadapt.runs.config import RunConfig, dump_config
from netadapt.runs.rundir import read_rows, same_config, write_rows
from netadapt.tasks import create_task

__all__ = ["train_reference", "evaluate_checkpoint", "model_config_of_checkpoint"]


def train_reference(cfg: RunConfig, out_dir: str | Path, resume: bool = False, progress: bool = True) -> dict:
    """Train the configured model with `pretrain:` settings; write model.pt, config.yaml, metrics.json and
    examples.png.

    With `pretrain.eval_every`, the network is scored on the val and test splits every that many steps
    (learning_curve.csv and .png) and the training state is saved there (state.pt), so `resume=True` continues a killed
    training from its last scored step, on the same batches the uninterrupted training would have seen.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = resolve_device(cfg.device)
    model = create_model(cfg)
    task = create_task(cfg)
    state, curve = _start_or_resume(cfg, out_dir, model, resume)
    steps = cfg.pretrain.steps
    every = cfg.pretrain.eval_every or max(steps, 1)
    seconds = sum(row["seconds"] for row in curve)
    result = None
    while state is None or state.step < steps:
        start = state.step if state is not None else 0
        stop = min(steps, (start // every + 1) * every)
        result = finetune(model, task, cfg.pretrain, device=device, seed=cfg.seed, workers=cfg.data.workers,
                          progress=progress, desc="pretrain", resume=state, stop_at=stop)
        state, seconds = result.state, seconds + result.seconds
        if cfg.pretrain.eval_every:
            curve.append(_curve_row(task, model, device, stop, result))
            write_rows(out_dir / "learning_curve.csv", tuple(curve[0]), curve)
            _save_state(out_dir, model, cfg, state)
        if steps == 0:
            break
    if curve:  # its last row scored the final network already
        metrics = {k[len("val_"):]: v for k, v in curve[-1].items() if k.startswith("val_")}
    else:
        metrics = task.evaluate(model, "val", device=device)
    summary = {"steps": steps, "seconds": round(seconds, 2),
               "images_per_s": round(result.images_per_s, 2) if result else None,
               "final_loss": result.final_loss if result else None, "val": metrics}
    if curve:
        summary["test"] = {k[len("test_"):]: v for k, v in curve[-1].items() if k.startswith("test_")}
    save_checkpoint(out_dir / "model.pt", model, cfg.model, extra={"val": metrics, "steps": steps,
                                                                   "input_size": list(cfg.input_size)})
    write_json_atomic(out_dir / "metrics.json", summary)
    _draw(cfg, task, model.cpu(), out_dir, bool(curve))
    return summary


def _draw(cfg: RunConfig, task, model, out_dir: Path, curve: bool) -> None:
    """learning_curve.png (with a learning curve) and examples.png (for a task that draws its images)."""
    if curve:
        plot_learning_curve(out_dir, cfg.task.metric)
    if callable(getattr(task, "example_image", None)):
        draw_examples(task, [("reference", model)], out_dir / "examples.png", count=4,
                      title=f"reference network after {cfg.pretrain.steps} steps, on test images")


def _start_or_resume(cfg: RunConfig, out_dir: Path, model, resume: bool) -> tuple[TrainState | None, list[dict]]:
    """The state to continue from (None: from scratch) and the learning curve so far."""
    config_text = dump_config(cfg)
    state_path = out_dir / "state.pt"
    if not resume:
        if state_path.exists():
            raise ConfigError(f"{out_dir} holds an unfinished training ({state_path.name}); continue it with "
                              f"--resume or choose another --out")
        write_text_atomic(out_dir / "config.yaml", config_text)
        return None, []
    if not state_path.exists():
        raise ConfigError(f"{out_dir}: nothing to resume ({state_path.name} not found); run without --resume")
    saved = (out_dir / "config.yaml").read_text() if (out_dir / "config.yaml").exists() else None
    if saved is None or not same_config(saved, config_text):
        raise ConfigError(f"{out_dir}: the config differs from the one this training started with "
                          f"({out_dir / 'config.yaml'}); resume with that config or choose another --out")
    payload = load_checkpoint_into(model, state_path, cfg.model)
    raw = payload["extra"]["train_state"]
    state = TrainState(step=int(raw["step"]), optimizer=raw["optimizer"], scheduler=raw["scheduler"])
    curve = [row for row in read_rows(out_dir / "learning_curve.csv") if row["step"] <= state.step]
    return state, curve


def _curve_row(task, model, device, step: int, result) -> dict:
    row = {"step": step, "seconds": round(result.seconds, 2), "train_loss": round(result.final_loss, 5)}
    with torch.no_grad():
        for split in ("val", "test"):
            row.update({f"{split}_{k}": round(v, 5) for k, v in task.evaluate(model, split, device=device).items()})
    model.train()
    return row


def _save_state(out_dir: Path, model, cfg: RunConfig, state: TrainState) -> None:
    extra = {"train_state": {"step": state.step, "optimizer": state.optimizer, "scheduler": state.scheduler}}
    save_checkpoint(out_dir / "state.pt", model, cfg.model, extra=extra)


def model_config_of_checkpoint(cfg: RunConfig, path: str | Path):
    """The run config with its model section taken from the checkpoint (its widths included)."""
    from netadapt.runs.config import _model_from_dict

    payload = read_checkpoint(path)
    model_cfg = _model_from_dict({k: v for k, v in payload["model"].items() if v is not None})
    return dataclasses.replace(cfg, model=dataclasses.replace(model_cfg, checkpoint=str(path)))


def evaluate_checkpoint(cfg: RunConfig, path: str | Path, split: str = "test", runtime: str | None = None
                        ) -> dict[str, Any]:
    """Metrics of the network stored in `path` on `split` of the configured task. An exported network (`.onnx`)
    is scored under `runtime` (default resource.backend, or onnxruntime), as it is deployed."""
    if str(path).endswith(".onnx") or runtime not in (None, "torch"):
        return evaluate_deployed(cfg, path, split, runtime)
    cfg = model_config_of_checkpoint(cfg, path)
    device = resolve_device(cfg.device)
    model = create_model(cfg).to(device)
    with torch.no_grad():
        return create_task(cfg).evaluate(model, split, device=device)


def evaluate_deployed(cfg: RunConfig, path: str | Path, split: str = "test", runtime: str | None = None
                      ) -> dict[str, Any]:
    """Metrics of the exported network `path` (ONNX) run by `runtime` with resource.threads threads."""
    from netadapt.latency.runtimes.deployed import deployed_model

    if not str(path).endswith(".onnx"):
        raise ConfigError(f"--runtime {runtime}: scores an exported network; pass a .onnx (netadapt export "
                          f"{path} --onnx final.onnx), or leave --runtime out to score {path} in PyTorch")
    if runtime is None:
        runtime = cfg.resource.backend if cfg.resource.backend != "torch" else "onnxruntime"
    model = deployed_model(path, runtime, cfg.resource.threads, cfg.resource.device)
    with torch.no_grad():
        metrics = create_task(cfg).evaluate(model, split, device="cpu")
    return {**metrics, "runtime": model.runtime}
