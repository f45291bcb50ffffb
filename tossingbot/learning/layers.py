"""The network's building blocks (Sec. VI, "Network architecture details"): RB, MP and UP of
``tossingbot.learning.model``, on ``(B, C, H, W)`` tensors."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class ResidualBlock(nn.Module):
    """RB(c): conv3x3-BN-ReLU-conv3x3-BN + shortcut (1x1 conv + BN if channels change), ReLU."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.shortcut: nn.Module = (nn.Identity() if c_in == c_out else
                                    nn.Sequential(nn.Conv2d(c_in, c_out, 1, bias=False), nn.BatchNorm2d(c_out)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return F.relu(y + self.shortcut(x))


class ConditionedResidualBlock(nn.Module):
    """RB(c) on ``x`` with a conditioning image ``c_img`` whose response bypasses batch norm: conv1(x) and the
    shortcut's projection are normalised, then the 3 x 3 (shortcut: 1 x 1) convolutions of ``c_img`` are added.

    Over the concatenation [x, c_img] one convolution is the sum of one on x and one on c_img, so the layer is
    ``ResidualBlock(c_in + c_cond, c_out)`` but for where its batch norm sits. Why: ``c_img`` holds one scalar at
    every pixel, so its response is a per-channel constant (except at the borders), which batch norm in training
    mode removes when the batch holds one sample (one update per sample, as the learner trains): the head then
    learns to use the condition only through the canvas borders' response, slowly (README, "What the v-hat condition
    reaches"; ``tests/test_trainer.py``)."""

    def __init__(self, c_in: int, c_cond: int, c_out: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.cond1 = nn.Conv2d(c_cond, c_out, 3, padding=1, bias=False)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, bias=False), nn.BatchNorm2d(c_out))
        self.cond_shortcut = nn.Conv2d(c_cond, c_out, 1, bias=False)

    def forward(self, x: torch.Tensor, c_img: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)) + self.cond1(c_img))
        y = self.bn2(self.conv2(y))
        return F.relu(y + self.shortcut(x) + self.cond_shortcut(c_img))


class MaxPool(nn.Module):
    """MP: 3 x 3 max pooling, stride 2. ``centred``: windows centred on even pixels (2k-1..2k+1, pad 1 each
    side); else windows 2k..2k+2 (padding only at the bottom/right, via ``ceil_mode``). Output ceil(n / 2)."""

    def __init__(self, centred: bool) -> None:
        super().__init__()
        self.centred = centred

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.centred:
            return F.max_pool2d(x, 3, stride=2, padding=1)
        return F.max_pool2d(x, 3, stride=2, padding=0, ceil_mode=True)


class Upsample(nn.Module):
    """UP: bilinear 2x upsampling (``align_corners=False``)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)
