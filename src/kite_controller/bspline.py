"""Uniform B-spline networks for the control derivatives (thesis §4.2.1, §5.3).

C_i(u*) = w_i · b(u*), i ∈ {x, y, z}, with b the B-spline basis over the steering range.

Reading of "3rd order with 21 uniformly spaced knots": *order* in de Boor's sense
(order k = polynomial degree + 1), so the pieces are quadratic and C¹; the 21 knots are the
breakpoints, spaced uniformly over [−steering_limit, +steering_limit] (20 intervals). The
knot sequence is extended uniformly by k − 1 knots beyond each end, which gives
20 + k − 1 = 22 basis functions that form a partition of unity on the whole range and
reproduce constants and linear functions exactly (weights = the function at the Greville
abscissae). At any u* only k = 3 basis functions are non-zero, which the estimator exploits.
Inputs outside the range are clamped to it (the controller never commands them).
"""

from __future__ import annotations

import numpy as np

__all__ = ["UniformBSpline", "dot"]


def dot(a, b) -> float:
    """Σ a_i·b_i of two short float sequences, added left to right from 0.0.

    This is how Python 3.11's ``sum()`` adds floats. Python 3.12's ``sum()`` compensates the
    rounding of a float sum (Neumaier's algorithm), which moves the last bits of the law's
    estimates and, through the feedback, a whole flight's last digits (J 0.0019468480974081481
    against 0.0019468480974084018 calm). Adding in a fixed order keeps a seed's flight, and its
    bag, the same bit for bit on both interpreters.
    """
    total = 0.0
    for x, y in zip(a, b):
        total += x * y
    return total


class UniformBSpline:
    """Uniform B-spline basis of a given order on [lower, upper].

    Parameters
    ----------
    lower, upper : float
        Range of the input (the steering range) [rad].
    knots : int
        Number of uniformly spaced breakpoints in the range, ends included (≥ 2).
    order : int
        de Boor order k = degree + 1 (≥ 1); 3 gives quadratic pieces.
    """

    def __init__(self, lower: float, upper: float, knots: int = 21, order: int = 3):
        if not upper > lower:
            raise ValueError(f"B-spline range [{lower}, {upper}] is empty")
        if knots < 2 or order < 1:
            raise ValueError("a B-spline needs at least 2 knots and order ≥ 1")
        self.lower = float(lower)
        self.upper = float(upper)
        self.knots = int(knots)
        self.order = int(order)
        self.intervals = self.knots - 1
        self.spacing = (self.upper - self.lower) / self.intervals
        #: number of basis functions (and weights per network)
        self.size = self.intervals + self.order - 1
        #: the full, uniformly extended knot vector (size + order knots)
        self.knot_vector = self.lower + self.spacing * np.arange(-(self.order - 1), self.intervals + self.order)

    def greville(self) -> np.ndarray:
        """Greville abscissae ξ_j (mean of the k − 1 inner knots of each basis function)."""
        t = self.knot_vector
        k = self.order
        if k == 1:
            return 0.5 * (t[:-1] + t[1:])
        return np.array([t[j + 1:j + k].mean() for j in range(self.size)])

    def active(self, u: float) -> tuple[int, list[float]]:
        """(j, values): the non-zero basis functions at u are j … j + order − 1 with these values.

        Cox–de Boor recursion on the uniform knots (order² flops, Python floats).
        """
        x = (min(max(float(u), self.lower), self.upper) - self.lower) / self.spacing
        i = int(x)
        if i >= self.intervals:
            i = self.intervals - 1
        t = x - i  # position in the interval, [0, 1]
        if self.order == 3:  # closed form of the quadratic case (the default), for speed
            return i, [0.5 * (1.0 - t) ** 2, 0.5 + t * (1.0 - t), 0.5 * t * t]
        values = [1.0]
        for d in range(1, self.order):
            values = _cox_de_boor_step(values, t, d)
        return i, values

    def basis(self, u: float) -> np.ndarray:
        """The full basis vector b(u), shape (size,); sums to 1 on [lower, upper]."""
        j, values = self.active(u)
        b = np.zeros(self.size)
        b[j:j + self.order] = values
        return b

    def evaluate(self, weights: np.ndarray, u: float) -> float:
        """w · b(u) for one network (weights shape (size,))."""
        j, values = self.active(u)
        w = weights[j:j + self.order]
        return dot(w.tolist(), values)

    def fit(self, function) -> np.ndarray:
        """Weights reproducing ``function`` at the Greville abscissae (exact for affine functions)."""
        return np.array([float(function(x)) for x in self.greville()])


def _cox_de_boor_step(values: list[float], t: float, d: int) -> list[float]:
    """Raise the active uniform B-spline values from degree d − 1 to degree d.

    Knots one unit apart, current interval [i, i + 1], x = i + t. ``values[m]`` is the
    degree-(d − 1) function whose support starts at knot i − (d − 1) + m. Cox–de Boor,
    N_{j,d} = (x − t_j)/d · N_{j,d−1} + (t_{j+d+1} − x)/d · N_{j+1,d−1}, becomes for the new
    function n (support from knot i − d + n): new[n] = (t + d − n)/d · old[n − 1] + (n + 1 − t)/d · old[n].
    """
    new = [0.0] * (d + 1)
    for m, b in enumerate(values):
        new[m] += b * (m + 1 - t) / d
        new[m + 1] += b * (t + d - 1 - m) / d
    return new
