"""A run's trajectory against its own uniform baseline, on hand-made rows."""

import pytest

from netadapt.app.trajectory import curve_at, trajectory_margins, uniform_curve

SUMMARY = {"metric": "delta1", "resource_before": 10.0, "val_before": {"delta1": 0.80},
           "uniform_baseline": [{"scale": 0.9, "resource": 8.0, "val_delta1": 0.70},
                                {"scale": 0.8, "resource": 6.0, "val_delta1": 0.50}]}


def test_the_uniform_curve_starts_at_the_reference_and_is_read_between_its_points():
    curve = uniform_curve(SUMMARY)
    assert curve == [(6.0, 0.50), (8.0, 0.70), (10.0, 0.80)]
    assert curve_at(curve, 9.0) == pytest.approx(0.75)
    assert curve_at(curve, 7.0) == pytest.approx(0.60)
    assert curve_at(curve, 5.0) is None and curve_at(curve, 11.0) is None


def test_margins_are_above_or_below_uniform_at_each_iterations_resource():
    history = [{"iteration": 0, "resource": 9.0, "val_delta1": 0.78},
               {"iteration": 1, "resource": 7.0, "val_delta1": 0.55},
               {"iteration": 2, "resource": 5.0, "val_delta1": 0.40}]
    rows = trajectory_margins(SUMMARY, history)
    assert [r["margin"] for r in rows[:2]] == [pytest.approx(0.03), pytest.approx(-0.05)]
    assert rows[2]["uniform"] is None and rows[2]["margin"] is None  # below the curve's cheapest point
