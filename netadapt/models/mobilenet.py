"""MobileNet v1 encoder (Howard et al., 2017), blocks 0-13 without the classifier, as FastDepth uses it."""

from __future__ import annotations

from torch import nn

from netadapt.models.layers import ConvBNAct, SeparableConv

__all__ = ["MOBILENET_WIDTHS", "MOBILENET_STRIDES", "MobileNetEncoder"]

# Output width and stride of blocks 0-13: a 3x3 conv, then 13 depthwise-separable blocks.
MOBILENET_WIDTHS = (32, 64, 128, 128, 256, 256, 512, 512, 512, 512, 512, 512, 1024, 1024)
MOBILENET_STRIDES = (2, 1, 2, 1, 2, 1, 2, 1, 1, 1, 1, 1, 2, 1)


class MobileNetEncoder(nn.Sequential):
    """Blocks `encoder.0` ... `encoder.13`; block i outputs `widths[i]` channels. ReLU6 as in MobileNet v1."""

    def __init__(self, widths: tuple[int, ...] = MOBILENET_WIDTHS):
        if len(widths) != len(MOBILENET_WIDTHS):
            raise ValueError(f"MobileNetEncoder needs {len(MOBILENET_WIDTHS)} widths, got {len(widths)}")
        blocks = [ConvBNAct(3, widths[0], 3, MOBILENET_STRIDES[0], act=nn.ReLU6)]
        for i in range(1, len(widths)):
            blocks.append(SeparableConv(widths[i - 1], widths[i], 3, MOBILENET_STRIDES[i], act=nn.ReLU6))
        super().__init__(*blocks)

    @property
    def out_channels(self) -> int:
        return self[-1].out_conv.out_channels
