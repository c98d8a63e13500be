"""Bistatic geometry of a uniformly accelerated target and the crossing times.

Frame: local East-North-Up, metres, seconds from the scenario's t = 0.

The target moves as ``P(t) = p + v tau + a tau^2 / 2`` with ``tau = t - t_ref_s``
(``p, v, a`` are the state at ``t_ref_s``). Satellite ``n`` moves on a straight line
``T_n(t) = T_n0 + u_n t`` (``u_n = 0`` for a fixed transmitter); receivers are fixed.

The crossing time of baseline (n, k) is the instant at which the bistatic excess path

    f(t) = |T_n(t) - P(t)| + |P(t) - R_k| - |T_n(t) - R_k|

is minimum (the Doppler zero of the scattered path relative to the direct one, the
closest approach to the baseline; PHYSICS.md section 1.1, DESIGN.md section 2). It is
found by a coarse grid over the observation window followed by a safeguarded Newton
iteration on ``f'(t) = 0`` with analytic first and second derivatives, to about 1e-13 s.
A minimum at an end of the window is no crossing (NaN).

All functions broadcast: transmitter arrays are shaped ``(..., n_tx, 3)``, receiver
arrays ``(..., n_rx, 3)``, target arrays ``(..., 3)``, times ``(..., n_tx, n_rx)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NEWTON_TOL_S = 1e-13
NEWTON_MAX_ITER = 80


def _unit(x):
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / n, n[..., 0]


def target_state(p_m, v_mps, a_mps2, tau_s):
    """Position and velocity of the target ``tau_s`` after its reference time.

    p_m, v_mps, a_mps2 : (..., 3) state at the reference time (m, m/s, m/s^2).
    tau_s : (...) time since the reference (s); broadcast against the state's leading dims.
    Returns pos_m (..., 3), vel_mps (..., 3).
    """
    tau = np.asarray(tau_s)[..., None]
    pos = p_m + v_mps * tau + 0.5 * a_mps2 * tau**2
    vel = v_mps + a_mps2 * tau
    return pos, vel


@dataclass(frozen=True)
class PairGeometry:
    """Broadcast-ready arrays of the stations for all (tx, rx) pairs.

    tx_pos_m : (..., n_tx, 3) transmitter positions at t = 0 (m)
    tx_vel_mps : (..., n_tx, 3) transmitter velocities (m/s)
    rx_pos_m : (..., n_rx, 3) receiver positions (m)
    """

    tx_pos_m: np.ndarray
    tx_vel_mps: np.ndarray
    rx_pos_m: np.ndarray

    def expanded(self):
        T0 = np.asarray(self.tx_pos_m, float)[..., :, None, :]
        U = np.asarray(self.tx_vel_mps, float)[..., :, None, :]
        R = np.asarray(self.rx_pos_m, float)[..., None, :, :]
        return T0, U, R


def _terms(geom: PairGeometry, p, v, a, t_ref_s, t_s):
    """Vectors of the excess path at times t_s (..., n_tx, n_rx)."""
    T0, U, R = geom.expanded()
    t = np.asarray(t_s, float)
    tau = t - np.asarray(t_ref_s, float)[..., None, None]
    P, VP = target_state(np.asarray(p)[..., None, None, :], np.asarray(v)[..., None, None, :],
                         np.asarray(a)[..., None, None, :], tau)
    AP = np.broadcast_to(np.asarray(a)[..., None, None, :], P.shape)
    T = T0 + U * t[..., None]
    return T, U, R, P, VP, AP


def excess_path_m(geom: PairGeometry, p, v, a, t_ref_s, t_s):
    """Bistatic excess path f(t) (m), computed without the cancellation of |T-P| - |T-R|.

    |a| - |c| = ((a - c).(a + c)) / (|a| + |c|) with a = P - T, c = T - R, a + c = P - R.
    """
    T, U, R, P, VP, AP = _terms(geom, p, v, a, t_ref_s, t_s)
    av = P - T
    b = P - R
    c = T - R
    na = np.linalg.norm(av, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    nc = np.linalg.norm(c, axis=-1)
    return nb + np.einsum("...i,...i->...", P + R - 2.0 * T, b) / (na + nc)


def excess_path_rates(geom: PairGeometry, p, v, a, t_ref_s, t_s):
    """First and second time derivatives of the excess path (m/s, m/s^2).

    f'  = (a^ + b^).V_P - (a^ + c^).V_T
    f'' = d f'/dt, with the target's and the satellite's motion (satellite unaccelerated).
    Returns (f1, f2, parts) where parts holds the vectors reused by the Jacobians.
    """
    T, U, R, P, VP, AP = _terms(geom, p, v, a, t_ref_s, t_s)
    ua, na = _unit(P - T)
    ub, nb = _unit(P - R)
    uc, nc = _unit(T - R)
    gV = ua + ub  # d f' / d V_P
    f1 = np.einsum("...i,...i->...", gV, VP) - np.einsum("...i,...i->...", ua + uc, U)
    dv = VP - U

    def perp(u, x):
        return x - u * np.einsum("...i,...i->...", u, x)[..., None]

    gP = perp(ua, dv) / na[..., None] + perp(ub, VP) / nb[..., None]  # d f'/d P
    gT = -perp(ua, dv) / na[..., None] - perp(uc, U) / nc[..., None]  # d f'/d T
    gR = -perp(ub, VP) / nb[..., None] + perp(uc, U) / nc[..., None]  # d f'/d R
    f2 = (np.einsum("...i,...i->...", gP, VP) + np.einsum("...i,...i->...", gV, AP)
          + np.einsum("...i,...i->...", gT, U))
    return f1, f2, dict(gP=gP, gV=gV, gT=gT, gR=gR, P=P, VP=VP)


def _newton(geom, p, v, a, t_ref_s, t, lo, hi):
    """Safeguarded Newton on f'(t) = 0 inside the bracket [lo, hi] (arrays)."""
    for _ in range(NEWTON_MAX_ITER):
        f1, f2, _ = excess_path_rates(geom, p, v, a, t_ref_s, t)
        lo = np.where(f1 < 0, t, lo)
        hi = np.where(f1 > 0, t, hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            tn = t - f1 / f2
        bad = ~np.isfinite(tn) | (f2 <= 0) | (tn < lo) | (tn > hi)
        tn = np.where(bad, 0.5 * (lo + hi), tn)
        d = np.abs(tn - t)
        d = d[np.isfinite(d)]  # (a NaN guess stays NaN)
        step = float(d.max()) if d.size else 0.0
        t = tn
        if not step > NEWTON_TOL_S:
            break
    return t


def crossing_times_s(geom: PairGeometry, p, v, a, t_ref_s, t_start_s, t_end_s, n_grid=512):
    """Crossing time of every baseline inside (t_start_s, t_end_s).

    Returns (..., n_tx, n_rx) float64 seconds, NaN where the excess path has its minimum
    at an end of the window (the target does not cross that baseline in the window): a
    crossing is where the excess path's rate changes sign inside the window. One time per
    pair: where the excess path has more than one minimum in the window (a target whose
    along-track motion reverses, crossing a baseline twice over a window of minutes), the
    deepest on the grid of n_grid points is the one returned, pair by pair; choose a
    window that holds one crossing to get a particular one.
    """
    if not (np.isfinite(t_start_s) and np.isfinite(t_end_s) and t_end_s > t_start_s):
        raise ValueError(f"crossing_times_s: the window ({t_start_s!r}, {t_end_s!r}) s must be "
                         "finite with t_end_s > t_start_s")
    if int(n_grid) < 3:
        raise ValueError(f"crossing_times_s: n_grid {n_grid!r} must be at least 3")
    n_grid = int(n_grid)
    T0, U, R = geom.expanded()
    shape = np.broadcast_shapes(T0.shape[:-1], R.shape[:-1], np.shape(p)[:-1] + (1, 1))
    grid = np.linspace(t_start_s, t_end_s, n_grid)
    # evaluate on the grid with the grid as a trailing axis folded into the batch
    tg = np.broadcast_to(grid[:, None, None], (n_grid,) + shape[-2:])
    geom_g = PairGeometry(np.asarray(geom.tx_pos_m)[..., None, :, :],
                          np.asarray(geom.tx_vel_mps)[..., None, :, :],
                          np.asarray(geom.rx_pos_m)[..., None, :, :])
    pg = np.asarray(p, float)[..., None, :]
    vg = np.asarray(v, float)[..., None, :]
    ag = np.asarray(a, float)[..., None, :]
    rg = np.asarray(t_ref_s, float)[..., None]
    ff = excess_path_m(geom_g, pg, vg, ag, rg, tg)  # (..., n_grid, n_tx, n_rx)
    ff = np.broadcast_to(ff, shape[:-2] + (n_grid,) + shape[-2:])
    i = np.argmin(ff, axis=-3)
    # the bracket of the grid's minimum, one step each side (at an end of the grid: the end
    # and two steps in); a minimum inside the span is where the rate changes sign in it, so
    # that one within a step of an end counts too (it was NaN: 20 ms of a 10 s span)
    ic = np.clip(i, 1, n_grid - 2)
    lo = grid[ic - 1]
    hi = grid[ic + 1]
    t = _newton(geom, p, v, a, t_ref_s, grid[ic], lo, hi)
    f1_lo, _, _ = excess_path_rates(geom, p, v, a, t_ref_s, lo)
    f1_hi, _, _ = excess_path_rates(geom, p, v, a, t_ref_s, hi)
    ok = (f1_lo < 0) & (f1_hi > 0) & between_stations(geom, p, v, a, t_ref_s, t)
    return np.where(ok, t, np.nan)


def between_stations(geom, p, v, a, t_ref_s, t):
    """Whether the target at t lies between the pair's transmitter and receiver (its
    projection on the baseline inside the segment): a minimum of the excess path beyond
    either end (a target below the receivers, 14 km of excess path at the "crossing") is
    not a crossing."""
    T0, U, R = geom.expanded()
    tt = np.asarray(t, float)
    tt = np.where(np.isfinite(tt), tt, 0.0)  # (a NaN time: any answer, masked by the caller)
    P, _ = target_state(np.asarray(p, float)[..., None, None, :],
                        np.asarray(v, float)[..., None, None, :],
                        np.asarray(a, float)[..., None, None, :],
                        tt - np.asarray(t_ref_s, float)[..., None, None])
    T = T0 + U * tt[..., None]
    with np.errstate(invalid="ignore"):
        return (np.sum((P - R) * (T - R), axis=-1) > 0) & (np.sum((P - T) * (R - T), axis=-1)
                                                           > 0)


def refine_crossing_times_s(geom: PairGeometry, p, v, a, t_ref_s, t_guess_s, half_width_s=5.0,
                            strict=False):
    """Crossing times near a guess (Newton in [guess - w, guess + w]); used by estimators.
    Where the excess path has no minimum in that bracket (its rate f' no zero), the
    bracket's end nearer the minimum is returned (a smooth penalty that keeps an
    optimiser's trial steps finite), or NaN if strict: a solution's check, that t is a
    minimum, f'' > 0 and the Newton step |f' / f''| below 1 us (ml3d had fitted such ends,
    converged, 6.6 km off, on a network the target misses by kilometres)."""
    t0 = np.asarray(t_guess_s, float)
    t = _newton(geom, p, v, a, t_ref_s, t0, t0 - half_width_s, t0 + half_width_s)
    if not strict:
        return t
    f1, f2, _ = excess_path_rates(geom, p, v, a, t_ref_s, t)
    with np.errstate(divide="ignore", invalid="ignore"):
        root = (f2 > 0) & (np.abs(f1 / f2) < 1e-6)
    return np.where(root, t, np.nan)


def crossing_time_partials(geom: PairGeometry, p, v, a, t_ref_s, t_c_s):
    """Partial derivatives of each crossing time, by the implicit function theorem.

    With g = f'(t_c; theta, stations) = 0:  dt_c/dx = -(dg/dx) / f''(t_c).
    Returns dict with
      theta : (..., n_tx, n_rx, 9) d t_c / d(p, v, a) at t_ref (s/m, s/(m/s), s/(m/s^2))
      tx    : (..., n_tx, n_rx, 3) d t_c / d T_n0 (position of that pair's transmitter at t=0)
      rx    : (..., n_tx, n_rx, 3) d t_c / d R_k
      f2    : (..., n_tx, n_rx) f''(t_c) (m/s^2)
    """
    f1, f2, q = excess_path_rates(geom, p, v, a, t_ref_s, t_c_s)
    tau = (np.asarray(t_c_s) - np.asarray(t_ref_s)[..., None, None])[..., None]
    gP, gV = q["gP"], q["gV"]
    dtheta = np.concatenate([gP, gP * tau + gV, gP * 0.5 * tau**2 + gV * tau], axis=-1)
    inv = -1.0 / f2[..., None]
    return dict(theta=dtheta * inv, tx=q["gT"] * inv, rx=q["gR"] * inv, f2=f2)
