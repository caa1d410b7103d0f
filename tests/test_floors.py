"""The floors: how narrow each channel group may be cut, over the run and in one iteration."""

import torch
from toys import TinyEncoderDecoder

from netadapt.pruning.floors import WidthFloors, smallest_network
from netadapt.pruning.groups import channel_groups, group_widths
from netadapt.runs.config import NetAdaptConfig

EXAMPLE = torch.randn(1, 3, 16, 16)


def test_min_keep_floors_each_group_at_its_share_of_the_reference_width_rounded_before_the_ceiling():
    floors = WidthFloors.of(NetAdaptConfig(min_keep=0.07, min_channels=4), TinyEncoderDecoder(100), EXAMPLE)
    # 0.07 * 100 is 7.000000000000001 in floating point: 7 channels, not 8
    assert floors.floors == {"enc1.0+dec1.0": 7, "enc2.0": 14}
    assert floors.keys == "netadapt.min_keep or netadapt.min_channels"


def test_min_channels_is_the_floor_where_min_keep_asks_for_less_or_is_off():
    model = TinyEncoderDecoder(100)
    skip = channel_groups(model, EXAMPLE)[0]
    assert WidthFloors.of(NetAdaptConfig(min_keep=0.01, min_channels=4), model, EXAMPLE).min_width(skip) == 4
    off = WidthFloors.of(NetAdaptConfig(min_channels=12), model, EXAMPLE)
    assert off.floors == {} and off.min_width(skip) == 12 and off.keys == "netadapt.min_channels"


def test_max_cut_keeps_one_iteration_from_taking_more_than_its_share_of_a_group():
    model = TinyEncoderDecoder(32)
    enc2 = channel_groups(model, EXAMPLE)[1]  # 64 channels
    assert WidthFloors.of(NetAdaptConfig(min_channels=4, max_cut=0.25), model, EXAMPLE).narrowest(enc2) == 48
    assert WidthFloors.of(NetAdaptConfig(min_channels=4), model, EXAMPLE).narrowest(enc2) == 4


def test_the_smallest_network_has_every_group_at_its_floor_but_the_excluded_ones():
    model = TinyEncoderDecoder(32)
    floors = WidthFloors.of(NetAdaptConfig(min_channels=4), model, EXAMPLE)
    smallest = smallest_network(model, EXAMPLE, floors, granularity=8, exclude=("enc2.*",))
    assert group_widths(smallest, EXAMPLE) == {"enc1.0+dec1.0": 8, "enc2.0": 64}  # one grid step, not 4 channels
    assert group_widths(model, EXAMPLE) == {"enc1.0+dec1.0": 32, "enc2.0": 64}  # the model itself is untouched
