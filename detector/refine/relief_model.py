"""The relief model's design matrix, residual and exact variable-projection Jacobian.

The model is described in :mod:`detector.refine.relief` (strips of the top face, walls,
caps, halos and mirrors across each bar; amplitudes solved for at every evaluation). Here:
its columns (:data:`LINEAR_NAMES`), written once for floats and for
:class:`~detector.refine._dual.Dual` numbers (forward-mode derivatives by the nonlinear
parameters), and :class:`_Relief`, the model of one crop: design matrix, amplitudes and
residual, and the residual's Jacobian (Golub-Pereyra), by numpy or by the compiled kernel
(:mod:`detector.refine._numba.relief`, :func:`relief_kernel`).

Convention: pixels
    From :mod:`moldsim.conventions`: x right, y down, integer = pixel centre; ``X, Y`` are
    crop-local pixel-centre coordinates (the caller's reference point subtracted).
"""

from __future__ import annotations

import numpy as np

from detector.refine import _dual as dual
from detector.refine._dual import Dual
from detector.refine.backend import BACKENDS, kernels
from detector.refine.pixel_map import PixelMap
from detector.refine.view import BarGeometry, MarkerDims
from moldsim import conventions  # noqa: F401  (the pixel convention cited above)

#: the amplitudes solved for at each evaluation, in the order of the design matrix
LINEAR_NAMES = ("a", "gx", "gy", "top", "wall1+", "wall1-", "wall2+", "wall2-", "cap1+", "cap1-", "cap2+", "cap2-",
                "halo1+", "halo1-", "halo2+", "halo2-", "mirror1+", "mirror1-", "mirror2+", "mirror2-")
#: with a PixelMap, a fixed ridge on the features (and the S0 plane) of this fraction of the
#: largest a column's diagonal can be (n / 4): the cells' projection leaves some strips
#: (halos, the S0 plane) with a tiny residue whose amplitudes, and their derivatives, blew up
#: (a centre's Jacobian column of 1e17 on make demo's renders at the 1e-9 ridge)
CELL_RIDGE = 1e-4
#: a Jacobian column whose norm is at most this fraction of the largest one's is rounding
#: noise (a parameter the pixels do not see) and is made zeros (:meth:`_Relief.jacobian`)
JACOBIAN_NOISE = 1e-9
_RIDGE = 1e-9  # relative ridge on the feature amplitudes: a hidden wall's column is all zeros


def _box(z_lo, z_hi, s):
    """Blurred indicator of ``[z_lo, z_hi]`` (arrays of the coordinate minus the edges;
    arrays or :class:`~detector.refine._dual.Dual`)."""
    return dual.ndtr(z_lo / s) - dual.ndtr(z_hi / s)


def _halo(x, height):
    """The sky a wall of ``height`` hides from a panel point ``x >= 0`` beyond its foot
    (the cosine-weighted fraction for a long wall): the panel darkens, or its
    polarization changes, near the base of a relief under diffuse light."""
    return 1.0 - x / dual.sqrt(x * x + height * height)


def _wall_reaches(draft, offset):
    """How far each wall reaches beyond the top face's edge, ``(+n side, -n side)``: the
    draft plus or minus the base axis's offset, 0 where the wall is hidden."""
    return dual.positive_part(draft + offset), dual.positive_part(draft - offset)


def _wall_and_halo_strips(d, half, reaches, height, s, inner=None):
    """Across a bar (``d`` from the top-face axis, top face ``half`` wide each side, walls
    reaching ``reaches`` beyond it): the two walls and the two halos beyond their outer
    edges, each ``(+n side, -n side)``. ``inner``: the normal CDF at the top face's edges,
    ``(Phi((d - half) / s), Phi((d + half) / s))``, where the caller has them (they do not
    depend on the reaches)."""
    e_plus, e_minus = reaches
    lo, hi = d - half, d + half
    cdf_lo, cdf_hi = inner if inner is not None else (dual.ndtr(lo / s), dual.ndtr(hi / s))
    outside = (lo - e_plus, -(hi + e_minus))
    cdf_plus, cdf_minus = dual.ndtr(outside[0] / s), dual.ndtr((hi + e_minus) / s)
    walls = (cdf_lo - cdf_plus, cdf_minus - cdf_hi)
    # Phi(-x) as 1 - Phi(x): one CDF fewer, the same to 1e-16 (absolute)
    halos = (cdf_plus * _halo(dual.positive_part_array(outside[0]), height),
             (1.0 - cdf_minus) * _halo(dual.positive_part_array(outside[1]), height))
    return walls, halos


def _bar_coordinates(dx, dy, phi):
    """``(t, d)``: along the bar at ``phi`` and across it (along ``n = (-sin phi, cos phi)``)."""
    ux, uy = dual.cos(phi), dual.sin(phi)
    return dx * ux + dy * uy, -dx * uy + dy * ux


def _features(n_columns: int) -> np.ndarray:
    """Which of ``n_columns`` fitted columns (blocks of :data:`LINEAR_NAMES`) are features
    (ridged), not a block's background plane ``a, gx, gy``."""
    return np.arange(n_columns) % len(LINEAR_NAMES) >= 3


class _Relief:
    """The model for one crop: pixels, the fixed geometry (view) or the CAD ratios."""

    def __init__(self, xx, yy, data, dims: MarkerDims, geometry: list[BarGeometry] | None, view_p, free_top: bool,
                 kernel=None, stokes_factors=None, cells=None, fixed_columns=None, weights=None):
        self.xx, self.yy, self.data = (np.ascontiguousarray(a, dtype=np.float64) for a in (xx, yy, data))
        # (n,) int per pixel its group (a mosaic's 2 x 2 cell), or None: each group's mean is
        # projected out of the data and of every column (an unknown constant per group, the
        # panel's texture at the cell's scale); and (n,) per pixel a weight, or None: the
        # residuals the model minimises are T (y - M c), see PixelMap
        self.pixel_map = None if cells is None and weights is None else PixelMap(self.xx.size, cells, weights, kernel)
        # (n, k) columns that do not depend on the parameters (a texture image), appended to
        # the fitted design matrix with free amplitudes of their own, or None
        self.fixed = None if fixed_columns is None else np.ascontiguousarray(fixed_columns, np.float64).reshape(
            self.xx.size, -1)
        if self.fixed is not None and self.pixel_map is not None:
            self.fixed = self.pixel_map.apply(self.fixed)
        if self.pixel_map is not None:
            self.data = self.pixel_map.apply(self.data)
        # (n, 3) per pixel the factors of S0, S1, S2 in its value (a mosaic's pixel behind a
        # polarizer at t: (1, cos 2t, sin 2t) / 2), or None (the pixels are of one image): the
        # fitted design matrix is then B = 3 blocks of the 20 columns, one per Stokes component
        self.stokes_factors = None if stokes_factors is None else np.ascontiguousarray(stokes_factors, np.float64)
        self.n_blocks = 1 if stokes_factors is None else self.stokes_factors.shape[1]
        self.dims = dims
        self.geometry = geometry
        self.view_p = view_p  # the view's p (2,), or None
        self.free_top = free_top
        self.kernel = kernel  # detector.refine._numba.relief, or None: the numpy (dual) path
        self._last = None  # (q, m, lhs, largest, coef, residual) of the last residual evaluation
        self._edges = None  # (q, the kernel's edge offsets at q) of the last kernel call

    def row_factors(self) -> np.ndarray:
        """(n, B) ``F``: row ``i`` of block ``b`` of the fitted design matrix is ``F_ib`` times
        row ``i`` of the 20 columns (the pixel's Stokes factors; 1 for one image)."""
        return np.ones((self.xx.size, 1)) if self.stokes_factors is None else self.stokes_factors

    def fitted(self, m):
        """``(M_fit, y)``: the fitted problem's design matrix (n, 20 B) from the 20 columns
        ``m`` (n, 20) (``m`` itself for one image), and the data."""
        if self.stokes_factors is not None:
            f = self.stokes_factors
            if self.pixel_map is not None:
                m = self.pixel_map.expand(m, f)
            else:
                m = (f[:, :, None] * m[:, None, :]).reshape(m.shape[0], -1)
        if self.fixed is not None:
            m = np.hstack([m, self.fixed])
        return m, self.data

    def linear_names(self) -> tuple[str, ...]:
        """Names of the fitted amplitudes: :data:`LINEAR_NAMES`, per Stokes component
        (``"S1:wall1+"``) when the pixels are a mosaic's."""
        names = LINEAR_NAMES if self.stokes_factors is None else tuple(
            f"S{b}:{name}" for b in range(self.n_blocks) for name in LINEAR_NAMES)
        return names + tuple(f"fixed{k}" for k in range(0 if self.fixed is None else self.fixed.shape[1]))

    # parameter vector: cx cy phi1 phi2 s, then arms (4 with a view; 2 tied without), then p (without)
    def unpack(self, q):
        """``(cx, cy, phi1, phi2, s, arms, p)``; p is the view's with a view. Works on
        floats and on :class:`Dual` parameters alike."""
        cx, cy, phi1, phi2, s = q[:5]
        if self.geometry is not None:
            arms = tuple(q[5:9])
            p = self.view_p
        else:
            arms = (q[5], q[5], q[6], q[6])
            p = (q[7], q[8]) if isinstance(q[7], Dual) else np.array(q[7:9])
        return cx, cy, phi1, phi2, s, arms, p

    def _bar_terms(self, phis, arms, p):
        """Per bar ``(width, draft, offset)``: the view's, or from the arm lengths and ``p``
        (floats or :class:`Dual`)."""
        if self.geometry is not None:
            return [(g.width, g.draft, g.offset) for g in self.geometry]
        ratio = self.dims.bar_width_mm / self.dims.size_mm
        draft = self.dims.draft_extension_mm / self.dims.bar_width_mm
        lengths = (arms[0] + arms[1], arms[2] + arms[3])
        out = []
        for j, phi in enumerate(phis):
            w = lengths[1 - j] * ratio
            out.append((w, w * draft, -(p[0] * -dual.sin(phi) + p[1] * dual.cos(phi))))
        return out

    def bar_geometry(self, phis, arms, p) -> list[BarGeometry]:
        if self.geometry is not None:
            return self.geometry
        return [BarGeometry(width=float(dual.value(w)), draft=float(dual.value(t)), offset=float(dual.value(b)))
                for w, t, b in self._bar_terms(phis, arms, p)]

    def _columns(self, q, derivatives: bool):
        """The design matrix's columns (:data:`LINEAR_NAMES`) as :class:`Dual` (with their
        derivatives by parameter index when ``derivatives``), and the bars' geometry."""
        q = [Dual.variable(float(x), i if derivatives else None) for i, x in enumerate(q)]
        cx, cy, phi1, phi2, s, arms, p = self.unpack(q)
        dx, dy = self.xx - cx, self.yy - cy
        tops, features, caps = [], [], []
        for j, (phi, (width, draft, offset)) in enumerate(zip((phi1, phi2), self._bar_terms((phi1, phi2), arms, p))):
            t, d = _bar_coordinates(dx, dy, phi)
            lp, lm = arms[2 * j], arms[2 * j + 1]
            along = _box(t + lm, t - lp, s)
            half = 0.5 * width
            inner = (dual.ndtr((d - half) / s), dual.ndtr((d + half) / s))
            top = inner[1] - inner[0]
            # halo: the panel beyond the wall's outer edge sees less of the diffuse light
            height = self.dims.height_mm * width / self.dims.bar_width_mm
            walls, halos = _wall_and_halo_strips(d, half, _wall_reaches(draft, offset), height, s, inner)
            # mirror: the visible wall's image in the glossy panel, from the base's edge to the
            # mirrored top edge (at top + 2 b), where the base is displaced by more than the draft
            b = offset
            zero = Dual(np.zeros_like(d.v))
            mirrors = (_box(d - half - draft - b, d - half - 2 * b, s) if dual.value(b) > dual.value(draft) else zero,
                       _box(d + half - 2 * b, d + half + draft - b, s) if -dual.value(b) > dual.value(draft) else zero)
            features.append([[f * along for f in pair] for pair in (walls, halos, mirrors)])
            b_along = -(p[0] * dual.cos(phi) + p[1] * dual.sin(phi))  # the base's offset along the bar
            f_plus = dual.positive_part(draft + b_along)
            f_minus = dual.positive_part(draft - b_along)
            caps.append((_box(t - lp, t - lp - f_plus, s) * top, _box(t + lm + f_minus, t + lm, s) * top))
            tops.append(top * along)
        top_union = tops[0] + tops[1] - tops[0] * tops[1]
        # each bar's walls, halos and mirrors are hidden under the other bar's top face
        shown = [[[f * (1.0 - tops[1 - j]) for f in pair] for pair in features[j]] for j in range(2)]
        cols = [Dual(np.ones_like(dx.v)), dx, dy, top_union, *shown[0][0], *shown[1][0],
                *[c for pair in caps for c in pair]]
        for kind in (1, 2):  # halos, mirrors
            cols += [*shown[0][kind], *shown[1][kind]]
        return cols, self.bar_geometry((phi1, phi2), [dual.value(a) for a in arms],
                                       [dual.value(c) for c in p])

    def design(self, q):
        """Design matrix (n, 20) of :data:`LINEAR_NAMES` at parameters ``q``."""
        if self.kernel is not None:
            return self._kernel_columns(q, False)[0], self._geometry_at(q)
        cols, geometry = self._columns(q, False)
        return np.stack([c.v for c in cols], axis=1), geometry

    def _geometry_at(self, q):
        _, _, phi1, phi2, _, arms, p = self.unpack(np.asarray(q, dtype=np.float64))
        return self.bar_geometry((phi1, phi2), arms, p)

    def _edge_offsets(self, q):
        """Per bar the offsets of the edges of :data:`detector.refine._numba.relief.EDGES`
        (2, 13), their derivatives (2, 13, P), the halo heights (2,) and derivatives (2, P),
        and which mirror strips are shown (2, 2): the geometry of :meth:`_columns`, on
        scalar duals."""
        n_par = len(q)
        qd = [Dual.variable(float(x), i) for i, x in enumerate(q)]
        _, _, phi1, phi2, _, arms, p = self.unpack(qd)
        n_edges = 13
        offsets, d_offsets = np.zeros((2, n_edges)), np.zeros((2, n_edges, n_par))
        heights, d_heights, mirrors = np.zeros(2), np.zeros((2, n_par)), np.zeros((2, 2), dtype=np.bool_)
        for j, (phi, (width, draft, b)) in enumerate(zip((phi1, phi2), self._bar_terms((phi1, phi2), arms, p))):
            lp, lm = arms[2 * j], arms[2 * j + 1]
            half = 0.5 * width
            e_plus, e_minus = _wall_reaches(draft, b)
            b_along = -(p[0] * dual.cos(phi) + p[1] * dual.sin(phi))
            f_plus, f_minus = dual.positive_part(draft + b_along), dual.positive_part(draft - b_along)
            edges = (lm, -lp, half, -half, -half - e_plus, half + e_minus, -half - e_minus, -half - draft - b,
                     -half - 2 * b, half - 2 * b, half + draft - b, -lp - f_plus, lm + f_minus)
            for e, edge in enumerate(edges + (self.dims.height_mm * width / self.dims.bar_width_mm,)):
                edge = edge if isinstance(edge, Dual) else Dual(edge)
                values, grads, at = (offsets[j], d_offsets[j], e) if e < n_edges else (heights, d_heights, j)
                values[at] = edge.v
                for k, g in edge.d.items():
                    grads[at, k] = g
            mirrors[j] = dual.value(b) > dual.value(draft), -dual.value(b) > dual.value(draft)
        return offsets, d_offsets, heights, d_heights, mirrors

    def _kernel_columns(self, q, derivatives, coef=None, residual=None, diag_column=None):
        """The compiled kernel's design matrix (n, 20), and with ``derivatives`` the fitted
        problem's ``(dM_k c (n, P), dM_k^T r (P, 20 B), d diag(M^T M) (P, 20 B))`` at its
        amplitudes ``coef`` (20 B,) and residual ``residual`` (n,), the last at the fitted
        column ``diag_column`` only (zeros elsewhere, and everywhere when None)."""
        q = np.asarray(q, dtype=np.float64)
        n, n_par = self.xx.size, len(q)
        if n_par != self.kernel.N_PAR:
            raise ValueError(f"the relief kernel takes {self.kernel.N_PAR} parameters, not {n_par}")
        m = np.empty((n, 20))
        if derivatives:
            f = self.row_factors()
            blocks = f.shape[1]
            per_pixel = np.ascontiguousarray(f @ np.reshape(coef[:20 * blocks], (blocks, 20)))
            residual, weights = np.ascontiguousarray(residual[:, None] * f), np.ascontiguousarray(f * f)
            sums = np.empty((n, n_par)), np.empty((blocks, n_par, 20)), np.empty((blocks, n_par, 20))
            coef = per_pixel
        else:
            coef, residual, weights = np.zeros((1, 20)), np.zeros((1, 1)), np.zeros((1, 1))
            sums = np.empty((0, 0)), np.empty((0, 0, 0)), np.empty((0, 0, 0))
        if self._edges is None or not np.array_equal(self._edges[0], q):
            self._edges = (q.copy(), self._edge_offsets(q))
        self.kernel.relief_columns(self.xx, self.yy, q[0], q[1], q[2:4].copy(), q[4], *self._edges[1],
                                   derivatives, coef, residual, weights, -1 if diag_column is None else diag_column,
                                   m, *sums)
        if derivatives:  # the blocks side by side, as the fitted design matrix's columns
            sums = sums[0], *(np.ascontiguousarray(a.transpose(1, 0, 2)).reshape(n_par, -1) for a in sums[1:])
            if self.fixed is not None:  # the fixed columns do not move with q
                pad = np.zeros((n_par, self.fixed.shape[1]))
                sums = sums[0], *(np.hstack([a, pad]) for a in sums[1:])
        return m, sums

    def solve_linear(self, q):
        """Amplitudes, residual and geometry at ``q`` (least squares with a tiny ridge)."""
        m, geometry = self.design(q)
        coef, residual = self.solve(m)
        return coef, residual, geometry

    def _normal_equations(self, m):
        """``(gram + ridge, the column whose diagonal sets the ridge or None)`` of ``m`` (its
        top-face column zeroed in place when the top face is tied)."""
        if not self.free_top:
            m[:, 3::20] = 0.0  # the top face reads as the background (its ridge keeps it at 0)
        gram = m.T @ m
        if self.pixel_map is not None:
            # a fixed ridge (no derivative): a column's diagonal is at most n / 4 (strips in
            # [0, 1] times Stokes factors of at most 1/2); the S0 plane is ridged too: its
            # constant is projected out with the groups' means, and what is left of its slopes
            # within a 2 x 2 cell is the S1 and S2 planes' constants' pattern
            ridge = np.where(self.ridged(m.shape[1]), CELL_RIDGE * max(0.25 * m.shape[0], 1e-12), 0.0)
            return gram + np.diag(ridge), None
        diagonal = np.diag(gram)
        largest = int(np.argmax(diagonal))
        scale = float(diagonal[largest])
        ridge = np.where(_features(m.shape[1]), _RIDGE * max(scale, 1e-12), 0.0)
        return gram + np.diag(ridge), (largest if scale > 1e-12 else None)

    def ridged(self, n_columns: int) -> np.ndarray:
        """Which of the fitted columns carry the ridge: the features, and with groups
        projected out the first block's constant (all zeros then)."""
        out = _features(n_columns)
        if self.pixel_map is not None:
            out[:3] = True
        return out

    def unweighted(self, residual: np.ndarray) -> np.ndarray:
        """A residual of the fitted problem on the noise's scale: without the pixel map's
        weights and projection factor (:meth:`PixelMap.unweighted`), itself without a map."""
        return residual if self.pixel_map is None else self.pixel_map.unweighted(residual)

    def solve(self, m):
        """Amplitudes and residual for the 20 columns ``m`` (its top-face column zeroed in place
        when the top face is tied and the pixels are of one image)."""
        mw, yw = self.fitted(m)
        lhs, _ = self._normal_equations(mw)
        coef = np.linalg.solve(lhs, mw.T @ yw)
        return coef, yw - mw @ coef

    def residual(self, q):
        if self.kernel is None:
            return self.solve_linear(q)[1]
        m = self._kernel_columns(q, False)[0]
        m, y = self.fitted(m)
        lhs, largest = self._normal_equations(m)
        coef = np.linalg.solve(lhs, m.T @ y)
        residual = y - m @ coef
        self._last = (np.array(q, dtype=np.float64), m, lhs, largest, coef, residual)
        return residual

    def jacobian(self, q):
        """(n, len(q)) exact Jacobian of :meth:`residual` (variable projection, Golub and
        Pereyra: the amplitudes' own change with ``q`` included, the ridge's too).

        With ``G c = M^T y`` (``G = M^T M + R``) and ``r = y - M c``, per parameter ``k``:
        ``dr = -(dM c + M dc)``, ``G dc = dM^T r - M^T dM c - dR c``; of a mosaic's pixels,
        ``M`` and ``dM`` are the blocks of the 20 columns times the pixels' Stokes factors.
        """
        jac = self._kernel_jacobian(q) if self.kernel is not None else self._numpy_jacobian(q)
        # a parameter the pixels do not see (the arm of a hidden cap) has a column of rounding
        # noise (~1e-16 of the others), not of zeros: the optimiser's x_scale="jac" then gives
        # it a trust region ~1e12 wide, and its steps, set by that noise, moved mosaic fits
        # into other minima (make demo: a change of summation order moved a kept centre by
        # 0.5 px); such columns are made zeros, which least_squares leaves at scale 1
        norms = np.sqrt(np.einsum("ij,ij->j", jac, jac))
        jac[:, norms <= JACOBIAN_NOISE * max(float(norms.max(initial=0.0)), 1e-300)] = 0.0
        return jac

    def _numpy_jacobian(self, q):
        """:meth:`jacobian` by the numpy (dual) path."""
        cols, _ = self._columns(q, True)
        m = np.stack([c.v for c in cols], axis=1)
        m, y = self.fitted(m)
        lhs, largest = self._normal_equations(m)
        coef = np.linalg.solve(lhs, m.T @ y)
        residual = y - m @ coef
        f = self.row_factors()
        derivatives = [{} if (c == 3 and not self.free_top) else {k: f[:, b] * g for k, g in col.d.items()}
                       for b in range(f.shape[1]) for c, col in enumerate(cols)]
        dm_coef = np.zeros((len(q), m.shape[0]))  # dM_k c
        dm_r = np.zeros((len(q), m.shape[1]))  # dM_k^T r
        back = residual if self.pixel_map is None else self.pixel_map.apply_transposed(residual)  # T^T r
        for c, d in enumerate(derivatives):
            for k, g in d.items():
                dm_coef[k] += coef[c] * g
                dm_r[k, c] = g @ back if np.ndim(g) else g * back.sum()
        if self.pixel_map is not None:  # the mapped problem's dM is T dM
            dm_coef = self.pixel_map.apply(dm_coef.T).T
        rhs = dm_r - dm_coef @ m  # (P, 20 B): dM_k^T r - M^T dM_k c
        if largest is not None:  # the ridge follows the largest diagonal of the gram matrix
            d_ridge = np.zeros(len(q))
            for k, g in derivatives[largest].items():
                d_ridge[k] = 2.0 * _RIDGE * (g @ m[:, largest] if np.ndim(g) else g * m[:, largest].sum())
            features = _features(m.shape[1])
            rhs[:, features] -= d_ridge[:, None] * coef[features]
        d_coef = np.linalg.solve(lhs, rhs.T)  # (20, P)
        return -(dm_coef.T + m @ d_coef)

    def _kernel_jacobian(self, q):
        """:meth:`jacobian` by the compiled kernel (the amplitudes of the last
        :meth:`residual` evaluation reused when it was at ``q``, as the optimiser asks)."""
        q = np.asarray(q, dtype=np.float64)
        if self._last is None or not np.array_equal(self._last[0], q):
            self.residual(q)
        _, m, lhs, largest, coef, residual = self._last
        back = residual if self.pixel_map is None else self.pixel_map.apply_transposed(residual)  # T^T r
        _, (dm_coef, dm_r, d_diag) = self._kernel_columns(q, True, coef, back, largest)
        if self.pixel_map is not None:  # the mapped problem's dM is T dM
            dm_coef = self.pixel_map.apply(dm_coef)
        if not self.free_top:
            dm_r[:, 3::20] = 0.0
            d_diag[:, 3::20] = 0.0
        rhs = dm_r - dm_coef.T @ m
        if largest is not None:
            features = _features(m.shape[1])
            rhs[:, features] -= _RIDGE * d_diag[:, largest][:, None] * coef[features]
        d_coef = np.linalg.solve(lhs, rhs.T)
        return -(dm_coef + m @ d_coef)


def relief_kernel(backend: str = "auto"):
    """The compiled relief kernel (:mod:`detector.refine._numba.relief`) for ``backend``, or
    None for the numpy path (:func:`detector.refine.backend.kernels` imports it).

    Raises ImportError when ``backend == "numba"`` and numba cannot be imported.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    kern = kernels(backend)
    return None if kern is None else kern.relief
