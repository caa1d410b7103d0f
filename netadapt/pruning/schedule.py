"""NetAdapt's reduction schedule: iteration i asks for dR_i = initial_reduction * R0 * decay**i.

With the authors' defaults (0.025, 0.96) the steps sum to at most 0.025 / 0.04 = 62.5% of R0, however many
iterations run, so deeper budgets need a larger initial reduction or a decay closer to 1.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ReductionSchedule"]


@dataclass(frozen=True)
class ReductionSchedule:
    initial_resource: float
    initial_reduction: float = 0.025
    decay: float = 0.96

    def reduction(self, iteration: int) -> float:
        """dR for iteration `iteration` (0-based), in the oracle's unit."""
        return self.initial_reduction * self.initial_resource * self.decay ** iteration

    def target(self, iteration: int, current: float) -> float:
        """The resource a proposal must reach in this iteration."""
        return current - self.reduction(iteration)

    def total_reduction(self, iterations: int) -> float:
        """The most the schedule can remove in `iterations` iterations (every step met exactly)."""
        return sum(self.reduction(i) for i in range(iterations))
