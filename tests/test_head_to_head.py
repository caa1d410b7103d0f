"""The head-to-head: its baselines (global L2, a knob brought to a target) on a hand-checked toy, and its verdict,
the baseline curves read at a network's measured latency, by hand-checked rows."""
import importlib.util
from pathlib import Path

import pytest
import torch
from torch import nn

from netadapt.pruning.baselines import global_l2_pruned, global_l2_widths, largest_fitting
from netadapt.pruning.groups import channel_groups

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "bench_head_to_head.py"


@pytest.fixture(scope="module")
def bench():
    """The benchmark script as a module, loaded from its file (nothing added to sys.path)."""
    spec = importlib.util.spec_from_file_location("bench_head_to_head", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Chain(nn.Module):
    """1 -> 4 -> 2 -> 1 channels, 1x1 convs: two groups, `a` (4 channels) and `b` (2)."""

    def __init__(self):
        super().__init__()
        self.a = nn.Conv2d(1, 4, 1, bias=False)
        self.b = nn.Conv2d(4, 2, 1, bias=False)
        self.head = nn.Conv2d(2, 1, 1, bias=False)
        with torch.no_grad():
            self.a.weight.copy_(torch.tensor([1.0, 1.0, 1.0, 5.0]).view(4, 1, 1, 1))  # group a's norms 1 1 1 5
            self.b.weight.zero_()  # so group a's norms are a's rows alone, and group b's are head's columns
            self.head.weight.copy_(torch.tensor([3.0, 2.0]).view(1, 2, 1, 1))  # group b's norms 3 2

    def forward(self, x):
        return self.head(torch.relu(self.b(torch.relu(self.a(x)))))


EXAMPLE = torch.zeros(1, 1, 4, 4)


def test_global_l2_ranks_channels_against_their_own_groups_mean():
    # Divided by their group's mean: a 0.5 0.5 0.5 2.5, b 1.2 0.8. Keeping 3 of 6: a's 2.5, then both of b's, though
    # three of a's channels are smaller in absolute norm than b's.
    assert global_l2_widths(Chain(), EXAMPLE, 0.5, granularity=1, min_channels=1) == {"a": 1, "b": 2}
    assert global_l2_widths(Chain(), EXAMPLE, 5 / 6, granularity=1, min_channels=1) == {"a": 3, "b": 2}


def test_global_l2_keeps_every_group_at_its_floor_and_on_the_grid():
    # One channel kept in all (a's 2.5): b would have none, and is held at min_channels.
    assert global_l2_widths(Chain(), EXAMPLE, 0.01, granularity=1, min_channels=1) == {"a": 1, "b": 1}
    # 4 of 6 kept (a 2, b 2); on a grid of 2 with a floor of 2 both stay at 2.
    assert global_l2_widths(Chain(), EXAMPLE, 4 / 6, granularity=2, min_channels=2) == {"a": 2, "b": 2}
    pruned = global_l2_pruned(Chain(), EXAMPLE, 0.5, granularity=1, min_channels=1)
    assert {g.name: g.width for g in channel_groups(pruned, EXAMPLE)} == {"a": 1, "b": 2}
    assert pruned.a.weight.flatten().tolist() == [5.0]  # the largest channel is the one kept


def test_largest_fitting_finds_the_largest_knob_within_the_target_or_falls_back_to_the_low_end():
    knob, built = largest_fitting(lambda k: ("net", k), lambda net: net[1] ** 2, 0.25, 0.0, 1.0)
    assert built == ("net", knob) and 0.5 - 1 / 2**12 <= knob <= 0.5
    assert largest_fitting(lambda k: k, lambda k: k, -1.0, 0.05, 1.0) == (0.05, 0.05)


def row(name, family, ms, delta1, sd=0.0):
    return {"name": name, "family": family, "latency_ms": ms, "test_delta1": delta1, "test_delta1_sd": sd}


ROWS = [
    row("reference", "reference", 14.0, 0.88),
    row("uniform x0.578 (at NetAdapt's latency)", "uniform", 6.0, 0.86, 0.001),
    row("uniform x0.70", "uniform", 8.0, 0.87),
    row("global L2 keep 57% (at NetAdapt's latency)", "global_l2", 6.5, 0.85, 0.002),
    row("global L2 keep 70%", "global_l2", 9.0, 0.875),
    row("NetAdapt final", "netadapt", 7.0, 0.855, 0.001),
    row("NetAdapt iter 19", "netadapt", 8.5, 0.872),
    row("published pruned shape", "published", 10.0, 0.86),
]


def test_curve_at_is_linear_between_the_nearest_points_and_none_outside(bench):
    assert bench.curve_at(ROWS, "uniform", 7.0, "delta1") == pytest.approx(0.865)
    assert bench.curve_at(ROWS, "global_l2", 7.0, "delta1") == pytest.approx(0.855)
    assert bench.curve_at(ROWS, "uniform", 8.5, "delta1") is None


def test_verdict_reads_the_curves_at_the_final_and_at_every_other_searched_network(bench):
    result = bench.verdict(ROWS, "delta1")
    assert result["margin"] == pytest.approx(0.855 - 0.86)  # the best baseline at NetAdapt's latency: uniform's
    assert result["curve_margin"] == pytest.approx(0.855 - 0.865)
    assert result["checks"] == {"speedup >= 2.0": True, "lost <= 0.01": False, "margin >= 0.01": False,
                                "margin > 2 x spread": False}
    others = result["others_against_curves"]
    assert list(others) == ["NetAdapt iter 19", "published pruned shape"]
    iter19 = others["NetAdapt iter 19"]
    assert iter19["curves"]["uniform"] is None  # beyond the uniform curve's widest point
    assert iter19["curves"]["global_l2"] == pytest.approx(0.87)
    assert iter19["margin"] == pytest.approx(0.002)
    assert others["published pruned shape"] == {"latency_ms": 10.0, "curves": {"uniform": None, "global_l2": None},
                                                "margin": None}
    assert "NetAdapt iter 19 at 8.50 ms: global_l2 0.8700: margin +0.0020 over the best" in result["lines"]
    assert "published pruned shape at 10.00 ms: outside both curves" in result["lines"]


def _sat(row, sittings_ms, reference_ms):
    """`row` timed in sittings: its ms in each and its speedup over the reference's ms in the same sitting."""
    return {**row, "latency_sittings_ms": sittings_ms, "latency_ms": sorted(sittings_ms)[1],
            "speedup_sittings": [r / m for r, m in zip(reference_ms, sittings_ms)]}


def test_a_retimed_network_sits_where_its_ratios_within_sittings_put_it_not_at_its_median_ms(bench):
    ref_ms = [10.0, 20.0, 30.0]  # a host that slows from sitting to sitting
    rows = [_sat(row("reference", "reference", 0, 0.88), ref_ms, ref_ms),
            _sat(row("uniform x0.6 (at NetAdapt's latency)", "uniform", 0, 0.86), [5.0, 10.0, 15.0], ref_ms),  # 2x
            _sat(row("uniform x0.8", "uniform", 0, 0.87), [8.0, 16.0, 24.0], ref_ms),  # 1.25x in every sitting
            # Timed in the fast sitting at 4 ms, in the slow two at 12 and 14: its median ms (12) is slower than
            # uniform x0.6's (10), but its median speedup (30/14 = 2.14x) is the higher.
            _sat(row("NetAdapt final", "netadapt", 0, 0.855), [4.0, 12.0, 14.0], ref_ms)]
    assert bench.axis_ms(rows[3], rows) == pytest.approx(20.0 / (30.0 / 14.0))
    assert bench.axis_ms(row("x", "uniform", 7.0, 0.8), rows) == 7.0  # timed once: its own ms
    result = bench.verdict(rows, "delta1")
    assert result["speedup"] == pytest.approx(30.0 / 14.0)
    assert result["curves_at_measured_latency"]["uniform"] is None  # faster than the curve's fastest point
    assert result["curve_axis"] == "the reference's median ms over each network's median speedup within a sitting"
    slower = [*rows[:3], _sat(row("NetAdapt final", "netadapt", 0, 0.855), [6.0, 12.0, 20.0], ref_ms)]  # 1.67x
    at = 20.0 / (20.0 / 12.0)  # 12 ms on the axis: 1/3 of the way from x0.6 (10 ms) to x0.8 (16 ms)
    assert bench.axis_ms(slower[3], slower) == pytest.approx(at)
    assert bench.verdict(slower, "delta1")["curve_margin"] == pytest.approx(0.855 - (0.86 + 0.01 / 3))
    assert bench.verdict(ROWS, "delta1")["curve_axis"] == "each network's median measured ms"


def test_reverdict_gives_a_recorded_verdict_again_and_refuses_other_benchmarks(bench, tmp_path):
    import json
    ref_ms = [10.0, 20.0, 30.0]
    rows = [_sat(row("reference", "reference", 0, 0.88), ref_ms, ref_ms),
            _sat(row("uniform x0.6 (at NetAdapt's latency)", "uniform", 0, 0.86), [5.0, 10.0, 15.0], ref_ms),
            _sat(row("uniform x0.8", "uniform", 0, 0.87), [8.0, 16.0, 24.0], ref_ms),
            _sat(row("NetAdapt final", "netadapt", 0, 0.855), [6.0, 12.0, 20.0], ref_ms)]
    old = {"benchmark": "head_to_head", "metric": "delta1", "steps": 1500, "rows": rows, "verdict": {"speedup": 1.0}}
    (tmp_path / "h.json").write_text(json.dumps(old))
    bench.reverdict(str(tmp_path / "h.json"), tmp_path / "out")
    again = json.loads((tmp_path / "out" / "h.json").read_text())
    assert again["rows"] == rows and again["steps"] == 1500
    assert again["verdict"]["speedup"] == pytest.approx(20.0 / 12.0)
    assert (tmp_path / "out" / "h.png").stat().st_size > 0
    (tmp_path / "p.json").write_text('{"benchmark": "random_profiles"}')
    with pytest.raises(SystemExit, match=r"^--reverdict .*p\.json: not a head-to-head JSON \(benchmark: "
                                         r"'random_profiles'\)$"):
        bench.reverdict(str(tmp_path / "p.json"), tmp_path / "out")


def test_an_intermediate_network_can_decide_the_verdict_and_leaves_the_others_against_the_curves(bench):
    rows = [r if r["name"] != "NetAdapt final" else {**r, "name": "NetAdapt iter 30"} for r in ROWS]
    assert bench.verdict(rows, "delta1")["lines"] == ["no verdict: NetAdapt final is not among these networks"]
    result = bench.verdict(rows, "delta1", "NetAdapt iter 30")
    assert result["margin"] == pytest.approx(0.855 - 0.86)
    assert list(result["others_against_curves"]) == ["NetAdapt iter 19", "published pruned shape"]


def test_the_deciding_iteration_is_the_final_unless_an_earlier_one_is_named(bench, tmp_path):
    (tmp_path / "history.csv").write_text("iteration,resource\n0,9.0\n1,8.0\n2,7.0\n")
    assert bench.deciding_iteration(tmp_path, None) == (2, "NetAdapt final")
    assert bench.deciding_iteration(tmp_path, 2) == (2, "NetAdapt final")
    assert bench.deciding_iteration(tmp_path, 1) == (1, "NetAdapt iter 1")
    with pytest.raises(SystemExit, match="^--decide-at 3: the run has iterations 0-2$"):
        bench.deciding_iteration(tmp_path, 3)


def test_the_final_is_an_intermediate_network_when_an_earlier_iteration_decides(bench):
    assert bench.intermediate_iterations([49, 36, 32, 60], last=49, decide=36) == [49, 32]
    assert bench.intermediate_iterations([49, 36, 32], last=49, decide=49) == [36, 32]


def test_the_published_shape_is_reused_by_its_recorded_widths(bench):
    import torch

    published = bench.Candidate("published pruned shape", "published", None, 1, torch.nn.Identity())
    recorded = {"name": "published pruned shape", "family": "published", "knob": None,
                "widths": {"encoder.0": 16, "decoder.5": 16}}
    assert bench._same_network(published, [16, 16], recorded, None, None, None)
    assert not bench._same_network(published, [16, 24], recorded, None, None, None)
    assert not bench._same_network(published, [16, 16], {**recorded, "family": "netadapt"}, None, None, None)
    final = bench.Candidate("NetAdapt iter 49", "netadapt", 49.0, 1, torch.nn.Identity())
    as_final = {**recorded, "name": "NetAdapt final", "family": "netadapt", "knob": 49.0}
    assert bench._same_network(final, [16, 16], as_final, None, None, None)  # the run's last, however it was named
    assert not bench._same_network(final, [16, 24], as_final, None, None, None)


class _Scenes(torch.utils.data.Dataset):
    """Eight 1x4x4 inputs of mean 3 (targets unused): what a BatchNorm re-estimated on them reads."""

    def __len__(self):
        return 8

    def __getitem__(self, i):
        return torch.full((1, 4, 4), 3.0) + 0.1 * i, torch.zeros(1, 4, 4)


class _Task:
    def dataset(self, split):
        return _Scenes()


def test_a_budget_of_zero_steps_re_estimates_batchnorm_and_leaves_the_weights(tmp_path):
    from netadapt.pruning.comparison import Candidate, batchnorm_only, fine_tuned
    from netadapt.runs.config import TrainConfig

    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(1, 2, 1), nn.BatchNorm2d(2))
    weights = net[0].weight.detach().clone()
    assert net[1].running_mean.tolist() == [0.0, 0.0]
    out = batchnorm_only(net, _Task(), batch_size=4, seed=0)
    conv_mean = net[0](torch.stack([_Scenes()[i][0] for i in range(8)])).mean(dim=(0, 2, 3))
    assert torch.allclose(out[1].running_mean, conv_mean.detach(), atol=1e-5)  # the statistics of all 8 scenes
    assert torch.equal(out[0].weight, weights)

    class Cfg:
        seed = 0
    start = nn.Sequential(nn.Conv2d(1, 2, 1), nn.BatchNorm2d(2))
    c = Candidate("uniform x0.5", "uniform", 0.5, 1, start)
    model = fine_tuned(tmp_path, c, 0, Cfg(), _Task(), start, TrainConfig(steps=0, batch_size=4))
    assert model is not start and model[1].running_mean.abs().sum() > 0
    assert start[1].running_mean.tolist() == [0.0, 0.0]  # the candidate's start is not touched
    assert list(tmp_path.iterdir()) == []  # nothing kept: it takes seconds


def _h2h(path, steps, netadapt, uniform, seeds=1, decided_by=None, run_dir="runs/r2x"):
    import json
    rows = [{"name": "reference", "family": "reference", "seeds": 1, "test_delta1": 0.877, "test_delta1_sd": 0.0},
            {"name": "uniform x0.578 (at NetAdapt's latency)", "family": "uniform", "seeds": seeds,
             "test_delta1": uniform, "test_delta1_sd": 0.001 if seeds > 1 else 0.0, "latency_ms": 6.2},
            {"name": "uniform x0.70", "family": "uniform", "seeds": 1, "test_delta1": 0.9, "test_delta1_sd": 0.0},
            {"name": decided_by or "NetAdapt final", "family": "netadapt", "seeds": 1, "test_delta1": netadapt,
             "test_delta1_sd": 0.0, "latency_ms": 6.4}]
    if decided_by:  # a run's other iterations are in its JSON too, but not on its budget axis
        rows.append({**rows[-1], "name": "NetAdapt iter 3", "test_delta1": 0.5})
    data = {"benchmark": "head_to_head", "run_dir": run_dir, "metric": "delta1", "steps": steps, "rows": rows}
    path.write_text(json.dumps(data if decided_by is None else {**data, "decided_by": decided_by}))
    return str(path)


def test_the_budget_axis_joins_the_deciding_networks_by_steps_and_keeps_the_most_seeds(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_fine_tune_budget", SCRIPT.parent / "bench_fine_tune_budget.py")
    budget = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(budget)
    paths = [_h2h(tmp_path / "a.json", 1500, 0.80, 0.81), _h2h(tmp_path / "b.json", 0, 0.60, 0.20),
             _h2h(tmp_path / "c.json", 1500, 0.80, 0.83, seeds=3)]
    runs = budget.points(paths, {"runs/r2x": "2x"})
    run = runs["2x"]
    assert run["reference"] == 0.877
    assert [(p["steps"], p["mean"]) for p in run["families"]["netadapt"]] == [(0, 0.60), (1500, 0.80)]
    # The curve's x0.70 is not a network at NetAdapt's latency; of the two 1,500-step readings, the 3 seeds'.
    assert [(p["steps"], p["mean"], p["seeds"]) for p in run["families"]["uniform"]] == [(0, 0.20, 1), (1500, 0.83, 3)]
    # NetAdapt's lead in points wherever both were measured, the two seed spreads combined.
    lead = budget.margins(run)["uniform"]
    assert [(p["steps"], round(p["points"], 6), round(p["sd"], 6)) for p in lead] == [(0, 40.0, 0.0), (1500, -3.0, 0.1)]
    assert (tmp_path / "fig.png") == budget.plot(runs, tmp_path / "fig.png") and (tmp_path / "fig.png").stat().st_size
    with pytest.raises(SystemExit, match="not a head-to-head JSON"):
        (tmp_path / "x.json").write_text('{"benchmark": "ship_bracket"}')
        budget.points([str(tmp_path / "x.json")], {})
    # A JSON decided at an intermediate iteration is a panel of its own, named RUN_DIR@ITER.
    at = _h2h(tmp_path / "d.json", 0, 0.70, 0.30, decided_by="NetAdapt iter 7")
    runs = budget.points(paths + [at], {"runs/r2x": "2x", "runs/r2x@7": "2x, iteration 7"})
    assert list(runs) == ["2x", "2x, iteration 7"]
    assert [(p["steps"], p["mean"]) for p in runs["2x, iteration 7"]["families"]["netadapt"]] == [(0, 0.70)]
    assert runs["2x"]["families"] == run["families"]
    # A JSON that recorded the same run directory under another parent folder joins its panel.
    elsewhere = _h2h(tmp_path / "e.json", 6000, 0.86, 0.864, run_dir="/data/hosts/epyc/runs/r2x")
    runs = budget.points(paths + [elsewhere], {"runs/r2x": "2x"})
    assert list(runs) == ["2x"]
    assert [p["steps"] for p in runs["2x"]["families"]["netadapt"]] == [0, 1500, 6000]


def _retimed(path, steps, rows, host="AMD EPYC (25/1/1; avx2), 2 cores"):
    import json
    path.write_text(json.dumps({"benchmark": "head_to_head", "steps": steps, "distill": 0.0, "test_samples": 1000,
                                "metric": "delta1", "host": host, "rows": rows}))
    return str(path)


def _row(name, family, knob, widths, speedups, delta1, seeds=1):
    return {"name": name, "family": family, "knob": knob, "widths": widths, "speedup_sittings": speedups,
            "test_delta1": delta1, "test_delta1_sd": 0.002 if seeds > 1 else 0.0, "seeds": seeds}


def test_the_pareto_picture_reads_median_speedups_keeps_a_network_once_and_refuses_mixed_training(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_pareto", SCRIPT.parent / "bench_pareto.py")
    pareto = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pareto)
    a = _retimed(tmp_path / "a.json", 1500, [
        _row("reference", "reference", None, {"g": 64}, [1.0, 1.0, 1.0], 0.877),
        _row("uniform x0.50", "uniform", 0.5, {"g": 32}, [2.0, 2.6, 2.2], 0.85),
        _row("NetAdapt iter 9", "netadapt", 9.0, {"g": 40}, [1.5, 1.4, 1.9], 0.86)])
    b = _retimed(tmp_path / "b.json", 1500, [
        _row("uniform x0.5 (at NetAdapt's latency)", "uniform", 0.5, {"g": 32}, [2.1, 2.1, 2.1], 0.853, seeds=3)])
    picture = pareto.points([a, b])
    by_name = {p["name"]: p for p in picture["points"]}
    assert by_name["NetAdapt iter 9"]["speedup"] == 1.5 and by_name["NetAdapt iter 9"]["speedup_range"] == [1.4, 1.9]
    assert "uniform x0.50" not in by_name  # the same widths with 3 seeds in b
    assert by_name["uniform x0.5 (at NetAdapt's latency)"]["mean"] == 0.853
    assert pareto.plot(picture, tmp_path / "p.png").stat().st_size > 0
    c = _retimed(tmp_path / "c.json", 6000, [_row("reference", "reference", None, {"g": 64}, [1.0], 0.877)])
    with pytest.raises(SystemExit, match="the JSONs differ in steps"):
        pareto.points([a, c])
    d = _retimed(tmp_path / "d.json", 1500, [_row("reference", "reference", None, {"g": 64}, [1.0], 0.877)],
                 host="Intel Xeon")
    with pytest.raises(SystemExit, match="the JSONs differ in host"):
        pareto.points([a, d])


def _scored(name, family, widths, seeds, delta1, **extra):
    return {"name": name, "family": family, "knob": None, "widths": widths, "seeds": seeds,
            "test_delta1": delta1, "test_delta1_sd": 0.002 if seeds > 1 else 0.0,
            "test_delta1_seeds": [delta1] * seeds, **extra}


def test_rescoring_takes_more_seeds_of_the_same_network_and_keeps_the_timings(bench, tmp_path):
    import json
    timed = {"latency_ms": 3.0, "speedup_sittings": [3.2, 3.4, 3.3]}
    rows = [_scored("reference", "reference", {"a": 8, "b": 8}, 1, 0.877, latency_ms=10.0, speedup_sittings=[1.0]),
            _scored("NetAdapt iter 49", "netadapt", {"a": 2, "b": 4}, 1, 0.72, **timed),
            _scored("uniform x0.406 (at NetAdapt's latency)", "uniform", {"a": 3, "b": 3}, 1, 0.70, **timed)]
    base = {"benchmark": "head_to_head", "run_dir": "runs/r4x", "metric": "delta1", "steps": 1500,
            "test_samples": 1000, "distill": 0.0, "decided_by": "NetAdapt iter 36"}
    (tmp_path / "timed.json").write_text(json.dumps({**base, "rows": rows}))
    same_run = [rows[0], _scored("NetAdapt final", "netadapt", {"a": 2, "b": 4}, 3, 0.73),
                _scored("uniform x0.406 (at NetAdapt's latency)", "uniform", {"a": 3, "b": 2}, 3, 0.9)]
    (tmp_path / "seeds.json").write_text(json.dumps({**base, "rows": same_run}))
    other_run = [rows[0], _scored("NetAdapt final", "netadapt", {"a": 2, "b": 4}, 5, 0.1)]
    (tmp_path / "other.json").write_text(json.dumps({**base, "run_dir": "runs/elsewhere", "rows": other_run}))
    bench.rescore(str(tmp_path / "timed.json"), [str(tmp_path / "seeds.json"), str(tmp_path / "other.json")], tmp_path)
    out = json.loads((tmp_path / "timed-rescored.json").read_text())
    final, uniform = out["rows"][1], out["rows"][2]
    # The final takes its own run's 3 seeds (another run's 5 start from other weights), under its own name.
    assert (final["name"], final["seeds"], final["test_delta1"]) == ("NetAdapt iter 49", 3, 0.73)
    assert final["speedup_sittings"] == [3.2, 3.4, 3.3] and final["scores_reused_from"] == str(tmp_path / "seeds.json")
    # The uniform row of other widths is another network: the row keeps its one seed.
    assert (uniform["seeds"], uniform["test_delta1"]) == (1, 0.70)
    assert out["rescored_from"] == str(tmp_path / "timed.json")
    needs = "^--rescore needs --reuse-scores: the JSONs whose seeds the rows should take$"
    with pytest.raises(SystemExit, match=needs):
        bench.rescore(str(tmp_path / "timed.json"), None, tmp_path)
    with pytest.raises(SystemExit, match="its reference scores test delta1 0.500000, this one 0.877000"):
        (tmp_path / "another.json").write_text(json.dumps({**base, "rows": [
            {**rows[0], "test_delta1": 0.5}]}))
        bench.rescore(str(tmp_path / "timed.json"), [str(tmp_path / "another.json")], tmp_path)
