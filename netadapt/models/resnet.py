"""ResNet-18/50 encoders (He et al., 2016), torchvision-shaped, without the classifier.

As in FastDepth's encoder ablation, a 1x1 conv to 1024 channels is appended so that every encoder ends at
7x7x1024 for a 224x224 input.
"""

from __future__ import annotations

from torch import nn

from netadapt.models.layers import ConvBNAct

__all__ = ["BasicBlock", "Bottleneck", "ResNetEncoder", "RESNET_LAYOUTS"]


class BasicBlock(nn.Module):
    """Two 3x3 convs with an identity (or 1x1 projection) shortcut."""

    expansion = 1

    def __init__(self, in_ch: int, width: int, stride: int = 1):
        super().__init__()
        out_ch = width * self.expansion
        self.conv1 = ConvBNAct(in_ch, width, 3, stride)
        self.conv2 = ConvBNAct(width, out_ch, 3, act=None)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = ConvBNAct(in_ch, out_ch, 1, stride, act=None)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        return self.act(self.conv2(self.conv1(x)) + identity)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carrying the stride, as torchvision does), 1x1 expand by 4, with a shortcut."""

    expansion = 4

    def __init__(self, in_ch: int, width: int, stride: int = 1):
        super().__init__()
        out_ch = width * self.expansion
        self.conv1 = ConvBNAct(in_ch, width, 1)
        self.conv2 = ConvBNAct(width, width, 3, stride)
        self.conv3 = ConvBNAct(width, out_ch, 1, act=None)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = ConvBNAct(in_ch, out_ch, 1, stride, act=None)
        self.act = nn.ReLU(inplace=True)

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        return self.act(self.conv3(self.conv2(self.conv1(x))) + identity)


RESNET_LAYOUTS = {"resnet18": (BasicBlock, (2, 2, 2, 2)), "resnet50": (Bottleneck, (3, 4, 6, 3))}


class ResNetEncoder(nn.Module):
    """Stem (7x7/2 conv, 3x3/2 max-pool), four stages, then `proj`: 1x1 conv to `out_channels`."""

    def __init__(self, depth: str = "resnet18", out_channels: int = 1024):
        super().__init__()
        block, counts = RESNET_LAYOUTS[depth]
        self.stem = nn.Sequential(ConvBNAct(3, 64, 7, 2), nn.MaxPool2d(3, stride=2, padding=1))
        in_ch = 64
        for stage, (count, width) in enumerate(zip(counts, (64, 128, 256, 512)), start=1):
            blocks = []
            for i in range(count):
                blocks.append(block(in_ch, width, stride=2 if (i == 0 and stage > 1) else 1))
                in_ch = width * block.expansion
            setattr(self, f"layer{stage}", nn.Sequential(*blocks))
        self.proj = ConvBNAct(in_ch, out_channels, 1)

    @property
    def out_channels(self) -> int:
        return self.proj.conv.out_channels

    def forward(self, x):
        x = self.stem(x)
        for stage in range(1, 5):
            x = getattr(self, f"layer{stage}")(x)
        return self.proj(x)
