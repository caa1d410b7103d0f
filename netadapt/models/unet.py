"""A U-Net-style encoder-decoder (Ronneberger et al., MICCAI 2015) for dense prediction, e.g. segmentation.

Four resolutions. The encoder halves the resolution with strided 3x3 convs; the two lower stages end in a
residual block (conv-BN-ReLU, conv-BN, plus the block's input). The decoder upsamples (nearest x2),
concatenates the encoder feature of the same resolution, and fuses with a 3x3 conv; a 1x1 conv gives the
per-pixel output. `widths` (13 values, one per conv except the output conv) builds any pruned shape; the
residual adds tie widths 2 and 4 (stage 1) and 7 and 9 (stage 3), which must be equal.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from netadapt.errors import ConfigError
from netadapt.models.layers import ConvBNAct
from netadapt.plugins.models import register_model

__all__ = ["UNetOptions", "UNet", "ResidualBlock", "unet_widths", "RESIDUAL_PAIRS", "check_unet", "build_unet"]

# the layer behind each widths index
_LAYOUT = ("stem", "enc0", "down1", "res1.hidden", "res1.out", "down2", "enc2", "down3", "res3.hidden", "res3.out",
           "up2", "up1", "up0")
# widths index pairs a residual add ties together: (block input, block output)
RESIDUAL_PAIRS = ((2, 4), (7, 9))


@dataclass(frozen=True)
class UNetOptions:
    """The U-Net-specific keys under `model:`."""

    base_width: int = 32
    num_classes: int = 6


def unet_widths(base: int) -> tuple[int, ...]:
    """The unpruned widths for a base width: base at full resolution, doubling at each stage down."""
    b = base
    return (b, b, 2 * b, 2 * b, 2 * b, 4 * b, 4 * b, 8 * b, 8 * b, 8 * b, 4 * b, 2 * b, b)


class ResidualBlock(nn.Module):
    """x + BN(conv(ReLU(BN(conv(x))))): two 3x3 convs around an identity skip (no activation after the add)."""

    def __init__(self, channels: int, hidden: int, out: int | None = None):
        super().__init__()
        self.conv1 = ConvBNAct(channels, hidden, 3)
        self.conv2 = ConvBNAct(hidden, out if out is not None else channels, 3, act=None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv2(self.conv1(x))


class UNet(nn.Module):
    """Encoder (3 downsamplings, residual blocks at stages 1 and 3), decoder with concatenative skips."""

    def __init__(self, options: UNetOptions = UNetOptions(), widths: tuple[int, ...] | None = None):
        super().__init__()
        w = tuple(widths) if widths is not None else unet_widths(options.base_width)
        self.options = options
        self.stem = ConvBNAct(3, w[0], 3)
        self.enc0 = ConvBNAct(w[0], w[1], 3)
        self.down1 = ConvBNAct(w[1], w[2], 3, stride=2)
        self.res1 = ResidualBlock(w[2], w[3], w[4])
        self.down2 = ConvBNAct(w[4], w[5], 3, stride=2)
        self.enc2 = ConvBNAct(w[5], w[6], 3)
        self.down3 = ConvBNAct(w[6], w[7], 3, stride=2)
        self.res3 = ResidualBlock(w[7], w[8], w[9])
        self.up2 = ConvBNAct(w[9] + w[6], w[10], 3)
        self.up1 = ConvBNAct(w[10] + w[4], w[11], 3)
        self.up0 = ConvBNAct(w[11] + w[1], w[12], 3)
        self.head = nn.Conv2d(w[12], options.num_classes, 1)

    def width_layers(self) -> list[tuple[str, nn.Module]]:
        """The convs whose output channels are the model's widths, in `model.widths` order."""
        convs = [self.stem.conv, self.enc0.conv, self.down1.conv, self.res1.conv1.conv, self.res1.conv2.conv,
                 self.down2.conv, self.enc2.conv, self.down3.conv, self.res3.conv1.conv, self.res3.conv2.conv,
                 self.up2.conv, self.up1.conv, self.up0.conv]
        return list(zip(_LAYOUT, convs))

    @property
    def widths(self) -> tuple[int, ...]:
        return tuple(conv.out_channels for _, conv in self.width_layers())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s0 = self.enc0(self.stem(x))
        s1 = self.res1(self.down1(s0))
        s2 = self.enc2(self.down2(s1))
        x = self.res3(self.down3(s2))
        x = self.up2(torch.cat([F.interpolate(x, scale_factor=2, mode="nearest"), s2], dim=1))
        x = self.up1(torch.cat([F.interpolate(x, scale_factor=2, mode="nearest"), s1], dim=1))
        x = self.up0(torch.cat([F.interpolate(x, scale_factor=2, mode="nearest"), s0], dim=1))
        return self.head(x)


def couple_unet_widths(widths: list[int]) -> list[int]:
    """Make a widths list valid: each residual block's output equals its input."""
    out = list(widths)
    for a, b in RESIDUAL_PAIRS:
        out[b] = out[a]
    return out


def check_unet(options: UNetOptions, widths: tuple[int, ...] | None, input_size: tuple[int, int]) -> None:
    if options.base_width < 1:
        raise ConfigError(f"model.base_width: must be at least 1, got {options.base_width}")
    if options.num_classes < 1:
        raise ConfigError(f"model.num_classes: must be at least 1, got {options.num_classes}")
    if input_size[0] % 8 or input_size[1] % 8:
        raise ConfigError(f"input_size: the U-Net downsamples 3 times, so H and W must be multiples of 8, "
                          f"got {list(input_size)}")
    if widths is None:
        return
    if len(widths) != len(_LAYOUT):
        raise ConfigError(f"model.widths: expected {len(_LAYOUT)} widths ({', '.join(_LAYOUT)}), got {len(widths)}")
    for i, w in enumerate(widths):
        if w < 1:
            raise ConfigError(f"model.widths[{i}]: must be at least 1, got {w}")
    for a, b in RESIDUAL_PAIRS:
        if widths[a] != widths[b]:
            raise ConfigError(f"model.widths: the residual block adds {_LAYOUT[a]} to {_LAYOUT[b]}, so widths[{a}] "
                              f"and widths[{b}] must be equal, got {widths[a]} and {widths[b]}")


@register_model("unet", options=UNetOptions, check=check_unet, couple=lambda options: couple_unet_widths)
def build_unet(options: UNetOptions, widths: tuple[int, ...] | None, input_size: tuple[int, int]):
    return UNet(options, widths)
