"""The budget a run prunes to, resolved against the reference's resource and refused before the first iteration
when the floors or the reduction schedule cannot reach it (fail closed: the message names the keys to change)."""

from __future__ import annotations

import math
from typing import Any, Callable

import torch
from torch import nn

from netadapt.errors import ConfigError
from netadapt.plugins.oracles import Oracle
from netadapt.pruning.floors import WidthFloors, smallest_network
from netadapt.pruning.schedule import ReductionSchedule
from netadapt.runs.budget import parse_budget
from netadapt.runs.config import NetAdaptConfig

__all__ = ["check_budget"]


def check_budget(oracle: Oracle, model: nn.Module, initial: float, budget: float | str, settings: NetAdaptConfig,
                 floors: WidthFloors, example: torch.Tensor, log: Callable[[str], None]) -> float:
    """`resource.budget` in the oracle's unit for `model` (whose resource is `initial`), or a ConfigError where
    the smallest network the floors allow costs more, or the schedule cannot remove enough; a note where
    netadapt.max_iterations may stop the run first."""
    fixed = getattr(oracle, "fixed_budget", None)
    resolved = fixed if fixed is not None else parse_budget(budget).resolve(initial, oracle.unit)
    if resolved >= initial:
        return resolved
    smallest = smallest_network(model, example, floors, settings.granularity, settings.exclude)
    floor = float(oracle.resource(smallest))
    if resolved < floor:
        raise ConfigError(_below_floor(oracle, model, smallest, floor, resolved, settings, floors))
    cap = settings.initial_reduction / (1 - settings.decay) if settings.decay < 1 else math.inf
    if initial * (1 - cap) > resolved:
        raise ConfigError(
            f"resource.budget: not reachable with this schedule: initial_reduction={settings.initial_reduction} "
            f"and decay={settings.decay} remove at most {cap:.1%} of the initial resource however many "
            f"iterations run, and the budget needs {1 - resolved / initial:.1%}; raise netadapt.initial_reduction "
            f"or netadapt.decay"
        )
    schedule = ReductionSchedule(initial, settings.initial_reduction, settings.decay)
    most = schedule.total_reduction(settings.max_iterations)
    if initial - most > resolved:
        log(f"note: {settings.max_iterations} iterations remove at most {most / initial:.1%}; the run may "
            f"stop at netadapt.max_iterations before the budget")
    return resolved


def _below_floor(oracle: Any, model: nn.Module, smallest: nn.Module, floor: float, budget: float,
                 settings: NetAdaptConfig, floors: WidthFloors) -> str:
    """Why a budget below the smallest network's `floor` cannot be met: per target that misses its budget
    (resource.targets), or for the one resource."""
    if hasattr(oracle, "summary"):
        out = [t for t in oracle.summary(model, smallest) if not t["met"]]
        return "resource.targets: not reachable: " + "; ".join(
            f"the smallest network costs {t['after']:.4g} {t['unit']} on {t['name']}, above its budget "
            f"{t['budget']:.4g}" for t in out) + f"; raise those budgets or lower {floors.keys}"
    at = f"{max(settings.min_channels, settings.granularity)} channels"
    if settings.min_keep > 0:
        at = f"{settings.min_keep:g} of its width in the reference, and at least {at}"
    return (f"resource.budget: not reachable: the smallest network (every group at {at}"
            f"{', but those netadapt.exclude names' if settings.exclude else ''}) "
            f"costs {floor:.4g} {oracle.unit}, "
            f"above the budget {budget:.4g}; raise the budget or lower {floors.keys}")
