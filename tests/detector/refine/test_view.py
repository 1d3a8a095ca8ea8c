"""The view (:mod:`detector.refine.view`): which image the refiners use with it, and a crop's view."""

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


def test_a_shifted_view_sees_a_crop_as_the_view_sees_the_image():
    """:func:`shifted_view` of a crop at per-angle ``(ox, oy)``: a world point projects to
    its image position minus ``(ox, oy)`` (distortion included: OpenCV's applies before
    the principal point), and the crop's height vector at the shifted place is the image's;
    a view the same everywhere (LocalView) and None come back as they are."""
    import math

    import numpy as np

    from detector.refine.view import CameraIntrinsics, LocalView, MarkerDims, MarkerView, shifted_view

    rot = np.array([[1, 0, 0], [0, math.cos(0.4), -math.sin(0.4)], [0, math.sin(0.4), math.cos(0.4)]])
    w2c = np.eye(4)
    w2c[:3, :3], w2c[:3, 3] = rot, [5.0, -3.0, 550.0]
    K = np.array([[4200.0, 0, 1020.0], [0, 4200.0, 760.0], [0, 0, 1]])
    view = MarkerView(K, np.array([-0.1, 0.02, 0.0, 0.0, 0.0]), w2c, None, MarkerDims())
    crop = shifted_view(view, 300.0, 125.0)
    points = np.array([[0.0, 0.0, 0.0], [40.0, -25.0, 0.0], [-60.0, 30.0, 1.5]])
    np.testing.assert_allclose(crop.project(points), view.project(points) - [300.0, 125.0], atol=1e-9)
    x, y = view.project(points[1:2])[0]
    np.testing.assert_allclose(crop.height_vector(x - 300.0, y - 125.0), view.height_vector(x, y), atol=1e-9)
    assert view.K[0, 2] == 1020.0  # the original is not changed
    intrinsics = shifted_view(CameraIntrinsics(K, view.dist, view.dims), 300.0, 125.0)
    np.testing.assert_allclose(intrinsics.K[:2, 2], [720.0, 635.0])
    local = LocalView((1.0, -0.5), 3.3)
    assert shifted_view(local, 300.0, 125.0) is local and shifted_view(None, 1.0, 2.0) is None
