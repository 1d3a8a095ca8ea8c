"""The fast detector's network: a small CenterNet-style heat-map model (torch).

CenterNet (Zhou, Wang & Krähenbühl, "Objects as Points", arXiv:1904.07850) predicts, on a
grid of output stride ``S`` of its input (:data:`STRIDE` = 4, or 2 with a third FPN level),
one centre heat map per class, plus each object's box size and the sub-cell offset of its
centre. Ours is a few hundred times smaller than a Faster R-CNN ResNet-50: plain 3x3
convolutions with batch norm down to stride 16 for context (a dilated one there),
upsampled back to stride 4 with skip additions (a two-level FPN), one shared head; ~50 k parameters, ~0.3 GFLOP on a
512 x 384 input. (Depthwise-separable blocks have fewer FLOPs but ran 1.5-2x slower in
torch on these CPUs, forward and backward.) torchvision has no CenterNet, hence the
hand-written head and decoder (each a few lines).

Outputs per grid cell at stride ``S``: ``heat`` (K class logits), ``size`` (w, h of
the box in input pixels, as log), ``offset`` (dx, dy of the centre in output cells).

Checkpoints (:func:`save_fast`) hold the weights and a ``meta`` dict (format, classes,
stride, channels, the recommended score threshold, training provenance).

Convention: pixels
    Output cell ``(u, v)`` covers input pixels ``[S u, S u + S)``: its centre is input
    ``S (u + 0.5) - 0.5``; a decoded centre is ``S (u + 0.5 + dx) - 0.5`` (integer = pixel
    centre, as :mod:`moldsim.conventions`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from moldsim.errors import ConfigError

FAST_FORMAT = "moldsim-fast-detector/1"
STRIDE = 4


#: output strides the network can be built with
STRIDES = (2, 4)


def build_net(num_classes: int = 2, in_channels: int = 2, width: int = 16, stride: int = STRIDE):
    """The network (module docstring); ``width`` = channels at stride 4 (2x at 8, 3x at 16).

    ``stride`` 2 adds a third FPN level on the first (stride-2) features, ``width // 2``
    channels, with a head of ``width`` channels there: the heat-map peaks and offsets on a
    grid twice as fine (for the dots, 4-6 input px wide), ~30 % more FLOPs."""
    import torch
    from torch import nn

    def cbr(cin, cout, stride=1, dilation=1):
        return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, dilation, dilation=dilation, bias=False),
                             nn.BatchNorm2d(cout), nn.ReLU(inplace=True))

    w = int(width)
    if int(stride) not in STRIDES:
        raise ConfigError(f"fast detector: stride must be one of {STRIDES}, got {stride}")
    fine = int(stride) == 2

    class CentreNet(nn.Module):
        def __init__(self):
            super().__init__()
            # s4[0] is the stride-2 stage (one Sequential keeps the shipped weights' names)
            self.s4 = nn.Sequential(cbr(in_channels, w // 2, 2), cbr(w // 2, w, 2), cbr(w, w))
            self.s8 = nn.Sequential(cbr(w, 2 * w, 2), cbr(2 * w, 2 * w))
            self.s16 = nn.Sequential(cbr(2 * w, 3 * w, 2), cbr(3 * w, 3 * w, dilation=2), cbr(3 * w, 3 * w))
            self.lat16 = nn.Conv2d(3 * w, 2 * w, 1)
            self.lat8 = nn.Conv2d(2 * w, w, 1)
            self.fuse = cbr(w, w)
            if fine:
                self.lat4 = nn.Conv2d(w, w // 2, 1)
                self.fuse2 = cbr(w // 2, w // 2)
                self.head = nn.Sequential(cbr(w // 2, w), nn.Conv2d(w, num_classes + 4, 1))
            else:
                self.head = nn.Sequential(cbr(w, 2 * w), nn.Conv2d(2 * w, num_classes + 4, 1))
            self.num_classes = num_classes
            self.stride = int(stride)
            with torch.no_grad():  # CenterNet's prior: heat maps start near p = 0.01
                self.head[-1].bias[:num_classes].fill_(-4.6)

        def forward(self, x):
            up = nn.functional.interpolate
            f2 = self.s4[0](x)
            f4 = self.s4[2](self.s4[1](f2))
            f8 = self.s8(f4)
            f16 = self.s16(f8)
            p8 = f8 + up(self.lat16(f16), size=f8.shape[-2:], mode="nearest")
            p = self.fuse(f4 + up(self.lat8(p8), size=f4.shape[-2:], mode="nearest"))
            if fine:
                p = self.fuse2(f2 + up(self.lat4(p), size=f2.shape[-2:], mode="nearest"))
            out = self.head(p)
            k = self.num_classes
            return out[:, :k], out[:, k:]  # (N, K, h, w) logits; (N, 4, h, w): log w, log h, dx, dy

    return CentreNet()


def pad_to(x: np.ndarray, multiple: int = 16) -> np.ndarray:
    """Zero-pad a (C, H, W) image at the bottom/right to sides divisible by ``multiple``."""
    c, h, w = x.shape
    ph, pw = (-h) % multiple, (-w) % multiple
    if ph == 0 and pw == 0:
        return x
    out = np.zeros((c, h + ph, w + pw), dtype=x.dtype)
    out[:, :h, :w] = x
    return out


def decode(heat_logits, box, score_threshold: float, max_objects: int = 100, stride: int = STRIDE):
    """Peaks of the heat maps -> boxes in input pixels.

    Parameters
    ----------
    heat_logits : (K, h, w) torch tensor of one image; box : (4, h, w).
    score_threshold : minimum sigmoid score kept.
    max_objects : most detections returned (highest scores).
    stride : the network's output stride (its ``stride`` attribute; the checkpoint's meta).

    Returns
    -------
    boxes (N, 4) xyxy float64 input px, scores (N,), labels (N,) 1-based class index.
    """
    import torch

    heat = torch.sigmoid(heat_logits)
    peaks = heat == torch.nn.functional.max_pool2d(heat[None], 3, 1, 1)[0]  # 3x3 non-maximum suppression
    heat = heat * peaks
    k, h, w = heat.shape
    flat = heat.reshape(-1)
    n = min(int(max_objects), flat.numel())
    scores, idx = torch.topk(flat, n)
    keep = scores >= float(score_threshold)
    scores, idx = scores[keep], idx[keep]
    labels = idx // (h * w)
    cell = idx % (h * w)
    v, u = cell // w, cell % w
    b = box.reshape(4, -1)[:, cell]
    cx = stride * (u.to(b.dtype) + 0.5 + b[2]) - 0.5
    cy = stride * (v.to(b.dtype) + 0.5 + b[3]) - 0.5
    bw, bh = torch.exp(b[0].clamp(max=8.0)), torch.exp(b[1].clamp(max=8.0))
    boxes = torch.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], dim=1)
    return boxes.double().numpy(), scores.double().numpy(), labels.numpy().astype(np.int64) + 1


def save_fast(path: str | Path, net, meta: dict) -> None:
    """Write the weights (float32) and ``meta`` (needs class_names, category_ids, width)."""
    import torch

    missing = [k for k in ("class_names", "category_ids", "width", "score_threshold") if k not in meta]
    if missing:
        raise ValueError(f"fast detector meta lacks {missing}")
    payload = {"format": FAST_FORMAT, "stride": int(getattr(net, "stride", STRIDE)), **meta,
               "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}}
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(p)


def is_fast_checkpoint(path: str | Path) -> bool:
    """True when ``path`` holds a fast-detector checkpoint (False for a Faster R-CNN one)."""
    try:
        return _load(Path(path)).get("format") == FAST_FORMAT
    except ConfigError:
        return False


def _load(p: Path) -> dict:
    import torch

    try:
        obj = torch.load(p, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ConfigError(f"{p}: fast detector weights not found") from None
    except Exception as exc:
        first = (str(exc).strip().splitlines() or [""])[0]
        raise ConfigError(f"{p}: cannot read fast detector weights ({type(exc).__name__}: {first})") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"{p}: format: not a {FAST_FORMAT} checkpoint")
    return obj


def load_fast(path: str | Path):
    """``(net in eval mode, meta)`` from :func:`save_fast`'s file; ConfigError naming it."""
    p = Path(path)
    obj = _load(p)
    if obj.get("format") != FAST_FORMAT:
        raise ConfigError(f"{p}: format: not a {FAST_FORMAT} checkpoint")
    meta = {k: v for k, v in obj.items() if k != "state_dict"}
    net = build_net(len(meta["class_names"]), int(meta.get("in_channels", 2)), int(meta["width"]),
                    int(meta.get("stride", STRIDE)))
    net.load_state_dict(obj["state_dict"])
    net.eval()
    return net, meta
