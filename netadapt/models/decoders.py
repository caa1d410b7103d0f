"""FastDepth's decoder family: five upsampling blocks, each halving the channels and doubling the resolution.

- NNConv5: 5x5 conv, then nearest-neighbour x2 interpolation (FastDepth's choice: convolve at low resolution).
- UpConv (Laina et al.): 2x2 zero-insertion unpooling, then one 5x5 conv.
- UpProj (Laina et al.): unpooling, then a two-branch up-projection: 5x5 conv -> 3x3 conv, plus a 5x5 conv.
- DeConv5: 5x5 transposed conv with stride 2.
With `depthwise`, every kxk conv becomes a depthwise kxk conv followed by a pointwise 1x1 conv.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import nn

from netadapt.models.layers import ConvBNAct, conv_block, unpool2x

__all__ = ["NNConvBlock", "UpConvBlock", "UpProjBlock", "DeConvBlock", "DECODER_BLOCKS", "DECODER_WIDTHS"]

DECODER_WIDTHS = (512, 256, 128, 64, 32)


class NNConvBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, depthwise: bool):
        super().__init__()
        self.conv = conv_block(in_ch, out_ch, 5, depthwise)

    @property
    def out_conv(self) -> nn.Conv2d:
        return self.conv.out_conv

    def forward(self, x):
        return F.interpolate(self.conv(x), scale_factor=2, mode="nearest")


class UpConvBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, depthwise: bool):
        super().__init__()
        self.conv = conv_block(in_ch, out_ch, 5, depthwise)

    @property
    def out_conv(self) -> nn.Conv2d:
        return self.conv.out_conv

    def forward(self, x):
        return self.conv(unpool2x(x))


class UpProjBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, depthwise: bool):
        super().__init__()
        self.branch1 = nn.Sequential(
            conv_block(in_ch, out_ch, 5, depthwise), conv_block(out_ch, out_ch, 3, depthwise, last_act=False)
        )
        self.branch2 = conv_block(in_ch, out_ch, 5, depthwise, last_act=False)
        self.act = nn.ReLU(inplace=True)

    @property
    def out_conv(self) -> nn.Conv2d:
        return self.branch1[1].out_conv

    def forward(self, x):
        x = unpool2x(x)
        return self.act(self.branch1(x) + self.branch2(x))


class DeConvBlock(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, depthwise: bool):
        super().__init__()
        groups, mid = (in_ch, in_ch) if depthwise else (1, out_ch)
        self.deconv = nn.ConvTranspose2d(in_ch, mid, 5, stride=2, padding=2, output_padding=1, groups=groups,
                                         bias=False)
        self.bn = nn.BatchNorm2d(mid)
        self.act = nn.ReLU(inplace=True)
        self.pw = ConvBNAct(in_ch, out_ch, 1) if depthwise else None

    @property
    def out_conv(self) -> nn.Module:
        return self.pw.conv if self.pw is not None else self.deconv

    def forward(self, x):
        x = self.act(self.bn(self.deconv(x)))
        return self.pw(x) if self.pw is not None else x


DECODER_BLOCKS = {"nnconv5": NNConvBlock, "upconv": UpConvBlock, "upproj": UpProjBlock, "deconv5": DeConvBlock}
