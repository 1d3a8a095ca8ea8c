"""The options the ``moldsim`` commands share: one flag for one meaning, with one help
text (:data:`HELP`), and their choices taken from the library's own names
(:mod:`detector.names`, :mod:`moldsim.dataset_format`; both pure Python, so ``moldsim
--help`` stays fast).

A flag that was renamed keeps working for one release as a hidden alias
(:func:`deprecated_alias`) that prints one deprecation line to stderr.

Usage in a command module::

    @options.image()
    @options.method()
    @options.deprecated_alias("--margin-px", "--box-margin", "box_margin", type=float)
"""

from __future__ import annotations

import click
from click.core import ParameterSource

from detector import names
from moldsim.dataset_format import LAYOUTS

#: Help text of every shared flag; a command may add one sentence after it (its default).
HELP = {
    "--image": "Polarimetric image the centre refiner works on: Stokes s0/s1/s2 (DN), dolp (0-1), aolp "
               "(degrees), i0..i135 (DN).",
    "--method": "Centre refiner: model (ours: least-squares cross-model fit with covariance, near the CRLB) or "
                "hough (the paper's algorithm).",
    "--box-margin": "Grow each box by this many per-angle px on every side before refining.",
    "--arch": "Faster R-CNN backbone: r50 = ResNet-50-FPN (the paper's); mobilenet = MobileNetV3-Large-FPN "
              "(CPU-friendly).",
    "--camera": "Camera YAML (assets/cameras/*.yaml) for raw files; default: a sample folder's meta.json, else "
                "the shipped camera of the file's size.",
    "--view": "Give the model refiner each capture's view (camera and panel pose: a sample's meta.json, or "
              "--view-file), which predicts each marker's projected height vector (px) so that the centre is "
              "the top face's; --no-view keeps the 2-D cross fit (its centre lies on the visible wall, 1-3 px "
              "from the top face's off-axis), for comparison.",
    "--view-file": "JSON/YAML with a meta.json's camera (K_per_angle, distortion, world_to_camera; mm) and scene "
                   "(panel.curvature_radius_mm, markers.geometry) fields: the view of a real capture, for every "
                   "capture. Without camera.world_to_camera (a calibrated camera, pose unknown) the panel's pose is "
                   "fitted to the markers' sizes on S0 (3 or more markers).",
    "--tolerance": "Accurate-centre tolerance tau, per-angle px (one value per 2x2 superpixel; 0.5 px = one "
                   "sensor pixel).",
    "--no-crlb": "Skip the Cramer-Rao bounds (faster).",
    "--demosaic": "superpixel: one value per 2x2 superpixel, each angle at its own +-0.25 px offset; bilinear: "
                  "all angles interpolated onto the superpixel centres.",
    "--executor": "Where the samples run: a local process pool, or Ray (each sample a task declaring its cores "
                  "and memory; docs/scale_out.md). The bytes are the same either way.",
    "--address": "Ray cluster to join (ray://head:10001, or 'auto' on a cluster node); default: a local Ray "
                 "instance for this command.",
    "--tta": "Faster R-CNN only. Test-time augmentation: also detect on the frame's three mirror images "
             "(polarization mirrored with them) and fuse the boxes; about 4x the time.",
    "--layout": "full: every burst frame a PNG, float32 Stokes; compact: raw.png + mean_e.exr (the burst "
                "regenerated on read, byte-identical: simgen.storage.read_frames), float16 Stokes.",
    "--set": "Override a field of the YAML file (KEY=VALUE, the value in YAML), e.g. --set render.spp=64; "
             "repeatable.",
    "--no-progress": "No progress bars.",
    "--dot-box-partner": "Fast detector: weights of a second fast detector whose dot boxes are fused with the "
                         "model's (each dot's box the mean of the two; the partner's scores decide nothing; "
                         "docs/fast_detector.md). Default: the weights' own partner (the shipped weights: "
                         "assets/detector/fast_centrenet_s2.pt).",
    "--no-dot-box-partner": "Fast detector: no dot-box partner (the network's own dot boxes).",
}


def _help(flag: str, note: str | None) -> str:
    return HELP[flag] + (f" {note}" if note else "")


#: Help of train's ``--image``: the network's input, one image or a stack of them.
NETWORK_IMAGE_HELP = ("Network input: one polarimetric image (s0, s1, s2, dolp, aolp, i0..i135) or a stack of them "
                      "(int3, int4, stokes, hsl, pauli, poincare; paper Table 1, docs/detector.md).")


def network_image(default: str = "dolp"):
    """train's ``--image``: the representation the network sees."""
    return click.option("--image", "representation", type=click.Choice(list(names.REPRESENTATIONS)),
                        default=default, show_default=True, callback=_take_alias, help=NETWORK_IMAGE_HELP)


def image(*, multiple: bool = False, choices=names.SINGLE_IMAGES, default="dolp", note: str | None = None,
          param: str = "image"):
    """``--image``: the image refined (repeatable with ``multiple``)."""
    kw = {"multiple": True} if multiple else {"default": default, "show_default": default is not None}
    return click.option("--image", param, type=click.Choice(list(choices)), callback=_take_alias,
                        help=_help("--image", note), **kw)


def method(*, multiple: bool = False, default="model", note: str | None = None, param: str = "method"):
    """``--method``: the centre refiner (repeatable with ``multiple``)."""
    kw = {"multiple": True} if multiple else {"default": default, "show_default": default is not None}
    return click.option("--method", param, type=click.Choice(list(names.REFINE_METHODS)),
                        help=_help("--method", note), **kw)


def box_margin(param: str = "box_margin"):
    return click.option("--box-margin", param, type=click.FloatRange(min=0), default=0.0, show_default=True,
                        callback=_take_alias, help=HELP["--box-margin"])


def arch(default: str = "r50", note: str | None = None):
    return click.option("--arch", "arch", type=click.Choice(list(names.ARCHITECTURES)), default=default,
                        show_default=True, callback=_take_alias, help=_help("--arch", note))


def camera():
    return click.option("--camera", "camera_path", type=click.Path(exists=True, dir_okay=False), default=None,
                        help=HELP["--camera"])


def view(default: bool | None = True, note: str | None = None):
    return click.option("--view/--no-view", "use_view", default=default, show_default=default is not None,
                        help=_help("--view", note))


def view_file():
    return click.option("--view-file", type=click.Path(exists=True, dir_okay=False), default=None,
                        help=HELP["--view-file"])


def tolerance():
    return click.option("--tolerance", type=click.FloatRange(min=0, min_open=True), default=0.5, show_default=True,
                        help=HELP["--tolerance"])


def no_crlb():
    return click.option("--no-crlb", is_flag=True, help=HELP["--no-crlb"])


def demosaic():
    return click.option("--demosaic", type=click.Choice(list(names.DEMOSAIC_METHODS)), default="superpixel",
                        show_default=True, help=HELP["--demosaic"])


def executor():
    return click.option("--executor", type=click.Choice(["local", "ray"]), default="local", show_default=True,
                        help=HELP["--executor"])


def address():
    return click.option("--address", default=None, metavar="ADDR", help=HELP["--address"])


def tta():
    return click.option("--tta", is_flag=True, help=HELP["--tta"])


def layout():
    return click.option("--layout", type=click.Choice(list(LAYOUTS)), default=LAYOUTS[0], show_default=True,
                        help=HELP["--layout"])


def overrides(note: str | None = None):
    return click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help=_help("--set", note))


def no_progress():
    return click.option("--no-progress", is_flag=True, help=HELP["--no-progress"])


def dot_box_partner():
    """``--dot-box-partner PATH`` and ``--no-dot-box-partner`` (parameters ``dot_box_partner``,
    ``no_dot_box_partner``; :func:`partner_choice` turns them into the FastDetector argument)."""
    def decorate(f):
        f = click.option("--no-dot-box-partner", is_flag=True, help=HELP["--no-dot-box-partner"])(f)
        return click.option("--dot-box-partner", type=click.Path(exists=True, dir_okay=False), default=None,
                            help=HELP["--dot-box-partner"])(f)
    return decorate


def partner_choice(path, off: bool):
    """The ``dot_box_partner`` of :class:`detector.fast.pipeline.FastDetector`: the path, False
    (``--no-dot-box-partner``) or None (the weights' own); both flags: a one-line error."""
    if path is not None and off:
        from moldsim.errors import ConfigError

        raise ConfigError("--dot-box-partner and --no-dot-box-partner: give one")
    return False if off else path


_ALIAS_KEY = "moldsim.deprecated_alias"


def deprecated_alias(old: str, new: str, param: str, **kwargs):
    """A hidden option ``old`` that stands for ``new`` (whose click parameter is named
    ``param``) for one release: it prints ``moldsim: warning: OLD is deprecated ...; use
    NEW`` to stderr and gives its value to ``new`` (which must use the ``_take_alias``
    callback: the shared options here do). ``kwargs``: click option settings of the old
    flag (type, multiple, ...)."""

    def callback(ctx, _param, value):
        if ctx.get_parameter_source(_param.name) in (None, ParameterSource.DEFAULT):
            return
        click.echo(f"moldsim: warning: {old} is deprecated and will be removed in the next release; use {new}",
                   err=True)
        if param in ctx.params:  # ``new`` was processed already: it came first on the command line
            if ctx.get_parameter_source(param) is ParameterSource.COMMANDLINE:
                raise click.UsageError(f"{old} and {new} mean the same; give {new} only", ctx)
            ctx.params[param] = value
        else:
            ctx.meta.setdefault(_ALIAS_KEY, {})[param] = value

    return click.option(old, f"_deprecated_{param}", hidden=True, expose_value=False, callback=callback, **kwargs)


def _take_alias(ctx, param, value):
    """Callback of an option that a deprecated alias may stand for: the alias's value
    wins over the option's default."""
    given = ctx.meta.get(_ALIAS_KEY, {})
    if param.name in given:
        if ctx.get_parameter_source(param.name) is ParameterSource.COMMANDLINE:
            raise click.UsageError(f"{param.opts[0]} given twice (once by its old name)", ctx)
        return given.pop(param.name)
    return value
