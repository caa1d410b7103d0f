"""FastDepth (Wofk et al., ICRA 2019): an encoder, a five-block upsampling decoder and optional skips.

The paper's final network is MobileNet + NNConv5 with a depthwise decoder and additive skips from encoder
blocks 1, 3, 5 (64@112, 128@56, 256@28 for a 224x224 input) into the outputs of decoder blocks 4, 3, 2.
`widths` (19 values: encoder blocks 0-13, decoder blocks 1-5) builds any pruned shape directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from netadapt.errors import ConfigError
from netadapt.models.decoders import DECODER_BLOCKS, DECODER_WIDTHS
from netadapt.models.mobilenet import MOBILENET_WIDTHS, MobileNetEncoder
from netadapt.models.resnet import ResNetEncoder
from netadapt.plugins.models import register_model

__all__ = ["FastDepthOptions", "FastDepth", "DEFAULT_WIDTHS", "SKIP_PAIRS", "check_fastdepth", "build_fastdepth"]

DEFAULT_WIDTHS = MOBILENET_WIDTHS + DECODER_WIDTHS
# (encoder block, decoder block): the skip from the encoder block joins the decoder block's upsampled output.
SKIP_PAIRS = ((1, 4), (3, 3), (5, 2))
NUM_ENCODER_BLOCKS = len(MOBILENET_WIDTHS)


@dataclass(frozen=True)
class FastDepthOptions:
    """The FastDepth-specific keys under `model:`."""

    encoder: Literal["mobilenet", "resnet18", "resnet50"] = "mobilenet"
    decoder: Literal["nnconv5", "upconv", "upproj", "deconv5"] = "nnconv5"
    depthwise: bool = True
    skip: Literal["none", "add", "concat"] = "add"


def check_fastdepth(options: FastDepthOptions, widths: tuple[int, ...] | None, input_size: tuple[int, int]) -> None:
    """Reject shapes FastDepth cannot build, naming the key and the fix."""
    if any(side % 32 for side in input_size):
        raise ConfigError(f"input_size: FastDepth downsamples by 32, so H and W must be multiples of 32, "
                          f"got {list(input_size)}")
    if options.encoder != "mobilenet":
        if options.skip != "none":
            raise ConfigError(f"model.skip: skip connections are defined for the mobilenet encoder only; "
                              f"use model.skip=none with model.encoder={options.encoder}")
        if widths is not None:
            raise ConfigError(f"model.widths: widths are defined for the mobilenet encoder (19 values); "
                              f"leave it unset with model.encoder={options.encoder}")
        return
    if widths is None:
        return
    if len(widths) != len(DEFAULT_WIDTHS):
        raise ConfigError(f"model.widths: expected {len(DEFAULT_WIDTHS)} widths (encoder blocks 0-13, then "
                          f"decoder blocks 1-5), got {len(widths)}")
    for i, w in enumerate(widths):
        if w < 1:
            raise ConfigError(f"model.widths[{i}]: must be at least 1, got {w}")
    if options.skip == "add":
        for enc, dec in SKIP_PAIRS:
            e, d = widths[enc], widths[NUM_ENCODER_BLOCKS + dec - 1]
            if e != d:
                raise ConfigError(
                    f"model.widths: skip-add joins encoder block {enc} to decoder block {dec}, so "
                    f"widths[{enc}] and widths[{NUM_ENCODER_BLOCKS + dec - 1}] must be equal, got {e} and {d}"
                )


class FastDepth(nn.Module):
    """Encoder -> decoder blocks `decoder.1`..`decoder.5` -> `decoder.6` (1x1 conv to one depth channel)."""

    def __init__(self, options: FastDepthOptions = FastDepthOptions(), widths: tuple[int, ...] | None = None):
        super().__init__()
        self.options = options
        if options.encoder == "mobilenet":
            widths = tuple(widths or DEFAULT_WIDTHS)
            self.encoder = MobileNetEncoder(widths[:NUM_ENCODER_BLOCKS])
            decoder_widths = widths[NUM_ENCODER_BLOCKS:]
        else:
            self.encoder = ResNetEncoder(options.encoder)
            decoder_widths = DECODER_WIDTHS
        self._skip_into = {dec: enc for enc, dec in SKIP_PAIRS} if options.skip != "none" else {}
        block = DECODER_BLOCKS[options.decoder]
        blocks = {}
        in_ch = self.encoder.out_channels
        for i, out_ch in enumerate(decoder_widths, start=1):
            blocks[str(i)] = block(in_ch, out_ch, options.depthwise)
            in_ch = out_ch
            if options.skip == "concat" and i in self._skip_into:
                in_ch += self.encoder[self._skip_into[i]].out_conv.out_channels
        # The output layer is a plain 1x1 conv with bias: a BN + ReLU there (as in the authors' code) can leave a
        # freshly initialised or pruned network predicting 0 everywhere, where the ReLU passes no gradient.
        blocks["6"] = nn.Conv2d(in_ch, 1, 1)
        self.decoder = nn.ModuleDict(blocks)

    def width_layers(self) -> list[tuple[str, nn.Module]]:
        """The layers whose output channels are the model's widths, in `model.widths` order."""
        layers = []
        if isinstance(self.encoder, MobileNetEncoder):
            layers += [(f"encoder.{i}", blk.out_conv) for i, blk in enumerate(self.encoder)]
        layers += [(f"decoder.{i}", self.decoder[str(i)].out_conv) for i in range(1, 6)]
        return layers

    @property
    def widths(self) -> tuple[int, ...]:
        return tuple(conv.out_channels for _, conv in self.width_layers())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = {}
        if isinstance(self.encoder, MobileNetEncoder):
            wanted = set(self._skip_into.values())
            for i, blk in enumerate(self.encoder):
                x = blk(x)
                if i in wanted:
                    skips[i] = x
        else:
            x = self.encoder(x)
        for i in range(1, 6):
            x = self.decoder[str(i)](x)
            if i in self._skip_into:
                skip = skips[self._skip_into[i]]
                x = x + skip if self.options.skip == "add" else torch.cat([x, skip], dim=1)
        return self.decoder["6"](x)


def couple_fastdepth(options: FastDepthOptions):
    """With skip-add, each decoder block's width equals its skip partner's in the encoder."""
    def couple(widths: list[int]) -> list[int]:
        out = list(widths)
        if options.skip == "add":
            for enc, dec in SKIP_PAIRS:
                out[NUM_ENCODER_BLOCKS + dec - 1] = out[enc]
        return out

    return couple


@register_model("fastdepth", options=FastDepthOptions, check=check_fastdepth, couple=couple_fastdepth)
def build_fastdepth(options: FastDepthOptions, widths: tuple[int, ...] | None, input_size: tuple[int, int]):
    return FastDepth(options, widths)
