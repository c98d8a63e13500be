"""The Fresnel-Kirchhoff shadow field against closed forms and textbook limits."""

import numpy as np
import pytest

from fsrsim.scatter import fresnel_distance_m, polygon_field, rect_field, rect_polygon

LAM = 0.190294  # GPS L1 (m)
D = fresnel_distance_m(2.02e7, 7000.0)  # about 7 km below a GPS satellite


def test_infinite_screen_is_full_shadow():
    assert rect_field(-np.inf, np.inf, -np.inf, np.inf, LAM, D) == pytest.approx(-1.0)


def test_knife_edge_field_is_one_half():
    """A half-plane edge through the pierce point: the total field 1 + S is 1/2 (intensity
    1/4), the classical knife-edge value."""
    s = rect_field(-np.inf, 0.0, -np.inf, np.inf, LAM, D)
    assert 1 + s == pytest.approx(0.5, abs=1e-12)


@pytest.mark.parametrize("u0, v0", [(0, 0), (10, 2), (-35, -8), (80, 30), (20, 0)])
def test_rectangle_closed_form_equals_numerical_integration(u0, v0):
    """The 40 x 5 m plate, pierce point inside, on an edge and outside: closed form and the
    polygon quadrature agree to 1e-6 (absolute, |S| is of order 0.1)."""
    box = (-20 - u0, 20 - u0, -2.5 - v0, 2.5 - v0)
    assert abs(rect_field(*box, LAM, D) - polygon_field(rect_polygon(*box), LAM, D)) < 1e-6


def test_polygon_is_additive():
    """An L-shaped planform (fuselage and wing) is the sum of its two rectangles."""
    L = np.array([[-18.8, -2.0], [18.8, -2.0], [18.8, 2.0], [2.5, 2.0], [2.5, 17.0],
                  [-2.5, 17.0], [-2.5, 2.0], [-18.8, 2.0]]) - [3.0, 1.0]
    parts = (rect_field(-18.8 - 3, 18.8 - 3, -2 - 1, 2 - 1, LAM, D)
             + rect_field(-2.5 - 3, 2.5 - 3, 2 - 1, 17 - 1, LAM, D))
    assert abs(polygon_field(L, LAM, D) - parts) < 1e-6


def test_far_field_peak_is_area_over_lambda_d():
    """A << lambda d: the peak |S| at the crossing tends to A / (lambda d)."""
    A = 1.0 * 0.5
    s = rect_field(-0.5, 0.5, -0.25, 0.25, LAM, D)
    assert abs(s) == pytest.approx(A / (LAM * D), rel=1e-6)


def test_chirp_rate_near_the_crossing():
    """The phase of S near the crossing is a chirp of rate -v^2 / (lambda d) (within 1 %)
    for a target small against the Fresnel zone (10 x 3 m at 7 km: L^2/(lambda d) = 0.08).
    For the paper's 40 x 5 m plate (Fresnel number 1.2, the near field) the phase's chirp
    is about 16 % slower: the signature model, not this rate, is what a detector fits."""
    v = 200.0
    t = np.linspace(-0.02, 0.02, 201)

    def chirp(L, W):
        S = np.array([rect_field(-L / 2 - v * tt, L / 2 - v * tt, -W / 2, W / 2, LAM, D)
                      for tt in t])
        return np.polyfit(t, np.unwrap(np.angle(S)), 2)[0] / np.pi  # Hz/s

    want = -v * v / (LAM * D)
    assert chirp(10.0, 3.0) == pytest.approx(want, rel=0.01)
    assert chirp(2.0, 1.0) == pytest.approx(want, rel=1e-5)
    assert 0.75 < chirp(40.0, 5.0) / want < 0.95
