"""Test-time augmentation: mirrored Stokes, boxes mapped back, box fusion, and a detector
that sees the same marker in all four mirror images."""

import numpy as np
import pytest
import torch

from detector.augment import apply_geometry, flip_polarization
from detector.tta import detect_mirrored, fuse_detections, mirror_stokes, unmirror_boxes
from moldsim.conventions import intensity_at, stokes_from_intensities


def random_stokes(rng, h=9, w=12):
    s0 = rng.uniform(50, 100, (h, w))
    p, aolp = rng.uniform(0, 0.8, (h, w)), rng.uniform(0, np.pi, (h, w))
    return s0, s0 * p * np.cos(2 * aolp), s0 * p * np.sin(2 * aolp)


@pytest.mark.parametrize("hor, ver", [(True, False), (False, True), (True, True)])
def test_mirrored_stokes_match_the_polarization_preserving_flip(rng, hor, ver):
    s0, s1, s2 = random_stokes(rng)
    stack = np.stack([intensity_at(s0, s1, s2, t) for t in (0.0, 45.0, 90.0, 135.0)])
    # the augmentation's physically consistent flip: intensities changed once per mirror, then the geometry
    flipped = flip_polarization(stack) if hor != ver else stack
    moved = apply_geometry(flipped, np.zeros((0, 2)), np.zeros((0, 4)), hor, ver, 0.0).intensities
    want = stokes_from_intensities(*moved)
    for got, exp in zip(mirror_stokes(s0, s1, s2, hor, ver), want):
        np.testing.assert_allclose(got, exp, atol=1e-4)  # the warp runs in float32


def test_a_single_mirror_sends_aolp_to_minus_aolp(rng):
    s0, s1, s2 = random_stokes(rng)
    m0, m1, m2 = mirror_stokes(s0, s1, s2, True, False)
    aolp = np.degrees(0.5 * np.arctan2(s2, s1)) % 180
    aolp_m = np.degrees(0.5 * np.arctan2(m2, m1)) % 180
    np.testing.assert_allclose((aolp_m[:, ::-1] + aolp) % 180, 0, atol=1e-9)  # AoLP' = -AoLP at the mirrored pixel
    np.testing.assert_allclose(np.hypot(m1, m2) / m0, (np.hypot(s1, s2) / s0)[:, ::-1])  # DoLP moves unchanged


def test_boxes_of_a_mirrored_frame_map_back_onto_the_object():
    h, w = 30, 40
    mask = np.zeros((h, w), bool)
    mask[5:12, 21:33] = True
    def box(m):
        ys, xs = np.nonzero(m)
        return np.array([[xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5]])  # edges: half-integers
    for hor, ver in [(True, False), (False, True), (True, True)]:
        mirrored = mask[:, ::-1] if hor else mask
        mirrored = mirrored[::-1] if ver else mirrored
        np.testing.assert_allclose(unmirror_boxes(box(mirrored), w, h, hor, ver), box(mask))


def test_fusion_averages_agreeing_boxes_and_keeps_the_rest():
    boxes = np.array([[10, 10, 30, 30], [12, 10, 32, 30], [100, 100, 120, 120], [11, 10, 31, 30]], float)
    scores = np.array([0.9, 0.3, 0.8, 0.6])
    labels = np.array([1, 1, 1, 2])
    b, s, lab = fuse_detections(boxes, scores, labels, n_passes=2)
    assert len(b) == 3  # the two label-1 boxes at (10..32) fuse; the label-2 box stays apart
    k = int(np.flatnonzero((lab == 1) & (b[:, 0] < 50))[0])
    np.testing.assert_allclose(b[k], (0.9 * boxes[0] + 0.3 * boxes[1]) / 1.2)
    assert s[k] == pytest.approx(0.6) and sorted(s.tolist(), reverse=True) == s.tolist()
    assert s[lab == 2][0] == pytest.approx(0.3)
    empty = fuse_detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, int), 4)
    assert [len(a) for a in empty] == [0, 0, 0]


class BrightestRegion(torch.nn.Module):
    """A stand-in detector: one box around the input pixels above half their maximum."""

    def __init__(self):
        super().__init__()
        self.dummy = torch.nn.Parameter(torch.zeros(1))

    def forward(self, images):
        outs = []
        for img in images:
            ys, xs = torch.nonzero(img[0] > img[0].max() / 2, as_tuple=True)
            b = torch.tensor([[xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5]], dtype=torch.float32)
            outs.append({"boxes": b, "scores": torch.tensor([0.8]), "labels": torch.tensor([1])})
        return outs


def test_detect_mirrored_finds_the_object_once_where_it_is(rng):
    h, w = 48, 64
    s0 = np.full((h, w), 100.0)
    s1, s2 = np.zeros((h, w)), np.zeros((h, w))
    s2[10:20, 30:44] = 60.0  # a polarized patch (AoLP 45 deg) off-centre: mirrors move it
    out = detect_mirrored(BrightestRegion(), "dolp", s0, s1, s2)
    assert out["boxes"].shape == (1, 4)
    np.testing.assert_allclose(out["boxes"][0].numpy(), [29.5, 9.5, 43.5, 19.5])
    assert float(out["scores"][0]) == pytest.approx(0.8)  # found in all four passes
