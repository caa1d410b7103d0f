"""Budgets: a fraction of the initial resource (0.5) or an absolute amount in the oracle's unit ("5 ms")."""

from __future__ import annotations

import re
from dataclasses import dataclass

from netadapt.errors import ConfigError

__all__ = ["Budget", "parse_budget"]

_PREFIXES = {"": 1.0, "k": 1e3, "M": 1e6, "G": 1e9}
_ABSOLUTE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([A-Za-z]+)\s*$")
UNITS = ("ms", "MACs", "weights")


@dataclass(frozen=True)
class Budget:
    """Either `fraction` of the initial resource, or `amount` in `unit`."""

    fraction: float | None = None
    amount: float | None = None
    unit: str | None = None

    def resolve(self, initial: float, oracle_unit: str) -> float:
        """The budget in the oracle's unit, for a network whose initial resource is `initial`."""
        if self.fraction is not None:
            return self.fraction * initial
        if self.unit.lower() != oracle_unit.lower():
            raise ConfigError(f"resource.budget: given in {self.unit} but the oracle measures {oracle_unit}; "
                              f"give it in {oracle_unit} or as a fraction such as 0.5")
        return self.amount


def parse_budget(value: float | int | str) -> Budget:
    """Parse `resource.budget`: a number in (0, 1], or a string "<number> [k|M|G]<unit>" (e.g. "0.37 GMACs")."""
    if isinstance(value, bool):
        raise ConfigError(f"resource.budget: must be a fraction in (0, 1] or an amount such as '5 ms', got {value!r}")
    if isinstance(value, (int, float)):
        if not 0 < value <= 1:
            raise ConfigError(
                f"resource.budget: {value} is not a fraction in (0, 1]; a budget above 1 would grow the network. "
                f"For an absolute budget give the unit, e.g. '5 ms' or '0.37 GMACs'"
            )
        return Budget(fraction=float(value))
    match = _ABSOLUTE.match(str(value))
    if not match:
        raise ConfigError(f"resource.budget: cannot read {value!r}; use a fraction such as 0.5 or an amount with "
                          f"its unit such as '5 ms' or '0.37 GMACs'")
    number, token = match.groups()
    if token in UNITS:
        prefix, unit = "", token
    elif token[0] in _PREFIXES and token[1:] in UNITS and token[1:] != "ms":
        prefix, unit = token[0], token[1:]
    else:
        raise ConfigError(f"resource.budget: unknown unit {token!r} in {value!r} (units: ms, MACs, weights, "
                          f"with k, M or G before MACs and weights)")
    amount = float(number) * _PREFIXES[prefix]
    if amount <= 0:
        raise ConfigError(f"resource.budget: must be positive, got {value!r}")
    return Budget(amount=amount, unit=unit)
