"""`netadapt plot`: the pruned channel profile (as the FastDepth paper's pruning figure) and the trajectory."""

from __future__ import annotations

import json
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

from netadapt.errors import ConfigError  # noqa: E402
from netadapt.io import atomic_path  # noqa: E402
from netadapt.runs.rundir import read_rows  # noqa: E402

__all__ = ["plot_channels", "plot_trajectory", "plot_examples", "plot_run", "block_inputs"]


def _read_json(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"{path}: missing; is {path.parent} a finished netadapt run directory?")
    return json.loads(path.read_text(encoding="utf-8"))


def block_inputs(layers: list[dict]) -> list[tuple[str, int, int]]:
    """(label, input channels before, after) per block: the first conv of each `encoder.k` / `decoder.k`
    block, or every non-depthwise conv for models without numbered blocks. The first layer (RGB) is left out."""
    blocks: dict[str, tuple[int, int]] = {}
    for layer in layers:
        match = re.match(r"^((?:encoder|decoder)\.\d+)\.", layer["name"])
        if match:
            blocks.setdefault(match.group(1), (layer["in_before"], layer["in_after"]))
        elif not layer.get("depthwise"):
            blocks.setdefault(layer["name"], (layer["in_before"], layer["in_after"]))
    return [(name, b, a) for name, (b, a) in blocks.items() if b != 3]


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_channels(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Bars of input channels per layer after pruning, with the unpruned network shaded behind."""
    run_dir = Path(run_dir)
    manifest = _read_json(run_dir / "widths.json")
    rows = block_inputs(manifest["layers"])
    labels = [r[0] for r in rows]
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * len(rows) + 2), 4))
    xs = range(len(rows))
    ax.bar(xs, [r[1] for r in rows], color="#d9d9d9", label="before pruning")
    ax.bar(xs, [r[2] for r in rows], color="#2b6cb0", width=0.6, label="after pruning")
    for x, (_, _, after) in zip(xs, rows):
        ax.text(x, after, str(after), ha="center", va="bottom", fontsize=7)
    ax.set_xticks(list(xs), labels, rotation=60, ha="right", fontsize=8)
    ax.set_ylabel("input channels")
    ax.set_title("Channels after NetAdapt pruning")
    ax.legend(frameon=False)
    return _save(fig, Path(out) if out else run_dir / "channels.png")


def plot_trajectory(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """The held-out metric against the resource, per iteration, with the uniform-width baseline; for a run with
    several targets, one panel per target."""
    run_dir = Path(run_dir)
    summary = _read_json(run_dir / "summary.json")
    history = read_rows(run_dir / "history.csv")
    if summary.get("targets"):
        return _plot_targets(run_dir, summary, history, out)
    metric = summary["metric"]
    key = f"val_{metric}"
    xs = [summary["resource_before"]] + [row["resource"] for row in history]
    ys = [summary["val_before"][metric]] + [row[key] for row in history]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.plot(xs, ys, "o-", color="#2b6cb0", label="NetAdapt (short-term fine-tuned)")
    ax.annotate("reference", (xs[0], ys[0]), textcoords="offset points", xytext=(4, 4), fontsize=7)
    if len(xs) > 1:
        ax.annotate(f"iteration {len(xs) - 2}", (xs[-1], ys[-1]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7)
    baseline = summary.get("uniform_baseline") or []
    if baseline:
        pts = sorted((row["resource"], row[key]) for row in baseline)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "s--", color="#c05621",
                label="uniform width scaling (same fine-tune)")
    ax.scatter([summary["resource_after"]], [summary["test_after"][metric]], marker="*", s=120, color="#2f855a",
               zorder=5, label="final, long-term fine-tuned (test split)")
    missed = summary.get("budget_met") is False
    ax.axvline(summary["budget"], color="#c53030" if missed else "grey", ls=":", lw=1.5 if missed else 1,
               label="budget (not met)" if missed else "budget")
    if missed:
        ax.annotate("stopped above the budget", (summary["budget"], 0.02), xycoords=("data", "axes fraction"),
                    xytext=(-4, 0), textcoords="offset points", ha="right", fontsize=7, color="#c53030")
    if summary["unit"] != "ms":
        ax.xaxis.set_major_formatter(matplotlib.ticker.EngFormatter(unit=""))
    ax.set_xlabel(f"{summary['unit']} ({summary['oracle']} oracle)")
    ax.set_ylabel(f"{metric} (val split)")
    ax.invert_xaxis()
    target = summary.get("target")
    ax.set_title(f"NetAdapt trajectory, target {target}" if target else "NetAdapt trajectory",
                 fontsize=10 if target else None)
    ax.legend(frameon=False, fontsize=8)
    return _save(fig, Path(out) if out else run_dir / "trajectory.png")


def _plot_targets(run_dir: Path, summary: dict, history: list[dict], out: str | Path | None) -> Path:
    """One panel per target: the held-out metric against that target's resource, its budget marked."""
    targets = summary["targets"]
    metric = summary["metric"]
    ys = [summary["val_before"][metric]] + [row[f"val_{metric}"] for row in history]
    fig, axes = plt.subplots(1, len(targets), figsize=(4.2 * len(targets), 3.8), squeeze=False)
    for ax, t in zip(axes[0], targets):
        xs = [t["before"]] + [row.get(f"resource_{t['name']}") for row in history]
        ax.plot(xs, ys, "o-", color="#2b6cb0", label="NetAdapt (short-term fine-tuned)")
        ax.scatter([t["after"]], [summary["test_after"][metric]], marker="*", s=120, color="#2f855a", zorder=5,
                   label="final (test split)")
        ax.axvline(t["budget"], color="grey" if t["met"] else "#c53030", ls=":", lw=1.2,
                   label="budget" if t["met"] else "budget (not met)")
        if t["unit"] != "ms":
            ax.xaxis.set_major_formatter(matplotlib.ticker.EngFormatter(unit=""))
        ax.invert_xaxis()
        ax.set_xlabel(f"{t['unit']} ({t['name']}: {t.get('target') or t['oracle']})", fontsize=8)
        ax.set_title(f"{t['name']}: {'met' if t['met'] else 'NOT met'}", fontsize=10)
    axes[0][0].set_ylabel(f"{metric} (val split)")
    axes[0][0].legend(frameon=False, fontsize=7)
    fig.suptitle("NetAdapt trajectory on every target", fontsize=11)
    fig.tight_layout()
    return _save(fig, Path(out) if out else run_dir / "trajectory.png")


def load_run_models(run_dir: Path):
    """The run's config, task, reference network and final network, rebuilt from the run directory."""
    import torch

    from netadapt.pruning.engine import restore_pruned
    from netadapt.runs.checkpoint import create_model, read_checkpoint
    from netadapt.runs.config import load_config
    from netadapt.tasks import create_task

    cfg = load_config(run_dir / "config.yaml")
    saved = run_dir / "checkpoints" / "reference.pt"
    if saved.is_file():
        reference = create_model(_without_checkpoint(cfg))
        reference.load_state_dict(read_checkpoint(saved)["state_dict"])
    else:  # a run's shipped outputs, without its checkpoints: the config's model.checkpoint is the reference
        reference = create_model(cfg)
    final_payload = read_checkpoint(run_dir / "final.pt")
    example = torch.zeros(1, 3, *cfg.input_size)
    final = restore_pruned(reference, final_payload["extra"].get("prune_history", []), example)
    final.load_state_dict(final_payload["state_dict"])
    return cfg, create_task(cfg), reference.eval(), final.eval()


def _without_checkpoint(cfg):
    """The config without model.checkpoint: the run directory's own checkpoints are loaded instead."""
    import dataclasses

    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, checkpoint=None))


def plot_examples(run_dir: str | Path, out: str | Path | None = None, count: int = 4,
                  required: bool = True) -> Path | None:
    """Test images with their ground truth and the predictions of the reference and the pruned network.

    The task draws its own targets and outputs (`example_image`); for a task without it this is an error, or,
    with `required=False`, nothing is drawn and None returned.
    """
    run_dir = Path(run_dir)
    cfg, task, reference, final = load_run_models(run_dir)
    if not callable(getattr(task, "example_image", None)):
        if not required:
            return None
        raise ConfigError(f"--what examples: task {cfg.task.name} has no example_image(tensor, kind) method to "
                          f"draw its targets and outputs; draw channels or trajectory instead")
    return draw_examples(task, [("reference", reference), ("pruned", final)], Path(out) if out else
                         run_dir / "examples.png", count,
                         f"{cfg.task.name} on test images: reference and pruned network (same colour scale per row)")


def draw_examples(task, models: list, out: Path, count: int = 4, title: str = "") -> Path:
    """The first `count` test images: input, ground truth and each (title, model)'s output, one row each."""
    import torch

    data = task.dataset("test")
    count = min(count, len(data))
    fig, axes = plt.subplots(count, 2 + len(models), figsize=(2.5 * (2 + len(models)), 2.5 * count),
                             squeeze=False)
    for row in range(count):
        rgb, target = data[row]
        with torch.no_grad():
            outputs = [model.eval()(rgb[None])[0] for _, model in models]
        truth, style = task.example_image(torch.as_tensor(target), "target")
        style.setdefault("vmax", float(np.nanmax(truth)))  # one colour scale per row
        panels = [(rgb.permute(1, 2, 0).numpy(), "rgb", {}), (truth, "ground truth", style)]
        panels += [(task.example_image(o, "output")[0], name, style) for o, (name, _) in zip(outputs, models)]
        for ax, (image, name, kwargs) in zip(axes[row], panels):
            ax.imshow(image, **kwargs)
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(name, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, out)


def plot_learning_curve(train_dir: str | Path, metric: str, out: str | Path | None = None) -> Path:
    """A reference network's learning curve (`netadapt train` with pretrain.eval_every): `metric` and RMSE or
    the loss on the test split against training steps."""
    train_dir = Path(train_dir)
    rows = read_rows(train_dir / "learning_curve.csv")
    if not rows:
        raise ConfigError(f"{train_dir}: no learning_curve.csv (train with pretrain.eval_every set)")
    steps = [r["step"] for r in rows]
    second = "rmse" if "test_rmse" in rows[0] else None
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(steps, [r[f"test_{metric}"] for r in rows], "o-", color="C0", label=f"test {metric}")
    ax.set_xlabel("training steps")
    ax.set_ylabel(f"test {metric}", color="C0")
    ax.grid(alpha=0.3)
    if second:
        twin = ax.twinx()
        twin.plot(steps, [r[f"test_{second}"] for r in rows], "s--", color="C1", label=f"test {second}")
        twin.set_ylabel(f"test {second} [m]", color="C1")
    ax.set_title(f"Reference network: learning curve ({rows[-1]['step']} steps)", fontsize=10)
    return _save(fig, Path(out) if out else train_dir / "learning_curve.png")


def plot_run(run_dir: str | Path, what: str = "all", out: str | Path | None = None) -> list[Path]:
    """Draw `what` (channels | trajectory | examples | all) for a run directory; `out` names one figure's file."""
    if what not in ("channels", "trajectory", "examples", "all"):
        raise ConfigError(f"--what: unknown figure {what!r} (allowed: channels, trajectory, examples, all)")
    if what == "all" and out:
        raise ConfigError("--out: give --what channels or trajectory together with --out")
    done = []
    if what in ("channels", "all"):
        done.append(plot_channels(run_dir, out))
    if what in ("trajectory", "all"):
        done.append(plot_trajectory(run_dir, out))
    if what in ("examples", "all"):
        drawn = plot_examples(run_dir, out, required=what == "examples")
        if drawn is not None:
            done.append(drawn)
    return done
