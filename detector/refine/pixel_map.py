"""The relief model's pixel map: each group's weighted mean projected out of per-pixel
vectors, then each pixel weighted (:class:`PixelMap`), so that the relief fit
(:class:`detector.refine.relief_model._Relief`) minimises ``|T (y - M c)|^2``: a DoFP
mosaic's 2 x 2 cells each with a free constant, and the weights of iteratively reweighted
least squares. Split from :mod:`detector.refine.relief_model` (unchanged).
"""

from __future__ import annotations

import numpy as np


class PixelMap:
    """The linear map ``T v = sqrt(w) (v - mean_w over v's group)`` of per-pixel vectors:
    each group's weighted mean projected out, then each pixel weighted (no groups: only the
    weights; no weights: 1). The relief model then minimises ``|T (y - M c)|^2``.

    A mosaic's 2 x 2 cell sees one place of the panel through four polarizers: a free
    constant per cell absorbs whatever the panel's intensity is there (its weave's tows,
    shading), leaving each cell's contrasts between its polarizers (S1, S2) and the edges
    within it. The weights are those of iteratively reweighted least squares (a robust
    loss: fireflies and the weave's corners stop pulling).
    """

    def __init__(self, n: int, groups=None, weights=None, kernel=None):
        self.grouped = groups is not None
        self.kernel = kernel  # detector.refine._numba.relief, or None: numpy
        self.w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64)
        self.root_w = np.sqrt(self.w)
        groups = np.zeros(n, dtype=np.int64) if groups is None else np.asarray(groups).ravel()
        # the groups' sums through a (groups, largest group) table of pixel indices, padded
        # with the index n (a row of zeros appended): a gather and a sum, faster than
        # np.add.reduceat or a sparse product on (n, 60) columns
        _, index, count = np.unique(groups, return_inverse=True, return_counts=True)
        index = index.ravel()
        order = np.argsort(index, kind="stable")
        starts = np.r_[0, np.cumsum(count)[:-1]]
        slot = np.arange(n) - np.repeat(starts, count)
        self._table = np.full((count.size, int(count.max()) if n else 1), n, dtype=np.int64)
        self._table[index[order], slot] = order
        self._index = index
        self.n_groups = int(count.size) if self.grouped else 0
        self._w_sum = np.maximum(self._sums(self.w), 1e-300)
        #: per pixel ``sqrt(k / (k - 1))`` (k its group's size; 0 alone): a projected
        #: (unweighted) residual's factor to the noise's scale
        k = count[index].astype(np.float64)
        self.noise_factor = (np.where(k > 1, np.sqrt(k / np.maximum(k - 1, 1)), 0.0) if self.grouped else np.ones(n))

    def _sums(self, values):
        """Per group the sum of ``values`` (n,) or (n, k)."""
        padded = np.concatenate([values, np.zeros((1,) + values.shape[1:])], axis=0)
        return padded[self._table].sum(axis=1)

    def _spread(self, per_group):
        """Per pixel its group's entry of ``per_group`` (groups,) or (groups, k)."""
        return per_group[self._index]

    def _less_means(self, values, weights):
        if not self.grouped:
            return values
        w = weights if values.ndim == 1 else weights[:, None]
        sums = self._w_sum if values.ndim == 1 else self._w_sum[:, None]
        return values - self._spread(self._sums(w * values) / sums)

    def apply(self, values: np.ndarray) -> np.ndarray:
        """``T values`` for (n,) or (n, k) ``values``."""
        if values.ndim == 2 and self.kernel is not None:
            return self.expand(values, np.ones((values.shape[0], 1)))
        projected = self._less_means(values, self.w)
        return projected * (self.root_w if values.ndim == 1 else self.root_w[:, None])

    def expand(self, m: np.ndarray, factors: np.ndarray) -> np.ndarray:
        """``T`` of the (n, B k) matrix whose block ``b`` is ``factors[:, b]`` (n, B) times
        ``m`` (n, k): a mosaic's fitted design matrix from its 20 columns and its pixels'
        Stokes factors."""
        if self.kernel is None:
            return self.apply((factors[:, :, None] * m[:, None, :]).reshape(m.shape[0], -1))
        out = np.empty((m.shape[0], factors.shape[1] * m.shape[1]))
        self.kernel.expand_and_project(np.ascontiguousarray(m, dtype=np.float64),
                                       np.ascontiguousarray(factors, dtype=np.float64), self._index, self.w,
                                       self.root_w, self._w_sum, self.grouped, out)
        return out

    def apply_transposed(self, values: np.ndarray) -> np.ndarray:
        """``T^T values`` for (n,) ``values``: ``P_w^T u = u - w A (A^T u / A^T w)``."""
        u = self.root_w * values
        if not self.grouped:
            return u
        return u - self.w * self._spread(self._sums(u) / self._w_sum)

    def unweighted(self, residual: np.ndarray) -> np.ndarray:
        """A mapped residual without its weights, scaled to the noise (see ``noise_factor``)."""
        return np.where(self.root_w > 0, residual / np.maximum(self.root_w, 1e-300), 0.0) * self.noise_factor
