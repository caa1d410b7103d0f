"""Paired, sequential latency comparison: does a candidate network save at least a given fraction of its parent?

A measured oracle's single readings drift 5-10% between sittings on a shared machine, more than a NetAdapt step, so
absolute readings taken minutes apart cannot say whether a cut meets the step. Here a candidate is only ever
compared with its parent in the same sitting: each round times a block of calls of the parent and a block of the
candidate, back to back (the order alternating between rounds), and keeps the relative saving of that round,
1 - candidate / parent (block medians). Drift that slows both alike cancels in the ratio.

Rounds go on until a one-sided Student t bound at `confidence` resolves the question: the candidate meets a
required saving f when mean - t * se >= f, misses it when mean + t * se < f, at least `min_rounds` and at most
`max_rounds` rounds (then the mean decides, and the answer is marked unresolved). The bound is checked after every
round, so the test peeks; with three rounds a sample's spread is often small by chance and a wrong verdict comes
out resolved, hence at least five (a toy machine with 5% noise per reading chose a wrong width at three, the same
widths as a noiseless one at five: tests/test_paired.py). Each candidate's rounds are kept
per shape, so a second question about the same shape (another step, a resumed search) reuses them and adds only
what it needs; the last few candidates' warm sessions are kept too (TimerPool), so a confirmation's fresh rounds of
a width just searched start at once.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
from dataclasses import dataclass
from typing import Callable, Hashable

__all__ = ["PairedRule", "PairedSaving", "PairedSampler", "TimerPool", "decide", "t_quantile", "CONFIDENCES",
           "chained_bound"]

# One-sided Student t quantiles, degrees of freedom 1..30; beyond 30 the normal quantile (last entry).
_T = {
    0.8: [1.376, 1.061, 0.978, 0.941, 0.920, 0.906, 0.896, 0.889, 0.883, 0.879, 0.876, 0.873, 0.870, 0.868, 0.866,
          0.865, 0.863, 0.862, 0.861, 0.860, 0.859, 0.858, 0.858, 0.857, 0.856, 0.856, 0.855, 0.855, 0.854, 0.854,
          0.842],
    0.9: [3.078, 1.886, 1.638, 1.533, 1.476, 1.440, 1.415, 1.397, 1.383, 1.372, 1.363, 1.356, 1.350, 1.345, 1.341,
          1.337, 1.333, 1.330, 1.328, 1.325, 1.323, 1.321, 1.319, 1.318, 1.316, 1.315, 1.314, 1.313, 1.311, 1.310,
          1.282],
    0.95: [6.314, 2.920, 2.353, 2.132, 2.015, 1.943, 1.895, 1.860, 1.833, 1.812, 1.796, 1.782, 1.771, 1.761, 1.753,
           1.746, 1.740, 1.734, 1.729, 1.725, 1.721, 1.717, 1.714, 1.711, 1.708, 1.706, 1.703, 1.701, 1.699, 1.697,
           1.645],
    0.99: [31.821, 6.965, 4.541, 3.747, 3.365, 3.143, 2.998, 2.896, 2.821, 2.764, 2.718, 2.681, 2.650, 2.624, 2.602,
           2.583, 2.567, 2.552, 2.539, 2.528, 2.518, 2.508, 2.500, 2.492, 2.485, 2.479, 2.473, 2.467, 2.462, 2.457,
           2.326],
}
CONFIDENCES = tuple(_T)


def t_quantile(confidence: float, dof: int) -> float:
    """The one-sided Student t quantile at `confidence` (one of CONFIDENCES) for `dof` >= 1 degrees of freedom."""
    table = _T[confidence]
    return table[dof - 1] if dof <= 30 else table[-1]


@dataclass(frozen=True)
class PairedRule:
    """How a candidate's saving is resolved: `round_calls` timed calls per network and round."""

    confidence: float = 0.9
    min_rounds: int = 5
    max_rounds: int = 12
    round_calls: int = 10

    def __post_init__(self):
        if self.confidence not in _T:
            raise ValueError(f"confidence: one of {CONFIDENCES}, found {self.confidence}")
        if not 2 <= self.min_rounds <= self.max_rounds:
            raise ValueError(f"rounds: need 2 <= min_rounds <= max_rounds, found {self.min_rounds}, "
                             f"{self.max_rounds}")


@dataclass(frozen=True)
class PairedSaving:
    """A candidate's relative saving against its parent: mean over rounds, its one-sided bound, the verdict."""

    mean: float  # 1 - candidate / parent, averaged over rounds
    bound: float  # t * standard error (0 for a single round)
    rounds: int
    meets: bool
    resolved: bool  # False: max_rounds ran out and the mean decided


def decide(savings: list[float], required: float, rule: PairedRule) -> PairedSaving | None:
    """The verdict on `savings` (one relative saving per round), or None while more rounds are needed."""
    n = len(savings)
    if n < rule.min_rounds:
        return None
    mean = statistics.fmean(savings)
    bound = t_quantile(rule.confidence, n - 1) * statistics.stdev(savings) / math.sqrt(n)
    if mean - bound >= required:
        return PairedSaving(mean, bound, n, True, True)
    if mean + bound < required:
        return PairedSaving(mean, bound, n, False, True)
    if n >= rule.max_rounds:
        return PairedSaving(mean, bound, n, mean >= required, False)
    return None


def chained_bound(parent_bound: float, saving: float, bound: float) -> float:
    """The relative bound of a latency estimated as its parent's times (1 - saving): the parent's relative bound
    and the saving's (relative to what is left) added in quadrature, as independent errors are."""
    return math.hypot(parent_bound, bound / max(1.0 - saving, 1e-9))


BlockTimer = Callable[[int], float]  # times `calls` calls of one network, returns their median in ms


class TimerPool:
    """The block timers (runtime sessions, warmed up) of the networks a sitting timed last, by shape key: a network
    measured again in the same sitting (a confirmation right after its search, a re-measurement) reuses its warm
    session instead of exporting, loading and warming up another. At most `keep` are held."""

    def __init__(self, timer_for: Callable[[object], BlockTimer], keep: int = 4):
        self._timer_for = timer_for
        self._keep = keep
        self._timers: dict[Hashable, BlockTimer] = {}

    def timer(self, key: Hashable, network: Callable[[], object]) -> BlockTimer:
        """The timer of the network `key` names, made from `network()` if none is held; most recent last."""
        found = self._timers.pop(key, None)
        if found is None:
            found = self._timer_for(network())
        self._timers[key] = found
        while len(self._timers) > self._keep:
            del self._timers[next(iter(self._timers))]
        return found


class PairedSampler:
    """Compares candidates with one parent network, paired round by round, rounds kept per candidate shape.

        >>> sampler = PairedSampler(oracle.block_timer(parent), oracle.block_timer, rule)
        >>> sampler.saving(lambda: candidate, key=("encoder.3", 96), required=0.025).meets

    `timer_for` makes a candidate's block timer, or is a TimerPool that a sibling sampler shares (`fresh`).
    """

    def __init__(self, parent: BlockTimer, timer_for: Callable[[object], BlockTimer] | TimerPool, rule: PairedRule):
        self._parent = parent
        self._pool = timer_for if isinstance(timer_for, TimerPool) else TimerPool(timer_for)
        self.rule = rule
        self._rounds: dict[Hashable, list[float]] = {}
        self.rounds_timed = 0

    def fresh(self, rule: PairedRule | None = None) -> "PairedSampler":
        """A sampler against the same parent, with none of this one's rounds (a confirmation's fresh rounds),
        sharing its parent's session and the candidates' warm sessions."""
        return PairedSampler(self._parent, self._pool, rule or self.rule)

    def _round(self, key: Hashable, candidate: BlockTimer) -> float:
        calls = self.rule.round_calls
        if len(self._rounds[key]) % 2 == 0:
            parent_ms, candidate_ms = self._parent(calls), candidate(calls)
        else:
            candidate_ms = candidate(calls)
            parent_ms = self._parent(calls)
        self.rounds_timed += 1
        return 1.0 - candidate_ms / parent_ms

    def saving(self, candidate: Callable[[], object], key: Hashable, required: float) -> PairedSaving:
        """Whether the network `candidate()` builds (`key` names its shape; it is built only if rounds are needed
        and no warm session of it is held) saves at least `required` of the parent."""
        rounds = self._rounds.setdefault(key, [])
        timer = None
        while True:
            verdict = decide(rounds, required, self.rule)
            if verdict is not None:
                return verdict
            timer = timer or self._pool.timer(key, candidate)
            rounds.append(self._round(key, timer))

    def remeasure(self, candidate: Callable[[], object], key: Hashable, required: float) -> PairedSaving:
        """`saving` again with `max_rounds` fresh rounds added to the ones `key` has: for a verdict that
        contradicts what else is known (a table of this machine), measured again rather than believed. The
        verdict is on all rounds together."""
        rounds = self._rounds.setdefault(key, [])
        timer = self._pool.timer(key, candidate)
        for _ in range(self.rule.max_rounds):
            rounds.append(self._round(key, timer))
        every = dataclasses.replace(self.rule, min_rounds=len(rounds), max_rounds=len(rounds))
        return decide(rounds, required, every)  # all rounds at once: decide always answers
