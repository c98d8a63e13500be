"""Cramer-Rao bound of the target's motion from crossing times and station errors.

Measurements: the crossing times t_i = h_i(q, s) + e_i (e_i ~ N(0, sigma_i^2)) of the used
pairs and the measured station coordinates s_m = s + e_s (per-axis sigmas). Unknowns
phi = (q, s): the motion parameters q and the true station coordinates (nuisance, only
those with a non-zero sigma). With H = d(t, s_m)/d(phi) and W the inverse measurement
covariance, the Fisher information is F = H^T W H, and the bound on any function g(phi)
is G F^-1 G^T with G = dg/dphi.

The reported quantity g is what the estimators report and the paper scores: the target's
position and velocity at its first crossing (the true intersection with the first
baseline, which moves with the stations) and its acceleration, in 3-D ENU.

Parameterisations ("constraint"):
  "3d"    q = (p, v, a) in 3-D at the reference time (9; 6 for constant velocity)
  "plane" q = the paper's 2-D (x0, y0, vx, vy, ax, ay) in the plane of the baselines, whose
          frame is built from the stations (``estimators.plane_basis``) and moves with them.

Derivatives are central finite differences of the exact crossing-time solver (an
independent route from the analytic Jacobians used by the Gauss-Newton estimators).
"""

from __future__ import annotations

import numpy as np

from .estimators import _lstsq, plane_basis
from .geometry import PairGeometry, refine_crossing_times_s, target_state

SIGMA_T_FLOOR_S = 1e-9
STEP = dict(pos=1e-2, vel=1e-3, acc=1e-4, rx=1e-2, tx=1.0)


def motion_crlb(tx_pos_m, tx_vel_mps, rx_pos_m, p_m, v_mps, a_mps2, t_ref_s, t_cross_s,
                sigma_s, rx_sigma_m, tx_sigma_m, model="ca", constraint="3d"):
    """Bound on the covariance of (position at first crossing, velocity there, acceleration).

    tx_pos_m (n_tx, 3), tx_vel_mps (n_tx, 3), rx_pos_m (n_rx, 3): true stations (m, m/s).
    p_m, v_mps, a_mps2 (3,): true target state at t_ref_s.
    t_cross_s (n_tx, n_rx): true crossing times, NaN for pairs not used.
    sigma_s (n_tx, n_rx) or scalar; rx_sigma_m (n_rx,) or scalar; tx_sigma_m (n_tx,) or scalar.
    Returns dict(cov (9, 9), std (9,), t_first_s, n_par) ; cov is inf where unobservable.
    """
    if model not in ("ca", "cv"):
        raise ValueError(f"model {model!r}: expected 'ca' or 'cv' (the bound is of one model; "
                         "'auto' chooses per estimate)")
    if constraint not in ("3d", "plane"):
        raise ValueError(f"constraint {constraint!r}: expected '3d' or 'plane'")
    tx = np.asarray(tx_pos_m, float)
    txv = np.asarray(tx_vel_mps, float)
    rx = np.asarray(rx_pos_m, float)
    if tx.ndim != 2 or tx.shape[1] != 3 or rx.ndim != 2 or rx.shape[1] != 3:
        raise ValueError(f"tx_pos_m {tx.shape} and rx_pos_m {rx.shape}: expected (n_tx, 3) "
                         "and (n_rx, 3)")
    n_tx, n_rx = tx.shape[0], rx.shape[0]
    tc = np.asarray(t_cross_s, float)
    if tc.shape != (n_tx, n_rx):
        raise ValueError(f"t_cross_s {tc.shape}: expected (n_tx, n_rx) = {(n_tx, n_rx)}")
    if model == "cv" and np.any(np.asarray(a_mps2, float) != 0):
        raise ValueError("model 'cv' with a nonzero a_mps2: the bound would be of another "
                         "trajectory than t_cross_s's (use model 'ca')")
    used = np.isfinite(tc)
    n_idx, k_idx = np.nonzero(used)
    sigmas = {}
    for name, val, shape in (("sigma_s", sigma_s, (n_tx, n_rx)), ("rx_sigma_m", rx_sigma_m,
                                                                   (n_rx,)),
                             ("tx_sigma_m", tx_sigma_m, (n_tx,))):
        v = np.asarray(val, float)
        if v.ndim and v.shape != shape:  # (a (4,) sigma_s on 4 x 4 had broadcast silently)
            raise ValueError(f"{name} {v.shape}: expected a scalar or {shape}")
        w = v[used] if name == "sigma_s" and v.ndim else v  # (unused pairs' sigma: any)
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"{name} must be finite and >= 0 (0: exact), got {val!r}")
        sigmas[name] = np.broadcast_to(v, shape)
    sig_t = sigmas["sigma_s"][n_idx, k_idx]
    sig_rx, sig_tx = sigmas["rx_sigma_m"], sigmas["tx_sigma_m"]
    i_first = int(np.argmin(np.where(used, tc, np.inf).ravel()))
    nf, kf = divmod(i_first, n_rx)
    t_first = tc[nf, kf]
    # the state at the first crossing is the parameterisation point
    p1, v1 = target_state(np.asarray(p_m, float), np.asarray(v_mps, float),
                          np.asarray(a_mps2, float), t_first - t_ref_s)
    a1 = np.asarray(a_mps2, float)
    n_acc = 3 if model == "ca" else 0

    uk, un = np.unique(k_idx), np.unique(n_idx)

    def frame(rx_s, tx_s):  # the plane of the crossed baselines (used stations only)
        o, ex, ey = plane_basis(rx_s[uk][None], (tx_s + txv * np.nanmean(tc))[un][None])
        return o[0], ex[0], ey[0]

    if constraint == "plane":
        o, ex, ey = frame(rx, tx)
        xy = lambda w: np.array([w @ ex, w @ ey])  # noqa: E731
        q0 = np.concatenate([xy(p1 - o), xy(v1), xy(a1)[: 2 if n_acc else 0]])
    else:
        q0 = np.concatenate([p1, v1, a1[:n_acc]])
    n_q = q0.size
    free_rx = [k for k in range(n_rx) if sig_rx[k] > 0]
    free_tx = [n for n in range(n_tx) if sig_tx[n] > 0]
    phi0 = np.concatenate([q0, rx[free_rx].ravel(), tx[free_tx].ravel()])

    def unpack(phi):
        q = phi[:n_q]
        rx_s = rx.copy()
        tx_s = tx.copy()
        off = n_q
        for k in free_rx:
            rx_s[k] = phi[off:off + 3]
            off += 3
        for n in free_tx:
            tx_s[n] = phi[off:off + 3]
            off += 3
        if constraint == "plane":
            o, ex, ey = frame(rx_s, tx_s)
            qq = np.zeros(6)
            qq[:n_q] = q
            th = np.concatenate([o + qq[0] * ex + qq[1] * ey, qq[2] * ex + qq[3] * ey,
                                 qq[4] * ex + qq[5] * ey])
        else:
            th = np.zeros(9)
            th[:n_q] = q
        return th, rx_s, tx_s

    def h_and_g(phi):
        th, rx_s, tx_s = unpack(phi)
        geom = PairGeometry(tx_s, txv, rx_s)
        t = refine_crossing_times_s(geom, th[0:3], th[3:6], th[6:9], t_first,
                                    np.where(used, tc, np.nan))
        tf = t[nf, kf]
        P, V = target_state(th[0:3], th[3:6], th[6:9], tf - t_first)
        return t[n_idx, k_idx], np.concatenate([P, V, th[6:9]])

    steps = np.concatenate([_q_steps(n_q, constraint, n_acc),
                            np.full(3 * len(free_rx), STEP["rx"]),
                            np.full(3 * len(free_tx), STEP["tx"])])
    n_phi = phi0.size
    Ht = np.zeros((n_idx.size, n_phi))
    G = np.zeros((9, n_phi))
    for j in range(n_phi):
        d = np.zeros(n_phi)
        d[j] = steps[j]
        tp, gp = h_and_g(phi0 + d)
        tm, gm = h_and_g(phi0 - d)
        Ht[:, j] = (tp - tm) / (2 * steps[j])
        G[:, j] = (gp - gm) / (2 * steps[j])
    sig_s = np.concatenate([np.repeat(sig_rx[free_rx], 3), np.repeat(sig_tx[free_tx], 3)])
    w_t = 1.0 / np.maximum(sig_t, SIGMA_T_FLOOR_S)
    A = np.vstack([Ht * w_t[:, None],
                   np.hstack([np.zeros((sig_s.size, n_q)), np.diag(1.0 / sig_s)])
                   if sig_s.size else np.zeros((0, n_phi))])
    if A.shape[0] < n_phi:
        cov = np.full((9, 9), np.inf)
    else:
        norm = np.linalg.norm(A, axis=0)
        s = (np.linalg.svd(A / norm, compute_uv=False) if np.all(norm > 0)
             else np.zeros(1))  # (a column of zeros: coplanar stations' out-of-plane motion)
        if s[-1] <= 1e-12 * s[0]:
            cov = np.full((9, 9), np.inf)
        else:
            _, cov_phi = _lstsq(A[None], np.zeros((1, A.shape[0])))
            cov = G @ cov_phi[0] @ G.T
    return dict(cov=cov, std=np.sqrt(np.diag(cov)), t_first_s=t_first, n_par=n_q,
                first_pair=(nf, kf))


def _q_steps(n_q, constraint, n_acc):
    if constraint == "plane":
        per = [STEP["pos"]] * 2 + [STEP["vel"]] * 2 + [STEP["acc"]] * (2 if n_acc else 0)
    else:
        per = [STEP["pos"]] * 3 + [STEP["vel"]] * 3 + [STEP["acc"]] * n_acc
    return np.array(per[:n_q])

