"""SiamFC's AlexNet (Bertinetto et al. 2016) as a PyTorch module, and its ONNX conversion.

The layout is `huanglianghua/siamfc-pytorch`'s ``AlexNetV1`` (the keys of the state dicts in
../shared/peers/siamfc: ``backbone.convN.0`` conv, ``backbone.convN.1`` BatchNorm with eps 1e-6):
conv1 11x11 s2 -> BN -> ReLU -> max-pool 3 s2; conv2 5x5 groups 2 -> BN -> ReLU -> max-pool 3 s2;
conv3 3x3 -> BN -> ReLU; conv4 3x3 groups 2 -> BN -> ReLU; conv5 3x3 groups 2 (no BN, no ReLU).
No padding, total stride 8: a 127 crop gives 256x6x6, a 255 crop 256x22x22 (standard widths
96/256/384/384/256; FDSiamFC-30 %: 28/76/114/114/76). Input raw RGB 0..255, no normalisation;
the graphs here take the project's raw BGR crops and flip the channels inside.

`python -m tracker.training.siamfc_net --weights W.pth --out DIR` writes the two graphs the
runtime peer (tracker/siamfc.py) runs: ``<name>.exemplar.onnx`` (z [1,3,127,127] -> kernel) and
``<name>.search.onnx`` (x [S,3,255,255], kernel -> response [S,1,17,17] = 0.001 * xcorr, SiamFC's
head). The weights are research-use data: the graphs go to a cache, never into the repository.

``--paper`` writes instead the search graph of `bobby2-paper` (tracker/paper/): ``<name>.paper.onnx``,
x [S,3,255,255] and kernels [K,C,6,6] (the β buffered exemplars, K dynamic) -> ``response``
[S,K,17,17] (the same 0.001 * xcorr per exemplar, so with K = 1 it is SiamFC's map) and ``energy``
[S,1,17,17] (sum of squared search features under each 6x6 window: the patch norms the objectness
features need for a cosine similarity, at 1/C of the correlation's cost). One backbone pass serves
every exemplar: the buffer costs correlations, not extra forward passes.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from tracker.training import TrainingError

log = logging.getLogger(__name__)

#: SiamFC's head: the cross-correlation is scaled by this (siamfc-pytorch `out_scale`).
OUT_SCALE = 0.001
STANDARD_WIDTHS = (96, 256, 384, 384, 256)


class _BN(nn.BatchNorm2d):
    def __init__(self, channels: int) -> None:
        super().__init__(channels, eps=1e-6, momentum=0.05)


class SiamFCAlexNet(nn.Module):
    """AlexNetV1 of siamfc-pytorch with the given channel widths (keys conv1..conv5 as in the .pth)."""

    stride = 8

    def __init__(self, widths: tuple[int, int, int, int, int] = STANDARD_WIDTHS) -> None:
        super().__init__()
        c1, c2, c3, c4, c5 = widths
        self.widths = widths
        self.conv1 = nn.Sequential(nn.Conv2d(3, c1, 11, 2), _BN(c1), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2))
        self.conv2 = nn.Sequential(nn.Conv2d(c1, c2, 5, 1, groups=2), _BN(c2), nn.ReLU(inplace=True), nn.MaxPool2d(3, 2))
        self.conv3 = nn.Sequential(nn.Conv2d(c2, c3, 3, 1), _BN(c3), nn.ReLU(inplace=True))
        self.conv4 = nn.Sequential(nn.Conv2d(c3, c4, 3, 1, groups=2), _BN(c4), nn.ReLU(inplace=True))
        self.conv5 = nn.Sequential(nn.Conv2d(c4, c5, 3, 1, groups=2))

    @property
    def out_channels(self) -> int:
        return self.widths[4]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Raw RGB 0..255 [N,3,S,S] -> features [N,C,(S-87)/8,(S-87)/8]."""
        return self.conv5(self.conv4(self.conv3(self.conv2(self.conv1(x)))))


def read_siamfc_state(path: Path) -> dict[str, torch.Tensor]:
    """The ``backbone.*`` tensors of a siamfc-pytorch state dict, prefix stripped."""
    if not path.is_file():
        raise TrainingError(f"SiamFC weights not found: {path} (../shared/peers/siamfc holds them)")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # corrupt files raise many types
        raise TrainingError(f"cannot read SiamFC weights {path}: {exc}") from exc
    if isinstance(blob, Mapping) and "state_dict" in blob:
        blob = blob["state_dict"]
    state = {k[len("backbone."):]: v for k, v in blob.items() if k.startswith("backbone.")}
    if not state:
        raise TrainingError(f"{path} has no 'backbone.*' keys: not a siamfc-pytorch state dict")
    return state


def widths_of(state: Mapping[str, torch.Tensor]) -> tuple[int, int, int, int, int]:
    """Channel widths read from the conv weights' output sizes."""
    try:
        w = tuple(int(state[f"conv{i}.0.weight"].shape[0]) for i in range(1, 6))
    except KeyError as exc:
        raise TrainingError(f"SiamFC state dict lacks {exc.args[0]}") from exc
    return w  # type: ignore[return-value]


def load_siamfc(path: Path) -> SiamFCAlexNet:
    """A SiamFCAlexNet of the right widths with the weights of `path` (strict), in eval mode."""
    state = read_siamfc_state(path)
    net = SiamFCAlexNet(widths_of(state))
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise TrainingError(f"SiamFC weights {path} do not fit AlexNetV1: {exc}") from exc
    return net.eval()


#: onnxruntime's x86 conv kernels work in blocks of 16 channels (NCHWc); a group of 14, 38 or 57 runs
#: the slow remainder path. Measured here on FDSiamFC-30 %'s layers: conv2 44 -> 31 ms with its
#: groups padded 38 -> 48, conv4 15 -> 4 ms at 57 -> 64 (machine under load; ratios, not times).
CHANNEL_BLOCK = 16


def _layout(width: int) -> tuple[int, torch.Tensor]:
    """(padded width, new index of each original channel): each of the two halves padded to a block."""
    half = width // 2
    padded_half = -(-half // CHANNEL_BLOCK) * CHANNEL_BLOCK
    j = torch.arange(width)
    return 2 * padded_half, (j // half) * padded_half + (j % half)


def pad_widths(net: SiamFCAlexNet) -> SiamFCAlexNet:
    """The same function with conv1-4's output halves zero-padded to multiples of CHANNEL_BLOCK.

    Padded channels have zero filters and zero BN scale and shift, so they are exactly 0 after every
    ReLU, and the next layer's weights on them are 0: the features equal the original net's up to
    float summation order (conv5's output width, the kernel the exemplar graph gives, is kept).
    The standard AlexNet widths (halves 48/128/192) are already whole blocks and come back unchanged.
    """
    w = net.widths
    layouts = [_layout(c) for c in w[:4]]
    new = SiamFCAlexNet((layouts[0][0], layouts[1][0], layouts[2][0], layouts[3][0], w[4])).eval()
    grouped = {1: False, 2: True, 3: False, 4: True, 5: True}
    with torch.no_grad():
        for i in range(1, 6):
            src, dst = getattr(net, f"conv{i}"), getattr(new, f"conv{i}")
            out_idx = layouts[i - 1][1] if i < 5 else torch.arange(w[4])
            if i == 1:
                in_idx = torch.arange(3)
            elif grouped[i]:
                in_idx = torch.arange(w[i - 2] // 2)  # a group sees its half; originals first, zeros after
            else:
                in_idx = layouts[i - 2][1]
            wt = torch.zeros_like(dst[0].weight)
            wt[out_idx[:, None], in_idx[None, :]] = src[0].weight
            dst[0].weight.copy_(wt)
            bias = torch.zeros_like(dst[0].bias)
            bias[out_idx] = src[0].bias
            dst[0].bias.copy_(bias)
            if i < 5:
                bn_s, bn_d = src[1], dst[1]
                bn_d.weight.zero_()
                bn_d.bias.zero_()
                bn_d.running_mean.zero_()
                bn_d.running_var.fill_(1.0)
                bn_d.weight[out_idx] = bn_s.weight
                bn_d.bias[out_idx] = bn_s.bias
                bn_d.running_mean[out_idx] = bn_s.running_mean
                bn_d.running_var[out_idx] = bn_s.running_var
    return new


class BGRToRGB(nn.Module):
    """The project's crops are raw BGR 0..255; SiamFC's nets were trained on RGB."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.flip(1)


class _Exemplar(nn.Module):
    def __init__(self, net: SiamFCAlexNet) -> None:
        super().__init__()
        self.net = net
        self.rgb = BGRToRGB()

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(self.rgb(z))


class _Search(nn.Module):
    def __init__(self, net: SiamFCAlexNet) -> None:
        super().__init__()
        self.net = net
        self.rgb = BGRToRGB()

    def forward(self, x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
        return F.conv2d(self.net(self.rgb(x)), kernel) * OUT_SCALE


class _PaperSearch(nn.Module):
    """x [S,3,255,255], kernels [K,C,6,6] -> (response [S,K,17,17], energy [S,1,17,17])."""

    def __init__(self, net: SiamFCAlexNet) -> None:
        super().__init__()
        self.net = net
        self.rgb = BGRToRGB()
        self.ones: torch.Tensor
        self.register_buffer("ones", torch.ones(1, net.out_channels, 6, 6))

    def forward(self, x: torch.Tensor, kernels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feat = self.net(self.rgb(x))
        return F.conv2d(feat, kernels) * OUT_SCALE, F.conv2d(feat * feat, self.ones)


def export_paper_search(weights: Path, path: Path) -> None:
    """Write bobby2-paper's multi-exemplar search graph (opset 17) of the SiamFC net in `weights`,
    channel-padded (`pad_widths`) so the light net runs on whole kernel blocks."""
    net = pad_widths(load_siamfc(weights))
    path.parent.mkdir(parents=True, exist_ok=True)
    x = torch.rand(3, 3, 255, 255) * 255
    kernels = torch.rand(4, net.out_channels, 6, 6)
    tmp = path.with_name(path.name + ".tmp")
    with torch.no_grad():
        torch.onnx.export(
            _PaperSearch(net).eval(), (x, kernels), str(tmp), dynamo=False, opset_version=17,
            input_names=["x", "kernels"], output_names=["response", "energy"],
            dynamic_axes={"x": {0: "scales"}, "kernels": {0: "exemplars"}, "response": {0: "scales", 1: "exemplars"},
                          "energy": {0: "scales"}},
        )
    tmp.replace(path)


def export_siamfc(weights: Path, exemplar_path: Path, search_path: Path) -> None:
    """Write the exemplar and search graphs (opset 17) of the SiamFC net in `weights`."""
    net = load_siamfc(weights)
    exemplar_path.parent.mkdir(parents=True, exist_ok=True)
    z = torch.rand(1, 3, 127, 127) * 255
    x = torch.rand(3, 3, 255, 255) * 255
    with torch.no_grad():
        kernel = _Exemplar(net)(z)
        tmp_e = exemplar_path.with_name(exemplar_path.name + ".tmp")
        tmp_s = search_path.with_name(search_path.name + ".tmp")
        torch.onnx.export(
            _Exemplar(net).eval(), (z,), str(tmp_e), dynamo=False, opset_version=17,
            input_names=["z"], output_names=["kernel"],
        )
        torch.onnx.export(
            _Search(net).eval(), (x, kernel), str(tmp_s), dynamo=False, opset_version=17,
            input_names=["x", "kernel"], output_names=["response"], dynamic_axes={"x": {0: "scales"}, "response": {0: "scales"}},
        )
    tmp_e.replace(exemplar_path)
    tmp_s.replace(search_path)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m tracker.training.siamfc_net",
        description="Convert a siamfc-pytorch AlexNet state dict into the two ONNX graphs of the siamfc peer. "
        "Example: --weights ../shared/peers/siamfc/FDSiamfc_30.pth --out ~/.cache/tu3-follow/siamfc --name siamfc-fd30",
    )
    parser.add_argument("--weights", type=Path, required=True, help="siamfc-pytorch .pth (backbone.convN.* keys)")
    parser.add_argument("--out", type=Path, required=True, help="folder for <name>.exemplar.onnx and <name>.search.onnx")
    parser.add_argument("--name", required=True, help="file stem inside --out")
    parser.add_argument("--paper", action="store_true",
                        help="write <name>.paper.onnx, bobby2-paper's multi-exemplar search graph, instead")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(1)
    try:
        if args.paper:
            export_paper_search(args.weights, args.out / f"{args.name}.paper.onnx")
        else:
            export_siamfc(args.weights, args.out / f"{args.name}.exemplar.onnx", args.out / f"{args.name}.search.onnx")
    except TrainingError as exc:
        print(f"siamfc conversion: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / args.name}." + ("paper.onnx" if args.paper else "exemplar.onnx and .search.onnx"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
