"""Confirmation by measurement: the chained interval on a measured resource, who takes an unconfirmed place, and the
measured stop, kept so that a resumed run takes the same decision."""

import json
import math

import pytest
import torch
from toys import TinyEncoderDecoder

from netadapt.latency.paired import PairedRule
from netadapt.pruning.confirmation import (
    chained_interval,
    check_stop,
    confirm_proposals,
    paired_sampler,
    screen_order,
)
from netadapt.pruning.evaluation import IterationState
from netadapt.pruning.groups import channel_groups, pruned_copy
from netadapt.pruning.proposal import Proposal
from netadapt.runs.rundir import RunDir

EXAMPLE = torch.randn(1, 3, 16, 16)
RULE = PairedRule(confidence=0.9, min_rounds=2, max_rounds=4, round_calls=1)


class QuietMachine:
    """A noiseless measured timer: 0.1 ms per conv output channel."""

    def __init__(self):
        self.blocks = 0

    @staticmethod
    def ms(model) -> float:
        return 0.1 * sum(m.out_channels for m in model.modules() if isinstance(m, torch.nn.Conv2d))

    def block_timer(self, model):
        ms = self.ms(model)

        def block(calls):
            self.blocks += 1
            return ms

        return block


def interval(resource, bound):
    return pytest.approx({"resource_low": resource * (1 - bound), "resource_high": resource * (1 + bound)})


def test_the_first_interval_is_the_cut_s_own_bound_relative_to_what_is_left():
    row = {"resource": 90.0, "measured_saving": 0.1, "saving_bound": 0.018}
    assert chained_interval(row, None) == interval(90.0, 0.02)
    # a parent row with no interval (the reference's reading, or an empty CSV cell) counts as exact
    assert chained_interval(row, {"resource": 100.0, "resource_high": ""}) == interval(90.0, 0.02)


def test_the_parent_s_bound_and_the_cut_s_add_in_quadrature():
    parent = {"resource": 100.0, "resource_high": 103.0}
    row = {"resource": 90.0, "measured_saving": 0.1, "saving_bound": 0.036}
    assert chained_interval(row, parent) == interval(90.0, math.hypot(0.03, 0.04))


def test_spare_proposals_queue_behind_the_chosen_ones_best_screened_first():
    a, b, c, d = (Proposal(0, name, i, 8, 1.0) for i, name in enumerate("abcd"))
    screened = {b: (0.2, 0.0), c: (0.7, 0.0)}
    e = Proposal(0, "e", 4, 8, 1.0)  # never screened: last
    assert screen_order([d, a], [b, e, c], screened) == [d, a, c, b, e]


def _state(tmp_path, model, proposals):
    rd = RunDir(tmp_path)
    return IterationState(rd, 0, model, channel_groups(model, EXAMPLE), "parent-hash", resource=12.9,
                          current_metric=0.5, target=12.9 * 0.9, proposals=proposals, rows=[])


def test_a_proposal_that_does_not_save_the_step_gives_its_place_to_a_spare_one_that_does(tmp_path):
    model = TinyEncoderDecoder()  # 129 conv output channels: 12.9 ms on the quiet machine
    small = Proposal(0, "enc2.0", 1, 60, 12.9 - 0.4 - 1.0)  # the oracle says 11%; it saves 4 channels, 3.1%
    big = Proposal(0, "enc1.0+dec1.0", 0, 16, 12.9 - 3.2)  # saves 32 channels, 24.8%
    it = _state(tmp_path, model, [small, big])
    it.screened = {big: (0.5, 0.1)}
    confirmer = paired_sampler(model, QuietMachine(), RULE)
    assert confirm_proposals(it, [small], confirmer, lambda msg: None) == [big]
    assert it.measured[small][:2] == (pytest.approx(4 / 129), False)
    assert it.measured[big][:2] == (pytest.approx(32 / 129), True)
    rows = it.rd.proposals()
    assert [(r["group"], r["status"]) for r in rows] == [("enc2.0", "unconfirmed")]
    assert rows[0]["measured_saving"] == pytest.approx(4 / 129)
    assert rows[0]["predicted_saving"] == pytest.approx(1.4 / 12.9)


def test_when_none_confirms_the_oracle_s_choice_stands(tmp_path):
    model = TinyEncoderDecoder()
    small = Proposal(0, "enc2.0", 1, 60, 12.9 * 0.89)
    it = _state(tmp_path, model, [small])
    said = []
    assert confirm_proposals(it, [small], paired_sampler(model, QuietMachine(), RULE), said.append) == [small]
    assert said == ["iteration 0: no proposal's saving is confirmed by measurement on this machine; fine-tuning "
                    "the oracle's choice, recorded as unconfirmed"]
    assert it.rd.proposals() == []  # it is fine-tuned: no unconfirmed row


def test_the_stop_is_measured_against_the_reference_once_and_kept(tmp_path):
    reference = TinyEncoderDecoder()
    skip = channel_groups(reference, EXAMPLE)[0]
    current = pruned_copy(reference, skip, 16)  # 97 of 129 channels
    said = []
    sampler = paired_sampler(reference, QuietMachine(), RULE)
    check = check_stop(RunDir(tmp_path), sampler, current, EXAMPLE, 3, 12.9, 12.9 * 0.7, "on the table", said.append)
    assert check["measured_share"] == pytest.approx(97 / 129) and check["meets"] is False
    assert said == ["budget met on the table after 3 iterations; measured here at 0.752 of the reference against "
                    "0.700: not yet, pruning on"]
    assert json.loads((tmp_path / "budget_checks.json").read_text()) == [check]
    # A resumed run asks again: the kept answer stands, nothing is timed.
    machine = QuietMachine()
    again = check_stop(RunDir(tmp_path), paired_sampler(reference, machine, RULE), current, EXAMPLE, 3, 12.9,
                       12.9 * 0.7, "on the table", said.append)
    assert again == check and machine.blocks == 0 and len(said) == 1


def test_a_stop_check_measured_on_a_busy_machine_is_measured_again_once_it_is_quiet(tmp_path, monkeypatch):
    import netadapt.pruning.confirmation as confirmation

    shares = iter([0.45, 0.02, 0.0])  # the check measured busy, then quiet; a third, quiet check to compare

    class Load:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.share = next(shares)

    waits = []
    monkeypatch.setattr(confirmation, "OtherLoad", Load)
    monkeypatch.setattr(confirmation, "wait_until_quiet", lambda max_wait: waits.append(max_wait) or 42.0)
    reference = TinyEncoderDecoder()
    current = pruned_copy(reference, channel_groups(reference, EXAMPLE)[0], 16)
    machine, said = QuietMachine(), []
    check = check_stop(RunDir(tmp_path), paired_sampler(reference, machine, RULE), current, EXAMPLE, 3, 12.9,
                       12.9 * 0.7, "on the table", said.append)
    assert waits == [confirmation.STOP_CHECK_WAIT_S]
    assert said[0] == ("iteration 3: other processes kept 45% of the CPUs busy while the stop was measured (0.752 "
                       "of the reference); waiting for a quiet machine to measure it again")
    assert check["others_busy"] == 0.02 and check["busy_at_first"] == 0.45 and check["waited_s"] == 42.0
    assert check["measured_share"] == pytest.approx(97 / 129) and check["meets"] is False
    once = QuietMachine()  # what one check times on a quiet machine
    check_stop(RunDir(tmp_path / "once"), paired_sampler(reference, once, RULE), current, EXAMPLE, 3, 12.9, 12.9 * 0.7,
               "on the table", [].append)
    assert machine.blocks == 2 * once.blocks  # measured twice: the fresh rounds are timed anew
    assert said[1:] == ["budget met on the table after 3 iterations; measured here at 0.752 of the reference "
                        "against 0.700: not yet, pruning on"]
