"""Crossing times against closed forms, and the analytic Jacobians against differences."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from fsrsim.geometry import (PairGeometry, crossing_time_partials, crossing_times_s,
                             excess_path_m, excess_path_rates, refine_crossing_times_s)

from conftest import CROSSING_TIME_ATOL_S, rotation as _rotation


def _closed_form_2d(R, T0, U, p, v, a, t_lo, t_hi):
    """Instant at which the planar target lies on the segment R - T(t): the roots of
    cross(P(t) - R, T0 + U t - R) = 0, a cubic in t (a quadratic for a fixed satellite)."""
    # P(t) - R = A + B t + C t^2 ; T(t) - R = D + E t
    A, B, C = p - R, v, 0.5 * a
    D, E = T0 - R, U

    def cr(x, y):
        return x[0] * y[1] - x[1] * y[0]

    coeffs = [cr(C, E), cr(C, D) + cr(B, E), cr(B, D) + cr(A, E), cr(A, D)]
    coeffs = np.array(coeffs)
    coeffs[np.abs(coeffs) < 1e-12 * np.max(np.abs(coeffs))] = 0.0  # vanishing terms
    roots = np.roots(np.trim_zeros(coeffs, "f"))
    roots = roots[np.abs(roots.imag) < 1e-9].real
    roots = roots[(roots > t_lo) & (roots < t_hi)]
    # keep the root at which the target is between R and T (on the segment)
    out = []
    for t in roots:
        P = p + v * t + 0.5 * a * t * t
        T = T0 + U * t
        s = np.dot(P - R, T - R) / np.dot(T - R, T - R)
        if 0 < s < 1:
            out.append(t)
    return out


@settings(max_examples=60, deadline=None)
@given(h=st.floats(1000, 10000), speed=st.floats(80, 900), acc=st.floats(-30, 30),
       vy=st.floats(-30, 30), sat_x=st.floats(-8e6, 8e6), sat_u=st.floats(-3000, 3000),
       rx_x=st.floats(-500, 500), ang=st.tuples(*(st.floats(0, 6.28),) * 3))
def test_crossing_time_matches_closed_form(h, speed, acc, vy, sat_x, sat_u, rx_x, ang):
    """A target in the plane of a baseline meets it where the 2-D cross product vanishes:
    the minimum of the excess path (zero there) must be that instant, to 1e-9 s, for a fixed
    or a moving satellite, in any orientation of the plane in 3-D."""
    R2 = np.array([rx_x, 0.0])
    T2 = np.array([sat_x, 2.02e7])
    U2 = np.array([sat_u, 0.0])
    # the target passes the baseline at about t = 5 s
    x_at_h = rx_x + (sat_x - rx_x) * h / 2.02e7
    p2 = np.array([x_at_h - speed * 5.0 - 0.5 * acc * 25.0, h - vy * 5.0])
    v2 = np.array([speed, vy])
    a2 = np.array([acc, 0.0])
    truth = _closed_form_2d(R2, T2, U2, p2, v2, a2, 0.0, 10.0)
    # a single clean crossing in the window, not at its ends (a reversing target can meet
    # the baseline twice)
    assume(len(truth) == 1 and 0.5 < truth[0] < 9.5)
    M = _rotation(*ang)[:, :2]  # embeds the plane in 3-D
    off = np.array([120.0, -40.0, 3.0])
    to3 = lambda x: M @ x  # noqa: E731
    geom = PairGeometry((to3(T2) + off)[None], to3(U2)[None], (to3(R2) + off)[None])
    t = crossing_times_s(geom, to3(p2) + off, to3(v2), to3(a2), 0.0, 0.0, 10.0)
    assert abs(t[0, 0] - truth[0]) < CROSSING_TIME_ATOL_S


def test_crossing_is_minimum_of_excess_path(table3):
    sc = table3
    geom = PairGeometry(sc.tx_pos_m, sc.tx_vel_mps, sc.rx_pos_m)
    p, v, a = (np.array(x) for x in (sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2))
    tc = crossing_times_s(geom, p, v, a, 0.0, 0.0, sc.duration_s)
    assert np.all(np.isfinite(tc))
    f1, f2, _ = excess_path_rates(geom, p, v, a, 0.0, tc)
    assert np.all(np.abs(f1) < 1e-9) and np.all(f2 > 0)
    for dt in (1e-4, -1e-4):
        assert np.all(excess_path_m(geom, p, v, a, 0.0, tc + dt) > excess_path_m(
            geom, p, v, a, 0.0, tc))
    # the paper's scenario: six crossings within about 2.7 s (0.41 .. 3.11 s)
    assert 0.3 < tc.min() < 0.5 and 3.0 < tc.max() < 3.2


def test_no_crossing_is_nan():
    """A target flying away from every baseline has its minimum at the window's start."""
    geom = PairGeometry(np.array([[0.0, 0.0, 2e7]]), np.zeros((1, 3)), np.zeros((1, 3)))
    t = crossing_times_s(geom, np.array([100.0, 0, 7000]), np.array([200.0, 0, 0]),
                         np.zeros(3), 0.0, 0.0, 10.0)
    assert np.isnan(t[0, 0])


def test_batched_equals_single(table3):
    sc = table3
    p = np.array(sc.target_pos_m)
    v = np.array(sc.target_vel_mps)
    a = np.array(sc.target_acc_mps2)
    geom = PairGeometry(sc.tx_pos_m, sc.tx_vel_mps, sc.rx_pos_m)
    one = crossing_times_s(geom, p, v, a, 0.0, 0.0, 10.0)
    pb = np.stack([p, p + [10.0, 0, 0], p])
    gb = PairGeometry(np.broadcast_to(sc.tx_pos_m, (3, 2, 3)), sc.tx_vel_mps,
                      np.broadcast_to(sc.rx_pos_m, (3, 3, 3)))
    many = crossing_times_s(gb, pb, v, a, np.zeros(3), 0.0, 10.0)
    np.testing.assert_array_equal(many[0], one)
    np.testing.assert_array_equal(many[2], one)
    assert np.all(many[1] < one)


@pytest.mark.parametrize("moving", [False, True])
def test_partials_match_finite_differences(table3, moving):
    sc = table3
    txv = np.array([[1200.0, -2500.0, 300.0], [-800.0, 1900.0, -150.0]]) if moving else \
        sc.tx_vel_mps
    geom = PairGeometry(sc.tx_pos_m, txv, sc.rx_pos_m)
    th = np.concatenate([sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2])
    t_ref = 0.7
    # state at t_ref
    tau = t_ref
    p = th[0:3] + th[3:6] * tau + 0.5 * th[6:9] * tau**2
    v = th[3:6] + th[6:9] * tau
    a = th[6:9]
    tc = crossing_times_s(geom, p, v, a, t_ref, 0.0, 10.0)
    d = crossing_time_partials(geom, p, v, a, t_ref, tc)
    base = np.concatenate([p, v, a])
    steps = [1e-3] * 3 + [1e-4] * 3 + [1e-5] * 3
    for j in range(9):
        e = np.zeros(9)
        e[j] = steps[j]
        tp = refine_crossing_times_s(geom, *np.split(base + e, 3), t_ref, tc)
        tm = refine_crossing_times_s(geom, *np.split(base - e, 3), t_ref, tc)
        np.testing.assert_allclose(d["theta"][..., j], (tp - tm) / (2 * steps[j]), rtol=2e-5,
                                   atol=1e-12)
    for which, h in (("rx", 1e-3), ("tx", 1.0)):
        for i in range(3):
            for n in range(2):
                for k in range(3):
                    T0 = sc.tx_pos_m.copy()
                    R = sc.rx_pos_m.copy()
                    arr = R if which == "rx" else T0
                    idx = k if which == "rx" else n
                    arr[idx, i] += h
                    tp = refine_crossing_times_s(PairGeometry(T0, txv, R), p, v, a, t_ref, tc)
                    arr[idx, i] -= 2 * h
                    tm = refine_crossing_times_s(PairGeometry(T0, txv, R), p, v, a, t_ref, tc)
                    fd = (tp - tm)[n, k] / (2 * h)
                    assert abs(d[which][n, k, i] - fd) <= 2e-5 * abs(fd) + 1e-13


def test_crossing_within_a_grid_step_of_the_span_ends():
    """A zenith baseline crossed at 200 m/s: a crossing 4 ms after the start or before the
    end of a 10 s span (inside the grid's first or last step, span / 511 = 20 ms) is found
    at its hand-computed time (it was NaN); one 4 ms outside the span is none."""
    from fsrsim.geometry import PairGeometry, crossing_times_s

    geom = PairGeometry(np.array([[0.0, 0.0, 2.02e7]]), np.zeros((1, 3)), np.zeros((1, 3)))
    v = np.array([200.0, 0.0, 0.0])
    for tc, want in ((0.004, 0.004), (9.996, 9.996), (-0.004, np.nan), (10.004, np.nan)):
        p = np.array([-200.0 * tc, 0.0, 5000.0])  # over the receiver at t = tc
        got = crossing_times_s(geom, p, v, np.zeros(3), 0.0, 0.0, 10.0)[0, 0]
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=str(tc))


def test_no_crossing_beyond_the_ends_of_a_baseline():
    """A target flying 7 km below a receiver, across the baseline's extension, has a
    minimum of its excess path (about 14 km) where the bistatic Doppler is zero, but never
    passes between the satellite and the receiver: no crossing (NaN). It had been reported
    as one, with exit 0 from fsr crossings and fsr montecarlo. The same track 7 km above
    crosses, where the excess path is zero."""
    tx = np.array([[0.0, 0.0, 2.02e7]])
    rx = np.array([[0.0, 0.0, 0.0]])
    geom = PairGeometry(tx, np.zeros_like(tx), rx)
    v, a = np.array([200.0, 0.0, 0.0]), np.zeros(3)
    for h, crossed in ((7000.0, True), (-7000.0, False)):
        p = np.array([-1000.0, 0.0, h])  # over (or under) the receiver at t = 5 s
        t = crossing_times_s(geom, p, v, a, 0.0, 0.0, 10.0)[0, 0]
        if crossed:
            assert t == pytest.approx(5.0, abs=1e-9)
            assert excess_path_m(geom, p, v, a, 0.0, np.array([[t]]))[0, 0] < 1e-6
        else:
            assert np.isnan(t)
