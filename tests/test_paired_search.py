"""The paired width search on a measured oracle: it starts where MACs say, and learns per group how far latency
follows MACs, so the next search of that group starts at the answer."""

import pytest
import torch
from toys import TinyEncoderDecoder

from netadapt.latency.paired import PairedRule
from netadapt.oracles.macs import MacsOracle
from netadapt.pruning.confirmation import paired_sampler
from netadapt.pruning.floors import WidthFloors
from netadapt.pruning.groups import channel_groups
from netadapt.pruning.paired_search import PairedSearch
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
