"""B-spline networks of the control derivatives (§4.2.1, §5.3)."""

import numpy as np
import pytest
from scipy.interpolate import BSpline

from kite_controller.bspline import UniformBSpline, dot

LIM = 0.015


def test_default_network_shape():
    s = UniformBSpline(-LIM, LIM)  # order 3 (quadratic), 21 knots
    assert (s.order, s.knots, s.size) == (3, 21, 22)
    assert s.spacing == pytest.approx(0.0015)
    j, values = s.active(0.0)
    assert len(values) == 3


@pytest.mark.parametrize("order", [2, 3, 4])
def test_partition_of_unity_and_reproduction(order):
    s = UniformBSpline(-LIM, LIM, 21, order)
    u = np.linspace(-LIM, LIM, 2001)
    B = np.array([s.basis(x) for x in u])
    assert np.all(B >= -1e-15)
    assert np.max(np.abs(B.sum(axis=1) - 1.0)) < 1e-14
    assert np.max(np.abs(B @ s.fit(lambda x: 6.3) - 6.3)) < 1e-13
    assert np.max(np.abs(B @ s.fit(lambda x: 2.0 - 300.0 * x) - (2.0 - 300.0 * u))) < 1e-13
    assert np.count_nonzero(B[1000]) <= order


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_matches_scipy(order):
    s = UniformBSpline(-LIM, LIM, 21, order)
    rng = np.random.default_rng(order)
    w = rng.normal(size=s.size)
    ref = BSpline(s.knot_vector, w, order - 1, extrapolate=False)
    for x in rng.uniform(-LIM, LIM * 0.999, 50):
        assert s.evaluate(w, x) == pytest.approx(float(ref(x)), abs=1e-12)


def test_inputs_outside_the_range_are_clamped():
    s = UniformBSpline(-LIM, LIM)
    assert np.allclose(s.basis(0.02), s.basis(LIM))
    assert np.allclose(s.basis(-1.0), s.basis(-LIM))


def test_invalid_arguments():
    with pytest.raises(ValueError):
        UniformBSpline(1.0, 1.0)
    with pytest.raises(ValueError):
        UniformBSpline(-1.0, 1.0, knots=1)


def test_dot_adds_left_to_right_from_zero_on_every_python():
    # 1e16 + 1 rounds to 1e16 (the spacing of doubles there is 2), so a left-to-right sum of
    # 1e16, 1, -1e16 is 0; Python 3.12's compensated sum() gives 1. The law's estimates use the
    # former so that a flight is the same bit for bit on Python 3.11 and 3.12.
    assert dot([1e16, 1.0, -1e16], [1.0, 1.0, 1.0]) == 0.0
    assert dot([0.1, 0.2, 0.3], [1.0, 1.0, 1.0]) == (0.0 + 0.1) + 0.2 + 0.3  # 0.6000000000000001
    assert dot([-0.0], [1.0]) == 0.0 and str(dot([-0.0], [1.0])) == "0.0"  # as sum() from 0
    assert dot([], []) == 0.0
    s = UniformBSpline(-LIM, LIM)
    w = np.random.default_rng(7).normal(size=s.size)
    j, c = s.active(0.0041)
    assert s.evaluate(w, 0.0041) == ((0.0 + w[j] * c[0]) + w[j + 1] * c[1]) + w[j + 2] * c[2]


def test_the_law_s_code_adds_no_floats_with_the_builtin_sum():
    """CI runs Python 3.11, whose sum() adds left to right like dot(): a sum() brought back on
    the law's path would pass every test here and move the last bits on Python 3.12 (a review).
    So the modules the law's numbers go through call no builtin sum() at all."""
    import ast
    from pathlib import Path

    import kite_controller

    package = Path(kite_controller.__file__).parent
    for name in ("adaptive", "bspline", "controller", "geometry", "reference", "pi", "supervisor"):
        tree = ast.parse((package / f"{name}.py").read_text())
        calls = [n.lineno for n in ast.walk(tree)
                 if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "sum"]
        assert not calls, f"kite_controller/{name}.py calls sum() at lines {calls}: use bspline.dot or math.fsum"
