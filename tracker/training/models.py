"""BOBBY2 model configurations in PyTorch: `pi` (what flies) and `paper` (the publication's network).

`pi`: NanoTrack v2's backbone and BAN head (pretrained, see backbone.py) with BOBBY2's exemplar buffer.
Each of the β buffered exemplars is correlated with the scene by NanoTrack's own pixel-wise
correlation; the β correlation maps are fused (`ModelConfig.fusion`: the masked mean over the valid
slots, which ships, or a learned masked per-location softmax, per branch or shared by both, whose last
layer starts at zero); the fused maps go through NanoTrack's towers once. A buffer of one exemplar (or
of identical exemplars) reproduces NanoTrack exactly with every fusion. A small objectness head reads
the cls tower (pooled) and the response-map statistics and says whether the target is in the scene.

`paper`: the paper's layout, a "stripped-down AlexNet": AlexNet's five conv layers shared by scene and
exemplars, its three FC layers (58.6 M of vanilla AlexNet's 61.1 M parameters) replaced by a box head
on the channel-concatenated features: 1x1 mixing conv, FC 9216-2000-500-6 (box x1, y1, x2, y2 in
scene-crop pixels + 2 objectness logits). With torchvision's AlexNet at 224 px that is the paper's
22.2 M parameters (63.6 % fewer than 61.1 M). The backbone that ships (`backbone="siamfc"`) is
SiamFC's tracking-pretrained AlexNet (siamfc_net.py, 2.33 M parameters, 127 px -> 256x6x6 = 9216, the
same FC input); `mix_channels` and `fc_hidden` shrink the head (see PAPER).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import torch
from torch import nn

from tracker.training.backbone import BanHead, NanoBackbone, PixelwiseCorrelation

# Masked slots get this logit instead of -inf so the softmax stays finite in ONNX and int8.
_MASKED_LOGIT = -1.0e4


@dataclass(frozen=True)
class ModelConfig:
    """What a checkpoint needs to rebuild its network (stored inside every checkpoint)."""

    variant: Literal["pi", "paper"]
    exemplar_size: int
    search_size: int
    beta: int = 4
    context_amount: float = 0.5
    # attention: a learned per-location softmax over the slots for each branch; shared: one such softmax,
    # scored on the cls maps, weights both branches (half the fusion's cost); mean: no learned weights.
    fusion: Literal["attention", "shared", "mean"] = "attention"
    # paper only: the conv features (torchvision AlexNet at 224 px, ImageNet-normalised, or SiamFC's
    # AlexNet at 127 px on raw RGB), the 1x1 mixing conv's output channels and the FC hidden widths.
    backbone: Literal["alexnet", "siamfc"] = "alexnet"
    mix_channels: int = 256
    fc_hidden: tuple[int, ...] = (2000, 500)
    # paper only: dropout on the concatenated features (channels) and after each FC layer (training only;
    # the exported graphs do not change)
    mix_dropout: float = 0.5
    fc_dropout: float = 0.5
    # pi: which correlation map NanoTrack's box (loc) tower reads. fused: the fusion of every slot, as
    # the cls branch; first: slot 0 only, the operator's exemplar (BOBBY2 issue 13: averaging refreshed
    # views taken around slightly wrong boxes blurred the box; no trained weight depends on it).
    box_from: Literal["fused", "first"] = "fused"


PI = ModelConfig(variant="pi", exemplar_size=127, search_size=255)
#: The paper's exact network: torchvision AlexNet at 224 px, 22.24 M parameters (its Table 1: 22.23 M).
PAPER_TORCHVISION = ModelConfig(variant="paper", exemplar_size=224, search_size=224)
#: The paper's head on SiamFC's AlexNet: 22.1 M parameters on SiamFC's AlexNet (88 MB fp32).
PAPER_FULL = ModelConfig(variant="paper", exemplar_size=127, search_size=127, backbone="siamfc")
#: What `--config paper` trains and ships: the same layout with the head shrunk 28x (mixing conv to
#: 64 channels, FC 2304-256-128-6: 0.71 M head parameters, 2.8 MB), so the trained head is small
#: enough to commit and is fitted by ~40 CPU minutes on a few thousand frames.
PAPER = ModelConfig(
    variant="paper", exemplar_size=127, search_size=127, backbone="siamfc", mix_channels=64, fc_hidden=(256, 128)
)


def slot_sum(t: torch.Tensor) -> torch.Tensor:
    """Sum over dim 1 (the β slots) as β - 1 adds: onnxruntime's ReduceSum over that axis of a 5-D
    tensor cost about 60 µs per call at 1 thread, the adds a few µs (measured); same result."""
    out = t[:, 0]
    for k in range(1, t.shape[1]):
        out = out + t[:, k]
    return out


class SlotFusion(nn.Module):
    """Masked per-location softmax over β correlation maps.

    The weight of slot k at each location comes from its own map and the mean of the valid maps, so a
    slot that disagrees with the rest (a distractor patch, a drifted refresh) can be turned down.
    Zero-initialised output: at start every valid slot weighs the same.
    """

    def __init__(self, channels: int = 64, hidden: int = 32, learned: bool = True) -> None:
        super().__init__()
        self.learned = learned
        self.score = nn.Sequential(nn.Conv2d(2 * channels, hidden, 1), nn.ReLU(inplace=True), nn.Conv2d(hidden, 1, 1))
        last = self.score[2]
        if isinstance(last, nn.Conv2d):
            nn.init.zeros_(last.weight)
            if last.bias is not None:
                nn.init.zeros_(last.bias)

    def forward(self, maps: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """maps [N,β,P,H,W], mask [N,β] (1 = slot valid) -> fused [N,P,H,W]."""
        return slot_sum(self.weights(maps, mask) * maps)

    def weights(self, maps: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """maps [N,β,P,H,W], mask [N,β] -> per-location slot weights [N,β,1,H,W] (0 on masked slots)."""
        n, beta, p, h, w = maps.shape
        m = mask.reshape(n, beta, 1, 1, 1)
        mean = slot_sum(maps * m) / m.sum(dim=1).clamp(min=1.0)
        if self.learned:
            pair = torch.cat([maps, mean.unsqueeze(1).expand(-1, beta, -1, -1, -1)], dim=2)
            logits = self.score(pair.reshape(n * beta, 2 * p, h, w)).reshape(n, beta, 1, h, w)
        else:
            logits = torch.zeros(n, beta, 1, h, w, dtype=maps.dtype, device=maps.device)
        logits = logits * m + (1.0 - m) * _MASKED_LOGIT
        return torch.softmax(logits, dim=1)


class ObjectnessHead(nn.Module):
    """Scene objectness: pooled cls-tower features + response-map statistics -> one logit."""

    stats = 4

    def __init__(self, channels: int = 96, hidden: int = 32) -> None:
        super().__init__()
        self.reduce = nn.Sequential(nn.Conv2d(channels, hidden, 1), nn.ReLU(inplace=True))
        self.mlp = nn.Sequential(nn.Linear(2 * hidden + self.stats, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))

    def forward(self, cls_feat: torch.Tensor, score: torch.Tensor) -> torch.Tensor:
        """cls_feat [N,96,H,W], score [N,1,H,W] foreground probability -> logit [N]."""
        r = self.reduce(cls_feat)
        pooled = torch.cat([r.mean(dim=(2, 3)), r.amax(dim=(2, 3))], dim=1)
        s = score.flatten(1)
        peak = s.amax(dim=1, keepdim=True)
        mean = s.mean(dim=1, keepdim=True)
        spread = (s - mean).pow(2).mean(dim=1, keepdim=True).sqrt()
        mass = torch.sigmoid((s - 0.5) * 10.0).mean(dim=1, keepdim=True)
        return self.mlp(torch.cat([pooled, peak, mean, spread, mass], dim=1)).squeeze(1)


@dataclass(frozen=True)
class PiOutput:
    cls_logits: torch.Tensor  # [N,2,H,W]; softmax channel 1 = target centre here
    loc: torch.Tensor  # [N,4,H,W] l, t, r, b in search-crop pixels
    obj_logit: torch.Tensor  # [N]


class Bobby2Pi(nn.Module):
    """BOBBY2 `pi`: NanoTrack v2 features + exemplar buffer fusion + objectness.

    What the buffer holds (`exemplar()`) is each exemplar's correlation kernels for both branches
    ([N, 96, 8, 8]: NanoTrack's two 1x1 kernel convs applied once, at refresh time), so a tracked
    frame never recomputes them. `track()` consumes that buffer; `track_features()` is the training
    form on cached backbone features.
    """

    def __init__(self, config: ModelConfig = PI, detach_objectness: bool = True) -> None:
        super().__init__()
        self.config = config
        self.backbone = NanoBackbone()
        self.head = BanHead()
        learned = config.fusion != "mean"
        self.fusion_cls = SlotFusion(learned=learned)
        self.fusion_reg = None if config.fusion == "shared" else SlotFusion(learned=learned)
        self.objectness = ObjectnessHead()
        self.detach_objectness = detach_objectness

    @property
    def stride(self) -> int:
        return NanoBackbone.stride

    @property
    def score_size(self) -> int:
        return -(-self.config.search_size // self.stride)

    @property
    def score_offset(self) -> float:
        """Crop pixel (continuous coordinates, as tracker.crop) of location (0, 0).

        NanoTrack's grid puts location (size//2, size//2) on the crop centre X/2.
        """
        return self.config.search_size / 2.0 - (self.score_size // 2) * self.stride

    def buffer_features(self, zf: torch.Tensor) -> torch.Tensor:
        """Backbone features [N,48,h,w] -> both branches' correlation kernels [N,96,h,w]."""
        return torch.cat([self.head.corr_pw_cls.conv_kernel(zf), self.head.corr_pw_reg.conv_kernel(zf)], dim=1)

    def exemplar(self, z: torch.Tensor) -> torch.Tensor:
        """Raw BGR exemplar crop -> what one buffer slot holds."""
        return self.buffer_features(self.backbone(z))

    @staticmethod
    def _maps(corr: PixelwiseCorrelation, kbuf: torch.Tensor, xf: torch.Tensor) -> torch.Tensor:
        """kbuf [N,β,C,h,w] kernels, xf [N,48,H,W] -> channel-attended correlation maps [N,β,h*w,H,W]."""
        n, beta, c, h, w = kbuf.shape
        # every slot's h*w kernels against the scene in one matmul (no copy of the scene per slot)
        kernels = kbuf.reshape(n, beta, c, h * w).transpose(2, 3).reshape(n, beta * h * w, c)
        search = corr.search(xf)
        hh, ww = search.shape[2:]
        raw = corr.correlate(kernels, search).reshape(n * beta, h * w, hh, ww)
        return corr.CA_layer(raw).reshape(n, beta, h * w, hh, ww)

    def track_kernels(self, xf: torch.Tensor, kbuf: torch.Tensor, zmask: torch.Tensor) -> PiOutput:
        """Scene features + buffer (as `exemplar()` makes it) -> outputs."""
        c = kbuf.shape[2] // 2
        cls_maps = self._maps(self.head.corr_pw_cls, kbuf[:, :, :c], xf)
        if self.config.box_from == "first":
            cls_corr = self.fusion_cls(cls_maps, zmask)
            reg_corr = self._maps(self.head.corr_pw_reg, kbuf[:, :1, c:], xf)[:, 0]
            return self._outputs(cls_corr, reg_corr)
        reg_maps = self._maps(self.head.corr_pw_reg, kbuf[:, :, c:], xf)
        if self.fusion_reg is None:
            weights = self.fusion_cls.weights(cls_maps, zmask)
            cls_corr, reg_corr = slot_sum(weights * cls_maps), slot_sum(weights * reg_maps)
        else:
            cls_corr, reg_corr = self.fusion_cls(cls_maps, zmask), self.fusion_reg(reg_maps, zmask)
        return self._outputs(cls_corr, reg_corr)

    def _outputs(self, cls_corr: torch.Tensor, reg_corr: torch.Tensor) -> PiOutput:
        """Fused correlation maps of both branches -> NanoTrack's towers -> outputs + objectness."""
        cls, loc, cls_feat = self.head.towers(cls_corr, reg_corr)
        score = torch.softmax(cls, dim=1)[:, 1:2]
        if self.detach_objectness:
            cls_feat, score = cls_feat.detach(), score.detach()
        return PiOutput(cls, loc, self.objectness(cls_feat, score))

    def track_features(self, xf: torch.Tensor, zbuf: torch.Tensor, zmask: torch.Tensor) -> PiOutput:
        """Training form: scene and buffer both as backbone features (zbuf [N,β,48,h,w])."""
        n, beta = zbuf.shape[:2]
        kbuf = self.buffer_features(zbuf.flatten(0, 1))
        return self.track_kernels(xf, kbuf.reshape(n, beta, *kbuf.shape[1:]), zmask)

    def track(self, x: torch.Tensor, kbuf: torch.Tensor, zmask: torch.Tensor) -> PiOutput:
        """Raw BGR scene crop + buffer of `exemplar()` outputs -> outputs (the exported graph)."""
        return self.track_kernels(self.backbone(x), kbuf, zmask)

    def trainable_groups(self, head_lr_scale: float, head_parts: str = "all") -> list[dict[str, object]]:
        """Fusion and objectness at the full rate; NanoTrack's head at `head_lr_scale` (0 = frozen):
        all of it, or (`head_parts="cls"`) its class tower and predictor only, the box tower frozen."""
        groups: list[dict[str, object]] = [
            {
                "params": [
                    *self.fusion_cls.parameters(),
                    *(self.fusion_reg.parameters() if self.fusion_reg is not None else ()),
                    *self.objectness.parameters(),
                ],
                "lr_scale": 1.0,
            }
        ]
        if head_lr_scale > 0:
            if head_parts == "cls":
                params = [p for name, p in self.head.named_parameters() if name.startswith(("cls_pw_tower", "cls_pred"))]
            else:
                params = list(self.head.parameters())
            groups.append({"params": params, "lr_scale": head_lr_scale})
        return groups


class AlexNetFeatures(nn.Module):
    """torchvision AlexNet's `features` (keys features.0/3/6/8/10), 224 -> 256x6x6."""

    def __init__(self) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(3, 64, 11, 4, 2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(64, 192, 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(192, 384, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(384, 256, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(256, 256, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


class ImageNetNormalize(nn.Module):
    """Raw BGR 0..255 -> RGB, ImageNet mean/std (inside the graph, so the runtime feeds raw crops)."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1) * 255.0)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1) * 255.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x.flip(1) - self.mean) / self.std


@dataclass(frozen=True)
class PaperOutput:
    box: torch.Tensor  # [N,4] x1, y1, x2, y2 in scene-crop pixels
    obj_logits: torch.Tensor  # [N,2], index 1 = present


class Bobby2Paper(nn.Module):
    """The paper's BOBBY2: shared AlexNet features, concatenation fusion, FC regression.

    Params: torchvision AlexNet + 2000/500 FC: 22.2 M; SiamFC AlexNet + 2000/500: 22.1 M; PAPER: 3.0 M.
    """

    def __init__(self, config: ModelConfig = PAPER) -> None:
        super().__init__()
        self.config = config
        self.normalize: nn.Module
        self.backbone: nn.Module
        if config.backbone == "siamfc":
            from tracker.training.siamfc_net import BGRToRGB, SiamFCAlexNet

            self.normalize = BGRToRGB()
            self.backbone = SiamFCAlexNet()
            channels = self.backbone.out_channels
        else:
            self.normalize = ImageNetNormalize()
            self.backbone = AlexNetFeatures()
            channels = 256
        side = self.feature_side(config.exemplar_size)
        if self.feature_side(config.search_size) != side:
            raise ValueError("paper config: scene and exemplar features must have the same size (concatenation)")
        cin = channels * (config.beta + 1)
        self.mix = nn.Sequential(nn.Dropout2d(config.mix_dropout), nn.Conv2d(cin, config.mix_channels, 1), nn.ReLU(inplace=True))
        layers: list[nn.Module] = [nn.Flatten()]
        width = config.mix_channels * side * side
        for hidden in config.fc_hidden:
            layers += [nn.Linear(width, hidden), nn.ReLU(inplace=True), nn.Dropout(config.fc_dropout)]
            width = hidden
        last = nn.Linear(width, 6)
        # Start from "the target stays where the crop puts it": box = the exemplar's place in a crop with
        # context 0.5 (the middle half of the side), objectness leaning to present (70 % of samples
        # are). With a few hundred steps of CPU training a random start regressed an average box.
        with torch.no_grad():
            last.weight.mul_(0.01)
            last.bias.copy_(torch.tensor([0.25, 0.25, 0.75, 0.75, -1.0, 1.0]))
        layers.append(last)
        self.fc = nn.Sequential(*layers)

    def feature_side(self, size: int) -> int:
        """Side of the backbone's feature map for a `size` crop (SiamFC: no padding, stride 8)."""
        if self.config.backbone == "siamfc":
            return (size - 87) // 8 + 1
        with torch.no_grad():
            return int(AlexNetFeatures()(torch.zeros(1, 3, size, size)).shape[-1])

    def exemplar(self, z: torch.Tensor) -> torch.Tensor:
        return self.backbone(self.normalize(z))

    def track_features(self, xf: torch.Tensor, zbuf: torch.Tensor, zmask: torch.Tensor) -> PaperOutput:
        n, beta, c, h, w = zbuf.shape
        z = (zbuf * zmask.reshape(n, beta, 1, 1, 1)).reshape(n, beta * c, h, w)
        out = self.fc(self.mix(torch.cat([xf, z], dim=1)))
        # the FC regresses the box as a fraction of the crop; the graph reports crop pixels
        return PaperOutput(out[:, :4] * float(self.config.search_size), out[:, 4:])

    def track(self, x: torch.Tensor, zbuf: torch.Tensor, zmask: torch.Tensor) -> PaperOutput:
        return self.track_features(self.exemplar(x), zbuf, zmask)


def build_model(config: ModelConfig) -> Bobby2Pi | Bobby2Paper:
    return Bobby2Pi(config) if config.variant == "pi" else Bobby2Paper(config)


def count_macs(module: nn.Module, *inputs: torch.Tensor) -> int:
    """Multiply-accumulates of one forward pass (torch's FLOP counter: convs, matmuls, linears)."""
    from torch.utils.flop_counter import FlopCounterMode

    detached = [t.detach() for t in inputs]
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        module(*detached)
    return int(counter.get_total_flops() // 2)


def count_params(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def load_siamfc_features(model: Bobby2Paper, path: Path) -> None:
    """Initialise a `backbone="siamfc"` paper model's conv layers from a siamfc-pytorch .pth."""
    from tracker.training import TrainingError
    from tracker.training.siamfc_net import read_siamfc_state, widths_of

    state = read_siamfc_state(path)
    if widths_of(state) != model.backbone.widths:
        raise TrainingError(f"{path}: widths {widths_of(state)} differ from the model's {model.backbone.widths}")
    try:
        model.backbone.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise TrainingError(f"SiamFC weights do not fit: {exc}") from exc


def load_alexnet_features(model: Bobby2Paper, state: dict[str, torch.Tensor]) -> None:
    """Load a torchvision AlexNet state_dict (`features.N.weight/bias`; the classifier is ignored)."""
    from tracker.training import TrainingError

    feats = {k: v for k, v in state.items() if k.startswith("features.")}
    if not feats:
        raise TrainingError("state_dict has no 'features.*' keys: not a torchvision AlexNet")
    try:
        model.backbone.load_state_dict(feats, strict=True)
    except RuntimeError as exc:
        raise TrainingError(f"AlexNet weights do not fit: {exc}") from exc


def nanotrack_equivalence_input(beta: int, zf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A buffer holding `zf` in slot 0 only (the others empty): the pi model then equals NanoTrack."""
    n, c, h, w = zf.shape
    zbuf = torch.zeros(n, beta, c, h, w, dtype=zf.dtype)
    zbuf[:, 0] = zf
    zmask = torch.zeros(n, beta, dtype=zf.dtype)
    zmask[:, 0] = 1.0
    return zbuf, zmask


