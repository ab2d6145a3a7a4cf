"""NanoTrack v2's backbone and BAN head, written here as plain PyTorch modules.

The network layout was read from the ONNX graphs shipped in ../shared/peers/nanotrack/v2 (op by op)
and the state-dict keys of ``pytorch/nanotrackv2.pth``; the module attribute names mirror those keys
so `load_nanotrack_state` is a key-prefix strip, nothing more. Weights are data (Apache-2.0, see
tracker/models/LICENSE.nanotrack and NOTICE.nanotrack); this code is ours.

Backbone: a LightTrack / MobileNetV3-style stack, stride 16. Input is raw BGR 0..255 with no
normalisation; a 127 crop gives 48x8x8, a 255 crop 48x16x16.
Head: pixel-wise correlation (exemplar positions become channels) -> channel attention -> two
depthwise-separable towers (cls: 2 logits per location, loc: exp() distances l, t, r, b).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from tracker.training import TrainingError


class SqueezeExcite(nn.Module):
    """GAP -> Linear -> ReLU -> Linear -> hard-sigmoid gate (keys ``fc.0``, ``fc.2``)."""

    def __init__(self, channels: int, reduced: int) -> None:
        super().__init__()
        self.fc = nn.Sequential(
            nn.Linear(channels, reduced), nn.ReLU(inplace=True), nn.Linear(reduced, channels), nn.Hardsigmoid()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = self.fc(x.mean(dim=(2, 3)))
        return x * gate[:, :, None, None]


class _FirstBlock(nn.Module):
    """features.1: depthwise 3x3 s2 -> BN -> ReLU -> SE -> pointwise -> BN (no expansion)."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(16, 16, 3, 2, 1, groups=16, bias=False),
            nn.BatchNorm2d(16),
            nn.ReLU(inplace=True),
            SqueezeExcite(16, 8),
            nn.Conv2d(16, 16, 1, bias=False),
            nn.BatchNorm2d(16),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class InvertedResidual(nn.Module):
    """pw expand -> BN -> act -> dw kxk -> BN -> (SE) -> act -> pw project -> BN, residual if shapes allow.

    Indices match the checkpoint: conv.0/1 expand, conv.3/4 depthwise, conv.5 SE (or Identity),
    conv.7/8 project.
    """

    def __init__(
        self, cin: int, hidden: int, cout: int, kernel: int, stride: int, se: int, hswish: bool
    ) -> None:
        super().__init__()

        def act() -> nn.Module:
            return nn.Hardswish() if hswish else nn.ReLU(inplace=True)

        self.conv = nn.Sequential(
            nn.Conv2d(cin, hidden, 1, bias=False),
            nn.BatchNorm2d(hidden),
            act(),
            nn.Conv2d(hidden, hidden, kernel, stride, kernel // 2, groups=hidden, bias=False),
            nn.BatchNorm2d(hidden),
            SqueezeExcite(hidden, se) if se else nn.Identity(),
            act(),
            nn.Conv2d(hidden, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        )
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv(x)
        return x + y if self.residual else y


class NanoBackbone(nn.Module):
    """NanoTrack v2 feature extractor: raw BGR 0..255 [N,3,S,S] -> [N,48,S/16,S/16]."""

    out_channels = 48
    stride = 16

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Sequential(nn.Conv2d(3, 16, 3, 2, 1, bias=False), nn.BatchNorm2d(16), nn.Hardswish()),
            _FirstBlock(),
            InvertedResidual(16, 72, 24, 3, 2, 0, False),
            InvertedResidual(24, 88, 24, 3, 1, 0, False),
            InvertedResidual(24, 96, 40, 5, 2, 24, True),
            InvertedResidual(40, 240, 40, 5, 1, 64, True),
            InvertedResidual(40, 240, 40, 5, 1, 64, True),
            InvertedResidual(40, 120, 48, 5, 1, 32, True),
            InvertedResidual(48, 144, 48, 5, 1, 40, True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


class ChannelAttention(nn.Module):
    """CA_layer: GAP -> 1x1 -> ReLU -> 1x1 -> sigmoid gate over the 64 correlation channels."""

    def __init__(self, channels: int = 64) -> None:
        super().__init__()
        self.fc1 = nn.Conv2d(channels, channels, 1)
        self.fc2 = nn.Conv2d(channels, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        gate = torch.sigmoid(self.fc2(F.relu(self.fc1(F.adaptive_avg_pool2d(x, 1)))))
        return x * gate


class PixelwiseCorrelation(nn.Module):
    """NanoTrack's ``corr_pw``: 1x1 conv+BN on both inputs, then every exemplar position (h*w of them)
    becomes one output channel holding its dot product with each scene position; then channel attention.
    """

    def __init__(self, channels: int = 48, exemplar_positions: int = 64) -> None:
        super().__init__()
        self.conv_kernel = nn.Sequential(nn.Conv2d(channels, channels, 1), nn.BatchNorm2d(channels))
        self.conv_search = nn.Sequential(nn.Conv2d(channels, channels, 1), nn.BatchNorm2d(channels))
        self.CA_layer = ChannelAttention(exemplar_positions)

    def kernel(self, zf: torch.Tensor) -> torch.Tensor:
        """[N,C,h,w] -> [N,h*w,C]: exemplar positions as correlation kernels."""
        k = self.conv_kernel(zf)
        return k.flatten(2).transpose(1, 2)

    def search(self, xf: torch.Tensor) -> torch.Tensor:
        return self.conv_search(xf)

    def correlate(self, kernel: torch.Tensor, search: torch.Tensor) -> torch.Tensor:
        """kernel [N,P,C], search [N,C,H,W] -> raw correlation [N,P,H,W] (before channel attention)."""
        n, c, h, w = search.shape
        return torch.bmm(kernel, search.reshape(n, c, h * w)).reshape(n, kernel.shape[1], h, w)

    def forward(self, zf: torch.Tensor, xf: torch.Tensor) -> torch.Tensor:
        return self.CA_layer(self.correlate(self.kernel(zf), self.search(xf)))


def _tower(cin: int = 64, width: int = 96, depth: int = 6) -> nn.Sequential:
    """Depthwise 3x3 -> pointwise -> BN -> ReLU6, `depth` times (keys 0,1,2,3 / 4,5,6,7 / ...)."""
    layers: list[nn.Module] = []
    c = cin
    for _ in range(depth):
        layers += [
            nn.Conv2d(c, c, 3, 1, 1, groups=c, bias=False),
            nn.Conv2d(c, width, 1, bias=False),
            nn.BatchNorm2d(width),
            nn.ReLU6(inplace=True),
        ]
        c = width
    return nn.Sequential(*layers)


class BanHead(nn.Module):
    """NanoTrack v2's head, split so the correlation and the towers can be called separately."""

    def __init__(self) -> None:
        super().__init__()
        self.corr_pw_reg = PixelwiseCorrelation()
        self.corr_pw_cls = PixelwiseCorrelation()
        self.cls_pw_tower = _tower()
        self.bbox_pw_tower = _tower()
        self.cls_pred = nn.Sequential(nn.Conv2d(96, 2, 1))
        self.bbox_pred = nn.Sequential(nn.Conv2d(96, 4, 1))

    def towers(
        self, cls_corr: torch.Tensor, reg_corr: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Correlation maps -> (cls logits [N,2,H,W], loc distances [N,4,H,W], cls tower features)."""
        cls_feat = self.cls_pw_tower(cls_corr)
        cls = self.cls_pred(cls_feat)
        loc = torch.exp(self.bbox_pred(self.bbox_pw_tower(reg_corr)))
        return cls, loc, cls_feat

    def forward(self, zf: torch.Tensor, xf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cls, loc, _ = self.towers(self.corr_pw_cls(zf, xf), self.corr_pw_reg(zf, xf))
        return cls, loc


def read_nanotrack_checkpoint(path: Path) -> dict[str, torch.Tensor]:
    """The ``state_dict`` of nanotrackv2.pth, with a clear error when the file is not one."""
    if not path.is_file():
        raise TrainingError(f"NanoTrack checkpoint not found: {path}")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise TrainingError(f"cannot read NanoTrack checkpoint {path}: {exc}") from exc
    state = blob.get("state_dict", blob) if isinstance(blob, Mapping) else None
    if not isinstance(state, Mapping) or not any(str(k).startswith("backbone.") for k in state):
        raise TrainingError(f"{path} has no 'backbone.*' weights: not a NanoTrack v2 checkpoint")
    return {str(k): v for k, v in state.items()}


def load_nanotrack_state(
    backbone: NanoBackbone, head: BanHead | None, state: Mapping[str, torch.Tensor]
) -> None:
    """Copy NanoTrack weights into our modules; every tensor of ours must be found (strict)."""

    def part(prefix: str) -> dict[str, torch.Tensor]:
        return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}

    try:
        backbone.load_state_dict(part("backbone."), strict=True)
        if head is not None:
            head.load_state_dict(part("ban_head."), strict=True)
    except RuntimeError as exc:
        raise TrainingError(f"NanoTrack weights do not fit the module: {exc}") from exc
