"""Estimators of a uniformly accelerated target's motion from baseline crossing times.

Every estimator is batched: inputs carry a leading batch axis B (Monte Carlo trials;
B = 1 for a single estimate) and one common set of used pairs. Each returns the state
at ``t_ref_s``, the first measured crossing (the paper's time origin) for the plane's
least squares and ``line3d``, the fitted trajectory's crossing of that baseline for
``mlplane`` and ``ml3d`` (docs/FORMAT.md): position
``pos_m`` (B, 3), velocity ``vel_mps`` (B, 3), acceleration ``acc_mps2`` (B, 3), and a
9x9 covariance of (pos, vel, acc) from first-order propagation of the stated errors.

Methods (``METHODS``), chosen by name:

``paper``
    The paper's least squares, exactly [P1 eqs. 1-10]: the plane of the baselines
    with R1 as origin and the receivers along the x axis, 2-D coordinates by eq. (1)
    (projection on the x axis, distance from it), C and F by eqs. (5)-(7),
    X = (C^T C)^-1 C^T F (eq. 8), back to 3-D by eq. (10).
``wls``
    The paper's equations (5)-(7) weighted by the variance of each row's residual,
    propagated from that crossing's time sigma and its stations' position sigmas
    (diagonal weights, iterated).
``gls``
    As ``wls`` with the full covariance of the rows: rows that share a receiver or a
    transmitter, or the reference crossing, have correlated errors.
``mlplane``
    Maximum likelihood on the crossing times themselves with the paper's plane
    constraint: the exact Doppler-zero (minimum excess path) model in 3-D, Gauss-Newton
    from ``gls``, station errors folded into the time covariance.
``line3d``
    No common plane: each crossing puts the target on the 3-D baseline line at the
    crossing time (satellite positions at that time), two linear equations per crossing,
    solved by least squares with each row weighted by its propagated error variance.
    Exact when the trajectory meets every baseline (coplanar stations); otherwise the
    miss distances are model error, which ``ml3d`` removes.
``ml3d``
    No plane and no intersection assumption: the exact closest-approach model in 3-D
    (9 unknowns; 6 for constant velocity), Gauss-Newton from ``line3d``.

Models: ``ca`` (constant acceleration), ``cv`` (constant velocity, a = 0) and ``auto``,
which fits both and keeps ``cv`` unless the likelihood-ratio statistic
chi2_cv - chi2_ca exceeds the chi-square quantile of (1 - alpha) with the difference
in the number of unknowns as degrees of freedom (nested-model test).

References: [P1] "Parameter Estimation for Uniformly Accelerating Moving Target in the
Forward Scatter Radar Network", Remote Sens. 2022, 14, 1006 (../shared/paper.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .geometry import (PairGeometry, between_stations, crossing_time_partials,
                       refine_crossing_times_s)

RANK_RTOL = 1e-7
GN_MAX_ITER = 60
GN_TOL = 1e-10
CHI2_TOL = 1e-9
GLS_ITER = 3
MODEL_ALPHA = 0.01
MISS_START_M = (30.0,)  # ml3d also starts this far to either side of line3d (m)


class GeometryError(ValueError):
    """The geometry or the crossings cannot determine the unknowns (exit code 2)."""


@dataclass(frozen=True)
class Crossings:
    """Measured inputs of an estimator, batched over a leading axis B.

    tx_pos_m : (B, n_tx, 3) transmitter positions at t = 0 (m), as measured
    tx_vel_mps : (n_tx, 3) or (B, n_tx, 3) transmitter velocities (m/s)
    rx_pos_m : (B, n_rx, 3) receiver positions (m), as measured
    time_s : (B, n_tx, n_rx) measured crossing times (s); NaN where not crossed
    sigma_s : (n_tx, n_rx) 1-sigma of each crossing time (s)
    rx_sigma_m : (n_rx,) 1-sigma per axis of each receiver position (m)
    tx_sigma_m : (n_tx,) 1-sigma per axis of each transmitter position (m)
    tx_id, rx_id : names used in messages
    """

    tx_pos_m: np.ndarray
    tx_vel_mps: np.ndarray
    rx_pos_m: np.ndarray
    time_s: np.ndarray
    sigma_s: np.ndarray
    rx_sigma_m: np.ndarray
    tx_sigma_m: np.ndarray
    tx_id: tuple = ()
    rx_id: tuple = ()

    def __post_init__(self):
        # float arrays whatever was given (lists, int arrays: an int64 station array had
        # failed deep in the covariance with a ufunc casting error, lists with a TypeError)
        for name in ("tx_pos_m", "tx_vel_mps", "rx_pos_m", "time_s", "sigma_s", "rx_sigma_m",
                     "tx_sigma_m"):
            try:
                arr = np.asarray(getattr(self, name), dtype=float)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"Crossings.{name}: expected a numeric array ({exc})") from None
            object.__setattr__(self, name, arr)

    @property
    def n_tx(self):
        return self.tx_pos_m.shape[-2]

    @property
    def n_rx(self):
        return self.rx_pos_m.shape[-2]

    @property
    def used(self):
        """(n_tx, n_rx) pairs with a crossing in every batch element."""
        return np.all(np.isfinite(self.time_s), axis=0)

    def names(self, n, k):
        tx = self.tx_id[n] if self.tx_id else f"T{n + 1}"
        rx = self.rx_id[k] if self.rx_id else f"R{k + 1}"
        return f"{tx}-{rx}"


def single(tx_pos_m, rx_pos_m, time_s, sigma_s=1e-3, rx_sigma_m=0.0, tx_sigma_m=0.0,
           tx_vel_mps=None, tx_id=(), rx_id=()):
    """Build a B = 1 ``Crossings`` from unbatched arrays (scalars broadcast)."""
    tx = np.asarray(tx_pos_m, float)
    rx = np.asarray(rx_pos_m, float)
    t = np.asarray(time_s, float)
    n_tx, n_rx = tx.shape[0], rx.shape[0]
    vel = np.zeros_like(tx) if tx_vel_mps is None else np.asarray(tx_vel_mps, float)
    return Crossings(tx[None], vel, rx[None], t[None],
                     np.broadcast_to(np.asarray(sigma_s, float), (n_tx, n_rx)).copy(),
                     np.broadcast_to(np.asarray(rx_sigma_m, float), (n_rx,)).copy(),
                     np.broadcast_to(np.asarray(tx_sigma_m, float), (n_tx,)).copy(),
                     tuple(tx_id), tuple(rx_id))


@dataclass
class Estimate:
    """Result of an estimator (batched). Covariance order: pos (3), vel (3), acc (3)."""

    method: str
    model: np.ndarray  # (B,) str, 'ca' or 'cv'
    t_ref_s: np.ndarray  # (B,)
    pos_m: np.ndarray  # (B, 3) at t_ref_s
    vel_mps: np.ndarray  # (B, 3) at t_ref_s
    acc_mps2: np.ndarray  # (B, 3)
    cov: np.ndarray  # (B, 9, 9)
    chi2: np.ndarray  # (B,)
    dof: int  # of chi2 (model 'auto', a mixed batch: ca's; extra["dof_per_trial"])
    used: np.ndarray  # (n_tx, n_rx)
    n_iter: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def theta(self):
        return np.concatenate([self.pos_m, self.vel_mps, self.acc_mps2], axis=-1)


# ----------------------------------------------------------------------------- helpers


def _unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _top_eigvec(S):
    """Eigenvector of the largest eigenvalue of symmetric (B, 3, 3)."""
    w, V = np.linalg.eigh(S)
    return V[..., :, -1]


def _pairs(cr: Crossings):
    used = cr.used
    n_idx, k_idx = np.nonzero(used)
    return used, n_idx, k_idx


def check_crossings(cr: Crossings):
    """Refuse inputs of the wrong shape, and stated sigmas that are negative or not finite
    where they are used, naming the field (ValueError)."""
    def arr(name):
        return np.asarray(getattr(cr, name))

    tx, rx, t = arr("tx_pos_m"), arr("rx_pos_m"), arr("time_s")
    for name, a in (("tx_pos_m", tx), ("rx_pos_m", rx)):
        if a.ndim != 3 or a.shape[-1] != 3:
            raise ValueError(f"Crossings.{name}: shape {a.shape}, expected (B, n, 3)")
    B, n_tx, n_rx = tx.shape[0], tx.shape[1], rx.shape[1]
    if rx.shape[0] != B:
        raise ValueError(f"Crossings.rx_pos_m: {rx.shape[0]} batch rows, tx_pos_m has {B}")
    if t.shape != (B, n_tx, n_rx):
        raise ValueError(f"Crossings.time_s: shape {t.shape}, expected (B, n_tx, n_rx) = "
                         f"{(B, n_tx, n_rx)}")
    vel = arr("tx_vel_mps")
    if vel.shape not in ((n_tx, 3), (B, n_tx, 3)):
        raise ValueError(f"Crossings.tx_vel_mps: shape {vel.shape}, expected {(n_tx, 3)} or "
                         f"{(B, n_tx, 3)}")
    used = cr.used
    n_idx, k_idx = np.nonzero(used)
    for name, shape, idx in (("sigma_s", (n_tx, n_rx), (n_idx, k_idx)),
                             ("rx_sigma_m", (n_rx,), (np.unique(k_idx),)),
                             ("tx_sigma_m", (n_tx,), (np.unique(n_idx),))):
        a = arr(name)
        if a.shape != shape:
            raise ValueError(f"Crossings.{name}: shape {a.shape}, expected {shape}")
        v = a[idx]
        if not np.all(np.isfinite(v)) or np.any(v < 0):
            bad = v[~(np.isfinite(v) & (v >= 0))][0]
            raise ValueError(f"Crossings.{name}: a stated sigma is {bad} where it is used; "
                             "sigmas are finite and non-negative")


def check_geometry(cr: Crossings, n_unknown: int, what: str):
    """Refuse configurations that cannot be solved, saying why (paper appendix A)."""
    used, n_idx, k_idx = _pairs(cr)
    for name, pos, ids in (("receiver", cr.rx_pos_m, np.unique(k_idx)),
                           ("transmitter", cr.tx_pos_m, np.unique(n_idx))):
        bad = [j for j in ids if not np.all(np.isfinite(pos[:, j]))]
        if bad:
            label = (lambda j: cr.names(0, j).split("-")[1]) if name == "receiver" else (
                lambda j: cr.names(j, 0).split("-")[0])
            raise GeometryError(f"{what}: {name} position not finite (NaN or infinite) for "
                                + ", ".join(label(j) for j in bad))
    P = n_idx.size
    if P < n_unknown:
        missing = [cr.names(n, k) for n in range(cr.n_tx) for k in range(cr.n_rx)
                   if not used[n, k]]
        raise GeometryError(
            f"{what}: {P} crossings for {n_unknown} unknowns; fewer crossings than unknowns"
            + (f" (no crossing on {', '.join(missing)})" if missing else ""))
    if np.unique(n_idx).size == 1:
        raise GeometryError(
            f"{what}: all {P} crossings are on baselines of one transmitter "
            f"({cr.names(n_idx[0], k_idx[0]).split('-')[0]}): a trajectory scaled about the "
            "transmitter crosses every baseline at the same instants, so the rank is one short "
            "(T-R^N, paper appendix A); at least 2 transmitters and 3 receivers or 3 and 2 "
            "are needed")
    if np.unique(k_idx).size == 1:
        raise GeometryError(
            f"{what}: all {P} crossings are on baselines of one receiver "
            f"({cr.names(n_idx[0], k_idx[0]).split('-')[1]}): a trajectory scaled about the "
            "receiver crosses every baseline at the same instants (T^N-R, paper appendix A); "
            "at least 2 transmitters and 3 receivers or 3 and 2 are needed")
    T = cr.tx_pos_m[0][n_idx]
    R = cr.rx_pos_m[0][k_idx]
    u = _unit(T - R)
    cosang = np.abs(u @ u.T)
    if np.all(cosang > 1.0 - 1e-15):
        raise GeometryError(f"{what}: all baselines are parallel; their crossings cannot fix "
                            "the target's position along them")
    return used, n_idx, k_idx


def _orders(n_par, dim):
    """Time order of each unknown (0 position, 1 velocity, 2 acceleration)."""
    per = [0, 0, 1, 1, 2, 2] if dim == 2 else [0, 0, 0, 1, 1, 1, 2, 2, 2]
    return np.array(per[:n_par])


def _check_rank(A, n_unknown, what, orders, span_s):
    """Raise if the design A (B, m, n) is rank-deficient (batch element 0).

    Columns are put in comparable physical units first (an unknown of time order j has
    the scale L / span_s^j, span_s the spread of the crossing times, so its column is
    multiplied by span_s^-j), so a column that is zero up to rounding, e.g. motion the
    crossings cannot see, stays small.
    """
    if float(span_s) == 0.0 and np.max(orders) >= 1:
        raise GeometryError(f"{what}: every crossing time is the same (a span of 0 s): the "
                            "velocity and the acceleration are not determined")
    A0 = A[0] * (max(float(span_s), 1e-3) ** (-orders.astype(float)))[None, :]
    if np.any(np.linalg.norm(A0, axis=0) == 0):
        raise GeometryError(f"{what}: rank-deficient geometry (a column of the design matrix "
                            "is zero, e.g. baselines perpendicular to the ground and parallel)")
    s = np.linalg.svd(A0, compute_uv=False)
    rank = int(np.sum(s > RANK_RTOL * s[0]))
    if rank < n_unknown:
        raise GeometryError(f"{what}: rank-deficient geometry (rank {rank} of {n_unknown} "
                            "unknowns): the crossing times do not determine the motion")


def _lstsq(A, b):
    """Batched least squares min |A x - b| by QR with column equilibration.

    A (B, m, n), b (B, m). Returns x (B, n) and (A^T A)^-1 (B, n, n).
    """
    scale = np.linalg.norm(A, axis=-2)
    scale = np.where(scale > 0, scale, 1.0)
    As = A / scale[..., None, :]
    Q, Rm = np.linalg.qr(As)
    y = np.einsum("...mi,...m->...i", Q, b)
    try:
        Rinv = np.linalg.inv(Rm)
    except np.linalg.LinAlgError:
        # a singular trial in a batch: pseudo-inverse, so the others are unaffected
        Rinv = np.linalg.pinv(Rm)
    xs = np.einsum("...ij,...j->...i", Rinv, y)
    covs = Rinv @ np.swapaxes(Rinv, -1, -2)
    x = xs / scale
    cov = covs / scale[..., :, None] / scale[..., None, :]
    return x, cov


def _whitener(Sigma):
    """Lower Cholesky factor of Sigma (B, P, P) with a small relative jitter."""
    P = Sigma.shape[-1]
    tr = np.trace(Sigma, axis1=-2, axis2=-1)[..., None, None] / P
    jitter = np.where(tr > 0, tr * 1e-12, 1.0)
    return np.linalg.cholesky(Sigma + jitter * np.eye(P))


def _gls(A, b, Sigma):
    """Generalised least squares. Returns x, cov (A^T S^-1 A)^-1, chi2."""
    L = _whitener(Sigma)
    Aw = np.linalg.solve(L, A)
    bw = np.linalg.solve(L, b[..., None])[..., 0]
    x, cov = _lstsq(Aw, bw)
    r = bw - np.einsum("...mn,...n->...m", Aw, x)
    return x, cov, np.einsum("...m,...m->...", r, r)


def _floor_var(v):
    """Variances with zeros replaced by a tiny fraction of the largest (or 1)."""
    top = np.max(v, axis=-1, keepdims=True)
    return np.where(v > 0, v, np.where(top > 0, top * 1e-12, 1.0))


def _sandwich(A, covW, w, Sigma):
    """Covariance of a weighted LS solution (A^T W A)^-1 A^T W S W A (A^T W A)^-1."""
    AW = A * w[..., None]
    return covW @ (np.swapaxes(AW, -1, -2) @ Sigma @ AW) @ covW


def _chi2(r, Sigma):
    """r^T Sigma^-1 r, batched."""
    L = _whitener(Sigma)
    rw = np.linalg.solve(L, r[..., None])[..., 0]
    return np.sum(rw**2, axis=-1)


def _ref_index(t):
    """(B,) index of the first crossing among the used pairs (t: (B, P))."""
    return np.argmin(t, axis=-1)


def _time_error_jac(rate, iref):
    """d residual_i / d e_j for residuals whose time is t_i - t_ref (rate: (B, P) or (B,P,m)).

    Crossing j's time error moves its own row and, through the time origin, every other.
    Returns (B, P*, P) where P* is the residual count (P or P*m rows).
    """
    B, P = rate.shape[:2]
    eye = np.eye(P)
    onehot = eye[iref]  # (B, P)
    dtau = eye[None] - onehot[:, None, :]  # (B, P_i, P_j) d tau_i / d e_j
    if rate.ndim == 2:
        return rate[..., None] * dtau
    m = rate.shape[-1]
    J = rate[..., :, None] * dtau[:, :, None, :]  # (B, P, m, P)
    return J.reshape(B, P * m, P)


# ---------------------------------------------------------------------- the paper's plane


def plane_basis(rx_pos_m, tx_pos_m):
    """The paper's 2-D frame: origin R1, x axis along the receivers, y in the baselines' plane.

    rx_pos_m (B, K, 3), tx_pos_m (B, N, 3). The x axis is the least-squares line through R1
    and the other receivers (the direction R1->R2 for K = 2); the y axis is perpendicular to
    it, in the plane that best contains the directions from R1 to the transmitters, pointing
    towards them. Returns origin (B, 3), ex (B, 3), ey (B, 3).
    """
    origin = rx_pos_m[..., 0, :]
    D = rx_pos_m[..., 1:, :] - origin[..., None, :]
    if D.shape[-2] == 0:
        raise GeometryError("the paper's plane needs at least two receivers")
    ex = _top_eigvec(np.einsum("...ki,...kj->...ij", D, D))
    ex = ex * np.sign(np.einsum("...i,...i->...", ex, D.sum(axis=-2)))[..., None]
    u = _unit(tx_pos_m - origin[..., None, :])
    w = u - ex[..., None, :] * np.einsum("...ni,...i->...n", u, ex)[..., None]
    ey = _top_eigvec(np.einsum("...ni,...nj->...ij", w, w))
    ey = ey * np.sign(np.einsum("...i,...i->...", ey, w.sum(axis=-2)))[..., None]
    ey = _unit(ey - ex * np.einsum("...i,...i->...", ey, ex)[..., None])
    return origin, ex, ey


def to_plane(Q, origin, ex, ey):
    """Eq. (1): x = projection on the x axis, y = distance from it (signed by side of ey).

    Q (B, M, 3) -> x (B, M), y (B, M).
    """
    d = Q - origin[..., None, :]
    x = np.einsum("...mi,...i->...m", d, ex)
    rperp = d - x[..., None] * ex[..., None, :]
    dist = np.linalg.norm(rperp, axis=-1)
    side = np.where(np.einsum("...mi,...i->...m", rperp, ey) < 0, -1.0, 1.0)
    return x, side * dist


def _tx_at_crossings(cr: Crossings, n_idx, t):
    """(B, P, 3) each used pair's transmitter where it was at that pair's crossing time t
    (B, P): straight-line motion from t = 0."""
    return cr.tx_pos_m[:, n_idx] + np.asarray(cr.tx_vel_mps)[..., n_idx, :] * t[..., None]


def _plane_setup(cr: Crossings, n_idx, k_idx):
    """Times, 2-D station coordinates of the used pairs, and the basis."""
    B = cr.time_s.shape[0]
    t = cr.time_s[:, n_idx, k_idx]  # (B, P)
    t_mid = np.mean(t, axis=-1)
    tx_now = cr.tx_pos_m + np.asarray(cr.tx_vel_mps) * t_mid[:, None, None]
    # the plane of the crossed baselines: stations without a used crossing take no part
    origin, ex, ey = plane_basis(cr.rx_pos_m[:, np.unique(k_idx)], tx_now[:, np.unique(n_idx)])
    # each row's satellite where it was at that row's crossing (PHYSICS.md 6), in the plane
    # of the mean crossing time (until session 13 every row took the satellite at the mean
    # time: 3.2 m of bias with no noise for satellites at 3 km/s)
    xt, yt = to_plane(_tx_at_crossings(cr, n_idx, t), origin, ex, ey)
    xr, yr = to_plane(cr.rx_pos_m, origin, ex, ey)
    iref = _ref_index(t)
    t_ref = t[np.arange(B), iref]
    tau = t - t_ref[:, None]
    return dict(t=t, tau=tau, iref=iref, t_ref=t_ref, origin=origin, ex=ex, ey=ey,
                xt=xt, yt=yt, xr=xr[:, k_idx], yr=yr[:, k_idx])


def _paper_design(s, n_par):
    """Eqs. (5)-(7): rows [dy, dx, dy t, dx t, dy t^2/2, dx t^2/2], F = x_r y_t - x_t y_r."""
    dy = s["yt"] - s["yr"]
    dx = s["xr"] - s["xt"]
    tau = s["tau"]
    cols = [dy, dx, dy * tau, dx * tau, 0.5 * dy * tau**2, 0.5 * dx * tau**2]
    C = np.stack(cols[:n_par], axis=-1)
    F = s["xr"] * s["yt"] - s["xt"] * s["yr"]
    return C, F


def _plane_to_3d(X, s, n_par):
    """Eq. (10) for position (plus R1) and the same direction cosines for v and a."""
    ex, ey = s["ex"], s["ey"]
    B = X.shape[0]
    Xf = np.zeros((B, 6))
    Xf[:, :n_par] = X
    pos = s["origin"] + Xf[:, 0:1] * ex + Xf[:, 1:2] * ey
    vel = Xf[:, 2:3] * ex + Xf[:, 3:4] * ey
    acc = Xf[:, 4:5] * ex + Xf[:, 5:6] * ey
    M = np.zeros((B, 9, n_par))
    for j in range(n_par):
        blk, comp = divmod(j, 2)
        M[:, 3 * blk:3 * blk + 3, j] = ex if comp == 0 else ey
    return pos, vel, acc, M


def _plane_row_cov(cr, s, X, n_idx, k_idx, n_par, split=False):
    """Covariance (B, P, P) of the rows' residuals r = C X - F from the stated errors.

    r_i = (y_t - y_r)(X(tau) - x_t) + (x_r - x_t)(Y(tau) - y_t); station errors enter
    through their in-plane coordinates, time errors through tau (and the time origin).
    split: return (the time errors' part alone, the whole). (The whole is the weighting's
    model: the frame, which moves with the measured stations, is held fixed; the reported
    covariance takes it in, `_station_jacobian_cov`.)
    """
    B, P = s["tau"].shape
    Xf = np.zeros((B, 6))
    Xf[:, :n_par] = X
    tau = s["tau"]
    Xt = Xf[:, 0:1] + Xf[:, 2:3] * tau + 0.5 * Xf[:, 4:5] * tau**2
    Yt = Xf[:, 1:2] + Xf[:, 3:4] * tau + 0.5 * Xf[:, 5:6] * tau**2
    Vx = Xf[:, 2:3] + Xf[:, 4:5] * tau
    Vy = Xf[:, 3:4] + Xf[:, 5:6] * tau
    xt, yt, xr, yr = s["xt"], s["yt"], s["xr"], s["yr"]
    rate = (yt - yr) * Vx + (xr - xt) * Vy
    Jt = _time_error_jac(rate, s["iref"])  # (B, P, P)
    sig_t = cr.sigma_s[n_idx, k_idx]
    Sigma_t = np.einsum("bij,j,bkj->bik", Jt, sig_t**2, Jt)
    # station errors: d r / d (x_t, y_t, x_r, y_r)
    d_xt, d_yt = -(Yt - yr), Xt - xr
    d_xr, d_yr = Yt - yt, -(Xt - xt)
    zero = np.zeros_like(d_xr)
    Sigma = Sigma_t + _station_cov_3d(cr, n_idx, k_idx, np.stack([d_xr, d_yr, zero], axis=-1),
                                      np.stack([d_xt, d_yt, zero], axis=-1))
    return (Sigma_t, Sigma) if split else Sigma


def _n_par(model, dim):
    return {("ca", 2): 6, ("cv", 2): 4, ("ca", 3): 9, ("cv", 3): 6}[(model, dim)]


def _finish(method, model, pos, vel, acc, cov9, chi2, dof, used, t_ref, n_iter=0,
            extra=None):
    B = pos.shape[0]
    return Estimate(method=method, model=np.full(B, model), t_ref_s=t_ref, pos_m=pos,
                    vel_mps=vel, acc_mps2=acc, cov=cov9, chi2=chi2, dof=dof, used=used,
                    n_iter=n_iter, extra=extra or {})


def _station_jacobian_cov(cr, n_idx, k_idx, out_of):
    """Covariance (B, 9, 9) of an estimate from the stations' stated position errors.

    out_of(cr') -> (B, 9) is the estimate (position, velocity, acceleration) from the same
    times with the stations of cr'. Its derivatives with respect to every coordinate of each
    used station are taken by central differences, so that whatever depends on the measured
    stations is included: in the paper's plane that is also the frame itself (origin R1, the
    receivers' line, the transmitters' side), which an error of R1 normal to the plane moves
    with the whole solution.
    """
    B = cr.time_s.shape[0]
    cov = np.zeros((B, 9, 9))
    for name, sig, idx in (("rx_pos_m", cr.rx_sigma_m, np.unique(k_idx)),
                           ("tx_pos_m", cr.tx_sigma_m, np.unique(n_idx))):
        base = getattr(cr, name)
        for j in idx:
            if not sig[j] > 0:
                continue
            h = max(1e-7 * float(np.max(np.abs(base[:, j, :]))), 1e-3)  # m
            for ax in range(3):
                outs = []
                for sgn in (1.0, -1.0):
                    arr = base.copy()
                    arr[:, j, ax] += sgn * h
                    outs.append(out_of(replace(cr, **{name: arr})))
                d = (outs[0] - outs[1]) / (2.0 * h)  # (B, 9)
                cov += sig[j] ** 2 * d[:, :, None] * d[:, None, :]
    return cov


def _residual_chi2(r, C, w, Sigma):
    """Chi-square of the residuals r = F - C X of a fit with diagonal weights w (B, P):
    r^T pinv(S_r) r, S_r = (I - H) Sigma (I - H)^T, H = C (C^T W C)^-1 C^T W, of rank
    P - n_par. (r^T Sigma^-1 r is a chi-square only for the generalised fit, whose weights
    are Sigma^-1.)

    Computed on the weighted rows, in the basis N of the complement of W^1/2 C (from its
    complete QR): with r_w = W^1/2 r = N z and Sigma_w = W^1/2 Sigma W^1/2 the form is
    z^T pinv(N^T Sigma_w N) z, (P - n) x (P - n), scaled by its own diagonal (the quadratic
    form of a vector in the range of S_r is unchanged by an invertible transform of the
    rows). Forming (C^T W C)^-1 directly loses the projector where the weights span 1e12 (the
    reference crossing's near-zero variance with exact stations, `_floor_var`), and its
    pseudo-inverse then cut off columns (chi2 / dof 1e4 to 1e6 on a coplanar network);
    scaling the P x P form by its diagonal, whose reference entry is at rounding level, put
    it 10 % off per trial (median)."""
    P, n = C.shape[-2], C.shape[-1]
    rank = P - n
    if rank <= 0:  # as many rows as unknowns: an exact solve, nothing to test
        return np.zeros(r.shape[0])
    sw = np.sqrt(w)
    N = np.linalg.qr(C * sw[..., None], mode="complete")[0][..., n:]  # (B, P, P - n)
    A = np.swapaxes(N, -1, -2) @ (Sigma * sw[..., :, None] * sw[..., None, :]) @ N
    z = np.einsum("bpi,bp->bi", N, r * sw)
    d = np.sqrt(np.maximum(np.diagonal(A, axis1=-2, axis2=-1), 0.0))
    d = np.where(d > 0, d, 1.0)
    lam, U = np.linalg.eigh(A / d[..., :, None] / d[..., None, :])
    y = np.einsum("bij,bi->bj", U, z / d)
    keep = lam > 1e-10 * lam[..., -1:]
    return np.sum(np.where(keep, y * y / np.where(keep, lam, 1.0), 0.0), axis=-1)


def _plane_family(cr: Crossings, model: str, weighting: str, covariance: bool = True):
    n_par = _n_par(model, 2)
    what = f"method '{weighting}' ({model})"
    used, n_idx, k_idx = check_geometry(cr, n_par, what)
    s = _plane_setup(cr, n_idx, k_idx)
    C, F = _paper_design(s, n_par)
    _check_rank(C, n_par, what, _orders(n_par, 2), np.ptp(s["t"][0]))
    X, covLS = _lstsq(C, F)  # eq. (8)
    # the weighting's row model (time and in-plane station errors) and the time errors'
    # part alone; the covariance's station part follows the whole chain (frame included)
    if weighting == "paper":
        w = np.ones(C.shape[:2])
        Sigma_t, Sigma = _plane_row_cov(cr, s, X, n_idx, k_idx, n_par, split=True)
        covX = _sandwich(C, covLS, w, Sigma_t)

        def solve(C_, F_):
            return _lstsq(C_, F_)[0]
    elif weighting == "wls":
        for _ in range(GLS_ITER):
            Sigma = _plane_row_cov(cr, s, X, n_idx, k_idx, n_par)
            w = 1.0 / _floor_var(np.diagonal(Sigma, axis1=-2, axis2=-1))
            X, covW = _lstsq(C * np.sqrt(w)[..., None], F * np.sqrt(w))
        Sigma_t, Sigma = _plane_row_cov(cr, s, X, n_idx, k_idx, n_par, split=True)
        covX = _sandwich(C, covW, w, Sigma_t)
        sw = np.sqrt(w)

        def solve(C_, F_):
            return _lstsq(C_ * sw[..., None], F_ * sw)[0]
    else:
        for _ in range(GLS_ITER):
            Sigma = _plane_row_cov(cr, s, X, n_idx, k_idx, n_par)
            X, covG, _ = _gls(C, F, Sigma)
        L = _whitener(Sigma)
        Cw = np.linalg.solve(L, C)
        Sigma_t = _plane_row_cov(cr, s, X, n_idx, k_idx, n_par, split=True)[0]
        St = np.linalg.solve(L, np.swapaxes(np.linalg.solve(L, Sigma_t), -1, -2))
        G = covG @ np.swapaxes(Cw, -1, -2)
        covX = G @ St @ np.swapaxes(G, -1, -2)

        def solve(C_, F_):
            return _lstsq(np.linalg.solve(L, C_), np.linalg.solve(L, F_[..., None])[..., 0])[0]
    r = F - np.einsum("bpi,bi->bp", C, X)
    chi2 = _chi2(r, Sigma) if weighting == "gls" else _residual_chi2(r, C, w, Sigma)
    pos, vel, acc, M = _plane_to_3d(X, s, n_par)
    cov9 = M @ covX @ np.swapaxes(M, -1, -2)

    def out_of(cr_):
        s_ = _plane_setup(cr_, n_idx, k_idx)
        C_, F_ = _paper_design(s_, n_par)
        p_, v_, a_, _ = _plane_to_3d(solve(C_, F_), s_, n_par)
        return np.concatenate([p_, v_, a_], axis=-1)

    if covariance:
        cov9 = cov9 + _station_jacobian_cov(cr, n_idx, k_idx, out_of)
    else:
        cov9 = np.full_like(cov9, np.nan)
    return _finish(weighting, model, pos, vel, acc, cov9, chi2,
                   C.shape[-2] - n_par, used, s["t_ref"], extra=dict(plane=s, X=X))


# --------------------------------------------------------------------------- 3-D methods


def _perp_basis(u):
    """Two unit vectors orthogonal to unit u (..., 3) and to each other."""
    h = np.where(np.abs(u[..., 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0]))
    e1 = _unit(np.cross(h, u))
    e2 = np.cross(u, e1)
    return e1, e2


def _station_cov_3d(cr, n_idx, k_idx, d_rx, d_tx):
    """Covariance from station errors of residuals whose partials are d_rx, d_tx (B, m, 3).

    Row r belongs to pair idx_rows[r]; rows of pairs sharing a station are correlated.
    """
    m = d_rx.shape[1]
    reps = m // n_idx.size
    kk = np.repeat(k_idx, reps)
    nn = np.repeat(n_idx, reps)
    Sigma = 0.0
    for idx, sig, D in ((kk, cr.rx_sigma_m, d_rx), (nn, cr.tx_sigma_m, d_tx)):
        same = (idx[:, None] == idx[None, :]).astype(float)
        Sigma = Sigma + same * (sig[idx] ** 2)[None, :] * np.einsum("bri,bsi->brs", D, D)
    return Sigma


def _line3d(cr: Crossings, model: str):
    n_par = _n_par(model, 3)
    what = f"method 'line3d' ({model})"
    used, n_idx, k_idx = check_geometry(cr, (n_par + 1) // 2, what)
    B = cr.time_s.shape[0]
    t = cr.time_s[:, n_idx, k_idx]
    iref = _ref_index(t)
    t_ref = t[np.arange(B), iref]
    tau = t - t_ref[:, None]
    T = _tx_at_crossings(cr, n_idx, t)
    R = cr.rx_pos_m[:, k_idx]
    u = _unit(T - R)
    e1, e2 = _perp_basis(u)
    E = np.stack([e1, e2], axis=-2)  # (B, P, 2, 3)
    tt = tau[..., None, None]
    blocks = [E, E * tt, 0.5 * E * tt**2][: n_par // 3]
    A = np.concatenate(blocks, axis=-1).reshape(B, -1, n_par)
    b = np.einsum("bpji,bpi->bpj", E, R).reshape(B, -1)
    _check_rank(A, n_par, what, _orders(n_par, 3), np.ptp(t[0]))
    x, cov = _lstsq(A, b)
    chi2 = np.zeros(B)
    L = np.linalg.norm(T - R, axis=-1)
    for _ in range(GLS_ITER):
        xf = np.zeros((B, 9))
        xf[:, :n_par] = x
        Pp = xf[:, None, 0:3] + xf[:, None, 3:6] * tau[..., None] + 0.5 * xf[:, None, 6:9] * tau[..., None] ** 2
        V = xf[:, None, 3:6] + xf[:, None, 6:9] * tau[..., None]
        s_along = np.einsum("bpi,bpi->bp", u, Pp - R)
        rate = np.einsum("bpji,bpi->bpj", E, V)  # (B, P, 2)
        Jt = _time_error_jac(rate, iref)  # (B, 2P, P)
        sig_t = cr.sigma_s[n_idx, k_idx]
        Sigma = np.einsum("bij,j,bkj->bik", Jt, sig_t**2, Jt)
        frac = (s_along / L)[..., None, None]
        d_tx = (-frac * E).reshape(B, -1, 3)
        d_rx = (-(1.0 - frac) * E).reshape(B, -1, 3)
        Sigma = Sigma + _station_cov_3d(cr, n_idx, k_idx, d_rx, d_tx)
        # diagonal weights: the intersection model is exact only for coplanar stations, and
        # full GLS would trust station-free combinations of the rows far beyond the model
        w = 1.0 / _floor_var(np.diagonal(Sigma, axis1=-2, axis2=-1))
        x, covW = _lstsq(A * np.sqrt(w)[..., None], b * np.sqrt(w))
    cov = _sandwich(A, covW, w, Sigma)
    # chi-square in the metric of the fit (its diagonal weights), so that the ca and cv fits
    # are nested and the model-selection test compares like with like
    chi2 = np.sum(w * (b - np.einsum("bmn,bn->bm", A, x)) ** 2, axis=-1)
    xf = np.zeros((B, 9))
    xf[:, :n_par] = x
    cov9 = np.zeros((B, 9, 9))
    cov9[:, :n_par, :n_par] = cov
    return _finish("line3d", model, xf[:, 0:3], xf[:, 3:6], xf[:, 6:9], cov9, chi2,
                   A.shape[-2] - n_par, used, t_ref)


def _ml(cr: Crossings, model: str, plane: bool, covariance: bool = True):
    """Gauss-Newton on the measured crossing times with the exact Doppler-zero model."""
    method = "mlplane" if plane else "ml3d"
    dim = 2 if plane else 3
    n_par = _n_par(model, dim)
    what = f"method '{method}' ({model})"
    used, n_idx, k_idx = check_geometry(cr, n_par, what)
    B = cr.time_s.shape[0]
    if not plane:
        _check_not_coplanar(cr, n_idx, k_idx, what)
    try:
        init = (_plane_family(cr, model, "gls", covariance=False) if plane
                else _line3d(cr, model))
    except GeometryError as exc:  # name the method the user asked for
        raise GeometryError(str(exc).replace("method 'gls'", f"method '{method}'")
                            .replace("method 'line3d'", f"method '{method}'")) from None
    t_ref = init.t_ref_s
    if plane:
        s = init.extra["plane"]
        _, _, _, M = _plane_to_3d(np.zeros((B, n_par)), s, n_par)
        c = np.zeros((B, 9))
        c[:, 0:3] = s["origin"]
        q = init.extra["X"].copy()
    else:
        # line3d's start meets every baseline, where the crossing times cannot tell a pass
        # on one side of the baselines from one on the other: start also 30 m to each side.
        # With stated station errors, from line3d without them too: where the baselines
        # are missed by kilometres either start can lie outside the exact model's basin
        # (a network missed by 2 to 2.8 km: 7 of 20 trials solved from the weighted start
        # alone, 20 with both; a random network of the tests: the other way round)
        inits = [init]
        if np.any(np.asarray(cr.rx_sigma_m) > 0) or np.any(np.asarray(cr.tx_sigma_m) > 0):
            try:
                inits.append(_line3d(replace(
                    cr, rx_sigma_m=np.zeros_like(np.asarray(cr.rx_sigma_m, float)),
                    tx_sigma_m=np.zeros_like(np.asarray(cr.tx_sigma_m, float))), model))
            except GeometryError:
                pass
        u = cr.tx_pos_m[:, n_idx] - cr.rx_pos_m[:, k_idx]
        u = _unit(np.sum(_unit(u), axis=1))
        starts = []
        for ini in inits:
            q = ini.theta[:, :n_par].copy()
            side = _unit(np.cross(ini.vel_mps, u))
            starts.append(q)
            for off in MISS_START_M:
                for sgn in (1.0, -1.0):
                    starts.append(q.copy())
                    starts[-1][:, 0:3] += sgn * off * side
        n_st = len(starts)
        q = np.concatenate(starts)
        B1, B = B, n_st * B
        t_ref = np.tile(t_ref, n_st)
        cr_one = cr
        cr = _tile(cr, n_st)
        M = np.broadcast_to(np.eye(9)[:, :n_par], (B, 9, n_par))
        c = np.zeros((B, 9))
    geom = PairGeometry(cr.tx_pos_m, np.broadcast_to(cr.tx_vel_mps, cr.tx_pos_m.shape),
                        cr.rx_pos_m)
    t_meas = cr.time_s
    sig_t = cr.sigma_s[n_idx, k_idx]

    with_stations = [True]  # (the weights' stations part: off in the first stage below)

    def evaluate(q, t_guess, L=None, rows=None):
        """Whitened residuals and Jacobian at q; weights of q's geometry unless L is given.
        rows: the batch's trials that q, t_guess and L belong to (default all of them)."""
        c_, M_, g_, tr_, tm_ = c, M, geom, t_ref, t_meas
        if rows is not None:
            c_, M_, tr_, tm_ = c[rows], M[rows], t_ref[rows], t_meas[rows]
            g_ = PairGeometry(geom.tx_pos_m[rows], geom.tx_vel_mps[rows], geom.rx_pos_m[rows])
        th = c_ + np.einsum("bij,bj->bi", M_, q)
        t_hat = refine_crossing_times_s(g_, th[:, 0:3], th[:, 3:6], th[:, 6:9], tr_, t_guess)
        part = crossing_time_partials(g_, th[:, 0:3], th[:, 3:6], th[:, 6:9], tr_, t_hat)
        J = np.einsum("bpi,bij->bpj", part["theta"][:, n_idx, k_idx], M_)
        r = (tm_ - t_hat)[:, n_idx, k_idx]
        if L is None:
            Sigma = np.broadcast_to(np.eye(n_idx.size) * sig_t**2,
                                    (q.shape[0], n_idx.size, n_idx.size))
            if with_stations[0]:
                Sigma = Sigma + _station_cov_3d(cr, n_idx, k_idx, part["rx"][:, n_idx, k_idx],
                                                part["tx"][:, n_idx, k_idx])
            L = _whitener(Sigma)
        Jw = np.linalg.solve(L, J)
        rw = np.linalg.solve(L, r[..., None])[..., 0]
        cost = np.sum(rw**2, axis=-1)
        cost = np.where(np.isfinite(cost), cost, np.inf)
        return dict(t_hat=t_hat, J=J, Jw=Jw, rw=rw, r=r, cost=cost, L=L)

    # Two stages where stations have stated errors: first with the crossing times' weights
    # alone, then with the stations' part too, from there. The stations' part of the
    # weights depends on the trajectory; far from the solution (line3d's start, kilometres
    # off where the baselines are missed by kilometres) it had steered the fit away: with
    # exact times and a stated 2 m on the satellites, ml3d ended 4.1 km off (chi-square 3e9)
    # where it solved the same times to 1e-10 m with the satellites stated exact.
    stations = [False, True] if (np.any(np.asarray(cr.rx_sigma_m) > 0)
                                 or np.any(np.asarray(cr.tx_sigma_m) > 0)) else [True]
    for stage in stations:
        with_stations[0] = stage
        st = {k: np.array(v) for k, v in evaluate(q, np.where(used, t_meas, np.nan)).items()}
        # Levenberg-Marquardt: a Gauss-Newton step, damped per trial until the cost drops;
        # each iteration on the trials still moving alone (`evaluate`'s rows)
        lam = np.full(B, 1e-6)
        converged = np.zeros(B, bool)
        it = 0
        for it in range(1, GN_MAX_ITER + 1):
            a = np.nonzero(~converged)[0]
            Jw, rw = st["Jw"][a], st["rw"][a]
            A = np.einsum("bpi,bpj->bij", Jw, Jw)
            g = np.einsum("bpi,bp->bi", Jw, rw)
            d = np.sqrt(np.diagonal(A, axis1=-2, axis2=-1))
            d = np.where(d > 0, d, 1.0)
            As = A / d[:, :, None] / d[:, None, :]
            dq = np.linalg.solve(As + lam[a, None, None] * np.eye(n_par), (g / d)[..., None])
            dq = dq[..., 0] / d
            qa = q[a] + dq
            # judge the step with the current weights, then re-weight at the accepted point
            new = evaluate(qa, np.where(used, st["t_hat"][a], np.nan), st["L"][a], a)
            better = new["cost"] <= st["cost"][a] * (1 + 1e-9) + 1e-300
            if np.any(better):
                ab = a[better]
                new = evaluate(qa[better], new["t_hat"][better], None, ab)
                q[ab] = qa[better]
                for key in st:
                    st[key][ab] = new[key]
            lam_step = lam[a]
            lam[a] = np.where(better, np.maximum(lam_step / 10, 1e-12),
                              np.minimum(lam_step * 10, 1e12))
            # stop on a negligible step (accepted or not: a stationary point to rounding) or
            # when no damping gives descent; trials still moving at the end are polished
            small = np.all(np.abs(dq) <= GN_TOL * np.maximum(np.abs(q[a]), 1.0), axis=-1)
            # or when the step's predicted decrease of chi-square is negligible (chi2 units)
            flat = (np.einsum("bi,bi->b", g, dq) < CHI2_TOL) & better & (lam_step < 1e-2)
            converged[a] |= small | flat | (lam[a] >= 1e10)
            if np.all(converged):
                break
        if not with_stations[0]:  # (the last stage polishes: the first one's LM end is
            continue  # the second's start)
        if plane:
            if not np.all(converged):  # (each trial on its own: the batch does not change it)
                q, st, converged = _polish(q, st, converged, evaluate, used, ~converged)
            continue
        # the starts of a trial, best first: a start left above a converged start's cost of
        # the same trial is not worth polishing (starts kilometres off, or a constant-
        # velocity fit of an accelerating target: up to 2000 evaluations each; polishing
        # every start had made model 'auto' on network_4x4 22 s a 100 trials)
        # (a converged fit that does not cross every used baseline is no ceiling: a network
        # missed by kilometres had lost trials)
        tried = converged.copy()
        while True:
            cost = st["cost"].reshape(n_st, B1)
            solves = _pairs_not_crossed(geom, c + np.einsum("bij,bj->bi", M, q), t_ref,
                                        st["t_hat"], n_idx, k_idx) == 0
            good = (converged & solves).reshape(n_st, B1)
            ceiling = np.min(np.where(good, cost, np.inf), axis=0)
            left = (~tried).reshape(n_st, B1) & (cost <= ceiling)
            if not np.any(left):
                break
            pick = np.argmin(np.where(left, cost, np.inf), axis=0)
            todo = np.zeros((n_st, B1), bool)
            todo[pick, np.arange(B1)] = np.any(left, axis=0)
            todo = todo.ravel()
            tried |= todo
            q, st, converged = _polish(q, st, converged, evaluate, used, todo)
    if not plane:  # keep the best of the starts
        best = np.argmin(st["cost"].reshape(n_st, B1), axis=0) * B1 + np.arange(B1)
        q = q[best]
        st = {k: v[best] for k, v in st.items()}
        converged = converged[best]
        B, M, c, t_ref = B1, M[:B1], c[:B1], t_ref[:B1]
        t_meas = t_meas[best]
        cr = cr_one
        geom = PairGeometry(cr.tx_pos_m, np.broadcast_to(cr.tx_vel_mps, cr.tx_pos_m.shape),
                            cr.rx_pos_m)
    # the rank is judged at the solution: at line3d's start, a trajectory that meets every
    # baseline, the crossing times are blind to miss distance to first order
    _check_rank(st["J"], n_par, what + (
        ": the fit ended where the crossing times cannot see motion out of the stations' "
        "plane (nearly coplanar stations, or a local minimum far from the solution); use "
        "'mlplane'" if not plane else ""),
        _orders(n_par, dim), np.ptp(t_meas[0][used]))
    th = c + np.einsum("bij,bj->bi", M, q)
    _, cov = _lstsq(st["Jw"], st["rw"])
    if plane:
        # the weights' model holds the stations' partials for a fixed 3-D trajectory, but
        # the plane's frame moves with the measured stations: here the time errors' part
        # alone, the stations' part below through the whole chain (`_station_jacobian_cov`)
        Kq = cov @ np.swapaxes(np.linalg.solve(np.swapaxes(st["L"], -1, -2), st["Jw"]), -1, -2)
        cov = np.einsum("bip,p,bjp->bij", Kq, sig_t**2, Kq)
    cov9 = M @ cov @ np.swapaxes(M, -1, -2)
    # Report the state where the fitted trajectory crosses the first baseline (the paper's
    # estimand, the intersection with it), not at its noisy measured time: tau1 is the
    # fitted crossing time of that pair, and the covariance follows through d tau1/d theta.
    ref = np.argmin(t_meas[:, n_idx, k_idx], axis=-1)
    nr, kr = n_idx[ref], k_idx[ref]
    bi = np.arange(B)
    t1 = st["t_hat"][bi, nr, kr]
    tau = (t1 - t_ref)[:, None]
    pos = th[:, 0:3] + th[:, 3:6] * tau + 0.5 * th[:, 6:9] * tau**2
    vel = th[:, 3:6] + th[:, 6:9] * tau
    part = crossing_time_partials(geom, th[:, 0:3], th[:, 3:6], th[:, 6:9], t_ref, st["t_hat"])
    dt1 = part["theta"][bi, nr, kr]  # (B, 9)
    G = np.zeros((B, 9, 9))
    eye = np.eye(3)
    t_ = tau[:, :, None]
    G[:, 0:3, 0:3] = eye
    G[:, 0:3, 3:6] = eye * t_
    G[:, 0:3, 6:9] = 0.5 * eye * t_**2
    G[:, 3:6, 3:6] = eye
    G[:, 3:6, 6:9] = eye * t_
    G[:, 6:9, 6:9] = eye
    G[:, 0:3, :] += vel[:, :, None] * dt1[:, None, :]
    G[:, 3:6, :] += th[:, 6:9, None] * dt1[:, None, :]
    cov9 = G @ cov9 @ np.swapaxes(G, -1, -2)
    if plane:
        def out_of(cr_):
            """The reported state from cr_'s stations, the fit linearised at q."""
            s_ = _plane_setup(cr_, n_idx, k_idx)
            _, _, _, M_ = _plane_to_3d(np.zeros((B, n_par)), s_, n_par)
            c_ = np.zeros((B, 9))
            c_[:, 0:3] = s_["origin"]
            geom_ = PairGeometry(cr_.tx_pos_m,
                                 np.broadcast_to(cr_.tx_vel_mps, cr_.tx_pos_m.shape),
                                 cr_.rx_pos_m)

            def crossings(theta, guess):
                return refine_crossing_times_s(geom_, theta[:, 0:3], theta[:, 3:6],
                                               theta[:, 6:9], t_ref, guess)
            t_q = crossings(c_ + np.einsum("bij,bj->bi", M_, q), st["t_hat"])
            dr = (st["t_hat"] - t_q)[:, n_idx, k_idx]  # the residuals' change at q
            th_ = c_ + np.einsum("bij,bj->bi", M_, q + np.einsum("bip,bp->bi", Kq, dr))
            tau_ = (crossings(th_, t_q)[bi, nr, kr] - t_ref)[:, None]
            return np.concatenate([th_[:, 0:3] + th_[:, 3:6] * tau_
                                   + 0.5 * th_[:, 6:9] * tau_**2,
                                   th_[:, 3:6] + th_[:, 6:9] * tau_, th_[:, 6:9]], axis=-1)

        cov9 = (cov9 + _station_jacobian_cov(cr, n_idx, k_idx, out_of) if covariance
                else np.full_like(cov9, np.nan))
    # a solution whose trajectory does not cross a used baseline near its time (the fit's
    # crossing an end of the Newton bracket) is no solution: NaN, and said
    no_cross = _pairs_not_crossed(geom, th, t_ref, st["t_hat"], n_idx, k_idx)
    if np.any(no_cross):
        bad = no_cross > 0
        pos, vel, cov9 = (np.where(bad.reshape((B,) + (1,) * (x.ndim - 1)), np.nan, x)
                          for x in (pos, vel, cov9))
        th = np.where(bad[:, None], np.nan, th)
        converged = converged & ~bad
    return _finish(method, model, pos, vel, th[:, 6:9], cov9, st["cost"],
                   n_idx.size - n_par, used, t1, n_iter=it,
                   extra=dict(converged=converged, residual_s=st["r"],
                              pairs_not_crossed=no_cross))


COPLANAR_P = 1e-3


def _check_not_coplanar(cr, n_idx, k_idx, what):
    """Refuse the 3-D model when every baseline lies in one plane (element 0): the times
    then carry no information on motion out of it (first order). "In one plane" is a test
    of the used stations against their stated errors: the plane that best fits them,
    weighted by 1 / sigma^2 (the smallest principal axis of their weighted scatter), leaves
    a chi-square with n_stations - 3 degrees of freedom if the true stations are coplanar,
    and the model is refused unless that is rejected at COPLANAR_P. (Exactly coplanar
    stations measured with errors had passed the exact test, and ml3d returned a position
    3.2 km off with a stated sigma of 745 m.) Stations stated exact count with a sigma of
    1e-6 m (receivers) or 1e-12 of their distance (satellites): the exact test as before.
    For a batch, the mean chi-square of its trials is tested."""
    from scipy import stats

    uk, un = np.unique(k_idx), np.unique(n_idx)
    sig = np.concatenate([np.asarray(cr.rx_sigma_m, float)[uk],
                          np.asarray(cr.tx_sigma_m, float)[un]])
    stated = np.any(sig > 0)
    chi2s = []
    for b in range(cr.rx_pos_m.shape[0]):  # (a batch: every trial, the mean decides)
        R = cr.rx_pos_m[b][uk]
        T = cr.tx_pos_m[b][un]
        X = np.concatenate([R, T])
        floor = np.concatenate([np.full(uk.size, 1e-6),
                                1e-12 * np.maximum(np.linalg.norm(T - R[0], axis=-1), 1.0)])
        w = 1.0 / np.maximum(sig, floor) ** 2
        c = np.sum(w[:, None] * X, axis=0) / np.sum(w)
        D = X - c
        V = np.linalg.eigh(np.einsum("i,ij,ik->jk", w, D, D))[1]
        chi2s.append(float(np.sum(w * (D @ V[:, 0]) ** 2)))
    # one trial: its chi-square; a batch of trials sharing the network (a Monte Carlo
    # chunk): their mean, so that every chunk decides alike (element 0 alone had decided
    # for the whole chunk, and a borderline network could refuse one chunk of a run)
    chi2 = float(np.mean(chi2s))
    dof = uk.size + un.size - 3
    if dof > 0 and chi2 > stats.chi2.isf(COPLANAR_P, dof):
        return
    within = "" if not stated else (
        f" (within the stations' stated errors: chi-square {chi2:.3g} on {dof} degrees of "
        "freedom)" if dof > 0 else " (3 stations or fewer: always in one plane)")
    raise GeometryError(f"{what}: all baselines lie in one plane{within}, so the crossing "
                        "times cannot see motion out of it; use 'mlplane' or 'line3d'")


def _tile(cr: Crossings, n: int) -> Crossings:
    """The batch repeated n times along its leading axis."""
    vel = np.asarray(cr.tx_vel_mps)
    return replace(cr, tx_pos_m=np.concatenate([cr.tx_pos_m] * n),
                   rx_pos_m=np.concatenate([cr.rx_pos_m] * n),
                   time_s=np.concatenate([cr.time_s] * n),
                   tx_vel_mps=np.concatenate([vel] * n) if vel.ndim == 3 else vel)


def _pairs_not_crossed(geom, th, t_ref, t_hat, n_idx, k_idx):
    """(B,) how many used pairs a fit th (B, 9) does not cross near its crossing times t_hat:
    a trajectory with no excess-path minimum there (the fit's crossing an end of the Newton
    bracket) or one outside the stations is no solution."""
    t_all = refine_crossing_times_s(geom, th[:, 0:3], th[:, 3:6], th[:, 6:9], t_ref, t_hat,
                                    strict=True)
    with np.errstate(invalid="ignore"):  # (and the fit's own crossing, between the stations)
        real = (np.abs(t_all - t_hat) < 1e-6) & between_stations(
            geom, th[:, 0:3], th[:, 3:6], th[:, 6:9], t_ref, t_all)
    return np.sum(~real[:, n_idx, k_idx], axis=-1)


def _polish(q, st, converged, evaluate, used, todo):
    """Finish the trials the batched Levenberg-Marquardt left unconverged (narrow curved
    valleys: nearly coplanar networks, or a start kilometres off where the baselines are
    missed by kilometres) with scipy's trust-region least squares, one by one, each on its
    own row of the batch (`evaluate`'s rows), with the analytic Jacobian and the weights of
    the current point. todo: the rows to polish. Returns q, st and the converged flags: a
    polished trial is converged when scipy's fit ends on one of its tolerances (not on its
    evaluation budget).

    Whatever the batch's size (until session 17 only batches of up to 48 rows were
    polished: a Monte Carlo chunk returned its unconverged fits, 160 m off where the same
    trial alone was 3 m off, and an estimate depended on its batch's size). st's arrays are
    updated in place."""
    from scipy.optimize import least_squares

    q = q.copy()
    converged = converged.copy()
    for b in np.nonzero(todo)[0]:
        rows = np.array([b])
        guess = [np.where(used, st["t_hat"][rows], np.nan)]
        L = st["L"][rows]

        def fun(x):
            e = evaluate(x[None], guess[0], L, rows)
            guess[0] = np.where(np.isfinite(e["t_hat"]), e["t_hat"], guess[0])
            return np.where(np.isfinite(e["rw"][0]), e["rw"][0], 1e6)

        def jac(x):
            return -evaluate(x[None], guess[0], L, rows)["Jw"][0]

        res = least_squares(fun, q[b], jac=jac, method="trf", x_scale="jac", xtol=1e-15,
                            ftol=1e-15, gtol=1e-15, max_nfev=2000)
        e = evaluate(res.x[None], guess[0], None, rows)
        kept = e["cost"][0] <= st["cost"][b]
        if kept:
            q[b] = res.x
            for key in st:
                st[key][b] = e[key][0]
        # (scipy's fit converged; where its re-weighted cost is above the start's, the start
        # is kept: the weights depend on the point, and the two costs are of different
        # weights. Marking those unconverged would drop 3 of 300 network_4x4 trials)
        converged[b] = res.status > 0
    return q, st, converged


_IMPL = {
    "paper": lambda cr, model, cov=True: _plane_family(cr, model, "paper", cov),
    "wls": lambda cr, model, cov=True: _plane_family(cr, model, "wls", cov),
    "gls": lambda cr, model, cov=True: _plane_family(cr, model, "gls", cov),
    "mlplane": lambda cr, model, cov=True: _ml(cr, model, plane=True, covariance=cov),
    "line3d": lambda cr, model, cov=True: _line3d(cr, model),  # (its covariance is cheap)
    "ml3d": lambda cr, model, cov=True: _ml(cr, model, plane=False, covariance=cov),
}

METHODS = {
    "paper": "the paper's least squares, eqs. (1)-(10), exactly",
    "wls": "the paper's equations, rows weighted by their propagated error variance",
    "gls": "the paper's equations with the full covariance of the rows",
    "mlplane": "maximum likelihood on the crossing times, exact Doppler-zero model, in the "
               "paper's plane",
    "line3d": "3-D, no common plane: the target on each baseline line at its crossing time",
    "ml3d": "3-D, no plane and no intersection assumption: maximum likelihood with the exact "
            "closest-approach model",
}
MODELS = ("ca", "cv", "auto")
DIM = {"paper": 2, "wls": 2, "gls": 2, "mlplane": 2, "line3d": 3, "ml3d": 3}


def error_mahalanobis(err, cov, rtol=1e-12):
    """The Mahalanobis distance of an error vector err (n,) under a covariance cov (n, n)
    that may be singular, and where err leaves it.

    The plane's methods report the position at the first measured crossing: there the
    target is on that baseline whatever its time error, and in the plane, so their position
    covariance has rank 1 (wls, gls without station errors) or 2, and ``err @ solve(cov,
    err)`` is rounding noise (or a LinAlgError). The distance is taken in the covariance's
    numerical range: the eigenvectors whose eigenvalue exceeds rtol times the largest
    (rounding leaves 1e-16 to 1e-14 of it in the null space; a genuine eigenvalue 1.3e-10 of
    the largest was seen with moving transmitters), d^2 = sum_i (v_i . err)^2 / lambda_i, a
    chi-square with `rank` degrees of freedom for a consistent estimate.
    Returns (d, rank, outside): outside the norm of err's part in the null space (model
    error, in err's units: the estimator says nothing there). (NaN, 0, NaN) when err or cov
    is not finite, when cov has no positive eigenvalue, or when it has an eigenvalue below
    -rtol times the largest (not a covariance)."""
    e = np.ravel(np.asarray(err, float))
    C = np.asarray(cov, float)
    nan = (float("nan"), 0, float("nan"))
    if C.shape != (e.size, e.size):
        raise ValueError(f"error_mahalanobis: err ({e.size},) needs cov ({e.size}, "
                         f"{e.size}), got {C.shape}")
    if not (np.all(np.isfinite(C)) and np.all(np.isfinite(e))):
        return nan
    lam, V = np.linalg.eigh(0.5 * (C + C.T))
    top = float(lam[-1]) if lam.size else 0.0
    if not top > 0.0 or float(lam[0]) < -rtol * top:
        return nan
    keep = lam > rtol * top
    proj = V.T @ e
    d = float(np.sqrt(np.sum(proj[keep] ** 2 / lam[keep])))
    return d, int(np.count_nonzero(keep)), float(np.sqrt(np.sum(proj[~keep] ** 2)))


def estimate(cr: Crossings, method: str = "paper", model: str = "ca",
             alpha: float = MODEL_ALPHA, covariance: bool = True) -> Estimate:
    """Estimate the motion with a named method and model ('ca', 'cv' or 'auto').

    covariance=False skips the station errors' part of the covariance of the plane's methods
    (central differences through the frame, 6 solves per station: most of their time) and
    leaves `cov` NaN; for Monte Carlo runs that score the estimates only."""
    if method not in _IMPL:
        raise ValueError(f"unknown method '{method}'; known: {', '.join(METHODS)}")
    if model not in MODELS:
        raise ValueError(f"unknown model '{model}'; known: {', '.join(MODELS)}")
    if model == "auto" and not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha (the model test's false-alarm rate) must be in (0, 1), got "
                         f"{alpha}")
    check_crossings(cr)
    if model != "auto":
        return _IMPL[method](cr, model, covariance)
    ca = _IMPL[method](cr, "ca", covariance)
    cv = _IMPL[method](cr, "cv", covariance)
    dp = _n_par("ca", DIM[method]) - _n_par("cv", DIM[method])
    from scipy import stats  # here: scipy.stats costs 0.8 s to import, every command paid it

    crit = stats.chi2.ppf(1.0 - alpha, dp)
    keep_cv = (cv.chi2 - ca.chi2) < crit
    out = replace(ca)
    for name in ("pos_m", "vel_mps", "acc_mps2"):
        setattr(out, name, np.where(keep_cv[:, None], getattr(cv, name), getattr(ca, name)))
    out.cov = np.where(keep_cv[:, None, None], cv.cov, ca.cov)
    out.chi2 = np.where(keep_cv, cv.chi2, ca.chi2)
    out.t_ref_s = np.where(keep_cv, cv.t_ref_s, ca.t_ref_s)
    out.model = np.where(keep_cv, "cv", "ca")
    out.dof = cv.dof if np.all(keep_cv) else ca.dof  # per trial: ca.dof + dp where cv kept
    out.extra = dict(lrt_statistic=cv.chi2 - ca.chi2, lrt_critical=crit, alpha=alpha,
                     dof_ca=ca.dof, dof_cv=cv.dof, ca=ca.extra, cv=cv.extra,
                     dof_per_trial=np.where(keep_cv, cv.dof, ca.dof))
    for key in ("converged", "pairs_not_crossed"):  # (the ML methods' per-trial flags, of
        if key in ca.extra and key in cv.extra:  # the model kept: they had been left in
            out.extra[key] = np.where(keep_cv, cv.extra[key], ca.extra[key])  # ca / cv only)
    return out

