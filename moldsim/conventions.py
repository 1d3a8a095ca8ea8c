"""The coordinate, mosaic and Stokes conventions of moldsim, stated once.

Every other module that depends on a convention imports it from here and says so in a
"Convention:" paragraph. This module is pure numpy: ``simgen`` and ``detector`` both
import it without importing each other.

Convention: pixels
    Pixel coordinates are ``(x, y)``, x to the right, y down, and an **integer coordinate
    is the centre of a pixel**: pixel ``(0, 0)`` covers ``[-0.5, 0.5) x [-0.5, 0.5)``.
    Mitsuba's film puts pixel ``i`` on ``[i, i + 1)``, so ``x_ours = x_mitsuba - 0.5``.

Convention: frames
    The *mosaic* frame has one value per sensor pixel. The *per-angle* frame (the
    default one, used by annotations) has one value per 2x2 polarizer superpixel:
    superpixel ``(i, j)`` (column ``i``, row ``j``) is centred at mosaic
    ``(2 i + 0.5, 2 j + 0.5)``. Inside a superpixel the four polarizer pixels sit at
    their own offsets (+-0.5 mosaic px, +-0.25 per-angle px) from that centre.

Convention: mosaic layout
    A layout is a 2x2 tuple of polarizer angles in degrees, ``layout[row][col]``, for
    the superpixel whose top-left sensor pixel is ``(0, 0)``. The Sony IMX250MZR /
    IMX253MZR layout as documented is ``((90, 45), (135, 0))``.

Convention: Stokes
    The Stokes frame's x axis is image right; angles (AoLP, polarizer angles, rotations)
    are counter-clockwise **as seen by the viewer of the image**, i.e. from +x towards
    image up (-y). A polarization direction at angle theta points along
    ``(cos theta, -sin theta)`` in ``(x, y-down)`` pixel coordinates. AoLP is in
    ``[0, 180)`` degrees. This is Mitsuba's ``stokes`` integrator convention (SPIE).
    Equations (theta = polarizer angle; tested in tests/moldsim/test_conventions.py):

    1. ``S0 = (I0 + I45 + I90 + I135) / 2``, ``S1 = I0 - I90``, ``S2 = I45 - I135``
    2. ``I(theta) = (S0 + S1 cos 2theta + S2 sin 2theta) / 2``
    3. ``I0 + I90 = I45 + I135 = S0``
    4. ``AoLP = atan2(S2, S1) / 2``
    5. ``DoLP = sqrt(S1^2 + S2^2) / S0``
    6. a sensor rotated about its optical axis by alpha sees
       ``S1' = S1 cos 2alpha + S2 sin 2alpha``, ``S2' = -S1 sin 2alpha + S2 cos 2alpha``
    7. a horizontal or vertical image flip maps AoLP -> -AoLP (swap I45 and I135).
"""

from __future__ import annotations

import numpy as np

#: Sony IMX250MZR / IMX253MZR polarizer layout as documented (``layout[row][col]``).
SONY_MOSAIC_LAYOUT: tuple[tuple[int, int], tuple[int, int]] = ((90, 45), (135, 0))

#: Offset between Mitsuba's continuous film coordinate and ours (see module docstring).
MITSUBA_FILM_OFFSET = 0.5

POLARIZER_ANGLES = (0, 45, 90, 135)


def check_layout(layout) -> tuple[tuple[int, int], tuple[int, int]]:
    """Validate a 2x2 mosaic layout holding each of 0, 45, 90, 135 once.

    Parameters
    ----------
    layout : sequence of 2 sequences of 2 ints (degrees), ``layout[row][col]``.

    Returns
    -------
    The layout as a tuple of tuples of int. Raises ``ValueError`` otherwise.
    """
    try:
        rows = tuple(tuple(int(a) for a in row) for row in layout)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"mosaic layout must be 2x2 angles in degrees, got {layout!r}") from exc
    if len(rows) != 2 or any(len(r) != 2 for r in rows):
        raise ValueError(f"mosaic layout must be 2x2, got {layout!r}")
    if sorted(a for r in rows for a in r) != list(POLARIZER_ANGLES):
        raise ValueError(f"mosaic layout must hold 0, 45, 90 and 135 once each, got {layout!r}")
    return rows  # type: ignore[return-value]


def polarizer_angle_map(layout, height: int, width: int) -> np.ndarray:
    """Polarizer angle (degrees) of every sensor pixel of a mosaic.

    Parameters
    ----------
    layout : 2x2 layout (see module docstring).
    height, width : mosaic size in sensor pixels (even).

    Returns
    -------
    angles : (height, width) float64 array of 0/45/90/135.
    """
    rows = np.asarray(check_layout(layout), dtype=np.float64)
    reps = (-(-height // 2), -(-width // 2))
    return np.tile(rows, reps)[:height, :width]


def angle_position_in_superpixel(layout, angle: int) -> tuple[int, int]:
    """``(row, col)`` of the pixel carrying polarizer ``angle`` inside a superpixel."""
    rows = check_layout(layout)
    for r in range(2):
        for c in range(2):
            if rows[r][c] == angle:
                return r, c
    raise ValueError(f"angle {angle} not in layout {layout!r}")


def angle_offset_per_angle(layout, angle: int) -> tuple[float, float]:
    """Offset ``(dx, dy)`` in per-angle pixels of polarizer ``angle``'s pixel from its
    superpixel centre (each of +-0.25)."""
    r, c = angle_position_in_superpixel(layout, angle)
    return (c - 0.5) / 2.0, (r - 0.5) / 2.0


def mosaic_to_per_angle(x, y):
    """Map mosaic pixel coordinates to per-angle coordinates: ``((x - 0.5)/2, (y - 0.5)/2)``."""
    return (np.asarray(x, dtype=np.float64) - 0.5) / 2.0, (np.asarray(y, dtype=np.float64) - 0.5) / 2.0


def per_angle_to_mosaic(x, y):
    """Inverse of :func:`mosaic_to_per_angle`: superpixel ``(i, j)`` -> ``(2i + 0.5, 2j + 0.5)``."""
    return 2.0 * np.asarray(x, dtype=np.float64) + 0.5, 2.0 * np.asarray(y, dtype=np.float64) + 0.5


# --- Stokes ------------------------------------------------------------------------------

def stokes_from_intensities(i0, i45, i90, i135):
    """Equation 1: ``(S0, S1, S2)`` from the four polarizer intensities (same shapes)."""
    i0, i45, i90, i135 = (np.asarray(a, dtype=np.float64) for a in (i0, i45, i90, i135))
    return (i0 + i45 + i90 + i135) / 2.0, i0 - i90, i45 - i135


def intensity_at(s0, s1, s2, theta_deg):
    """Equation 2: intensity behind an ideal linear polarizer at ``theta_deg``."""
    t = np.deg2rad(np.asarray(theta_deg, dtype=np.float64))
    return 0.5 * (np.asarray(s0) + np.asarray(s1) * np.cos(2 * t) + np.asarray(s2) * np.sin(2 * t))


def aolp_deg(s1, s2):
    """Equation 4: angle of linear polarization in degrees, in ``[0, 180)``."""
    a = 0.5 * np.rad2deg(np.arctan2(np.asarray(s2, dtype=np.float64), np.asarray(s1, dtype=np.float64)))
    a = np.mod(a, 180.0)
    return np.where(a >= 180.0, 0.0, a)


AOLP_CONVENTIONS = ("image", "facing-source")


def aolp_facing_source_deg(aolp_image_deg):
    """AoLP counted counter-clockwise as seen by an observer *facing the light source*
    (looking into the beam, the usual sense of a polarizer's angle mark), in ``[0, 180)``.

    Convention: Stokes
        The library's AoLP (Eq. 4) is counter-clockwise as seen by the viewer of the image,
        who looks along the beam. Facing the beam reverses the sense of rotation while a
        horizontal line stays horizontal, so ``AoLP_facing = -AoLP_image (mod 180)``. The
        hand-labelled polarizer filters of the real IMX250MZR capture follow this sense
        (docs/detector.md, tests/detector/test_real_captures.py).
    """
    a = np.mod(-np.asarray(aolp_image_deg, dtype=np.float64), 180.0)
    return np.where(a >= 180.0, 0.0, a)


def dolp(s0, s1, s2):
    """Equation 5: degree of linear polarization; NaN where ``S0 <= 0``."""
    s0 = np.asarray(s0, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.hypot(s1, s2) / s0
    return np.where(s0 > 0, d, np.nan)


def rotate_stokes(s1, s2, alpha_deg):
    """Equation 6: ``(S1', S2')`` seen by a sensor rotated by ``alpha_deg`` about its axis
    (AoLP' = AoLP - alpha)."""
    a = np.deg2rad(2.0 * np.asarray(alpha_deg, dtype=np.float64))
    s1 = np.asarray(s1, dtype=np.float64)
    s2 = np.asarray(s2, dtype=np.float64)
    return s1 * np.cos(a) + s2 * np.sin(a), -s1 * np.sin(a) + s2 * np.cos(a)


def polarization_direction(theta_deg):
    """Unit vector ``(dx, dy)`` in pixel coordinates (y down) of a polarization at
    ``theta_deg`` (counter-clockwise as seen by the viewer)."""
    t = np.deg2rad(np.asarray(theta_deg, dtype=np.float64))
    return np.cos(t), -np.sin(t)
