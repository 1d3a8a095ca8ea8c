"""Acceptance of the polarization-preserving rotation against a physically rolled camera.

Renders one scene with simgen with the camera rolled by alpha about its optical axis and
checks that rotating the unrolled render with the polarization-based rotation (Eq. 6
on the intensities, then the geometric rotation) lands within 3 deg of the rolled
render's AoLP on marker pixels while the conventional rotation is off by alpha (so at
least alpha / 3 deg times closer: 5x at 15 deg, 30x at 90 deg), and closer in the
linear polarization vector (S1, S2) (whose error is dominated by resampling the thin,
polarized marker walls, which both rotations share).

DoLP is the exception: Eq. 6 rotates (S1, S2) and keeps S1^2 + S2^2, so both rotations
give the *same* DoLP (the issue asked for 2x there too; no rotation of the intensities
can deliver it). The test checks that invariance instead.
"""

import numpy as np
import pytest

from moldsim.conventions import aolp_deg, dolp, intensity_at

pytestmark = pytest.mark.render

ROLLS = (15.0, 30.0, 45.0, 90.0)
SCENE = {
    "markers": {"layout": "explicit", "explicit": [
        {"shape": "cross", "position_mm": [0, 0], "rotation_deg": 10},
        {"shape": "cross", "position_mm": [28, -18], "rotation_deg": 35},
        {"shape": "cross", "position_mm": [-25, 20], "rotation_deg": 60}]},
    "camera": {"lens": {"distortion": {"k1": 0.0}}},
    "pose": {"distance_mm": 320},
    # 48 LEDs: every roll tested maps the ring onto itself, so lighting rolls with the camera.
    "lighting": {"ring": {"led_count": 48, "power_w": 0.01, "beam_angle_deg": 40}},
    "render": {"resolution_scale": 0.25, "spp": 16, "marker_spp": None},  # as measured (README)
}


def _intensities(stokes_dn):
    s0, s1, s2 = stokes_dn.astype(np.float64)
    return np.stack([intensity_at(s0, s1, s2, a) for a in (0, 45, 90, 135)])


def _dolp_aolp(i):
    s0 = 0.5 * i.sum(0)
    s1, s2 = i[0] - i[2], i[1] - i[3]
    return np.nan_to_num(dolp(s0, s1, s2)), aolp_deg(s1, s2)


@pytest.fixture(scope="module")
def renders(renderer):
    from simgen.pipeline import render_sample
    from simgen.scenario import scenario_from_dict

    out = {}
    for roll in (0.0, *ROLLS):
        tree = {**SCENE, "pose": {**SCENE["pose"], "roll_deg": roll}}
        res = render_sample(scenario_from_dict(tree), 0, 0)
        out[roll] = (_intensities(res.stokes_dn), res.labels)
    return out


@pytest.mark.parametrize("alpha", ROLLS)
def test_polarization_rotation_matches_a_rolled_camera(renders, alpha):
    from detector.augment import apply_params

    base, _ = renders[0.0]
    truth, labels = renders[alpha]
    d_true, a_true = _dolp_aolp(truth)
    # Rolling the camera by +alpha turns the image content by -alpha.
    common = {"flip_h": False, "flip_v": False, "image_angle_deg": -alpha, "pol_flip": False}
    none = np.zeros((0, 2)), np.zeros((0, 4))
    conv = apply_params(base, *none, {**common, "pol_angle_deg": 0.0}).intensities
    polar = apply_params(base, *none, {**common, "pol_angle_deg": -alpha}).intensities
    markers = labels > 0
    assert markers.sum() > 200
    polarized = markers & (d_true > 0.05)
    errors = {}
    for name, img in (("conventional", conv), ("polar", polar)):
        img = img.astype(np.float64)
        d, a = _dolp_aolp(img)
        da = np.abs((a - a_true + 90.0) % 180.0 - 90.0)
        p_err = np.hypot(img[0] - img[2] - (truth[0] - truth[2]), img[1] - img[3] - (truth[1] - truth[3]))
        p_rel = p_err[markers].mean() / np.hypot(truth[0] - truth[2], truth[1] - truth[3])[markers].mean()
        errors[name] = (np.mean(np.abs(d - d_true)[markers]), np.mean(da[polarized]), p_rel)
    (dc, ac, ic), (dp, ap, ip) = errors["conventional"], errors["polar"]
    print(f"roll {alpha}: AoLP MAE conventional {ac:.2f} deg, polar {ap:.2f} deg; (S1, S2) error (relative) "
          f"conventional {ic:.4f}, polar {ip:.4f}; DoLP MAE both {dc:.4f} / {dp:.4f}")
    # The conventional rotation leaves the polarization unturned: every AoLP is off by alpha
    # (known answer, within 5 %). The polarization rotation's error is the floor set by
    # resampling the thin walls and the renders' Monte Carlo noise (measured 0.95-2.32 deg):
    # at most 3 deg, so the ratio docs/detector.md quotes is asserted >= alpha / 3 deg.
    assert ac == pytest.approx(alpha, rel=0.05)
    assert ap <= 3.0
    assert ip < ic
    assert dp == pytest.approx(dc, rel=1e-3, abs=1e-5)  # DoLP is invariant under Eq. 6
