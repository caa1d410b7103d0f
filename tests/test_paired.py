"""The paired, sequential latency test: the decision rule, and a width search a noisy, drifting machine cannot steer."""

import math
import random

import pandas as pd
import pytest
import torch
from toys import TinyEncoderDecoder, ToyTask

import netadapt.pruning.engine
from netadapt.errors import ConfigError
from netadapt.latency.paired import PairedRule, PairedSampler, TimerPool, decide, t_quantile
from netadapt.pruning.engine import NetAdapt
from netadapt.runs.config import config_from_dict

EXAMPLE = torch.randn(1, 3, 16, 16)


def test_the_t_bound_decides_meets_misses_or_asks_for_more():
    rule = PairedRule(confidence=0.9, min_rounds=3, max_rounds=6)
    assert t_quantile(0.9, 2) == 1.886 and t_quantile(0.95, 100) == 1.645
    assert decide([0.10, 0.11], 0.05, rule) is None  # fewer than min_rounds
    # mean 0.10, sd 0.01, se 0.00577, bound 1.886 * se = 0.0109: 0.10 - 0.0109 >= 0.08
    verdict = decide([0.09, 0.10, 0.11], 0.08, rule)
    assert verdict.meets and verdict.resolved and verdict.rounds == 3
    assert verdict.bound == pytest.approx(1.886 * 0.01 / math.sqrt(3))
    assert not decide([0.09, 0.10, 0.11], 0.12, rule).meets  # 0.10 + 0.0109 < 0.12
    assert decide([0.09, 0.10, 0.11], 0.105, rule) is None  # within the bound: more rounds
    # max_rounds ran out: the mean decides, marked unresolved
    verdict = decide([0.05, 0.15, 0.05, 0.15, 0.05, 0.15], 0.099, rule)
    assert verdict.meets and not verdict.resolved and verdict.rounds == 6


def recording_timers(made: list, ms: float = 8.0):
    """A `timer_for` whose timers read `ms` for every block, recording each network it makes a timer for."""
    def timer_for(model):
        made.append(model)
        return lambda n: ms

    return timer_for


def test_rounds_are_kept_per_shape_and_reused_for_another_step():
    calls = []
    sampler = PairedSampler(lambda n: 10.0, recording_timers(calls), PairedRule(min_rounds=3, max_rounds=5))
    assert sampler.saving(lambda: "small", "small", 0.1).meets  # saves 20%, exactly, every round
    assert sampler.rounds_timed == 3 and calls == ["small"]
    assert not sampler.saving(lambda: "small", "small", 0.3).meets  # same rounds, another question
    assert sampler.rounds_timed == 3 and calls == ["small"]


def test_a_confirmation_s_fresh_rounds_reuse_the_searched_network_s_warm_session():
    made = []
    search = PairedSampler(lambda n: 10.0, recording_timers(made), PairedRule(min_rounds=3, max_rounds=5))
    assert search.saving(lambda: "small", "small", 0.1).meets
    confirm = search.fresh()
    assert confirm.saving(lambda: "small", "small", 0.1).meets
    assert confirm.rounds_timed == 3  # rounds of its own ...
    assert made == ["small"]  # ... on the session the search warmed up


def test_the_pool_holds_the_most_recently_timed_sessions_only():
    made = []
    pool = TimerPool(recording_timers(made), keep=2)
    for key in ["a", "b", "a", "c", "a", "b"]:
        pool.timer(key, lambda key=key: key)
    assert made == ["a", "b", "c", "b"]  # "b" was the oldest when "c" came, "a" was used again each time


def test_a_bad_confidence_is_refused_in_one_line():
    with pytest.raises(ConfigError, match=r"^resource.confidence: 0.7 is not one of 0.8, 0.9, 0.95, 0.99"):
        config_from_dict({"resource": {"confidence": 0.7}})


class NoisyMachine:
    """A toy measured oracle: latency 0.1 ms per conv output channel, read on a machine that drifts slowly (up to
    +-30% over a few hundred readings) and whose every reading is off by `noise` (relative, Gaussian)."""

    name, unit = "latency", "ms"

    def __init__(self, noise: float, drift: float, seed: int = 0):
        self.noise, self.drift = noise, drift
        self.rng = random.Random(seed)
        self.readings = 0

    @staticmethod
    def true_ms(model) -> float:
        return 0.1 * sum(m.out_channels for m in model.modules() if isinstance(m, torch.nn.Conv2d))

    def _reading(self, ms: float) -> float:
        self.readings += 1
        return ms * (1 + self.drift * math.sin(self.readings / 150)) * (1 + self.rng.gauss(0, self.noise))

    def resource(self, model) -> float:
        return self._reading(self.true_ms(model))

    def block_timer(self, model):
        ms = self.true_ms(model)
        return lambda calls: self._reading(ms)


class AbsoluteReadings(NoisyMachine):
    """The same machine asked the old way: one absolute reading per network, no pairing."""

    block_timer = None


def _run(oracle, tmp_path, name, **netadapt):
    cfg = config_from_dict({
        "input_size": [32, 32], "device": "cpu", "pretrain": {"steps": 0},
        "resource": {"budget": 0.65, "confidence": 0.99, "min_rounds": 5, "max_rounds": 400, "round_calls": 1},
        "netadapt": {"granularity": 4, "min_channels": 4, "initial_reduction": 0.0775, "decay": 1.0,
                     "max_iterations": 6, "short_term": {"steps": 1, "batch_size": 8, "lr": 0.01},
                     "long_term": {"steps": 1, "batch_size": 8}, **netadapt}})
    if getattr(oracle, "block_timer", None) is None:
        oracle = _Priced(oracle)
    torch.manual_seed(0)
    engine = NetAdapt(TinyEncoderDecoder(), ToyTask(), oracle, cfg, progress=False, example_inputs=EXAMPLE)
    return engine.run(tmp_path / name)


class _Priced:
    """Hides `block_timer`, so the engine prices each network by one reading."""

    def __init__(self, oracle):
        self._oracle = oracle
        self.name, self.unit = oracle.name, oracle.unit

    def resource(self, model):
        return self._oracle.resource(model)


def test_a_noisy_drifting_machine_yields_the_noiseless_widths_with_the_paired_search(tmp_path):
    # Every reading is off by 5% (sd), more than half the 7.75% step, and the machine drifts by up to 30%.
    clean = _run(NoisyMachine(noise=0.0, drift=0.0), tmp_path, "clean")
    noisy = _run(NoisyMachine(noise=0.05, drift=0.3, seed=1), tmp_path, "noisy")
    assert len(clean.history) >= 3
    assert list(noisy.history["widths"]) == list(clean.history["widths"])
    assert noisy.summary["budget_met"] is True and clean.summary["budget_met"] is True
    # The paired search re-measured each parent and says what it cost.
    assert (noisy.history["timed_rounds"] > 0).all() and "parent_resource" in noisy.history
    # Asked the old way (one absolute reading each), the same machine steers the search elsewhere.
    absolute = _run(AbsoluteReadings(noise=0.05, drift=0.3, seed=1), tmp_path, "absolute")
    assert list(absolute.history["widths"]) != list(clean.history["widths"])


def _table_run(table, tmp_path, name, confirm, max_iterations, confirmer=None, resume=False):
    """The toy pruned on `table` to 0.8 of its price, this machine (if confirming) timing the true latency."""
    cfg = config_from_dict({
        "input_size": [32, 32], "device": "cpu", "pretrain": {"steps": 0},
        "resource": {"oracle": "lut", "table": "toy.csv", "budget": 0.8, "confirm": confirm, "min_rounds": 3},
        "netadapt": {"granularity": 4, "min_channels": 4, "initial_reduction": 0.05, "decay": 1.0,
                     "max_iterations": max_iterations, "top_k": 1,
                     "short_term": {"steps": 1, "batch_size": 8, "lr": 0.01},
                     "long_term": {"steps": 1, "batch_size": 8}}})
    torch.manual_seed(0)
    engine = NetAdapt(TinyEncoderDecoder(), ToyTask(), table, cfg, progress=False, example_inputs=EXAMPLE)
    if confirm:
        engine._confirmer = confirmer or NoisyMachine(noise=0.0, drift=0.0)
    return engine.run(tmp_path / name, resume=resume)


class TableThatLies:
    """A priced oracle that says enc2.0 is ten times as expensive per channel as it is: its cuts look big."""

    name, unit = "lut", "ms"

    def resource(self, model) -> float:
        convs = dict(model.named_modules())
        return 0.1 * sum(m.out_channels * (10 if n == "enc2.0" else 1) for n, m in convs.items()
                         if isinstance(m, torch.nn.Conv2d))


def test_a_confirmed_table_cannot_steer_the_run_with_a_saving_the_machine_does_not_see(tmp_path):
    import pandas as pd

    result = _table_run(TableThatLies(), tmp_path, "run", confirm=True, max_iterations=1)
    proposals = pd.read_csv(tmp_path / "run" / "proposals.csv")
    # The table's enc2.0 proposal (one grid step: 4 channels, "5% of the network") saves 0.4 ms of the real 12.9:
    # the machine measures 3.1%, below the 5% step, so it is not fine-tuned; enc1's cut, which the machine
    # confirms, is.
    by_group = proposals.set_index("group")
    assert by_group.loc["enc2.0", "status"] == "unconfirmed"
    assert by_group.loc["enc2.0", "measured_saving"] == pytest.approx(4 / 129, abs=1e-9)
    assert by_group.loc["enc1.0+dec1.0", "status"] == "done"
    row = result.history.iloc[0]
    assert row["group"] == "enc1.0+dec1.0" and bool(row["confirmed"]) is True
    assert row["measured_saving"] >= 0.05 and "predicted_saving" in result.history
    assert len(proposals) == 2


class TableThatFlatters:
    """A table that prices every network 9 ms below this machine's true latency (12.9 ms for the toy): each cut
    looks a larger share of the network than it is, so the table reaches a budget share before the machine does."""

    name, unit = "lut", "ms"

    def resource(self, model) -> float:
        return NoisyMachine.true_ms(model) - 9.0


def _flattered_run(tmp_path, name, confirm, confirmer=None, resume=False):
    return _table_run(TableThatFlatters(), tmp_path, name, confirm, max_iterations=12, confirmer=confirmer,
                      resume=resume)


def test_a_confirmed_table_stops_only_when_this_machine_measures_the_budget_met(tmp_path):
    import json

    plain = _flattered_run(tmp_path, "plain", confirm=False)
    # Unconfirmed, the run stops where the table says 0.8 of the reference (3.9 ms -> at most 3.12): the machine
    # measures that network at more than 0.8 of the reference's 12.9 ms.
    assert plain.summary["budget_met"] is True and "budget_check" not in plain.summary
    assert NoisyMachine.true_ms(plain.model) / 12.9 > 0.8
    confirmed = _flattered_run(tmp_path, "confirmed", confirm=True)
    checks = json.loads((tmp_path / "confirmed" / "budget_checks.json").read_text())
    # Confirmed, the table's "budget met" is measured first, refused, and the run prunes on, one check after each
    # iteration, until the machine measures at most 0.8: the one network that stops it is its final network.
    history = confirmed.history
    assert checks[0]["meets"] is False and checks[0]["iteration"] >= 1
    assert [c["meets"] for c in checks] == [False] * (len(checks) - 1) + [True]
    assert [c["iteration"] for c in checks] == list(range(checks[0]["iteration"], len(history) + 1))
    assert (history["resource"].iloc[checks[0]["iteration"] - 1:] <= 0.8 * 3.9).all()  # the table said met
    assert checks[-2]["measured_share"] > 0.8 >= checks[-1]["measured_share"]
    assert checks[-1]["measured_share"] == pytest.approx(NoisyMachine.true_ms(confirmed.model) / 12.9)
    assert confirmed.summary["budget_met"] is True and confirmed.summary["budget_check"] == checks[-1]
    # Resumed on a machine that would answer otherwise (it sees no saving at all), the run keeps the decisions
    # it took: the same iterations and widths.
    class Frozen(NoisyMachine):
        def block_timer(self, model):
            return lambda calls: 12.9

    resumed = _flattered_run(tmp_path, "confirmed", confirm=True, confirmer=Frozen(0.0, 0.0), resume=True)
    assert list(resumed.history["widths"]) == list(confirmed.history["widths"])
    assert resumed.summary["budget_check"] == checks[-1]


def test_confirm_stop_measures_the_stop_and_leaves_the_tables_steps_alone(tmp_path):
    import json

    plain = _flattered_run(tmp_path, "plain", confirm=False)
    stop_only = _flattered_run(tmp_path, "stop", confirm="stop")
    both = _flattered_run(tmp_path, "both", confirm=True)
    checks = json.loads((tmp_path / "stop" / "budget_checks.json").read_text())
    # No step is measured: the iterations the table chose before its budget was met are the unconfirmed run's,
    # with none of the confirmation columns; then the stop is refused until the machine measures at most 0.8.
    assert not {"measured_saving", "predicted_saving", "confirmed"} & set(stop_only.history.columns)
    assert list(stop_only.history["widths"])[:len(plain.history)] == list(plain.history["widths"])
    assert [c["meets"] for c in checks] == [False] * (len(checks) - 1) + [True]
    assert checks[-1]["measured_share"] <= 0.8 and stop_only.summary["budget_check"] == checks[-1]
    assert {"measured_saving", "confirmed"} <= set(both.history.columns)


@pytest.mark.parametrize("resource, named", [({"oracle": "macs"}, "oracle macs"),
                                             ({"oracle": "lut", "table": "t.csv", "targets": [
                                                 {"name": "a", "oracle": "lut", "budget": 0.5}]},
                                              r"a run with resource.targets \(a budget per target\)")])
def test_confirm_stop_without_a_single_latency_table_is_refused(resource, named):
    with pytest.raises(ConfigError, match=f"^resource.confirm: stop measures a latency table's stop, and {named} has "
                                          f"none to confirm: set it to true \\(each step measured\\) or false$"):
        config_from_dict({"resource": {**resource, "confirm": "stop"}})


def test_a_damaged_budget_check_file_is_refused_by_name_on_resume(tmp_path):
    from netadapt.io import IntegrityError

    _flattered_run(tmp_path, "run", confirm=True)
    (tmp_path / "run" / "budget_checks.json").write_text('[{"iteration": 2, "mea')
    (tmp_path / "run" / "final.pt").unlink()
    with pytest.raises(IntegrityError, match=r"budget_checks.json: not readable .*; delete it to measure the stop "
                                             r"again, or start over with --force$"):
        _flattered_run(tmp_path, "run", confirm=True, resume=True)


def test_the_mac_hint_learns_each_groups_latency_per_mac_and_only_the_cost_changes(tmp_path, monkeypatch):
    # The toy machine's latency counts output channels, not MACs, so the MAC hint starts off; scaled by what each
    # group's last cut saved per MAC, later iterations start at the answer: the same widths for fewer rounds.
    learned = _run(NoisyMachine(noise=0.0, drift=0.0), tmp_path, "learned")
    monkeypatch.setattr(NetAdapt, "_learn_latency_per_mac", lambda self, *args: None)
    raw = _run(NoisyMachine(noise=0.0, drift=0.0), tmp_path, "raw")
    assert list(learned.history["widths"]) == list(raw.history["widths"])
    assert learned.history["timed_rounds"].iloc[0] == raw.history["timed_rounds"].iloc[0]
    assert learned.history["timed_rounds"].iloc[1:].sum() < raw.history["timed_rounds"].iloc[1:].sum()


def test_a_measured_oracle_confirms_each_kept_cut_with_fresh_rounds_and_records_that_estimate(tmp_path):
    # The search's rounds chose the width; fresh rounds, not selected on, say what the kept cut saves.
    run = _run(NoisyMachine(noise=0.05, drift=0.3, seed=1), tmp_path, "noisy")
    history = run.history
    assert {"measured_saving", "predicted_saving", "confirmed"} <= set(history.columns)
    expected = history["parent_resource"] * (1 - history["measured_saving"])
    assert list(history["resource"].round(9)) == list(expected.round(9))
    assert history["confirmed"].astype(bool).all()


def test_with_screening_only_the_groups_the_screen_ranks_first_are_measured(tmp_path):
    # top_k: the screen ranks MAC-hinted widths; the paired search and the fresh confirmation run for the groups
    # taken in that order only, and the run still reaches its budget on a noisy, drifting machine.
    everything = _run(NoisyMachine(noise=0.0, drift=0.0), tmp_path, "all")
    screened = _run(NoisyMachine(noise=0.0, drift=0.0), tmp_path, "screened", top_k=1, bn_batches=1)
    noisy = _run(NoisyMachine(noise=0.05, drift=0.3, seed=1), tmp_path, "noisy", top_k=1, bn_batches=1)
    assert screened.summary["budget_met"] is True and noisy.summary["budget_met"] is True
    assert screened.history["timed_rounds"].sum() < everything.history["timed_rounds"].sum()
    assert list(noisy.history["widths"]) == list(screened.history["widths"])
    assert screened.history["confirmed"].astype(bool).all()


def test_a_measured_oracle_prices_the_uniform_baselines_paired_with_the_reference(tmp_path):
    # The machine drifts by up to 30%: one absolute reading per baseline would land anywhere in that band.
    from netadapt.pruning.uniform import uniformly_pruned

    machine = NoisyMachine(noise=0.0, drift=0.3, seed=3)
    run = _run(machine, tmp_path, "baselines", uniform_baseline=[0.75, 0.5], max_iterations=1)
    torch.manual_seed(0)
    reference = TinyEncoderDecoder()
    initial = run.summary["resource_before"]
    for row in run.summary["uniform_baseline"]:
        model = uniformly_pruned(reference, EXAMPLE, float(row["scale"]), 4, 4)
        true_ratio = NoisyMachine.true_ms(model) / NoisyMachine.true_ms(reference)
        assert float(row["resource"]) / initial == pytest.approx(true_ratio, rel=0.02)


def test_with_screening_every_fine_tuned_width_is_the_one_its_screen_score_judged(tmp_path, monkeypatch):
    # The screen ranks MAC-hinted widths; where the paired search moves a group's width, that width is
    # screened too, so the recorded screen score (and the recovery it feeds) is the fine-tuned cut's.
    judged = set()
    screen = NetAdapt._screen

    def spy(self, parent, groups, proposals):
        judged.update((p.iteration, p.group, p.width) for p in proposals)
        return screen(self, parent, groups, proposals)

    monkeypatch.setattr(NetAdapt, "_screen", spy)
    _run(NoisyMachine(noise=0.0, drift=0.0), tmp_path, "screened", top_k=1, bn_batches=1)
    rows = pd.read_csv(tmp_path / "screened" / "proposals.csv")
    fine_tuned = {(int(r.iteration), r.group, int(r.width)) for r in rows[rows["status"] == "done"].itertuples()}
    assert fine_tuned and fine_tuned <= judged
    # the case this is about happened: some group screened at its hinted width and again at a measured one
    assert len(judged) > len({(i, g) for i, g, _ in judged})


def test_on_a_measured_oracle_the_uniform_network_to_compare_is_matched_to_the_finals_measured_latency(
        tmp_path, monkeypatch):
    # This machine's end-to-end timing, made exact: every network at its true latency.
    monkeypatch.setattr(netadapt.pruning.engine, "measured_latency",
                        lambda timer, *models: [NoisyMachine.true_ms(m) for m in models])
    run = _run(NoisyMachine(noise=0.0, drift=0.0), tmp_path, "ship", compare_uniform=True, max_iterations=2)
    ship = run.summary["ship"]
    na_ms, uniform_ms = ship["netadapt"]["latency_ms"], ship["uniform"]["latency_ms"]
    assert uniform_ms / na_ms == pytest.approx(ship["uniform"]["resource"])  # the measured ratio it was matched at
    assert abs(uniform_ms / na_ms - 1) <= 0.1  # as near as the 4-channel grid of the toy allows
    assert ship["equal_latency"] == (abs(na_ms / uniform_ms - 1) <= 0.03)
