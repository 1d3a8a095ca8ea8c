"""Forward-mode derivatives for the relief model: a value with its partial derivatives.

The relief model's design matrix (:mod:`detector.refine.relief_model`) is a composition of
blurred boxes, products and a few piecewise terms of ~9 nonlinear parameters, each
entering only some columns. Its Jacobian is written here once, as the chain rule applied
by the arithmetic itself (forward-mode automatic differentiation): the model's code runs
unchanged on :class:`Dual` numbers and yields the columns and their derivatives in one
pass. Hand-written because the project's libraries do not offer it on numpy arrays
without a new dependency (jax, torch) whose per-call overhead on ~2k pixels would exceed
the model's own cost; derivatives are kept sparse (a dict by parameter index: a strip of
bar 1 does not depend on bar 2's arms), so a column costs only the parameters it depends
on. With no derivatives recorded (``Dual(value)``) the arithmetic is the plain one, in
the same order, so the values are those of the model written for floats.

Values are numpy arrays (n,) or floats; a derivative is an array (n,) or a float (the
derivative of a pixel-independent quantity, broadcast when used).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtr as _ndtr

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


class Dual:
    """A value ``v`` and its partial derivatives ``d`` (dict: parameter index -> derivative;
    absent: 0)."""

    __slots__ = ("v", "d")
    __array_ufunc__ = None  # ``array op Dual`` calls the Dual's reflected operator


    def __init__(self, v, d=None):
        self.v = v
        self.d = d if d is not None else {}

    @staticmethod
    def variable(value, index: int | None) -> "Dual":
        """Parameter ``index`` at ``value`` (``index`` None: no derivatives recorded)."""
        return Dual(value, {} if index is None else {index: 1.0})

    def __add__(self, other):
        if not isinstance(other, Dual):
            return Dual(self.v + other, self.d)
        d = dict(self.d)
        for k, g in other.d.items():
            d[k] = d[k] + g if k in d else g
        return Dual(self.v + other.v, d)

    def __radd__(self, other):
        return Dual(other + self.v, self.d)

    def __neg__(self):
        return Dual(-self.v, {k: -g for k, g in self.d.items()})

    def __sub__(self, other):
        if not isinstance(other, Dual):
            return Dual(self.v - other, self.d)
        d = dict(self.d)
        for k, g in other.d.items():
            d[k] = d[k] - g if k in d else -g
        return Dual(self.v - other.v, d)

    def __rsub__(self, other):
        return Dual(other - self.v, {k: -g for k, g in self.d.items()})

    def __mul__(self, other):
        if not isinstance(other, Dual):
            return Dual(self.v * other, {k: g * other for k, g in self.d.items()})
        d = {k: g * other.v for k, g in self.d.items()}
        for k, g in other.d.items():
            d[k] = d[k] + self.v * g if k in d else self.v * g
        return Dual(self.v * other.v, d)

    def __rmul__(self, other):
        return Dual(other * self.v, {k: other * g for k, g in self.d.items()})

    def __rtruediv__(self, other):
        value = other / self.v
        return Dual(value, {k: -value * g / self.v for k, g in self.d.items()})

    def __truediv__(self, other):
        if not isinstance(other, Dual):
            return Dual(self.v / other, {k: g / other for k, g in self.d.items()})
        value = self.v / other.v
        d = {k: g / other.v for k, g in self.d.items()}
        for k, g in other.d.items():
            term = value * g / other.v
            d[k] = d[k] - term if k in d else -term
        return Dual(value, d)


def value(x):
    """The value of a Dual or of a plain number/array."""
    return x.v if isinstance(x, Dual) else x


def ndtr(x):
    """The standard normal CDF (scipy.special.ndtr) and its derivative, the density."""
    if not isinstance(x, Dual):
        return _ndtr(x)
    v = _ndtr(x.v)
    if not x.d:
        return Dual(v)
    pdf = np.exp(-0.5 * x.v * x.v) * _INV_SQRT_2PI
    return Dual(v, {k: pdf * g for k, g in x.d.items()})


def sqrt(x):
    if not isinstance(x, Dual):
        return np.sqrt(x)
    v = np.sqrt(x.v)
    if not x.d:
        return Dual(v)
    half_inv = 0.5 / v
    return Dual(v, {k: half_inv * g for k, g in x.d.items()})


def cos(x):
    if not isinstance(x, Dual):
        return math.cos(x)
    return Dual(math.cos(x.v), {k: -math.sin(x.v) * g for k, g in x.d.items()})


def sin(x):
    if not isinstance(x, Dual):
        return math.sin(x)
    return Dual(math.sin(x.v), {k: math.cos(x.v) * g for k, g in x.d.items()})


def positive_part(x):
    """``max(x, 0)`` of a pixel-independent Dual or float (derivative 0 where ``x <= 0``)."""
    if not isinstance(x, Dual):
        return max(x, 0.0)
    return x if x.v > 0.0 else Dual(0.0)


def positive_part_array(x):
    """``np.maximum(x, 0)`` of an array Dual (derivative 0 where ``x <= 0``)."""
    if not isinstance(x, Dual):
        return np.maximum(x, 0.0)
    v = np.maximum(x.v, 0.0)
    if not x.d:
        return Dual(v)
    keep = x.v > 0.0
    return Dual(v, {k: np.where(keep, g, 0.0) for k, g in x.d.items()})
