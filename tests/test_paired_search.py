"""The paired width search on a measured oracle: it starts where MACs say, and learns per group how far latency
follows MACs, so the next search of that group starts at the answer; a searched cut its confirmation does not bear
out is taken one grid step further."""

import pytest
import torch
from toys import TinyEncoderDecoder

from netadapt.latency.paired import PairedRule
from netadapt.oracles.macs import MacsOracle
from netadapt.pruning.confirmation import CONFIRM_STEPS, confirm_cut, paired_sampler
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.paired_search import PairedSearch
from netadapt.pruning.proposal import Proposal
from netadapt.runs.config import NetAdaptConfig

EXAMPLE = torch.randn(1, 3, 16, 16)


class QuietMachine:
    """A noiseless measured timer: 0.1 ms per conv output channel, which MACs do not follow one to one."""

    @staticmethod
    def block_timer(model):
        ms = 0.1 * sum(m.out_channels for m in model.modules() if isinstance(m, torch.nn.Conv2d))
        return lambda calls: ms


def test_after_one_measured_cut_the_next_search_of_the_group_starts_at_the_measured_answer():
    model = TinyEncoderDecoder()
    skip = channel_groups(model, EXAMPLE)[0]
    macs = MacsOracle((16, 16))
    search = PairedSearch(macs, None, WidthFloors.of(NetAdaptConfig(min_channels=4), model, EXAMPLE), 4)
    sampler = paired_sampler(model, QuietMachine(), PairedRule(min_rounds=2, max_rounds=4, round_calls=1))
    mac_count = macs.resource(model)
    resource = QuietMachine.block_timer(model)(1)
    assert search.start(model, skip, 0.1, mac_count).width == 28  # MACs taken for latency: too small a cut
    assert search.search(model, skip, 0.2, sampler, resource, mac_count, start=None).width == 16
    # every skip channel costs 2 of the 129 channels' latency but 1/32 of the MACs
    assert search.latency_per_mac == {skip.name: pytest.approx((2 / 129) / (1 / 32))}
    # another step of the same group: the learned ratio puts the start where the measurement ends
    assert search.start(model, skip, 0.1, mac_count).width == 24
    assert search.search(model, skip, 0.1, sampler, resource, mac_count, start=None).width == 24


def test_a_searched_cut_that_fresh_rounds_do_not_confirm_is_cut_one_grid_step_further():
    model = TinyEncoderDecoder()  # 129 conv output channels; each skip channel is 2 of them
    skip = channel_groups(model, EXAMPLE)[0]
    search = PairedSearch(MacsOracle((16, 16)), None, WidthFloors.of(NetAdaptConfig(min_channels=4), model, EXAMPLE),
                          4)
    confirmer = paired_sampler(model, QuietMachine(), PairedRule(min_rounds=2, max_rounds=4, round_calls=1))
    said = []
    searched = Proposal(0, skip.name, 0, 28, 11.0)  # 28 saves 8 of 129 channels, 6.2%: short of 10%
    q, verdict = confirm_cut(search, confirmer, model, [skip], searched, 12.9, 0.1, said.append)
    assert (q.width, verdict.meets) == (24, True) and verdict.mean == pytest.approx(16 / 129)
    assert q.resource == pytest.approx(12.9 * (1 - 16 / 129))
    assert said == [f"iteration 0: {skip.name}@28 saves 6.2% in fresh rounds, short of 10.0%; measuring {skip.name}@24"]
    # a step the group does not make within CONFIRM_STEPS grid steps ends there, unconfirmed
    q, verdict = confirm_cut(search, confirmer, model, [skip], searched, 12.9, 0.2, lambda msg: None)
    assert (q.width, verdict.meets) == (28 - 4 * CONFIRM_STEPS, False)
