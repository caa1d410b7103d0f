"""A run's trajectory against its uniform baseline: at each iteration's resource, how far NetAdapt's short-term
fine-tuned val metric lies above (or below) uniform width scaling's with the same short-term fine-tune.

The uniform curve is the run's own `netadapt.uniform_baseline` points (summary.json `uniform_baseline`) with the
reference as its first point, read by linear interpolation in the resource; an iteration outside the curve's range
has no margin (None): give the run more factors, e.g. down to the budget.
"""

from __future__ import annotations

__all__ = ["uniform_curve", "curve_at", "trajectory_margins"]


def uniform_curve(summary: dict) -> list[tuple[float, float]]:
    """(resource, val metric) of the reference and the uniform networks, by resource."""
    key = f"val_{summary['metric']}"
    points = [(float(summary["resource_before"]), float(summary["val_before"][summary["metric"]]))]
    points += [(float(row["resource"]), float(row[key])) for row in summary.get("uniform_baseline") or []]
    return sorted(points)


def curve_at(curve: list[tuple[float, float]], resource: float) -> float | None:
    """The curve's value at `resource`, interpolated between its neighbours; None outside its range."""
    for (x0, y0), (x1, y1) in zip(curve, curve[1:]):
        if x0 <= resource <= x1:
            return y0 if x1 == x0 else y0 + (y1 - y0) * (resource - x0) / (x1 - x0)
    return None


def trajectory_margins(summary: dict, history: list[dict]) -> list[dict]:
    """Per iteration: its resource, its val metric, uniform's at that resource, and the margin (in the metric's
    better direction; None where the uniform curve does not reach)."""
    metric = summary["metric"]
    sign = 1.0 if summary.get("higher_is_better", True) else -1.0
    curve = uniform_curve(summary)
    rows = []
    for row in history:
        resource, value = float(row["resource"]), float(row[f"val_{metric}"])
        uniform = curve_at(curve, resource)
        rows.append({"iteration": int(row["iteration"]), "resource": resource, "val": value, "uniform": uniform,
                     "margin": None if uniform is None else sign * (value - uniform)})
    return rows
