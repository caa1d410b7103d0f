"""The uniform networks a finished run is compared with: `netadapt.uniform_baseline`, each scale given one
short-term fine-tune and scored on val (baseline.csv, the trajectory's uniform curve), and `netadapt.compare_uniform`,
the uniform network at the final network's price given as many fine-tune steps as the final had
(netadapt.pruning.ship)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Callable

import torch
from torch import nn

from netadapt.latency.paired import PairedSampler
from netadapt.pruning.batchnorm import scored_statistics
from netadapt.pruning.proposal import proposal_seed
from netadapt.pruning.ship import FineTuneSteps, measured_match, uniform_counterpart
from netadapt.pruning.uniform import uniformly_pruned
from netadapt.runs.config import RunConfig
from netadapt.runs.rundir import read_rows, write_rows

__all__ = ["uniform_baseline", "fine_tuned_counterpart"]


def uniform_baseline(path: Path, reference: nn.Module, example: torch.Tensor, cfg: RunConfig, task: Any,
                     device: torch.device, train: Callable[..., Any], initial: float,
                     price: Callable[[nn.Module], float] | None,
                     checker: Callable[[], PairedSampler] | None) -> list[dict]:
    """The rows of baseline.csv at `path`, the scales not there yet fine-tuned, scored and added. Each is priced
    by `price`, or on a measured oracle as the run's own networks are: by `checker()` (built once, on first
    need), paired with the reference in this sitting (its saving on the reference's latency `initial`)."""
    na = cfg.netadapt
    rows = read_rows(path)
    done = {float(r["scale"]) for r in rows}
    sampler = None
    for index, scale in enumerate(na.uniform_baseline):
        if scale in done:
            continue
        model = uniformly_pruned(reference, example, scale, na.granularity, na.min_channels, exclude=na.exclude)
        train(model, task, na.short_term, device=device, seed=proposal_seed(cfg.seed, 10_000, index),
              workers=cfg.data.workers, progress=False, teacher=reference)
        scored_statistics(model, task, cfg, device)  # as a proposal is scored
        metrics = task.evaluate(model, "val", device=device)
        if checker is not None:
            sampler = sampler or checker()
            saving = sampler.saving(lambda m=model: copy.deepcopy(m), ("uniform", scale), 0.0).mean
            resource = initial * (1 - saving)
        else:
            resource = price(model)
        rows.append({"scale": scale, "resource": resource, **{f"val_{k}": v for k, v in metrics.items()}})
        write_rows(path, ("scale", "resource"), rows)
    return rows


def fine_tuned_counterpart(reference: nn.Module, current: nn.Module, example: torch.Tensor, cfg: RunConfig,
                           task: Any, device: torch.device, train: Callable[..., Any],
                           price: Callable[[nn.Module], float], steps: FineTuneSteps, progress: bool,
                           log: Callable[[str], None],
                           ratio: Callable[[nn.Module], float] | None = None) -> tuple[nn.Module, dict]:
    """The uniform network at `current`'s `price`, given the final's long-term recipe for as many steps as the
    final had in all (`steps.total`: its path's short-term steps and its long-term ones), with its test metrics.
    `ratio` (where the price is this machine's latency): a network's measured latency over `current`'s, timed beside
    it; the factor is then moved until the two measure alike (netadapt.pruning.ship.measured_match)."""
    na = cfg.netadapt
    counterpart = uniform_counterpart(reference, example, price, price(current), na.granularity, na.min_channels,
                                      na.exclude)
    matched = "price"
    if ratio is not None:
        counterpart = measured_match(lambda s: uniformly_pruned(reference, example, s, na.granularity,
                                                                na.min_channels, exclude=na.exclude),
                                     ratio, counterpart)
        matched = f"measured latency ({counterpart.resource:.3f} of it)"
    model = counterpart.model
    log(f"uniform x{counterpart.scale:g} at the final network's {matched}: long-term fine-tune "
        f"({steps.total} steps: the final's {steps.path} short-term and {steps.long_term} long-term)")
    train(model, task, steps.uniform_recipe(na.long_term), device=device, seed=cfg.seed + 1,
          workers=cfg.data.workers, progress=progress, teacher=reference, desc="uniform")
    metrics = task.evaluate(model, "test", device=device)
    return model, {"scale": counterpart.scale, "resource": counterpart.resource, "test_metrics": metrics,
                   "test": metrics[task.metric]}
