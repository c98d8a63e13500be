"""Compiled kernels (numba) and their plain-numpy twins.

``paper_batch(tx_pos_m, rx_pos_m, time_s, n_idx, k_idx, n_par)`` is the paper's estimator
(eqs. 1-10, the same frame and equations as ``fsrsim.estimators``' ``paper`` method) for a
batch of trials, fused into one loop per trial: no covariance, no chi-square, for Monte
Carlo. Its numpy twin, ``paper_batch_numpy``, runs the batched numpy implementation;
``tests/test_kernels.py`` checks that they agree. Set ``FSRSIM_NO_NUMBA=1`` to use the twin.

Inputs: tx_pos_m (B, N, 3) transmitter positions at the time used for the plane (m),
rx_pos_m (B, K, 3) receiver positions (m), time_s (B, P) crossing times of the used pairs
(s), n_idx / k_idx (P,) their transmitter / receiver indices, n_par 6 (ca) or 4 (cv).
Returns theta (B, 9): position and velocity at the first crossing, acceleration; and
t_ref_s (B,).
"""

from __future__ import annotations

import math
import os

import numpy as np

try:  # numba is a dependency; the twin keeps everything working without it
    if os.environ.get("FSRSIM_NO_NUMBA"):
        raise ImportError
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    HAVE_NUMBA = False


def paper_batch_numpy(tx_pos_m, rx_pos_m, time_s, n_idx, k_idx, n_par):
    """The twin: the batched numpy implementation of ``estimators`` (method 'paper')."""
    from .estimators import _lstsq, _paper_design, _plane_to_3d, plane_basis, to_plane

    B = time_s.shape[0]
    origin, ex, ey = plane_basis(rx_pos_m, tx_pos_m)
    xt, yt = to_plane(tx_pos_m, origin, ex, ey)
    xr, yr = to_plane(rx_pos_m, origin, ex, ey)
    iref = np.argmin(time_s, axis=-1)
    t_ref = time_s[np.arange(B), iref]
    s = dict(tau=time_s - t_ref[:, None], xt=xt[:, n_idx], yt=yt[:, n_idx], xr=xr[:, k_idx],
             yr=yr[:, k_idx], origin=origin, ex=ex, ey=ey)
    C, F = _paper_design(s, n_par)
    X, _ = _lstsq(C, F)
    pos, vel, acc, _ = _plane_to_3d(X, s, n_par)
    return np.concatenate([pos, vel, acc], axis=-1), t_ref


def _top_eigvec_py(S, v):
    """Power iteration in place on unit v for the top eigenvector of a symmetric 3x3 S,
    started from S's largest column. Returns whether it settled to 1e-15."""
    best = -1.0
    for c in range(3):
        n = math.sqrt(S[0, c] ** 2 + S[1, c] ** 2 + S[2, c] ** 2)
        if n > best:
            best = n
            if n > 0:
                v[0], v[1], v[2] = S[0, c] / n, S[1, c] / n, S[2, c] / n
    if best <= 0:
        return False
    for _ in range(500):
        w0 = S[0, 0] * v[0] + S[0, 1] * v[1] + S[0, 2] * v[2]
        w1 = S[1, 0] * v[0] + S[1, 1] * v[1] + S[1, 2] * v[2]
        w2 = S[2, 0] * v[0] + S[2, 1] * v[1] + S[2, 2] * v[2]
        n = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if n == 0.0:
            return False
        w0, w1, w2 = w0 / n, w1 / n, w2 / n
        d = abs(w0 - v[0]) + abs(w1 - v[1]) + abs(w2 - v[2])
        v[0], v[1], v[2] = w0, w1, w2
        if d < 1e-15:
            return True
    return False


def _lstsq_chol_py(C, F, n, G, g, X):
    """Eq. (8), X = (C^T C)^-1 C^T F, through the Cholesky factor of the column-equilibrated
    C^T C: half the work of Householder QR. The equilibrated C of these networks has a
    condition number of 15 (Table 3) to about 1e3 (3T-2R), so the normal equations lose at
    most six of sixteen digits; the twin test holds the kernel to the QR solution.
    G (6, 6), g (6,) and X (6,) are work buffers."""
    P = C.shape[0]
    for j in range(6):
        X[j] = 0.0
    for j in range(n):
        s = 0.0
        for i in range(P):
            s += C[i, j] * C[i, j]
        X[j] = math.sqrt(s) if s > 0 else 1.0  # column scales, kept in X until the end
    for a in range(n):
        acc = 0.0
        for i in range(P):
            acc += C[i, a] * F[i]
        g[a] = acc / X[a]
        for c in range(a + 1):
            acc = 0.0
            for i in range(P):
                acc += C[i, a] * C[i, c]
            G[a, c] = acc / (X[a] * X[c])
    for j in range(n):  # Cholesky, lower triangle in place
        d = G[j, j]
        for c in range(j):
            d -= G[j, c] * G[j, c]
        d = math.sqrt(d) if d > 0 else 0.0
        G[j, j] = d
        for i in range(j + 1, n):
            acc = G[i, j]
            for c in range(j):
                acc -= G[i, c] * G[j, c]
            G[i, j] = acc / d if d > 0 else 0.0
    for i in range(n):  # L y = g
        acc = g[i]
        for c in range(i):
            acc -= G[i, c] * g[c]
        g[i] = acc / G[i, i] if G[i, i] > 0 else 0.0
    for i in range(n - 1, -1, -1):  # L^T x = y
        acc = g[i]
        for c in range(i + 1, n):
            acc -= G[c, i] * g[c]
        g[i] = acc / G[i, i] if G[i, i] > 0 else 0.0
    for j in range(n):
        X[j] = g[j] / X[j]


if HAVE_NUMBA:
    _jit = numba.njit(cache=True, error_model="numpy")
    _top_eigvec = _jit(_top_eigvec_py)
    _lstsq_chol = _jit(_lstsq_chol_py)

    @numba.njit(cache=True, error_model="numpy")
    def _paper_kernel(tx, rx, tt, n_idx, k_idx, n_par, out, t_ref_out, ok):
        """One trial per iteration: frame, eq. (1), eqs. (5)-(7), eq. (8), eq. (10)."""
        B, N = tx.shape[0], tx.shape[1]
        K = rx.shape[1]
        P = tt.shape[1]
        S = np.empty((3, 3))
        C = np.empty((P, 6))
        F = np.empty(P)
        G = np.empty((6, 6))
        g = np.empty(6)
        X = np.empty(6)
        xs = np.empty(N + K)
        ys = np.empty(N + K)
        ex = np.empty(3)
        ey = np.empty(3)
        o = np.empty(3)
        sd = np.empty(3)
        for b in range(B):
            for i in range(3):
                o[i] = rx[b, 0, i]
            # x axis: top eigenvector of the receivers' offsets from R1 (scatter matrix)
            for i in range(3):
                sd[i] = 0.0
                for j in range(3):
                    S[i, j] = 0.0
            for k in range(1, K):
                for i in range(3):
                    di = rx[b, k, i] - o[i]
                    sd[i] += di
                    for j in range(3):
                        S[i, j] += di * (rx[b, k, j] - o[j])
            conv1 = _top_eigvec(S, ex)
            if ex[0] * sd[0] + ex[1] * sd[1] + ex[2] * sd[2] < 0:
                for i in range(3):
                    ex[i] = -ex[i]
            # y axis: top eigenvector of the satellites' unit directions less their x part
            for i in range(3):
                sd[i] = 0.0
                for j in range(3):
                    S[i, j] = 0.0
            for n in range(N):
                u0, u1, u2 = tx[b, n, 0] - o[0], tx[b, n, 1] - o[1], tx[b, n, 2] - o[2]
                un = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
                u0, u1, u2 = u0 / un, u1 / un, u2 / un
                a = u0 * ex[0] + u1 * ex[1] + u2 * ex[2]
                w0, w1, w2 = u0 - a * ex[0], u1 - a * ex[1], u2 - a * ex[2]
                sd[0] += w0
                sd[1] += w1
                sd[2] += w2
                S[0, 0] += w0 * w0
                S[0, 1] += w0 * w1
                S[0, 2] += w0 * w2
                S[1, 1] += w1 * w1
                S[1, 2] += w1 * w2
                S[2, 2] += w2 * w2
            S[1, 0], S[2, 0], S[2, 1] = S[0, 1], S[0, 2], S[1, 2]
            conv2 = _top_eigvec(S, ey)
            ok[b] = conv1 and conv2
            sg = -1.0 if ey[0] * sd[0] + ey[1] * sd[1] + ey[2] * sd[2] < 0 else 1.0
            a = ey[0] * ex[0] + ey[1] * ex[1] + ey[2] * ex[2]
            nn = 0.0
            for i in range(3):
                ey[i] = sg * ey[i] - sg * a * ex[i]
                nn += ey[i] * ey[i]
            nn = math.sqrt(nn)
            for i in range(3):
                ey[i] /= nn
            # eq. (1): projection on the x axis and signed distance from it
            for m in range(N + K):
                if m < N:
                    d0, d1, d2 = tx[b, m, 0] - o[0], tx[b, m, 1] - o[1], tx[b, m, 2] - o[2]
                else:
                    d0 = rx[b, m - N, 0] - o[0]
                    d1 = rx[b, m - N, 1] - o[1]
                    d2 = rx[b, m - N, 2] - o[2]
                x = d0 * ex[0] + d1 * ex[1] + d2 * ex[2]
                r0, r1, r2 = d0 - x * ex[0], d1 - x * ex[1], d2 - x * ex[2]
                dist = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                if r0 * ey[0] + r1 * ey[1] + r2 * ey[2] < 0:
                    dist = -dist
                xs[m] = x
                ys[m] = dist
            tr = tt[b, 0]
            for p in range(1, P):
                if tt[b, p] < tr:
                    tr = tt[b, p]
            t_ref_out[b] = tr
            # eqs. (5)-(7)
            for p in range(P):
                n = n_idx[p]
                k = k_idx[p]
                xt, yt, xr, yr = xs[n], ys[n], xs[N + k], ys[N + k]
                tau = tt[b, p] - tr
                dy = yt - yr
                dx = xr - xt
                C[p, 0] = dy
                C[p, 1] = dx
                C[p, 2] = dy * tau
                C[p, 3] = dx * tau
                C[p, 4] = 0.5 * dy * tau * tau
                C[p, 5] = 0.5 * dx * tau * tau
                F[p] = xr * yt - xt * yr
            _lstsq_chol(C, F, n_par, G, g, X)
            # eq. (10), and the same direction cosines for velocity and acceleration
            for i in range(3):
                out[b, i] = o[i] + X[0] * ex[i] + X[1] * ey[i]
                out[b, 3 + i] = X[2] * ex[i] + X[3] * ey[i]
                out[b, 6 + i] = (X[4] * ex[i] + X[5] * ey[i]) if n_par == 6 else 0.0


def paper_batch(tx_pos_m, rx_pos_m, time_s, n_idx, k_idx, n_par):
    """The paper's estimator for a batch (compiled; the twin without numba).

    Trials whose frame the power iteration did not settle (degenerate eigenvalues) are
    recomputed by the twin."""
    if not HAVE_NUMBA:
        return paper_batch_numpy(tx_pos_m, rx_pos_m, time_s, n_idx, k_idx, n_par)
    B = time_s.shape[0]
    out = np.empty((B, 9))
    t_ref = np.empty(B)
    ok = np.empty(B, np.bool_)
    _paper_kernel(np.ascontiguousarray(tx_pos_m, float), np.ascontiguousarray(rx_pos_m, float),
                  np.ascontiguousarray(time_s, float), np.ascontiguousarray(n_idx, np.int64),
                  np.ascontiguousarray(k_idx, np.int64), int(n_par), out, t_ref, ok)
    if not np.all(ok):
        bad = ~ok
        o2, t2 = paper_batch_numpy(tx_pos_m[bad], rx_pos_m[bad], time_s[bad], n_idx, k_idx,
                                   n_par)
        out[bad], t_ref[bad] = o2, t2
    return out, t_ref
