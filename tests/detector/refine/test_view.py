"""How the refiners' image follows the view (:func:`detector.refine.view.resolve_refine_image`)."""

from __future__ import annotations


def test_auto_refines_on_the_mosaic_only_with_the_full_view_and_the_model():
    """``moldsim detect``'s and ``moldsim refine``'s default ``--image auto``: the raw-mosaic
    fit where the model refiner has the capture's camera and panel pose, DoLP without a view,
    with intrinsics alone (pose unknown) or with hough; an image asked for by name is kept."""
    from types import SimpleNamespace

    from detector.refine import resolve_refine_image

    full, intrinsics = SimpleNamespace(world_to_camera=None, K=None), SimpleNamespace(K=None)
    assert resolve_refine_image("auto", "model", full) == "mosaic"
    assert [resolve_refine_image("auto", m, v) for m, v in (("model", None), ("model", intrinsics),
                                                             ("hough", full))] == ["dolp"] * 3
    assert resolve_refine_image("s0", "model", full) == "s0"
