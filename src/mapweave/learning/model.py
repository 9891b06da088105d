"""A small range-image segmentation network (RangeNet/SalsaNext family), torch.

Encoder-decoder on the (6, H, W) projection of :mod:`mapweave.perception.range_projection`. A
16-beam image has only 16 rows, so the encoder halves the width three times but the height once
(at the third stage); the decoder upsamples (nearest) and fuses the skip connection with a 1x1
convolution followed by a residual 3x3 block, like SalsaNext's decoder without its dilated
context module (approximation: no dilations, no dropout, no Lovasz loss). ``width`` scales every
stage (``width``, 2x, 4x, 4x channels); ``width=16`` has ~110 k parameters (~0.5 MB as ONNX).
Output: per-pixel logits (B, C, H, W).
"""

from __future__ import annotations

import torch
from torch import nn


def _conv(cin: int, cout: int, k: int = 3, stride=(1, 1)) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.LeakyReLU(0.1, inplace=True),
    )


class ResBlock(nn.Module):
    def __init__(self, ch: int):
        super().__init__()
        self.a = _conv(ch, ch)
        self.b = nn.Sequential(nn.Conv2d(ch, ch, 3, padding=1, bias=False), nn.BatchNorm2d(ch))
        self.act = nn.LeakyReLU(0.1, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(x + self.b(self.a(x)))


class Up(nn.Module):
    """Upsample by ``scale``, fuse with the skip (1x1), refine (residual 3x3)."""

    def __init__(self, cin: int, cskip: int, cout: int, scale: tuple[int, int]):
        super().__init__()
        self.up = nn.Upsample(scale_factor=scale, mode="nearest")
        self.fuse = _conv(cin + cskip, cout, k=1)
        self.refine = ResBlock(cout)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.refine(self.fuse(torch.cat([self.up(x), skip], dim=1)))


class RangeSegNet(nn.Module):
    """Range-image segmenter: (B, in_channels, H, W) -> logits (B, num_classes, H, W).

    W must be a multiple of 8 and H even."""

    def __init__(self, num_classes: int, in_channels: int = 6, width: int = 16):
        super().__init__()
        c1, c2, c3, c4 = width, 2 * width, 4 * width, 4 * width
        self.num_classes, self.in_channels, self.width = num_classes, in_channels, width
        self.stem = nn.Sequential(_conv(in_channels, c1), ResBlock(c1))
        self.down1 = nn.Sequential(_conv(c1, c2, stride=(1, 2)), ResBlock(c2))
        self.down2 = nn.Sequential(_conv(c2, c3, stride=(1, 2)), ResBlock(c3))
        self.down3 = nn.Sequential(_conv(c3, c4, stride=(2, 2)), ResBlock(c4), ResBlock(c4))
        self.up3 = Up(c4, c3, c3, (2, 2))
        self.up2 = Up(c3, c2, c2, (1, 2))
        self.up1 = Up(c2, c1, c1, (1, 2))
        self.head = nn.Conv2d(c1, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s1 = self.stem(x)
        s2 = self.down1(s1)
        s3 = self.down2(s2)
        y = self.down3(s3)
        y = self.up3(y, s3)
        y = self.up2(y, s2)
        return self.head(self.up1(y, s1))
