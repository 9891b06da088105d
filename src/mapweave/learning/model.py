"""The segmentation networks: one small U-Net, configured for range images and camera images.

:class:`UNet` is an encoder-decoder of the RangeNet/SalsaNext family: a stem, three encoder
stages (a strided 3x3 convolution, then residual 3x3 blocks), and a decoder that mirrors the
encoder's strides (:class:`Up`: nearest upsampling, 1x1 fusion with the skip connection, a
residual 3x3 refinement), then a 1x1 head. ``width`` scales every stage (``width``, 2x, 4x, 4x
channels). Approximations against SalsaNext: no dilated context module (only the optional
dilated last block), no dropout, no Lovasz loss. Output: per-pixel logits (B, C, H, W).

Two configurations, each its own class so the exported graphs and the metadata's
``architecture`` name stay as they were:

- :class:`RangeSegNet`: the LiDAR range image (6, H, W) of
  :mod:`mapweave.perception.range_projection`. A 16-beam image has only 16 rows, so the encoder
  halves the width three times but the height once (at the third stage); W must be a multiple
  of 8 and H even. ``width=16``: ~110 k parameters (~0.5 MB as ONNX).
- :class:`ImageSegNet`: normalised RGB (3, H, W), H and W multiples of 16. A stride-2 stem and
  three stride-2 stages; the last stage ends in a dilated residual block (a wider context); the
  decoder goes back to H/2, where the head's logits are upsampled bilinearly to the input size
  (approximation: class edges are resolved at half resolution). ``width=16``: ~0.41 M
  parameters, ~1.7 MB as ONNX (float32).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

Stride = tuple[int, int]


def _conv(cin: int, cout: int, k: int = 3, stride: Stride = (1, 1)) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=k // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.LeakyReLU(0.1, inplace=True),
    )


class ResBlock(nn.Module):
    """``x + conv(conv(x))`` (3x3, the first one dilated by ``dilation``), then LeakyReLU."""

    def __init__(self, ch: int, dilation: int = 1):
        super().__init__()
        self.a = nn.Sequential(
            nn.Conv2d(ch, ch, 3, padding=dilation, dilation=dilation, bias=False),
            nn.BatchNorm2d(ch),
            nn.LeakyReLU(0.1, inplace=True),
        )
        self.b = nn.Sequential(nn.Conv2d(ch, ch, 3, padding=1, bias=False), nn.BatchNorm2d(ch))
        self.act = nn.LeakyReLU(0.1, inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(x + self.b(self.a(x)))


class Up(nn.Module):
    """Upsample by ``scale``, fuse with the skip (1x1), refine (residual 3x3)."""

    def __init__(self, cin: int, cskip: int, cout: int, scale: Stride):
        super().__init__()
        self.up = nn.Upsample(scale_factor=scale, mode="nearest")
        self.fuse = _conv(cin + cskip, cout, k=1)
        self.refine = ResBlock(cout)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.refine(self.fuse(torch.cat([self.up(x), skip], dim=1)))


@dataclass(frozen=True)
class Layout:
    """What differs between the U-Net's configurations.

    ``stem_stride``: the stem's stride (both axes); ``stem_residual``: the stem's second block
    is residual (else a plain 3x3 convolution); ``strides``: the three encoder stages' strides
    (the decoder upsamples by the same in reverse); ``context_dilation``: dilation of the last
    stage's second block; ``out_scale``: bilinear upsampling of the logits (undoes the stem's
    stride)."""

    stem_stride: int
    stem_residual: bool
    strides: tuple[Stride, Stride, Stride]
    context_dilation: int
    out_scale: int


RANGE_IMAGE = Layout(1, True, ((1, 2), (1, 2), (2, 2)), 1, 1)  # 16 rows: height halved once
CAMERA_IMAGE = Layout(2, False, ((2, 2), (2, 2), (2, 2)), 2, 2)


class UNet(nn.Module):
    """(B, in_channels, H, W) -> logits (B, num_classes, H, W); see the module doc."""

    def __init__(self, num_classes: int, in_channels: int, width: int, layout: Layout):
        super().__init__()
        c1, c2, c3, c4 = width, 2 * width, 4 * width, 4 * width
        self.num_classes, self.in_channels, self.width = num_classes, in_channels, width
        self.out_scale = layout.out_scale
        strides, dilation = layout.strides, layout.context_dilation
        first = _conv(in_channels, c1, stride=(layout.stem_stride,) * 2)  # in order: seeded init
        self.stem = nn.Sequential(first, ResBlock(c1) if layout.stem_residual else _conv(c1, c1))
        self.down1 = nn.Sequential(_conv(c1, c2, stride=strides[0]), ResBlock(c2))
        self.down2 = nn.Sequential(_conv(c2, c3, stride=strides[1]), ResBlock(c3))
        self.down3 = nn.Sequential(
            _conv(c3, c4, stride=strides[2]), ResBlock(c4), ResBlock(c4, dilation)
        )
        self.up3 = Up(c4, c3, c3, strides[2])
        self.up2 = Up(c3, c2, c2, strides[1])
        self.up1 = Up(c2, c1, c1, strides[0])
        self.head = nn.Conv2d(c1, num_classes, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s1 = self.stem(x)
        s2 = self.down1(s1)
        s3 = self.down2(s2)
        y = self.down3(s3)
        y = self.head(self.up1(self.up2(self.up3(y, s3), s2), s1))
        if self.out_scale == 1:
            return y
        return F.interpolate(
            y, scale_factor=float(self.out_scale), mode="bilinear", align_corners=False
        )


class RangeSegNet(UNet):
    """Range-image segmenter: (B, in_channels, H, W) -> logits (B, num_classes, H, W).

    W must be a multiple of 8 and H even."""

    def __init__(self, num_classes: int, in_channels: int = 6, width: int = 16):
        super().__init__(num_classes, in_channels, width, RANGE_IMAGE)


class ImageSegNet(UNet):
    """Camera image segmenter: (B, 3, H, W) -> logits (B, num_classes, H, W); H, W multiples
    of 16."""

    def __init__(self, num_classes: int, width: int = 16):
        super().__init__(num_classes, 3, width, CAMERA_IMAGE)
