"""Building blocks shared by the model family: conv + BatchNorm + activation, separable convs, unpooling."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["ConvBNAct", "SeparableConv", "conv_block", "unpool2x"]


class ConvBNAct(nn.Sequential):
    """Conv2d (no bias) -> BatchNorm -> activation; `act=None` leaves the activation out."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int, stride: int = 1, groups: int = 1,
                 act: type[nn.Module] | None = nn.ReLU):
        super().__init__()
        self.conv = nn.Conv2d(in_ch, out_ch, kernel, stride, padding=(kernel - 1) // 2, groups=groups, bias=False)
        self.bn = nn.BatchNorm2d(out_ch)
        if act is not None:
            self.act = act(inplace=True)

    @property
    def out_conv(self) -> nn.Conv2d:
        return self.conv


class SeparableConv(nn.Sequential):
    """Depthwise kxk conv -> BN -> act, then pointwise 1x1 conv -> BN -> act (MobileNet's separable block)."""

    def __init__(self, in_ch: int, out_ch: int, kernel: int, stride: int = 1,
                 act: type[nn.Module] = nn.ReLU, last_act: bool = True):
        super().__init__()
        self.dw = ConvBNAct(in_ch, in_ch, kernel, stride, groups=in_ch, act=act)
        self.pw = ConvBNAct(in_ch, out_ch, 1, act=act if last_act else None)

    @property
    def out_conv(self) -> nn.Conv2d:
        return self.pw.conv


def conv_block(in_ch: int, out_ch: int, kernel: int, depthwise: bool, last_act: bool = True) -> nn.Module:
    """A kxk conv block, standard or depthwise-separable, both ending in BN (+ ReLU unless last_act=False)."""
    if depthwise:
        return SeparableConv(in_ch, out_ch, kernel, last_act=last_act)
    return ConvBNAct(in_ch, out_ch, kernel, act=nn.ReLU if last_act else None)


def unpool2x(x: torch.Tensor) -> torch.Tensor:
    """2x2 zero-insertion unpooling (Laina et al.): each value goes to the top-left of a 2x2 cell of zeros.

    Written as nearest x2 upsampling times a fixed 0/1 mask: channel-wise ops only, so channel coupling sees
    through it, it exports to ONNX as Resize and Mul, and it counts no MACs (as in the paper's UpConv/UpProj rows).
    """
    h, w = x.shape[-2:]
    mask = torch.zeros(1, 1, 2 * h, 2 * w, dtype=x.dtype, device=x.device)
    mask[..., ::2, ::2] = 1
    return F.interpolate(x, scale_factor=2, mode="nearest") * mask
