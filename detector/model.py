"""Faster R-CNN detectors (torchvision), built without downloading anything.

Architectures: ``r50`` = ``fasterrcnn_resnet50_fpn`` (the paper's model, §4.2) and
``mobilenet`` = ``fasterrcnn_mobilenet_v3_large_fpn`` (CPU-friendly). Both are built with
``weights=None, weights_backbone=None``; an optional *local* weights file (e.g. a COCO
checkpoint saved by torchvision) initialises every tensor whose name and shape match.

Any representation works as input: for C != 3 channels the first convolution is replaced
by one with C input channels whose kernel is the mean of the 3-channel kernel over its
inputs, repeated and scaled by 3/C, so that a pretrained filter keeps its response to a
uniform input; ``image_mean``/``image_std`` of the model's transform get C entries.

Checkpoints (:func:`save_checkpoint`) carry everything needed to rebuild and use the
model: format, versions, architecture, representation, image size, class names,
channel normalisation, demosaic method, training arguments and metrics.
"""

from __future__ import annotations

from pathlib import Path

from moldsim import __version__
from moldsim.errors import ConfigError

ARCHITECTURES = {"r50": "fasterrcnn_resnet50_fpn", "mobilenet": "fasterrcnn_mobilenet_v3_large_fpn"}
CHECKPOINT_FORMAT = "moldsim-detector/1"


def _first_line(exc: Exception) -> str:
    """A short reason for a failed ``torch.load`` (its messages run over many lines and
    advise unsafe loading, which we never do)."""
    import pickle

    if isinstance(exc, pickle.UnpicklingError):
        return f"not a torch file of tensors and plain data: {type(exc).__name__}"
    lines = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {lines[0] if lines else ''}"


def _first_conv_parent(model):
    """(module, attribute name) holding the backbone's first convolution."""
    body = model.backbone.body
    if hasattr(body, "conv1"):  # ResNet
        return body, "conv1"
    return body["0"], "0"  # MobileNetV3: Conv2dNormActivation's first module


def adapt_first_conv(model, in_channels: int) -> None:
    """Give the backbone's first convolution ``in_channels`` inputs (see module docstring)."""
    import torch

    parent, name = _first_conv_parent(model)
    conv = getattr(parent, name) if not name.isdigit() else parent[int(name)]
    if conv.in_channels == in_channels:
        return
    new = torch.nn.Conv2d(in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                          conv.dilation, conv.groups, conv.bias is not None)
    with torch.no_grad():
        mean_kernel = conv.weight.mean(dim=1, keepdim=True)
        new.weight.copy_(mean_kernel.repeat(1, in_channels, 1, 1) * (conv.in_channels / in_channels))
        if conv.bias is not None:
            new.bias.copy_(conv.bias)
    if name.isdigit():
        parent[int(name)] = new
    else:
        setattr(parent, name, new)


def load_local_weights(model, path: str | Path) -> dict:
    """Copy tensors of a local weights file into ``model`` where names and shapes match.

    ``path`` may be a plain state dict (torchvision's ``*.pth``) or a moldsim checkpoint.
    Returns ``{"loaded": n, "skipped": [names]}``; ConfigError if nothing matched.
    """

    p = Path(path)
    obj = _torch_load(p, "weights file", "weights")
    state = obj.get("state_dict", obj) if isinstance(obj, dict) else None
    if not isinstance(state, dict):
        raise ConfigError(f"{p}: not a state dict or moldsim checkpoint")
    own = model.state_dict()
    matched = {k: v for k, v in state.items() if k in own and tuple(own[k].shape) == tuple(v.shape)}
    if not matched:
        raise ConfigError(f"{p}: no tensor matches the model's names and shapes")
    model.load_state_dict(matched, strict=False)
    return {"loaded": len(matched), "skipped": sorted(set(state) - set(matched))}


def build_model(arch: str, num_classes: int, in_channels: int, image_mean, image_std, image_size: int,
                weights: str | Path | None = None, **detector_kwargs):
    """A Faster R-CNN for ``num_classes`` foreground classes (background added here).

    Parameters
    ----------
    arch : "r50" or "mobilenet".
    num_classes : number of object classes, without background.
    in_channels : channels of the representation (1, 3 or 4).
    image_mean, image_std : per-channel normalisation (``in_channels`` values each).
    image_size : longer side of the input, px (the transform's min_size = max_size). Inputs
        come already resized (:mod:`detector.dataset`), so in training the transform does
        not resize (torchvision's ``_skip_resize``: random windows keep their scale); in
        inference its resize of a full frame at ``image_size`` is the identity.
    weights : optional local weights file (nothing is ever downloaded).
    detector_kwargs : passed to torchvision's ``FasterRCNN`` (e.g. ``rpn_post_nms_top_n_test``,
        ``box_batch_size_per_image``: on a CPU the box head's cost grows with the number
        of proposals, not with the image size). Stored in checkpoints.
    """
    import torchvision.models.detection as det

    if arch not in ARCHITECTURES:
        raise ConfigError(f"model: must be one of {', '.join(ARCHITECTURES)}, got {arch!r}")
    if len(image_mean) != in_channels or len(image_std) != in_channels:
        raise ValueError(f"image_mean/std need {in_channels} values, got {len(image_mean)}/{len(image_std)}")
    builder = getattr(det, ARCHITECTURES[arch])
    model = builder(weights=None, weights_backbone=None, num_classes=num_classes + 1,
                    image_mean=[float(v) for v in image_mean], image_std=[float(v) for v in image_std],
                    min_size=int(image_size), max_size=int(image_size), _skip_resize=True, **detector_kwargs)
    if weights is not None:
        load_local_weights(model, weights)
    adapt_first_conv(model, in_channels)
    return model


def save_checkpoint(path: str | Path, model, meta: dict) -> None:
    """Write ``model``'s weights with ``meta`` (architecture, representation, ...)."""
    import torch
    import torchvision

    required = ("model", "representation", "image_size", "class_names", "category_ids", "in_channels",
                "image_mean", "image_std", "demosaic")
    missing = [k for k in required if k not in meta]
    if missing:
        raise ValueError(f"checkpoint meta lacks {missing}")
    payload = {"format": CHECKPOINT_FORMAT, "moldsim_version": __version__, "torch_version": str(torch.__version__),
               "torchvision_version": str(torchvision.__version__), **meta, "state_dict": model.state_dict()}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(path) + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def _torch_load(p: Path, missing: str, unreadable: str):
    """``torch.load`` on the CPU (tensors only), with one-line errors naming the file."""
    import torch

    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ConfigError(f"{p}: {missing} not found") from None
    except Exception as exc:
        raise ConfigError(f"{p}: cannot read {unreadable} ({_first_line(exc)})") from None


def load_checkpoint(path: str | Path):
    """``(model in eval mode, meta)`` from a checkpoint written by :func:`save_checkpoint`."""

    p = Path(path)
    obj = _torch_load(p, "checkpoint", "checkpoint")
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"{p}: format: not a {CHECKPOINT_FORMAT} checkpoint")
    meta = {k: v for k, v in obj.items() if k != "state_dict"}
    model = build_model(meta["model"], len(meta["class_names"]), int(meta["in_channels"]), meta["image_mean"],
                        meta["image_std"], int(meta["image_size"]), **meta.get("detector_kwargs", {}))
    model.load_state_dict(obj["state_dict"])
    model.eval()
    return model, meta
