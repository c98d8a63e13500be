"""Crossing-time detector for forward-scatter correlator outputs, and its Cramer-Rao bound.

Signal model (DESIGN.md section 2, PHYSICS.md sections 1.2-1.4). Prompt correlator samples at
the spacing dt = 1 / fs (normally dt = T_int = 1 ms), normalised so that the direct amplitude
is 1:

    y_m = b_m P(t_m) [1 + S(t_m)] + w_m,      w_m ~ CN(0, sigma^2),  sigma^2 = 1 / (C/N0 T_int)

b_m = +-1 the data-bit (and secondary-code) sign, P(t) the direct path (1, or a slowly varying
complex factor when a residual carrier phase is left), S the forward-scattered field of the
target's silhouette over the direct one (`fsrsim.scatter`). Amplitude-only inputs are
z_m = |y_m| (sign and phase free).

Signature model in normalised units. With a = sqrt(2 / (lambda d)), F(x) = C(x) - j S(x) (the
engineering sign convention of `scatter.rect_field`, phase ~ -pi mu (t - t0)^2) and
dF/dx = exp(-j pi x^2 / 2), a rectangle [-l, l] x [y1, y2] moving along its length at v with
miss distance rho gives, with tau = t - t0,

    S = c G(alpha tau; xi),   G(x; xi) = F(x + xi) - F(x - xi),
    alpha = a v  (1/s),   xi = a l,   c = -(j/2) [F(a (y2 + rho)) - F(a (y1 + rho))].

A silhouette symmetric along the track that is a signed sum of centred rectangles is therefore
S = sum_i c_i G(alpha tau; xi_i), one term per distinct along-track half-length: the
A320-like planform (fuselage, wing minus the overlap) has exactly K = 2 terms, a plate K = 1;
across-track sizes and the miss distance only enter the complex gains c_i. The chirp rate is
mu = v^2 / (lambda d) = alpha^2 / 2 and the half-length in time l / v = xi / alpha. G is even
in tau, so the signature of such a silhouette is symmetric about t0 (the model and the fit
cannot be biased by the edge chirps at t0 +- l / v, PHYSICS.md 2.4).

Detector (`detect`), in four stages (wipe-off of bits and secondary code first, on request):

1. Detection, with an exact false-alarm rule. The prompt is cut into non-overlapping
   rectangular windows of N_w samples (``window_s``, 0.256 s). A direct path constant over a
   window lives in its bin 0 only, so the bins k != 0 (for real input 1 .. N_w/2 - 1) hold
   noise and target; bin 0 (the window sums, where the shadow's dip is) is taken after a
   record-wide polynomial of degree ``dc_degree`` in time (the direct path and its slow drift)
   has been fitted out, each residual scaled by 1 / sqrt(1 - leverage) (for real input two
   window sums are paired into one exponential cell). Under white Gaussian noise the M cell
   powers I are iid exponential with an unknown common mean, and Fisher's statistic
   g = max I / sum I has the closed-form null distribution (Fisher 1929)

       P(g > x) = sum_{j=1}^{floor(1/x)} (-1)^(j-1) C(M, j) (1 - j x)^(M-1),

   whatever the noise level. A detection is declared when P(g > g_obs) <= p_fa: the
   false-alarm probability per channel is p_fa exactly (`max_cell_p_value`,
   `max_cell_threshold`; the polynomial removal correlates the M_t window-sum cells at
   O(dc_degree / M_t)). The window is fixed in advance, not chosen from the data, so the rule
   stays exact.
2. Ridge (coarse), around the strongest cell. Spectrograms with a bank of Hann windows
   (2^k samples, 0.03 to 0.6 s, about 1 / sqrt(mu) for the chirp rates searched), each in
   units of its median cell. A two-sided line search (Radon transform) over
   f = -mu (t - t0) (|f| = mu |t - t0| for amplitude-only), the cells |f| < 2 bins left out
   (the Doppler zero itself is notched out by the direct path), then the ridge followed
   cell by cell on both sides of zero and the line fitted by weighted least squares: its
   zero crossing t0 and slope mu are the coarse estimate (`Detection.coarse_time_s`,
   `coarse_chirp_rate_hzps`, `ridge_z`).
3. Matched-filter bank (`_matched_filter`): templates G(alpha (t - t0); xi) plus a chirp
   term, the local mean projected out, every sample t0 within the possible edge-chirp offset
   of the ridge (FFT correlation), alpha from the ridge. A faint ridge (or none) also opens
   the hypothesis of a signature whose energy is mostly in the shadow's dip (a plate narrow
   across the track: weak chirps): alpha over the whole chirp-rate range (on block means:
   templates 10 % or more apart in alpha cannot use the fast beat of the tails); each
   hypothesis is refined and the one whose final fit has the lower residual on a common
   window (gains and direct path re-fitted there, `_common_window_rss`) is kept: the
   likelihoods on the same samples.
4. Refinement (`_refine`): scans of alpha on the whole fit window (a chirp-rate error
   de-correlates the signature's tails long before it matters near t0: the fit's basin in
   alpha is about half a cycle at the window's edge, 1 / (4 mu W^2)), then a
   Levenberg-Marquardt fit, with the analytic Jacobian (dF/dx = exp(-j pi x^2 / 2)), of

       m(t) = P(t) [1 + sum_{i=1}^{K} c_i G(alpha (t - t0); xi_i)]       (complex)
       m(t) = p(t) |1 + sum_i c_i G(alpha (t - t0); xi_i)|               (amplitude-only)

   over the fit window t0 +- W (W = ``fit_half_window_s``, 2 s, shortened to keep the beat
   mu W below 0.9 of the Nyquist frequency and clipped to the record), P a complex (p a real)
   polynomial of degree ``direct_degree`` in t (it takes a residual direct phase), the c_i
   complex, K = 1 and K = 2 tried and K = 2 kept when it lowers the chi-square by more than
   ``model_select_chi2``. The noise variance is measured from the fit's residual,
   sigma^2 = RSS / (N - n_par / 2) (complex), sigma_A^2 = RSS / (N - n_par) (amplitude), and
   sigma_fisher_s is the t0 element of the inverse Fisher information of the fit at its
   solution, cov = (sigma^2 / 2) [Re(J^H J)]^-1 (complex), sigma_A^2 (J^T J)^-1 (amplitude);
   with the slope fitted, sigma_s adds the spread of the likelihood's side minima along the
   slope (`_side_minima`), sigma_s^2 = sigma_fisher_s^2 + sum_k w_k (t_k - t0)^2, the w_k
   their likelihoods relative to the fit's (all but nil outside the threshold region). The
   searches and the fits use a tabulated F (`_F_fast`, cubic Hermite, error < 5e-6); the
   final fit's cost and its information use scipy's exact Fresnel integrals. The hot loops
   (the table look-ups, the searches' templates F(x + xi) - F(x - xi), the model and its
   Jacobian in the Levenberg-Marquardt fits) are compiled with numba (`_interp_kernel`,
   `_G_kernel`, `_eval_kernel`; their numpy twins `_interp_numpy`, `_G_numpy`,
   `_Fit._eval_numpy`, tested to agree).

Bound (`crossing_time_crlb`, PHYSICS.md 2.2): J_ij = (2 / sigma^2) sum Re{du*/dtheta_i
du/dtheta_j} for complex samples of u = P (1 + S); for amplitude-only samples of |u| (noise
variance sigma^2 / 2 at high SNR) J_ij = (2 / sigma^2) sum Re{u* du/dtheta_i}
Re{u* du/dtheta_j} / |u|^2; with t0 alone var(t0) >= 1 / (2 C/N0 T_int sum |dS/dt0|^2).

Units are SI; names carry them (t_s, cn0_dbhz). docs/detection.md has the method, the
false-alarm rule and the measured efficiency.
"""

from __future__ import annotations

import contextvars
import math
import numbers
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy import fft as sp_fft
from scipy.optimize import brentq
from scipy.special import i0e, i1e

from .kernels import HAVE_NUMBA
from .scatter import fresnel_F as _F, rect_field

if HAVE_NUMBA:
    import numba

# Planforms in the body frame: (x1, x2, y1, y2, sign) in metres, x along the velocity,
# y across it; overlaps subtracted with sign -1 (PHYSICS.md section 8).
A320_RECTS = ((-18.8, 18.8, -2.0, 2.0, 1), (-2.5, 2.5, -17.0, 17.0, 1),
              (-2.5, 2.5, -2.0, 2.0, -1))
PLATE_40X5_RECTS = ((-20.0, 20.0, -2.5, 2.5, 1),)
PLATE_40X10_RECTS = ((-20.0, 20.0, -5.0, 5.0, 1),)

XI_GRID = np.geomspace(0.05, 2.5, 9)  # normalised half-lengths tried by the matched filter
XI_PAIRS = np.geomspace(0.05, 2.5, 17)  # half-length pairs tried for a two-term signature
ALPHA_GRID = np.array([1.0])  # relative to sqrt(2 mu_ridge): its chirp rate is kept


# ---------------------------------------------------------------------------------------------
# models


def planform_field(t_s, t0_s, rects, wavelength_m, d_m, v_mps, miss_m=0.0, accel_mps2=0.0):
    """Forward-scatter field S(t) of a planform crossing the baseline (test-signal model).

    S(t) = sum_r sign_r rect_field(x1 + s(t), x2 + s(t), y1 + rho, y2 + rho, lambda, d),
    s(t) = v (t - t0) + accel (t - t0)^2 / 2 the along-track position of the reference point
    (the planform's origin) from the baseline: the PHYSICS.md section 8 snippet's U - 1 in
    the engineering sign convention.

    t_s: (n,) float, s. t0_s: float, s, crossing time (the reference point on the baseline).
    rects: sequence of (x1, x2, y1, y2, sign), m (x along the motion). wavelength_m, d_m
    (Fresnel distance d_t d_r / (d_t + d_r)), v_mps (speed across the baseline at t0),
    miss_m (miss distance rho), accel_mps2 (acceleration along the track): floats.
    Returns (n,) complex128.
    """
    for name, v in (("wavelength_m", wavelength_m), ("d_m", d_m)):
        if not _positive(v):
            raise ValueError(f"planform_field: {name} must be a finite length > 0 (m), got "
                             f"{v!r}")
    t = np.asarray(t_s, float)
    xc = v_mps * (t - t0_s) + 0.5 * accel_mps2 * (t - t0_s) ** 2
    s = np.zeros(t.shape, complex)
    for x1, x2, y1, y2, sg in rects:
        s += sg * rect_field(x1 + xc, x2 + xc, y1 + miss_m, y2 + miss_m, wavelength_m, d_m)
    return s


def planform_model(rects, wavelength_m, d_m, v_mps, miss_m=0.0, accel_mps2=0.0,
                   t_int_s=None, sub_s=1e-4):
    """The callable s_model(t_s, t0_s, v_mps=v, miss_m=rho, accel=a) -> S of
    `planform_field`, for `crossing_time_crlb` (nuisance order: speed, miss distance,
    along-track acceleration).

    t_int_s: S averaged over each coherent interval centred at t_s (what a correlator
    integrating t_int_s outputs), by the midpoint rule on sub-samples at most sub_s apart;
    None (default): S at the instants t_s. The instants are right for T_int much shorter than
    the signature's beat period (1 ms: the paper's, and every bound in docs/detection.md);
    beyond, the point model misses the integration's loss of the fast tails and the bound
    comes out too low: the A320 at 10 km, 45 dB-Hz, L1, is 1.04, 1.24 and 1.70 x the point
    model's at 4, 10 and 20 ms with the interval mean (a review of session 14)."""
    if t_int_s is None:
        def s_model(t_s, t0_s, v=v_mps, rho=miss_m, acc=accel_mps2):
            return planform_field(t_s, t0_s, rects, wavelength_m, d_m, v, rho, acc)
        return s_model
    if not (math.isfinite(t_int_s) and t_int_s > 0 and math.isfinite(sub_s) and sub_s > 0):
        raise ValueError(f"planform_model: t_int_s {t_int_s!r} and sub_s {sub_s!r} must be "
                         "finite and positive")
    K = max(1, int(math.ceil(t_int_s / sub_s)))
    offs = (np.arange(K) + 0.5 - 0.5 * K) * (t_int_s / K)

    def s_mean(t_s, t0_s, v=v_mps, rho=miss_m, acc=accel_mps2):
        t = np.asarray(t_s, float)
        tt = (t.reshape(-1)[:, None] + offs[None, :]).ravel()
        S = planform_field(tt, t0_s, rects, wavelength_m, d_m, v, rho, acc)
        return S.reshape(-1, K).mean(axis=1).reshape(t.shape)

    return s_mean


_F_TABLE = {}
_F_X = 64.0  # table range: |x| < 64 (F exact beyond)
_F_H = 1.0 / 256.0  # table step: cubic Hermite error about h^4 (pi |x|)^3 / 384 < 5e-6


def _tables():
    """The table of the tabulated F (`_F_fast`): rows (Re F, Im F, Re E, Im E) at x = n h,
    n = 0 .. 64 / h + 2, E = dF/dx = exp(-j pi x^2 / 2) (F is odd, E even: |x| looks
    them up). 512 kB, so that a window's look-ups stay in the core's cache."""
    if "H" not in _F_TABLE:
        xs = np.arange(0.0, _F_X + 2.5 * _F_H, _F_H)
        F, E = _F(xs), _dF(xs)
        _F_TABLE["H"] = np.ascontiguousarray(np.stack([F.real, F.imag, E.real, E.imag], 1))
    return _F_TABLE["H"]


def _as_pairs(z):
    """A contiguous complex array as its (.., 2) float view (real, imaginary), which shares
    its memory: the compiled kernels' complex arguments and outputs."""
    z = np.ascontiguousarray(z, dtype=complex)
    return z.view(np.float64).reshape(z.shape + (2,))


def _hermite_numpy(x, want_e):
    """The twin of `_hermite_F` / `_hermite_FE` for |x| < 64 (array x): (F, E or None),
    the same look-ups and arithmetic in the same order (so equal to the last bit)."""
    tab = _tables()
    h, inv_h = _F_H, 1.0 / _F_H
    a = np.abs(x)
    u = a * inv_h
    n = u.astype(np.intp)
    t = u - n
    om = 1.0 - t
    h00 = (1.0 + 2.0 * t) * om * om
    h01 = t * t * (3.0 - 2.0 * t)
    h10 = h * t * om * om
    h11 = -h * t * t * om
    r0, r1 = tab[n], tab[n + 1]
    neg = x < 0.0
    fr = h00 * r0[..., 0] + h10 * r0[..., 2] + h01 * r1[..., 0] + h11 * r1[..., 2]
    fi = h00 * r0[..., 1] + h10 * r0[..., 3] + h01 * r1[..., 1] + h11 * r1[..., 3]
    F = np.where(neg, -fr, fr) + 1j * np.where(neg, -fi, fi)
    if not want_e:
        return F, None
    p0 = math.pi * (n * h)
    p1 = math.pi * ((n + 1) * h)
    er = h00 * r0[..., 2] + h10 * (p0 * r0[..., 3]) + h01 * r1[..., 2] + h11 * (p1 * r1[..., 3])
    ei = h00 * r0[..., 3] - h10 * (p0 * r0[..., 2]) + h01 * r1[..., 3] - h11 * (p1 * r1[..., 2])
    return F, er + 1j * ei


def _interp_numpy(which, x):
    """The twin of `_interp_kernel`: F (which 0) or E = dF/dx (which 1) at x (any shape)
    by cubic Hermite interpolation in the table (`_hermite_numpy`), exact for |x| >= 64."""
    x = np.asarray(x, float)
    exact = _dF if which else _F
    inside = np.abs(x) < _F_X
    if not inside.all():
        out = np.empty(x.shape, complex)
        out[inside] = _interp_numpy(which, x[inside])
        out[~inside] = exact(x[~inside])
        return out
    F, E = _hermite_numpy(x, which == 1)
    return E if which else F


def _interp(which, x):
    """Tabulated F (which 0) or dF/dx (which 1) at x (any shape): the compiled kernel when
    numba is there and x is inside the table, else `_interp_numpy`."""
    x = np.asarray(x, float)
    if not HAVE_NUMBA or x.size < 64:
        return _interp_numpy(which, x)
    flat = np.ascontiguousarray(x).ravel()
    out = np.empty(flat.size, complex)
    if not _interp_kernel(flat, _tables(), _F_X, _F_H, 1.0 / _F_H, which, _as_pairs(out)):
        return _interp_numpy(which, x)
    return out.reshape(x.shape)


def _F_fast(x):
    """F(x) by cubic Hermite interpolation in a table of F and its derivative E at steps of
    1/256 (|x| < 64; error about h^4 (pi |x|)^3 / 384, the leading term of the bound
    h^4 max|d4F/dx4| / 384 for |x| >~ 1: 4.9e-6 at 64, 8e-7 at 35) and exactly beyond:
    several times faster than `fresnel`, for the searches and the fits (the final fit's
    cost and its Fisher information use the exact F)."""
    return _interp(0, x)


def _dF_fast(x):
    """dF/dx = E(x) = exp(-j pi x^2 / 2) from the same table (Hermite with E' = -j pi x E;
    error below 1e-4 for |x| < 35, 1e-3 at 64): for the searches' chirp template and the
    fits' Jacobian only."""
    return _interp(1, x)


def _dF(x):
    return np.exp(-0.5j * np.pi * x * x)


def _G_numpy(xa, xis):
    """The twin of `_G_kernel`: F(xa + xi) - F(xa - xi) of the tabulated F (`_F_fast`) for
    xa (R, N) and xis (R, P): (R, P, N)."""
    xp = xa[:, None, :] + xis[:, :, None]
    xm = xa[:, None, :] - xis[:, :, None]
    return _F_fast(xp) - _F_fast(xm)


def _G_fast(xa, xis):
    """G(x; xi) = F(x + xi) - F(x - xi) of the tabulated F for every row of xa (R, N)
    (float) and each of its row's half-lengths xis (R, P): (R, P, N) complex, in one pass
    (the compiled `_G_kernel`; the twin `_G_numpy` without numba, for small arrays or where
    an argument leaves the table, exactly as `_F_fast` there). The searches' templates."""
    xa = np.ascontiguousarray(xa, dtype=float)
    xis = np.ascontiguousarray(xis, dtype=float)
    if xa.ndim != 2 or xis.ndim != 2 or xis.shape[0] != xa.shape[0]:
        raise ValueError(f"_G_fast: xa (R, N) and xis (R, P), found {xa.shape} and "
                         f"{xis.shape}")
    if not HAVE_NUMBA or xa.size * xis.shape[1] < 64:
        return _G_numpy(xa, xis)
    out = np.empty((xa.shape[0], xis.shape[1], xa.shape[1]), complex)
    if not _G_kernel(xa, xis, _tables(), _F_X, _F_H, 1.0 / _F_H, _as_pairs(out)):
        return _G_numpy(xa, xis)
    return out


# Compiled kernels (numba, module level, cached) of the searches' and fits' hot loops; their
# plain-numpy twins are `_interp_numpy`, `_G_numpy` and `_Fit._eval_numpy`
# (tests/test_detection.py checks that they agree). FSRSIM_NO_NUMBA=1 (fsrsim.kernels)
# selects the twins. Complex values are (.., 2) float arrays (real, imaginary), each
# complex product written out as numba's own (a c - b d, a d + b c) and a product by a
# real number without its zero imaginary part: the results of complex arithmetic to the
# last bit, signed zeros aside (checked against the complex-arithmetic `_eval_kernel` it
# replaced in session 12, bitwise on 60 random cases), with fewer operations.


def _hermite_basis_py(h, inv_h, z):
    """(n, h00, h01, h10, h11) at z (|z| < 64): the node n = floor(|z| / h) of `_tables`
    below |z| and the cubic Hermite basis at the fraction t = |z| / h - n, the derivative
    weights h10, h11 already times h."""
    u = abs(z) * inv_h
    n = int(u)
    t = u - n
    om = 1.0 - t
    return (n, (1.0 + 2.0 * t) * om * om, t * t * (3.0 - 2.0 * t), h * t * om * om,
            -h * t * t * om)


def _hermite_F_py(tab, h, inv_h, z):
    """(Re F, Im F) at z (|z| < 64) by cubic Hermite interpolation in `_tables`' rows n and
    n + 1 around |z| (F' = E); F is odd."""
    n, h00, h01, h10, h11 = _hermite_basis(h, inv_h, z)
    fr = h00 * tab[n, 0] + h10 * tab[n, 2] + h01 * tab[n + 1, 0] + h11 * tab[n + 1, 2]
    fi = h00 * tab[n, 1] + h10 * tab[n, 3] + h01 * tab[n + 1, 1] + h11 * tab[n + 1, 3]
    if z < 0.0:
        return -fr, -fi
    return fr, fi


def _hermite_FE_py(tab, h, inv_h, z):
    """(Re F, Im F, Re E, Im E) at z (|z| < 64): `_hermite_F` and E = dF/dx (even) by the
    same interpolation with E' = -j pi x E at the two nodes."""
    n, h00, h01, h10, h11 = _hermite_basis(h, inv_h, z)
    e0r = tab[n, 2]
    e0i = tab[n, 3]
    e1r = tab[n + 1, 2]
    e1i = tab[n + 1, 3]
    fr = h00 * tab[n, 0] + h10 * e0r + h01 * tab[n + 1, 0] + h11 * e1r
    fi = h00 * tab[n, 1] + h10 * e0i + h01 * tab[n + 1, 1] + h11 * e1i
    p0 = math.pi * (n * h)
    p1 = math.pi * ((n + 1) * h)
    er = h00 * e0r + h10 * (p0 * e0i) + h01 * e1r + h11 * (p1 * e1i)
    ei = h00 * e0i - h10 * (p0 * e0r) + h01 * e1i - h11 * (p1 * e1r)
    if z < 0.0:
        return -fr, -fi, er, ei
    return fr, fi, er, ei


if HAVE_NUMBA:
    _hermite_basis = numba.njit(cache=True, error_model="numpy",
                                inline="always")(_hermite_basis_py)
    _hermite_F = numba.njit(cache=True, error_model="numpy", inline="always")(_hermite_F_py)
    _hermite_FE = numba.njit(cache=True, error_model="numpy", inline="always")(_hermite_FE_py)
else:  # pragma: no cover
    _hermite_basis = _hermite_basis_py
    _hermite_F = _hermite_F_py
    _hermite_FE = _hermite_FE_py


def _interp_kernel_py(x, tab, x0, h, inv_h, which, out):
    """out[k] = F(x[k]) (which 0) or E(x[k]) (which 1) of the table (`_hermite_F`,
    `_hermite_FE`); out (n, 2) float. False (out unfinished) as soon as some |x[k]| >= x0."""
    for k in range(x.shape[0]):
        xk = x[k]
        if not abs(xk) < x0:
            return False
        if which == 0:
            fr, fi = _hermite_F(tab, h, inv_h, xk)
            out[k, 0] = fr
            out[k, 1] = fi
        else:
            fr, fi, er, ei = _hermite_FE(tab, h, inv_h, xk)
            out[k, 0] = er
            out[k, 1] = ei
    return True


def _G_kernel_py(xa, xis, tab, x0, h, inv_h, out):
    """out[r, p, n] = F(xa[r, n] + xis[r, p]) - F(xa[r, n] - xis[r, p]) of the table
    (`_hermite_F`); out (R, P, N, 2) float. False (out unfinished) as soon as an argument
    leaves (-x0, x0)."""
    for r in range(xa.shape[0]):
        for p in range(xis.shape[1]):
            xi = xis[r, p]
            for n in range(xa.shape[1]):
                xp = xa[r, n] + xi
                xm = xa[r, n] - xi
                if not (abs(xp) < x0 and abs(xm) < x0):
                    return False
                pr, pi = _hermite_F(tab, h, inv_h, xp)
                mr, mi = _hermite_F(tab, h, inv_h, xm)
                out[r, p, n, 0] = pr - mr
                out[r, p, n, 1] = pi - mi
    return True


def _eval_kernel_py(t, t_ref, scale, dt0, alpha, beta, slope, xi, c, dco, real, kappa,
                    tab, x0, h, inv_h, jac, m, Jr, S_out, P_out):
    """`_Fit.eval` sample by sample, in real arithmetic: the model m, S, the direct path
    (P_out; its real part for real input) and, with jac, the Jacobian into Jr in `_Fit`'s
    parameter order: (N, n_par) for real input, (2 N, n_par) for complex input (rows N + k
    the imaginary parts of rows k: the real form whose Gram matrix is Re J^H J). c (K, 2)
    the gains, m, S_out and P_out (N, 2) (real, imaginary); F and E = dF/dx from the table
    (`_hermite_F`, `_hermite_FE`). The signature is S = sum_i c_i [F(x + xi_i) -
    F(x - xi_i)], tapered by the code correlation when kappa > 0. False when some argument
    of F leaves the table (the caller falls back to the twin)."""
    N = t.shape[0]
    K = xi.shape[0]
    nS = 2 + 3 * K
    nd = dco.shape[0] // 2 if not real else dco.shape[0]
    rr = np.zeros(nS + 1)  # dS/dtheta of this sample: real and imaginary parts
    ri = np.zeros(nS + 1)
    for k in range(N):
        tau = t[k] - t_ref - dt0
        if slope:
            x = alpha * tau + beta * tau * tau
            dxdt = alpha + 2.0 * beta * tau
        else:
            x = alpha * tau
            dxdt = alpha
        sr = 0.0
        si = 0.0
        er = 0.0  # dS/dx before the taper
        ei = 0.0
        for i in range(K):
            xp = x + xi[i]
            xm = x - xi[i]
            if not (abs(xp) < x0 and abs(xm) < x0):
                return False
            cr = c[i, 0]
            ci = c[i, 1]
            if jac:
                fpr, fpi, dpr, dpi = _hermite_FE(tab, h, inv_h, xp)
                fmr, fmi, dmr, dmi = _hermite_FE(tab, h, inv_h, xm)
            else:
                fpr, fpi = _hermite_F(tab, h, inv_h, xp)
                fmr, fmi = _hermite_F(tab, h, inv_h, xm)
            gr = fpr - fmr
            gi = fpi - fmi
            sr += cr * gr - ci * gi
            si += cr * gi + ci * gr
            if jac:
                ar = dpr - dmr
                ai = dpi - dmi
                er += cr * ar - ci * ai
                ei += cr * ai + ci * ar
                br = dpr + dmr
                bi = dpi + dmi
                rr[2 + i] = cr * br - ci * bi
                ri[2 + i] = cr * bi + ci * br
                rr[2 + K + 2 * i] = gr
                ri[2 + K + 2 * i] = gi
                rr[3 + K + 2 * i] = -gi
                ri[3 + K + 2 * i] = gr
        if jac:
            rr[0] = -dxdt * er
            ri[0] = -dxdt * ei
            rr[1] = tau * er
            ri[1] = tau * ei
            t2 = tau * tau
            rr[nS] = t2 * er
            ri[nS] = t2 * ei
        if kappa > 0.0:  # the code taper of the tails: S -> T(x) S
            q2 = kappa * x * x
            T = 1.0 - q2 if q2 < 1.0 else 0.0
            dT = -2.0 * kappa * x if q2 < 1.0 else 0.0
            if jac:
                hr = sr * dT
                hi = si * dT
                for col in range(nS + 1):
                    rr[col] *= T
                    ri[col] *= T
                rr[0] += hr * (-dxdt)
                ri[0] += hi * (-dxdt)
                rr[1] += hr * tau
                ri[1] += hi * tau
                rr[nS] += hr * tau * tau
                ri[nS] += hi * tau * tau
            sr = T * sr
            si = T * si
        ur = 1.0 + sr
        ui = si
        v = (t[k] - t_ref) / scale
        S_out[k, 0] = sr
        S_out[k, 1] = si
        if real:
            p = 0.0
            vq = 1.0
            for q in range(nd):
                p += dco[q] * vq
                vq *= v
            au = max(math.hypot(ur, ui), 1e-12)
            m[k, 0] = p * au
            m[k, 1] = 0.0
            P_out[k, 0] = p
            P_out[k, 1] = 0.0
            if jac:
                w = p / au
                for col in range(nS):
                    Jr[k, col] = w * (ur * rr[col] + ui * ri[col])
                vq = 1.0
                for q in range(nd):
                    Jr[k, nS + q] = vq * au
                    vq *= v
                if slope:
                    Jr[k, nS + nd] = w * (ur * rr[nS] + ui * ri[nS])
        else:
            pr = 0.0
            pi = 0.0
            vq = 1.0
            for q in range(nd):
                pr += dco[2 * q] * vq
                pi += dco[2 * q + 1] * vq
                if jac:
                    Jr[k, nS + 2 * q] = vq * ur
                    Jr[N + k, nS + 2 * q] = vq * ui
                    Jr[k, nS + 2 * q + 1] = -vq * ui
                    Jr[N + k, nS + 2 * q + 1] = vq * ur
                vq *= v
            m[k, 0] = pr * ur - pi * ui
            m[k, 1] = pr * ui + pi * ur
            P_out[k, 0] = pr
            P_out[k, 1] = pi
            if jac:
                for col in range(nS):
                    Jr[k, col] = pr * rr[col] - pi * ri[col]
                    Jr[N + k, col] = pr * ri[col] + pi * rr[col]
                if slope:
                    Jr[k, nS + 2 * nd] = pr * rr[nS] - pi * ri[nS]
                    Jr[N + k, nS + 2 * nd] = pr * ri[nS] + pi * rr[nS]
    return True


if HAVE_NUMBA:
    _interp_kernel = numba.njit(cache=True, error_model="numpy")(_interp_kernel_py)
    _G_kernel = numba.njit(cache=True, error_model="numpy")(_G_kernel_py)
    _eval_kernel = numba.njit(cache=True, error_model="numpy")(_eval_kernel_py)
else:  # pragma: no cover
    _interp_kernel = _interp_kernel_py
    _G_kernel = _G_kernel_py
    _eval_kernel = _eval_kernel_py


def signature(t_s, t0_s, alpha_per_s, xi, c):
    """Normalised symmetric signature S(t) = sum_i c_i G(alpha (t - t0); xi_i).

    t_s: (n,) float, s. t0_s: float, s. alpha_per_s: float, 1/s (a v; chirp rate
    alpha^2 / 2). xi: (K,) float, normalised along-track half-lengths a l_i. c: (K,) complex
    gains. Returns (n,) complex128.
    """
    xi, c = np.atleast_1d(xi), np.atleast_1d(c)
    if xi.ndim != 1 or c.shape != xi.shape:
        raise ValueError(f"signature: xi and c must be 1-D of the same length (one gain per "
                         f"half-length), got shapes {xi.shape} and {c.shape}")
    x = alpha_per_s * (np.asarray(t_s, float) - t0_s)
    s = np.zeros(x.shape, complex)
    for xi_i, c_i in zip(xi, c):
        s += c_i * (_F(x + xi_i) - _F(x - xi_i))
    return s


# ---------------------------------------------------------------------------------------------
# Cramer-Rao bound


def crossing_time_crlb(s_model, t_s, cn0_dbhz, t_int_s, t0_s=0.0, amplitude_only=False,
                       window_s=None, nuisance=(), nuisance_steps=None, direct_degree=None,
                       step_s=1e-5):
    """Cramer-Rao bound (1 sigma, s) of the crossing time t0 from prompt samples.

    s_model: callable s_model(t_s, t0_s, *nuisance) -> (n,) complex S (scattered / direct).
    t_s: (n,) float, s, the sample times (uniform at 1 / T_int normally). cn0_dbhz: float or
    array (dB-Hz); the bound scales as 10^(-cn0/20) and is returned with its shape.
    t_int_s: coherent integration (s): sigma^2 = 1 / (C/N0 T_int) per sample. t0_s: the true
    crossing time (s) where the derivatives are taken. amplitude_only: bound for |y| samples.
    window_s: None (all of t_s), a half-width h (samples with |t - t0| <= h) or (t1, t2)
    (samples in [t1, t2]): the observation window, which must be stated with the bound.
    nuisance: values of s_model's extra parameters, estimated jointly (their steps
    nuisance_steps, default 1e-6 max(|value|, 1)). direct_degree: None (direct path known,
    = 1) or the degree of a complex polynomial direct path P(t) (real for amplitude-only)
    estimated jointly, as in `detect`'s fit. step_s: central-difference step for t0 (s).

    FIM (Kay 1993, complex Gaussian; u = P (1 + S)):
        complex:        J_ij = (2 / sigma^2) sum_m Re{conj(du_m/dth_i) du_m/dth_j}
        amplitude-only: J_ij = (2 / sigma^2) sum_m Re{conj(u) du/dth_i} Re{conj(u) du/dth_j}
                               / |u|^2
    and the bound is sqrt([J^-1]_00); with t0 alone and P = 1 (complex)
    var(t0) >= 1 / (2 C/N0 T_int sum |dS/dt0|^2).
    """
    t = np.asarray(t_s, float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)):
        raise ValueError("t_s must be a 1-D finite array of at least 2 sample times")
    if not np.all(np.isfinite(np.asarray(cn0_dbhz, float))):
        raise ValueError(f"cn0_dbhz must be finite (dB-Hz), got {cn0_dbhz!r}")
    if not _positive(t_int_s):
        raise ValueError(f"t_int_s must be a finite time > 0 (s), got {t_int_s!r}")
    if not (_real(t0_s) and math.isfinite(float(t0_s))):
        raise ValueError(f"t0_s must be a finite time (s), got {t0_s!r}")
    if direct_degree is not None and not _whole(direct_degree, 0):
        raise ValueError(f"direct_degree must be None or a whole number >= 0, got "
                         f"{direct_degree!r}")
    if window_s is None:
        sel = np.ones(t.size, bool)
    elif np.ndim(window_s) == 0:
        sel = np.abs(t - t0_s) <= float(window_s)
    else:
        if np.shape(window_s) != (2,):
            raise ValueError(f"window_s must be None, a half-width (s) or (t1, t2), got "
                             f"{window_s!r}")
        t1, t2 = window_s
        sel = (t >= t1) & (t <= t2)
    t = t[sel]
    if t.size < 2:
        raise ValueError("the window holds fewer than 2 samples")
    nuis = tuple(float(v) for v in nuisance)
    steps = ([1e-6 * max(abs(v), 1.0) for v in nuis] if nuisance_steps is None
             else [float(s) for s in nuisance_steps])
    if len(steps) != len(nuis):
        raise ValueError("nuisance_steps must have one step per nuisance value")

    def S(t0, th):
        s = np.asarray(s_model(t, t0, *th), complex)
        if s.shape != t.shape:
            raise ValueError(f"s_model returned shape {s.shape}, expected {t.shape}")
        return s

    u0 = 1.0 + S(t0_s, nuis)
    cols = [(S(t0_s + step_s, nuis) - S(t0_s - step_s, nuis)) / (2 * step_s)]
    for i, h in enumerate(steps):
        hp = list(nuis)
        hm = list(nuis)
        hp[i] += h
        hm[i] -= h
        cols.append((S(t0_s, tuple(hp)) - S(t0_s, tuple(hm))) / (2 * h))
    if direct_degree is not None:
        tau = (t - t0_s) / max(np.ptp(t) / 2, 1e-12)
        for q in range(int(direct_degree) + 1):
            cols.append(tau ** q * u0)
            if not amplitude_only:
                cols.append(1j * tau ** q * u0)
    D = np.stack(cols, axis=1)
    if amplitude_only:
        R = (np.conj(u0)[:, None] * D).real / np.abs(u0)[:, None]
        A = R.T @ R
    else:
        A = (D.conj().T @ D).real
    # unit-sigma information (2 / sigma^2 with sigma^2 = 1): scale afterwards
    A = 2.0 * A
    sc = np.sqrt(np.diag(A))
    if not sc[0] > 0:
        raise ValueError("the model does not depend on t0 in this window")
    # a nuisance the model does not depend on to first order (e.g. the miss distance of an
    # across-track symmetric silhouette at rho = 0) carries no information: leave it out
    keep = sc > 1e-12 * sc[0]
    A, sc = A[np.ix_(keep, keep)], sc[keep]
    inv = np.linalg.inv(A / np.outer(sc, sc)) / np.outer(sc, sc)
    var1 = inv[0, 0]  # for sigma^2 = 1
    sigma2 = 1.0 / (10.0 ** (np.asarray(cn0_dbhz, float) / 10.0) * t_int_s)
    out = np.sqrt(var1 * sigma2)
    return float(out) if out.ndim == 0 else out


# ---------------------------------------------------------------------------------------------
# data-bit and secondary-code wipe-off


def samples_per_bit(bit_period_s, t_int_s):
    """Prompt samples per data bit for ``wipe_bits``, or None when a sample spans a whole
    bit or more (nothing to wipe)."""
    for name, v in (("bit_period_s", bit_period_s), ("t_int_s", t_int_s)):
        if not _positive(v):
            raise ValueError(f"samples_per_bit: {name} must be a finite time > 0 (s), got "
                             f"{v!r}")
    per = int(round(bit_period_s / t_int_s))
    return per if per > 1 else None


def _as_pm1(secondary):
    code = np.asarray(secondary).astype(float).ravel()
    if code.size == 0:
        raise ValueError("secondary code is empty")
    vals = set(np.unique(code).tolist())
    if vals <= {0.0, 1.0} and 0.0 in vals:
        code = 1.0 - 2.0 * code  # logic 0/1 chips: 0 -> +1, 1 -> -1
    elif not vals <= {-1.0, 1.0}:
        raise ValueError("secondary code must be +-1 (or 0/1 logic) chips")
    return code


def _check_prompt_complex(prompt):
    y = np.asarray(prompt)
    if y.ndim != 1:
        raise ValueError(f"prompt must be 1-D, got shape {y.shape}")
    if not np.iscomplexobj(y):
        raise ValueError("prompt is real: bit wipe-off needs the complex prompt "
                         "(amplitude-only input carries no sign)")
    if not np.all(np.isfinite(y)):
        raise ValueError("prompt holds NaN or infinite samples")
    return y.astype(complex)


def _pattern(bit_period, secondary):
    if secondary is None:
        return np.ones(bit_period)
    code = _as_pm1(secondary)
    if bit_period % code.size:
        raise ValueError(f"bit_period {bit_period} is not a multiple of the secondary code "
                         f"length {code.size}")
    return np.tile(code, bit_period // code.size)


def bit_alignment(prompt, bit_period=20, secondary=None):
    """Offset o (0 <= o < bit_period) of the bit edges (and secondary-code start) in samples.

    prompt: (n,) complex, one sample per code period. secondary: None or (L,) +-1 chips, one
    per sample, with bit_period a multiple of L and the code period aligned with the bits.
    Sample m carries chip (m - o) mod bit_period of the tiled code. The offset maximises
    sum_k |B_k(o)|, B_k the coherent sum over bit k of the code-wiped prompt: at the right
    offset every bit adds up in full, whatever the carrier phase.
    """
    y = _check_prompt_complex(prompt)
    P = int(bit_period)
    if P < 1:
        raise ValueError("bit_period must be a positive integer")
    n = y.size
    if secondary is None and P > n:  # one bit over the record: every offset the same
        return 0  # (a bit period of 1e9 samples had looped over them all)
    pat = _pattern(P, secondary)
    m = np.arange(n)
    best, best_o = -1.0, 0
    for o in range(P):
        nb = (n - o) // P
        if nb < 1:
            continue
        z = y[o:o + nb * P] * pat[(m[o:o + nb * P] - o) % P]
        metric = np.abs(z.reshape(nb, P).sum(axis=1)).sum()
        if metric > best:
            best, best_o = metric, o
    return best_o


def wipe_bits(prompt, bit_period=20, secondary=None, smooth_bits=5):
    """Estimate and wipe off the data bits (and a known secondary code) from the prompt.

    prompt: (n,) complex, direct amplitude about 1, one sample per code period (1 ms).
    bit_period: samples per data bit (20 for 50 bit/s at 1 ms). secondary: None, or the
    secondary code as (L,) +-1 chips (0/1 logic chips are accepted: 0 -> +1) at one chip per
    sample, its period aligned with the bits (BeiDou D1: the 20-bit NH code); its alignment is
    searched with the bit edges (`bit_alignment`). smooth_bits: bits averaged for the carrier
    phase reference.

    Each bit is decided on its coherent sum B_k (code wiped), not per sample: at 30 dB-Hz
    (0 dB per sample) a 20 ms bit has 13 dB. The phase reference is the half angle of the
    moving average of B_k^2 over smooth_bits bits, unwrapped (so a slowly varying residual
    carrier phase is followed), on the branch whose mean lies within +-pi/2 of zero (the
    normalised direct phase): bit_k = sign Re{B_k exp(-j psi_k)}. With an unknown phase near
    +-pi the signs are those of -b (the inherent ambiguity). Partial bits at either end are
    decided on their partial sums.

    Returns (wiped (n,) complex128 = prompt * signs, signs (n,) int8 +-1 = bit x code).
    """
    y = _check_prompt_complex(prompt)
    if y.size == 0:
        raise ValueError("prompt is empty")
    if not _whole(bit_period, 1):
        raise ValueError(f"bit_period must be a whole number of samples >= 1, got "
                         f"{bit_period!r}")
    P = int(bit_period)
    n = y.size
    if secondary is None and P > n:
        P = n  # (a bit longer than the record: one bit)
    o = bit_alignment(y, P, secondary)
    pat = _pattern(P, secondary)
    m = np.arange(n)
    code = pat[(m - o) % P]
    k = (m - o) // P + (1 if o > 0 else 0)  # bit index; the partial first bit is index 0
    nbits = int(k[-1]) + 1
    B = np.bincount(k, weights=(y * code).real, minlength=nbits) \
        + 1j * np.bincount(k, weights=(y * code).imag, minlength=nbits)
    z = B * B
    h = min(max(int(smooth_bits), 1), nbits)  # (a record of fewer bits: all of them)
    ker = np.ones(h)
    num = np.convolve(z, ker, mode="same")
    psi = np.unwrap(np.angle(num)) / 2.0
    if np.cos(np.angle(np.mean(np.exp(1j * psi)))) < 0:
        psi = psi + np.pi
    bits = np.where((B * np.exp(-1j * psi)).real >= 0, 1, -1)
    signs = (bits[k] * code).astype(np.int8)
    return y * signs, signs


# ---------------------------------------------------------------------------------------------
# the false-alarm rule


def max_cell_p_value(statistic, n_cells):
    """P(max I / mean I > statistic) for n_cells iid exponential cells (any common mean).

    With g = statistic / n_cells (Fisher's g = max / sum), Fisher (1929):
        P(g > x) = sum_{j=1}^{floor(1/x)} (-1)^(j-1) C(M, j) (1 - j x)^(M-1).
    The series is summed in logs while its terms fall (they go about as p^j / j!); only
    where its terms grow past 1e5 (a small statistic over many cells, p near 1, where the
    alternating sum would cancel) is the independent-cells form 1 - (1 - exp(-statistic))^M
    returned instead (until session 13 wherever the first term exceeded 1/2: at p_fa 0.5 the
    threshold was then 0.77 for M = 2, 0.60 for M = 5).
    """
    if not _whole(n_cells, 1):
        raise ValueError(f"n_cells must be a whole number >= 1, got {n_cells!r}")
    if not _real(statistic) or math.isnan(float(statistic)):
        raise ValueError(f"statistic must be a number, got {statistic!r}")
    M = int(n_cells)
    x = float(statistic) / M
    if x >= 1.0:
        return 0.0
    if x <= 0.0:
        return 1.0
    terms = []
    lc = 0.0  # log C(M, j), built term by term (gammaln of M + 1 loses digits for large M)
    for j in range(1, int(math.floor(1.0 / x)) + 1):
        if j * x >= 1.0 or j > M:  # (1 - j x)^(M - 1) = 0, or C(M, j) = 0: the series ends
            break
        lc += math.log((M - j + 1) / j)
        lt = lc + (M - 1) * math.log1p(-j * x)
        terms.append(lt)
        if lt > math.log(1e5):  # cancellation: the independent-cells form, p near 1
            return float(-np.expm1(M * np.log1p(-math.exp(-float(statistic)))))
        if lt < max(terms) - 40.0:
            break
    t = np.exp(np.array(terms))
    sgn = (-1.0) ** np.arange(len(terms))
    return float(min(max(np.sum(sgn * t), 0.0), 1.0))


def max_cell_threshold(p_fa, n_cells):
    """Threshold eta on max I / mean I with P(statistic > eta) = p_fa exactly (H0, iid
    exponential cells; `max_cell_p_value`). p_fa in (0, 0.5]."""
    if not 0.0 < p_fa <= 0.5:
        raise ValueError(f"p_fa must be in (0, 0.5], got {p_fa}")
    if not _whole(n_cells, 2):
        # (one cell: max / mean is 1 whatever the data)
        raise ValueError(f"n_cells must be a whole number >= 2, got {n_cells!r}")
    M = int(n_cells)
    eta0 = -math.log(p_fa / M)  # first-order (Bonferroni) threshold: an upper bound
    f = lambda eta: math.log(max(max_cell_p_value(eta, M), 1e-300)) - math.log(p_fa)  # noqa
    lo = max(eta0 - 2.0, 1e-6)
    while f(lo) < 0:
        lo *= 0.5
    hi = eta0 + 1e-9
    if f(hi) > 0:  # (few cells and a large p_fa: the statistic's ceiling, M, bounds it)
        hi = M * (1.0 - 1e-12)
    # (a tolerance relative to eta: an absolute 1e-10 had left p_fa 2.4 % off at M = 2,
    # p_fa 1e-9, where p = 2 - eta)
    return float(brentq(f, lo, hi, xtol=1e-300, rtol=4.0 * np.finfo(float).eps))


WINDOW_S = 0.256  # `detect`'s detection window (s): the max-cell test's DFT length
R_NODES = 24  # `detection_probability`'s quadrature over the other cells' sum


def detection_probability(t_s, signal, t_int_s, cn0_dbhz, p_fa=1e-3, amplitude_only=False,
                          window_s=WINDOW_S, dc_degree=2):
    """The probability that `detect`'s max-cell test detects the noiseless prompt ``signal``
    at C/N0 ``cn0_dbhz`` (float or array: one probability each).

    t_s: (n,) uniform times (s); signal: (n,) complex, the noiseless prompt normalised so the
    direct amplitude is 1 (e.g. 1 + S), data bits wiped; t_int_s: the interval (s) whose
    C/N0 gives the noise, of total variance sigma^2 = 1 / (C/N0 T_int) a sample (complex).
    amplitude_only: the test runs on |y|, whose noiseless part is the Rician mean E|y| of
    each sample (`_rice_mean`: at 0 dB a sample, 30 dB-Hz, it follows |1 + S| with a slope
    of 0.78, not 1) and whose noise variance is the Rician one (`_rice_var`). p_fa, window_s,
    dc_degree: `detect`'s.

    The test's cells are linear in the input before their power is taken, so each is its
    noiseless cell c_i plus noise: with mean noise power m0 a cell, P_i / m0 = X_i / 2, X_i
    non-central chi-square with 2 degrees of freedom and non-centrality 2 c_i / m0, the
    cells independent (exact for the window DFT of white noise; the detrended window sums'
    correlation, dc_degree + 1 in M_t, which the exact null law counts, is left out). The
    test detects when max P_i > eta mean P (`max_cell_threshold`), so
    cell i crosses when P_i (1 - eta / M) > eta R / M, R the sum of the others, and
    pd = 1 - E[prod_i F(2 eta R / ((M - eta) m0); 2, 2 c_i / m0)], the expectation over R,
    taken as the Gamma law of mean (M - 1) m0 + sum c and variance (M - 1) m0^2 +
    2 m0 sum c (exact without a signal; R_NODES Gauss-Legendre nodes on its probability
    scale). With no signal it gives p_fa to 1e-4 of itself at 1e-3 and 1.4e-3 at 0.1 on the
    detector's 10 s records (about 10^4 cells); the one R for every cell is an
    approximation that fails with few cells and a large p_fa (64 cells at p_fa 0.5: 0.43
    against 0.49 measured). For |y| at a few dB a sample the Rician noise is not Gaussian
    and the prediction is off by up to about 0.02 (A320 at 2 km, 4000 trials: 0.018
    against 0.013 at 30 dB-Hz, 0.78 against 0.81 at 34). (With mean P fixed at its
    expectation, the null probability was 1.3 % (complex) and 2.1 % (|y|) above p_fa at
    1e-3: eta^2 / (2 M), the net of the mean's spread and of the maximum's own share in
    it.) It is the test's probability only: a detected channel may still fail its fit
    (`detect` then reports it detected without a time). Bits: a perfect wipe is assumed."""
    from scipy.stats import gamma as gamma_dist, ncx2

    if not (_real(p_fa) and 0.0 < p_fa <= 0.5):
        raise ValueError(f"p_fa must be a number in (0, 0.5], got {p_fa!r}")
    if not (_real(window_s) and math.isfinite(window_s) and window_s > 0):
        raise ValueError(f"window_s must be a positive finite number, got {window_s!r}")
    cn0 = np.asarray(cn0_dbhz, float)
    if not np.all(np.isfinite(cn0)):
        raise ValueError(f"cn0_dbhz must be finite, got {cn0_dbhz!r}")
    if not _whole(dc_degree, 0):
        raise ValueError(f"dc_degree must be a whole number >= 0 (as detect's), got "
                         f"{dc_degree!r}")
    real = bool(amplitude_only)
    t, u, dt = _check_inputs(t_s, signal, 1.0, t_int_s, real)  # (|signal| where real)
    n_w = int(round(window_s / dt))
    if n_w < 8 or u.size // n_w < int(dc_degree) + 4:
        raise ValueError(f"window_s {window_s} s: the record of {u.size} samples needs at "
                         f"least dc_degree + 4 = {int(dc_degree) + 4} windows of at least 8")
    if not real:
        cells = _detection_map(u, t, dt, n_w, False, int(dc_degree))[3]
    # Gauss-Legendre nodes on the probability scale of R's law (R = its quantile there)
    gl_x, gl_w = np.polynomial.legendre.leggauss(R_NODES)
    gl_u, gl_w = 0.5 * (gl_x + 1.0), 0.5 * gl_w
    out = np.empty(cn0.shape)
    for idx in np.ndindex(cn0.shape):
        sig2 = 10.0 ** (-float(cn0[idx]) / 10.0) / float(t_int_s)
        if real:  # the Rician mean and variance of each sample of |y|
            sig = math.sqrt(sig2)
            h = _rice_mean(np.abs(u) ** 2 / sig2)
            cells = _detection_map(sig * h, t, dt, n_w, True, int(dc_degree))[3]
            m0 = n_w * sig2 * float(np.mean(_rice_var(h)))
        else:
            m0 = n_w * sig2
        M = cells.size
        eta = max_cell_threshold(p_fa, M)
        lam = 2.0 * cells / m0
        # the weak cells by the first order in lam of the Poisson mixture of central
        # chi-squares, P(X > x) = e^(-x/2) (1 + lam x / 4) (the next term, lam^2 (x^2 / 8 -
        # x / 2) / 8, is 1e-5 of it at lam 1e-3, x 32), the others by scipy's ncx2
        big = lam >= 1e-3
        lam_weak = lam[~big]
        # a cell crosses when P_i (1 - eta / M) > eta R / M, R the sum of the other cells:
        # (M - 1) m0 + sum c on average, variance (M - 1) m0^2 + 2 m0 sum c, taken as the
        # Gamma law of that mean and variance (without a signal R is exactly Gamma, M - 1
        # exponential cells)
        r_mean = (M - 1) * m0 + float(cells.sum())
        r_var = (M - 1) * m0 * m0 + 2.0 * m0 * float(cells.sum())
        r_nodes = gamma_dist.ppf(gl_u, r_mean * r_mean / r_var, scale=r_var / r_mean)
        miss = 0.0
        for r, wg in zip(r_nodes, gl_w):
            thr = 2.0 * eta * r / ((M - eta) * m0)
            with np.errstate(divide="ignore"):  # (a cell certain to cross: pd = 1)
                lm = float(np.sum(np.log1p(-ncx2.sf(thr, 2.0, lam[big])))
                           + np.sum(np.log1p(-math.exp(-thr / 2) * (1 + 0.25 * thr
                                                                   * lam_weak))))
            miss += wg * math.exp(lm)
        out[idx] = min(max(1.0 - miss, 0.0), 1.0)
    return float(out) if out.ndim == 0 else out


# ---------------------------------------------------------------------------------------------
# result


@dataclass
class TFMap:
    """Time-frequency map of the detection stage.

    t_s (n_seg,) window centres (s); f_hz (n_bin,) bin frequencies (Hz); power (n_seg, n_bin)
    cell power over the mean of the used cells; used (n_bin,) bool, the bins that enter the
    statistic (M = n_seg x used.sum() cells for complex input). For amplitude-only input
    column 0 holds each window's squared DC residual, one real degree of freedom, while the
    test pairs two windows' residuals into one exponential cell, so there M is smaller and
    the map's largest cell need not be the test's `statistic`."""

    t_s: np.ndarray
    f_hz: np.ndarray
    power: np.ndarray
    used: np.ndarray


@dataclass
class Detection:
    """One channel's crossing.

    detected: the max-cell test fired (p_value <= p_fa). time_s: crossing time (s; NaN when
    not detected). sigma_s: 1-sigma of time_s (s): sqrt(sigma_fisher_s^2 + sum_k w_k (t_k -
    time_s)^2) over the likelihood's minima along the chirp-rate slope (minima_time_s t_k,
    minima_weight w_k, `_side_minima`; sigma_fisher_s alone with chirp_slope=False).
    sigma_fisher_s: the fit's inverse Fisher information with the measured noise variance
    (s), the local part. side_minima_weight: 1 - w_0, the likelihood's weight of the minima
    other than the reported one (0 outside the threshold region). chirp_rate_hzps:
    mu = alpha^2 / 2 of the fit (Hz/s).
    snr_db: 10 log10(sum |S_fit|^2 / sigma^2) over the fit window (sigma^2 the complex noise
    variance; for amplitude-only input 2 x the measured |y| variance). statistic: max cell over
    mean cell of the detection map; threshold: its value at p_fa; p_value: P(statistic >
    observed | noise only); n_cells: M. coarse_time_s, coarse_chirp_rate_hzps: the ridge's
    zero crossing and slope; ridge_z: its two-sided line-sum z-score (`_line_stat`).
    fit_window_s: (t1, t2) of the fit (s) - state it with any bound.
    n_terms: K of the fitted signature; half_lengths_s: (K,) xi_i / alpha = l_i / v (s);
    gains: (K,) complex c_i; alpha_per_s: a v (1/s). noise_var: measured complex sigma^2.
    cn0_dbhz: |P|^2 / (sigma^2 T_int) from the fit. v2_over_d_mps2: mu lambda = v^2 / d.
    converged: the refinement converged. False either when the fit failed (the
    matched-filter estimate is reported and sigma_s is NaN) or when the final fit stopped
    at its iteration cap (the fit's estimate and sigma reported).
    chi2_dof: residual chi-square per degree of freedom of the fit against the record-wide
    noise level (about 1 when the model fits). tf_map: the detection map when asked for.
    beta_per_s2: the chirp-rate slope of x = alpha tau + beta tau^2 (0 with
    chirp_slope=False); accel_over_v_per_s: 2 beta / alpha = acc / v (1/s), the along-track
    acceleration over the speed.
    ambiguity_index: sigma_fisher_s B, B = mu (t2 - t1) the signature's Doppler span over
    the fit window: the local sigma in units of the spacing 1 / B of the likelihood's side
    minima in t0. Below AMBIGUITY_THRESHOLD (0.18) the error is sigma_fisher_s to within 1.2
    to 1.5; above it the likelihood's threshold region, where side minima as likely as the
    truth's make the error 2 to 4 x sigma_fisher_s, and sigma_s, which takes them in, is
    within about 1.1 to 1.3 of it (docs/detection.md, measured).
    minima_time_s, minima_weight: the minima along the slope (the reported one first) and
    their normalised likelihood weights (empty with chirp_slope=False).
    direct_phase_span_rad: the direct path's phase excursion over the record, the span of
    the unwrapped phase of the detection windows' sums (NaN for amplitude-only input).
    Above DIRECT_PHASE_SPAN_RAD (1 rad) the record-wide quadratic no longer follows the
    direct path and the false-alarm law fails (a residual Doppler of 0.03 Hz on 10 s, 1.9
    rad: 40 of 40 noise-only channels detected at p_fa 0.01): derotate the prompt first.
    accel_at_limit: the fit ended on the stated acceleration limit (`detect`'s
    max_accel_mps2): its acc / v is the limit's, the time is then biased unless the target
    really accelerates at the limit, and the sigma is that of the fit with beta tied there.
    """

    detected: bool
    time_s: float = math.nan
    sigma_s: float = math.nan
    chirp_rate_hzps: float = math.nan
    snr_db: float = math.nan
    statistic: float = math.nan
    threshold: float = math.nan
    p_value: float = math.nan
    p_fa: float = math.nan
    n_cells: int = 0
    coarse_time_s: float = math.nan
    coarse_chirp_rate_hzps: float = math.nan
    ridge_z: float = math.nan
    fit_window_s: tuple = (math.nan, math.nan)
    n_terms: int = 0
    half_lengths_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gains: np.ndarray = field(default_factory=lambda: np.zeros(0, complex))
    alpha_per_s: float = math.nan
    noise_var: float = math.nan
    cn0_dbhz: float = math.nan
    v2_over_d_mps2: float = math.nan
    converged: bool = False
    chi2_dof: float = math.nan
    tf_map: TFMap | None = None
    beta_per_s2: float = 0.0
    accel_over_v_per_s: float = 0.0
    ambiguity_index: float = math.nan
    sigma_fisher_s: float = math.nan
    side_minima_weight: float = 0.0
    minima_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    minima_weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    accel_at_limit: bool = False
    direct_phase_span_rad: float = math.nan


# the direct path's phase excursion over the record above which the detection map's
# record-wide quadratic no longer removes it (measured, session 13: 1.3 rad over 10 s gave
# 1 false alarm in 40 at p_fa 0.01, 1.9 rad 40 in 40; 1.9 rad over 30 s 4 in 20)
DIRECT_PHASE_SPAN_RAD = 1.0


def direct_phase_span_rad(x, n_w):
    """The span (rad) of the unwrapped phase of the sums of x over consecutive windows of
    n_w samples: the direct path's phase excursion over the record (x complex)."""
    n_seg = x.size // n_w
    s0 = x[:n_seg * n_w].reshape(n_seg, n_w).sum(axis=1)
    return float(np.ptp(np.unwrap(np.angle(s0)))) if n_seg else math.nan


# ---------------------------------------------------------------------------------------------
# input checks


def _check_inputs(t_s, prompt, wavelength_m, t_int_s, amplitude_only):
    t = np.asarray(t_s)
    y = np.asarray(prompt)
    if t.ndim != 1:
        raise ValueError(f"t_s must be 1-D, got shape {t.shape}")
    if y.ndim != 1:
        raise ValueError(f"prompt must be 1-D, got shape {y.shape}")
    if t.shape != y.shape:
        raise ValueError(f"t_s {t.shape} and prompt {y.shape} differ in shape")
    if not np.issubdtype(t.dtype, np.number) or np.iscomplexobj(t):
        raise ValueError("t_s must be real numbers")
    t_kind = t.dtype if np.issubdtype(t.dtype, np.floating) else np.dtype(float)
    t = t.astype(float)
    if not np.issubdtype(y.dtype, np.number):
        raise ValueError("prompt must be numeric")
    if t.size < 64:
        raise ValueError(f"too few samples ({t.size}); the detector needs at least 64")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_s holds NaN or infinite times")
    if not np.all(np.isfinite(y)):
        raise ValueError("prompt holds NaN or infinite samples")
    d = np.diff(t)
    dt = (t[-1] - t[0]) / (t.size - 1)
    # (a few ulps of |t| beside 1e-6 dt: 1e-12 |t| was a whole millisecond at GPS times of
    # 1e9 s, where a dropped sample passed), in the input's own precision: float32 times of
    # a 10 s record are uniform to 1e-6 s, and were refused
    ulp = 8 * float(np.spacing(np.asarray(max(abs(t[0]), abs(t[-1])), dtype=t_kind)))
    if t_kind.itemsize < 8 and ulp > 0.05 * abs(dt):
        raise ValueError(f"t_s's precision ({t_kind}: {ulp / 8:.3g} s at |t| = "
                         f"{max(abs(t[0]), abs(t[-1])):.6g} s) is too coarse for its sample "
                         f"spacing {abs(dt):.3g} s: store the times as float64")
    if np.any(d <= 0):
        raise ValueError("t_s is not strictly increasing")
    if np.max(np.abs(d - dt)) > 1e-6 * dt + ulp:
        raise ValueError("t_s is not uniform (the detector needs a uniform time axis)")
    for name, v in (("wavelength_m", wavelength_m), ("t_int_s", t_int_s)):
        if not (np.ndim(v) == 0 and np.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a positive finite number, got {v!r}")
    # (1e-4: a recording's intervals, cut at the code epochs, are shorter than the nominal
    # period by the code Doppler and the receiver clock's offset, a few ppm: at 1e-6 an
    # approaching satellite above 1.6 kHz at L1 was refused)
    if t_int_s > dt * (1 + 1e-4):
        raise ValueError(f"t_int_s {t_int_s} exceeds the sample spacing {dt}")
    if amplitude_only:
        x = np.abs(y).astype(float) if np.iscomplexobj(y) else y.astype(float)
    else:
        if not np.iscomplexobj(y):
            raise ValueError("prompt is real: pass amplitude_only=True for |y| input")
        x = y.astype(complex)
    return t, x, dt


# ---------------------------------------------------------------------------------------------
# stage 1: detection map and test


def _detection_map(x, t, dt, n_w, real, dc_degree):
    """Cells of the max-cell test: rectangular non-overlapping windows of n_w samples.

    Bins k != 0: |DFT_k|^2 of each window (for real input k = 1 .. n_w/2 - 1). A direct path
    that is constant over a window lives in bin 0 only, so these cells hold noise and target.
    Bin 0 (the window sums, where the shadow's dip is): the sums minus a polynomial of degree
    dc_degree in time fitted over the record (the direct path and its slow drift), each
    residual divided by sqrt(1 - h_ii) (h the fit's leverage) so that its variance is that of
    every other cell; for real input (real sums, chi-square with 1 degree of freedom) the
    residuals are paired, (r_2i^2 + r_2i+1^2) / 2, an exponential cell again.

    Returns (tc (n_seg,) s, f (n_bin,) Hz, P (n_seg, n_bin) cell powers with the detrended DC
    column, cells (M,) the test's cells)."""
    n_seg = x.size // n_w
    seg = x[:n_seg * n_w].reshape(n_seg, n_w)
    if real:
        X = np.fft.rfft(seg, axis=1)
        f = np.fft.rfftfreq(n_w, dt)
    else:
        X = np.fft.fft(seg, axis=1)
        f = np.fft.fftfreq(n_w, dt)
    P = X.real ** 2 + X.imag ** 2
    tc = t[0] + (np.arange(n_seg) * n_w + (n_w - 1) / 2) * dt
    s0 = X[:, 0].real if real else X[:, 0]
    u = np.linspace(-1.0, 1.0, n_seg)
    Q, _ = np.linalg.qr(u[:, None] ** np.arange(dc_degree + 1)[None, :])
    h = np.sum(Q * Q, axis=1)
    r = (s0 - Q @ (Q.T @ s0)) / np.sqrt(1.0 - h)
    P[:, 0] = np.abs(r) ** 2
    if real:
        dc = 0.5 * (r[0:n_seg - 1:2] ** 2 + r[1:n_seg:2] ** 2)
        rest = P[:, 1:(n_w + 1) // 2]  # the Nyquist bin of an even n_w is real: left out
        cells = np.concatenate([dc, rest.ravel()])
    else:
        cells = P.ravel()
    return tc, f, P, cells


# ---------------------------------------------------------------------------------------------
# stage 2: ridge


def _spectrogram(x, t, dt, n_w, real):
    hop = max(n_w // 2, 1)
    n_seg = 1 + (x.size - n_w) // hop
    idx = np.arange(n_w)[None, :] + hop * np.arange(n_seg)[:, None]
    win = np.hanning(n_w + 2)[1:-1]
    seg = x[idx]
    seg = (seg - seg.mean(axis=1, keepdims=True)) * win
    if real:
        X = np.fft.rfft(seg, axis=1)
        f = np.fft.rfftfreq(n_w, dt)
    else:
        X = np.fft.fft(seg, axis=1)
        f = np.fft.fftfreq(n_w, dt)
    P = X.real ** 2 + X.imag ** 2
    tc = t[0] + (idx[:, 0] + (n_w - 1) / 2) * dt
    T_w = n_w * dt
    ok = np.abs(f) >= 2.0 / T_w
    med = np.median(P[:, ok]) if np.any(ok) else np.median(P)
    # noise units (the median of an exponential is ln 2 times its mean), the dynamic range
    # held to 40 dB below the strongest cell (a noiseless record has no noise floor)
    scale = max(med / math.log(2.0), 1e-4 * float(P.max()), 1e-300)
    return tc, f, P / scale, T_w


def _line_stat(P, tc, T_w, n_w, mus, t0s, span_s, f_lo, f_hi, real, cap=25.0):
    """Two-sided line sums of the map, (n_mu, n_t0).

    For the line f = -mu (t - t0) (|f| = mu |t - t0| for real input), z_side = sum (min(P,
    cap) - 1) / sqrt(n) over the line's cells with f_lo <= |f| <= f_hi within span_s before,
    and after, t0; the statistic is min(z_before, z_after): a crossing's ridge runs on both
    sides of its zero (the signature is symmetric), while a line that merely passes through
    one strong patch (the shadow's dip, seen by a slow line anchored elsewhere) is
    one-sided. The cap keeps single cells from carrying a line."""
    hop_t = tc[1] - tc[0] if tc.size > 1 else T_w
    n_span = int(round(span_s / hop_t))
    off = np.arange(-n_span, n_span + 1)
    ic = np.rint((t0s - tc[0]) / hop_t).astype(int)
    I = ic[:, None] + off[None, :]
    inside = (I >= 0) & (I < tc.size)
    Ic = np.clip(I, 0, tc.size - 1)
    dtt = tc[Ic] - t0s[:, None]
    before = dtt < 0
    z = np.full((mus.size, t0s.size), -np.inf)
    nb = P.shape[1]
    Pc = np.minimum(P, cap) - 1.0
    for a, mu in enumerate(mus):
        f = -mu * dtt
        af = np.abs(f)
        valid = inside & (af >= f_lo) & (af <= f_hi) & (np.abs(dtt) <= span_s)
        if real:
            k = np.clip(np.rint(af * T_w).astype(int), 0, nb - 1)
        else:
            k = np.rint(f * T_w).astype(int) % n_w
        vals = np.where(valid, Pc[Ic, k], 0.0)
        zs = []
        for side in (before, ~before):
            n = (valid & side).sum(axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                zz = np.where(side, vals, 0.0).sum(axis=1) / np.sqrt(n)
            zs.append(np.where(n >= 2, zz, -np.inf))
        z[a] = np.minimum(zs[0], zs[1])
    return z


def _ridge(x, t, dt, real, mu_range, t_centre, search_s):
    """Coarse (t0, mu) from the bank of spectrograms: line search, then the ridge's fit."""
    fs = 1.0 / dt
    T_rec = t[-1] - t[0]
    f_hi = 0.45 * fs
    best = (-np.inf, None)
    k_lo = max(int(math.ceil(math.log2(0.03 * fs))), 3)
    k_hi = int(math.floor(math.log2(min(0.6, T_rec / 8) * fs)))
    for kk in range(k_lo, k_hi + 1):
        n_w = 2 ** kk
        T_w = n_w * dt
        mu_c = 1.0 / T_w ** 2
        mus = mu_c * 4.0 ** (np.arange(-3, 4) / 6.0)
        if kk == k_lo:
            mus = np.concatenate([mus, mu_c * 4.0 ** (np.arange(4, 7) / 6.0)])
        if kk == k_hi:
            mus = np.concatenate([mu_c * 4.0 ** (np.arange(-6, -3) / 6.0), mus])
        mus = mus[(mus >= mu_range[0]) & (mus <= mu_range[1])]
        if mus.size == 0:
            continue
        tc, f, P, T_w = _spectrogram(x, t, dt, n_w, real)
        if tc.size < 4:
            continue
        hop_t = tc[1] - tc[0]
        lo = max(t_centre - search_s, tc[0])
        hi = min(t_centre + search_s, tc[-1])
        t0s = np.arange(lo, hi + 1e-12, hop_t / 2)
        span = min(1.5, max(8 * T_w, 0.5))
        z = _line_stat(P, tc, T_w, n_w, mus, t0s, span, 2.0 / T_w, f_hi, real)
        a, j = np.unravel_index(np.argmax(z), z.shape)
        if z[a, j] > best[0]:
            best = (z[a, j], (t0s[j], mus[a], tc, f, P, T_w, span))
    if best[1] is None:
        return t_centre, math.sqrt(mu_range[0] * mu_range[1]), 0.05, -np.inf, 0
    z_best = float(best[0])
    t0, mu, tc, f, P, T_w, span = best[1]
    n_pts = 0
    # follow the ridge: the peak cell near the line in every slice on both sides of zero,
    # then a weighted least-squares line f = -mu (t - t0) (signed |f| for amplitude-only)
    n_w = f.size if not real else 2 * (f.size - 1)
    df = 1.0 / T_w
    for _ in range(2):
        sel = np.abs(tc - t0) <= span
        ts, gs, ws = [], [], []
        for i in np.nonzero(sel)[0]:
            fp = -mu * (tc[i] - t0)
            if not 2.0 / T_w <= abs(fp) <= f_hi:
                continue
            if real:
                kp = int(round(abs(fp) * T_w))
                ks = np.arange(kp - 1, kp + 2)
                if ks[0] < 1 or ks[-1] >= f.size:
                    continue
                row = P[i, ks]
            else:
                kp = int(round(fp * T_w))
                ks = np.arange(kp - 1, kp + 2)
                row = P[i, ks % n_w]
            j = int(np.argmax(row))
            if row[j] < 4.0:
                continue
            if 0 < j < 2 and np.all(row > 0):
                lr = np.log(row)
                den = lr[0] - 2 * lr[1] + lr[2]
                frac = 0.5 * (lr[0] - lr[2]) / den if den < 0 else 0.0
            else:
                frac = 0.0
            fr = (ks[j] + frac) * df
            g = -np.sign(tc[i] - t0) * fr if real else fr
            ts.append(tc[i])
            gs.append(g)
            ws.append(row[j] - 1.0)
        n_pts = len(ts)
        if len(ts) < 4:
            break
        ts, gs, ws = np.array(ts), np.array(gs), np.array(ws)
        if np.ptp(ts) <= 0:
            break
        A = np.stack([np.ones_like(ts), ts - t0], axis=1) * np.sqrt(ws)[:, None]
        sol = np.linalg.lstsq(A, gs * np.sqrt(ws), rcond=None)[0]
        mu_n = -sol[1]
        if not (0.5 * mu < mu_n < 2.0 * mu):
            break
        t0_n = t0 + sol[0] / mu_n
        if abs(t0_n - t0) > 2 * T_w + 0.1:
            break
        t0, mu = t0_n, mu_n
    return float(t0), float(mu), float(T_w), z_best, n_pts


# ---------------------------------------------------------------------------------------------
# stage 3: matched-filter bank


def _matched_filter(x, t, dt, real, t0_c, sets, search_s, half_w, chirp_term=True):
    """Best (t0, alpha, xi, objective) of signature templates over every sample t0 in
    t0_c +- search_s, on windows t0 +- half_w.

    sets: sequence of (alpha, xi) with xi a float or a (K,) array of half-lengths: the
    template basis is G(alpha (t - t0); xi_i), i = 1..K, and with chirp_term the chirp
    exp(-j pi alpha^2 (t - t0)^2 / 2) = lim G / (2 xi) as xi -> 0 (a part short along the
    track, such as a wing: without it a single-term template fits a planform's signature
    best at a wrong alpha); for real input Re and -Im of each, since
    Re(c G) = Re c Re G - Im c Im G. The objective is the drop of the residual sum of
    squares with the gains free, b^H Q^-1 b (b the correlations of the basis with the data,
    Q its Gram matrix), each basis function less its mean over the window: the local mean
    (the direct path) is projected out. Correlations by FFT (or, for at most 64 lags, a
    matrix product)."""
    n = x.size
    i_c = int(round((t0_c - t[0]) / dt))
    n_s = int(round(search_s / dt))
    n_h = int(round(half_w / dt))
    if (i_c - n_s - n_h < 0 or i_c + n_s + n_h > n - 1) and n >= 2 * 64:
        # a window the record clips: every candidate's template is cut to the record
        # (`_matched_filter_clipped`), so that a crossing near an end keeps its full window
        # on the side the record holds
        return _matched_filter_clipped(x, t, dt, real, i_c, sets, n_s, n_h, chirp_term)
    # near the record's ends the window shrinks to what is left around the search's centre
    # (at least 64 samples), and the candidates keep whole windows inside the record
    n_h = min(n_h, max(min(i_c, n - 1 - i_c), 64))
    i_lo = max(i_c - n_s, n_h)
    i_hi = min(i_c + n_s, n - 1 - n_h)
    if i_hi < i_lo:  # record too short for this half-window: shrink it
        n_h = max(min(i_c, n - 1 - i_c, n_h) - 1, 8)
        i_lo = max(i_c - n_s, n_h)
        i_hi = min(i_c + n_s, n - 1 - n_h)
        if i_hi < i_lo:
            i_lo = i_hi = min(max(i_c, n_h), n - 1 - n_h)
    seg = x[i_lo - n_h:i_hi + n_h + 1]
    L = 2 * n_h + 1
    n_pos = i_hi - i_lo + 1
    csum = np.concatenate([[0.0], np.cumsum(seg)])
    win_sum = csum[L:L + n_pos] - csum[:n_pos]
    # circular correlation of length >= seg.size leaves the n_pos lags wanted un-wrapped
    nfft = sp_fft.next_fast_len(seg.size)
    if n_pos <= 64:
        lagged = np.lib.stride_tricks.sliding_window_view(seg, L)[:n_pos]  # (n_pos, L)
    else:
        Xs = sp_fft.fft(seg, nfft)
    tau = (np.arange(L) - n_h) * dt
    best = (-np.inf, t0_c) + tuple(sets[len(sets) // 2])
    # the sets in batches of equal K: one array of templates, one FFT, batched solves
    for idx, basis in _template_batches(sets, tau, real, chirp_term, 24):  # (n, r, L)
        mean = basis.mean(axis=2, keepdims=True)
        bm = basis - mean
        Q = np.einsum("nrl,nsl->nrs", bm.conj(), bm)
        if real:
            Q = Q.real
        # correlation <basis_k, seg[j:j+L]>, j = 0..n_pos-1, less mean_k * window sum:
        # by FFT, or for a few lags as one matrix product with the lagged windows
        if n_pos <= 64:
            nb_, nr_ = basis.shape[0], basis.shape[1]
            corr = (basis.conj().reshape(nb_ * nr_, L) @ lagged.T).reshape(nb_, nr_, n_pos)
        else:
            Gf = sp_fft.fft(basis[:, :, ::-1].conj(), nfft, axis=2)
            corr = sp_fft.ifft(Xs[None, None, :] * Gf, axis=2)[:, :, L - 1:L - 1 + n_pos]
        corr = corr - mean.conj() * win_sum[None, None, :]
        if real:
            corr = corr.real
        d = np.sqrt(np.abs(np.einsum("nrr->nr", Q)))
        d = np.where(d > 0, d, 1.0)
        Qs = Q / (d[:, :, None] * d[:, None, :]) + 1e-10 * np.eye(Q.shape[1])[None]
        Qi = np.linalg.inv(Qs) / (d[:, :, None] * d[:, None, :])
        obj = np.einsum("nkj,nkl,nlj->nj", corr.conj(), Qi, corr).real  # (n, n_pos)
        n_b, j = np.unravel_index(int(np.argmax(obj)), obj.shape)
        if obj[n_b, j] > best[0]:
            k = idx[n_b]
            best = (obj[n_b, j], t[i_lo + j], sets[k][0], sets[k][1])
    return best[1], best[2], best[3], best[0]


def _template_batches(sets, tau, real, chirp_term, size):
    """`sets` ((alpha, xi) pairs, xi a float or (K,)) in batches of at most `size` with
    equal K: (indices into sets, their basis `_template_rows` (n, r, L)) for each."""
    groups = {}
    for k, (_, xi) in enumerate(sets):
        groups.setdefault(np.atleast_1d(xi).size, []).append(k)
    for members in groups.values():
        for c0 in range(0, len(members), size):
            ids = members[c0:c0 + size]
            al = np.array([sets[k][0] for k in ids])
            xis = np.array([np.atleast_1d(sets[k][1]) for k in ids])  # (n, K)
            yield ids, _template_rows(tau, al, xis, real, chirp_term)


def _template_rows(tau, al, xis, real, chirp_term):
    """The basis of `_matched_filter`'s templates for alphas al (n,) and half-lengths xis
    (n, K): (n, r, L) rows G(alpha tau; xi_i) (and the chirp term), Re and -Im of each for
    real input."""
    xa = al[:, None] * tau[None, :]  # (n, L)
    rows = []
    G = _G_fast(xa, xis)  # (n, K, L)
    for i in range(xis.shape[1]):
        g = G[:, i]
        rows.extend([g.real, -g.imag] if real else [g])
    if chirp_term:  # lim G(x; xi) / (2 xi), xi -> 0: a part short along the track
        g = _dF_fast(xa)
        rows.extend([g.real, -g.imag] if real else [g])
    return np.stack(rows, axis=1)


def _matched_filter_clipped(x, t, dt, real, i_c, sets, n_s, n_h, chirp_term):
    """`_matched_filter` for candidates whose window t0 +- half_w the record clips: each
    candidate's window is cut to the record, and its objective is the drop of the residual
    sum of squares on the samples it holds, the local mean and the gains free: with a the
    basis [1, templates] on the window and mask m the record's samples,
    b_p = sum m a_p^* y, Q_pq = sum m a_p^* a_q (per lag, by FFT correlations of the data and
    of the mask with each product a_p^* a_q), objective = b^H Q^-1 b - |b_0|^2 / Q_00 (the
    same as the projection on the mean-free basis where nothing is clipped). Candidates:
    every sample within i_c +- n_s inside the record whose window holds at least 64 samples
    of it."""
    n = x.size
    L = 2 * n_h + 1
    i_lo, i_hi = max(i_c - n_s, 0), min(i_c + n_s, n - 1)
    n_pos = i_hi - i_lo + 1
    # the data and the mask on i_lo - n_h .. i_hi + n_h, zero outside the record
    j0 = i_lo - n_h
    m_len = n_pos + L - 1
    idx = np.arange(j0, j0 + m_len)
    inside = (idx >= 0) & (idx < n)
    xp = np.zeros(m_len, x.dtype)
    xp[inside] = x[idx[inside]]
    mp = inside.astype(float)
    nfft = sp_fft.next_fast_len(m_len + L)
    Xf = sp_fft.fft(xp, nfft)
    Mf = sp_fft.fft(mp, nfft)
    held = np.convolve(mp, np.ones(L), mode="valid")  # samples each window holds (n_pos,)
    ok = held >= 64
    tau = (np.arange(L) - n_h) * dt

    def corr(Af, Bf):  # sum_l conj(a(l)) b(j + l), j = 0..n_pos-1, a's spectrum reversed
        return sp_fft.ifft(Bf * Af, axis=-1)[..., L - 1:L - 1 + n_pos]

    best = (-np.inf, t[min(max(i_c, 0), n - 1)]) + tuple(sets[len(sets) // 2])
    for ids, B in _template_batches(sets, tau, real, chirp_term, 12):  # (nb, r, L)
        A = np.concatenate([np.ones((B.shape[0], 1, L), B.dtype), B], axis=1)
        r1 = A.shape[1]
        Ar = sp_fft.fft(A[:, :, ::-1].conj(), nfft, axis=2)
        b = corr(Ar, Xf[None, None, :])  # (nb, r1, n_pos)
        Q = np.empty((A.shape[0], n_pos, r1, r1), complex)
        for p_ in range(r1):
            prod = A[:, p_:p_ + 1, :].conj() * A[:, p_:, :]  # (nb, r1 - p, L)
            Pf = sp_fft.fft(prod[:, :, ::-1], nfft, axis=2)
            g = corr(Pf, Mf[None, None, :])  # (nb, r1 - p, n_pos)
            Q[:, :, p_, p_:] = g.transpose(0, 2, 1)
            Q[:, :, p_:, p_] = g.conj().transpose(0, 2, 1)
        if real:
            Q, b = Q.real, b.real
        bt = b.transpose(0, 2, 1)  # (nb, n_pos, r1)
        d = np.sqrt(np.abs(np.einsum("nkii->nki", Q)))
        d = np.where(d > 0, d, 1.0)
        Qs = Q / (d[..., :, None] * d[..., None, :]) + 1e-10 * np.eye(r1)
        sol = np.linalg.solve(Qs, (bt / d)[..., None])[..., 0] / d
        obj = (np.einsum("nki,nki->nk", bt.conj(), sol).real
               - np.abs(bt[..., 0]) ** 2 / np.maximum(np.abs(Q[..., 0, 0]), 1e-300))
        obj = np.where(ok[None, :], obj, -np.inf)
        n_b, j = np.unravel_index(int(np.argmax(obj)), obj.shape)
        if obj[n_b, j] > best[0]:
            k = ids[n_b]
            best = (obj[n_b, j], t[i_lo + j], sets[k][0], sets[k][1])
    return best[1], best[2], best[3], best[0]


def _block_mean(x, t, D):
    """Means of D consecutive samples (the record's end dropped), at the blocks' centres."""
    n = x.size // D
    return x[:n * D].reshape(n, D).mean(axis=1), t[:n * D].reshape(n, D).mean(axis=1)


def _coherent_band(alpha, rel_step):
    """The beat frequency (Hz) up to which templates spaced by rel_step in alpha stay within
    a quarter cycle of the signature: a relative alpha error delta is a chirp-rate error
    2 delta mu, a phase error 2 pi delta mu tau^2, pi / 2 at tau_c = 1 / sqrt(4 mu delta),
    where the beat is f_c = mu tau_c = sqrt(mu / (4 delta)) (mu = alpha^2 / 2)."""
    return math.sqrt(0.5 * alpha ** 2 / (4.0 * max(rel_step, 1e-12)))


def _bank_decimation(a_max, W, lv, rel_step, dt):
    """Block length D for a matched-filter bank on t0 +- W whose alphas reach a_max in
    steps of rel_step: the highest beat f_max = mu_max (W + lv) (lv the largest l / v with a
    margin), or twice `_coherent_band` when that is lower; D = 0.15 / (f_max dt), 1 to 8."""
    f_max = min(0.5 * a_max ** 2 * (W + lv), 2.0 * _coherent_band(a_max, rel_step))
    return int(min(max(math.floor(0.15 / (f_max * dt)), 1), 8))


def _alpha_scan(x, t, dt, real, t0, alpha, xi, W, rel_range, rel_step, search_s,
                lv_factors=(1.0,), chirp_term=True):
    """Scan alpha over exp(+-rel_range) in steps of rel_step and t0 over +-search_s on the
    window t0 +- W (`_matched_filter`), the half-lengths xi (K,) moving along
    mu l/v = const: the two edge chirps of a term beat at 2 mu l / v in the signature's tails,
    which their envelope fixes, so xi = alpha l / v goes as 1 / alpha (times lv_factors).
    The data are block-averaged by D = 0.15 / (f_max dt) samples, at most 8: a block mean is
    the sample at the block's centre to 3 % in amplitude, and the scan only has to land in
    the fit's basin. f_max is the highest beat scanned, or twice the band over which the
    scan's steps stay coherent (`_coherent_band`) when that is lower: a coarse step cannot
    use the tails' fast beat (their phase error exceeds a quarter cycle), so their block
    means lose nothing the scan could use."""
    xi = np.atleast_1d(np.asarray(xi, float))
    rels = np.exp(np.arange(-rel_range, rel_range + 1e-9, rel_step))
    D = _bank_decimation(alpha * rels[-1], W, 1.25 * np.max(xi) / alpha, rel_step, dt)
    xb, tb = _block_mean(x, t, D) if D > 1 else (x, t)
    sets = [(alpha * r, xi * q / r) for r in rels for q in lv_factors]
    t0_s, alpha_s, xi_s, obj = _matched_filter(xb, tb, D * dt, real, t0, sets,
                                               max(search_s, 2 * D * dt), W, chirp_term)
    return t0_s, alpha_s, np.atleast_1d(xi_s), obj


def _poly(V, coef):
    """V @ coef as a sum of columns (no BLAS call: see `_gram`)."""
    out = V[:, 0] * coef[0]
    for q in range(1, V.shape[1]):
        out = out + V[:, q] * coef[q]
    return out


def _blas_one_thread():
    """True when every BLAS library loaded in this process (numpy's OpenBLAS) runs on one
    thread, as threadpoolctl reads it from the library itself (`pipeline` pins OpenBLAS to
    one thread before numpy loads; a caller's numpy imported earlier may not be): the row
    blocks of `_gram` are then only overhead. False when it cannot tell."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:  # pragma: no cover - a dependency
        return False
    blas = [i for i in threadpool_info() if i.get("user_api") == "blas"]
    return bool(blas) and all(int(i.get("num_threads") or 0) == 1 for i in blas)


def _gram(A, r=None):
    """A^T A (and A^T r) of a real (N, n) matrix, by row blocks small enough that OpenBLAS
    runs them on one thread: these products are small, and on a shared machine the
    threaded path is many times slower than the single-threaded one. Where BLAS runs on
    one thread (`_blas_one_thread`), in one product each (measured 0.66 x the blocks'
    time for the (8000, 17) Jacobian of a 4 s window)."""
    N, n = A.shape
    if _BLAS_ONE_THREAD:
        return A.T @ A, (A.T @ r if r is not None else None)
    step = max(int(2.0e5 // max(n * n, 1)), 64)
    G = np.zeros((n, n))
    g = np.zeros(n) if r is not None else None
    for i in range(0, N, step):
        Ai = A[i:i + step]
        G += Ai.T @ Ai
        if r is not None:
            g += Ai.T @ r[i:i + step]
    return G, g


# read once, at import (numpy, and with it its OpenBLAS, is loaded by now)
_BLAS_ONE_THREAD = _blas_one_thread()

# The scattered path's code decorrelation (a taper of the signature's tails): kappa =
# f_chip / (4 f_carrier), set by `detect` for the duration of a call (a ContextVar: safe with
# threads), 0 = no taper.
_TAPER_KAPPA = contextvars.ContextVar("fsrsim_detection_taper_kappa", default=0.0)
# `detect`'s default target speeds (m/s): the chirp-rate search range, and the lower end
# the speed of a stated acceleration limit (max_accel_mps2)
SPEED_RANGE_MPS = (30.0, 350.0)
# the stated limit on |acc / v| (1/s) of `detect`'s max_accel_mps2 (inf: none): the slope's
# fits, walks and scans keep |beta| <= alpha g_max / 2
_ACCEL_RATIO = contextvars.ContextVar("fsrsim_detection_accel_ratio", default=math.inf)
# `detect`'s hypothesis box on |acc / v| (1/s) without a stated prior: the acceleration
# scan's own range (PAIR_SCAN_CLEAR's 0.2 / s: 40 m/s^2 at 200 m/s, 70 at 350). A search
# that ends outside it (the faint plate's fits at 0.2 to 0.9 / s, 40 to 180 m/s^2 on a
# target at constant speed) is re-run held to it (session 19, docs/detection.md "Method")
ACCEL_BOX_PER_S = 0.2


def code_taper(x, kappa):
    """The code correlation of the scattered path against the direct one at normalised
    along-track coordinate x (x = rho sqrt(2 / (lambda d))): the excess path is
    rho^2 / (2 d) = x^2 lambda / 4, i.e. tau = kappa x^2 chips with kappa = f_chip /
    (4 f_carrier), and the continuous-time correlation of a +-1 code is the triangle
    max(0, 1 - tau) over the first chip (about 0 beyond). Returns (T, dT/dx)."""
    q = kappa * x * x
    inside = q < 1.0
    return np.where(inside, 1.0 - q, 0.0), np.where(inside, -2.0 * kappa * x, 0.0)


class _Fit:
    """m(theta) and dm/dtheta of the refinement model on a set of samples.

    theta = [dt0, alpha, xi_1..xi_K, Re c_1, Im c_1, .., Re c_K, Im c_K, direct coefficients]
    with t0 = t_ref + dt0 and the direct polynomial in (t - t_ref) / scale: complex
    (Re d_0, Im d_0, .., Re d_D, Im d_D), or real (p_0, .., p_D) for amplitude-only input."""

    def __init__(self, t, t_ref, scale, K, deg, real, fast=False, slope=False):
        self.t_ref, self.K, self.deg, self.real = t_ref, K, deg, real
        self.F = _F_fast if fast else _F
        self.dF = _dF_fast if fast else _dF
        self.fast = bool(fast)
        self.t = np.ascontiguousarray(t, dtype=float)
        self._dummy_r = np.empty((1, 1))
        self.scale = scale
        self.slope = bool(slope)
        self.V = ((t - t_ref) / scale)[:, None] ** np.arange(deg + 1)[None, :]
        self.n_dir = (deg + 1) * (1 if real else 2)
        self.n_par = 2 + 3 * K + self.n_dir + int(self.slope)
        self.kappa = float(_TAPER_KAPPA.get())
        self.g_max = float(_ACCEL_RATIO.get()) if self.slope else math.inf

    def split(self, th):
        K = self.K
        c = th[2 + K:2 + 3 * K:2] + 1j * th[3 + K:2 + 3 * K:2]
        return th[0], th[1], th[2:2 + K], c, th[2 + 3 * K:2 + 3 * K + self.n_dir]

    def beta(self, th):
        """The chirp-rate slope beta (1/s^2) of x = alpha tau + beta tau^2 (0 without it)."""
        return float(th[-1]) if self.slope else 0.0

    def beta_bound(self, th):
        """The largest |beta| the stated acceleration limit allows at th's alpha (inf: no
        limit, or no slope)."""
        return 0.5 * self.g_max * abs(float(th[1])) if self.slope else math.inf

    def eval(self, th, jac=True):
        """(m, J, S, direct): the model (N,), its Jacobian (N, n_par) real-valued columns
        for real input, complex otherwise (None unless jac), S (N,) and the direct path.
        Tabulated F (fast): the compiled `_eval_kernel`, else (or outside the table) the
        twin `_eval_numpy`."""
        if self.fast and HAVE_NUMBA:
            out = self._eval_compiled(th, jac)
            if out is not None:
                return out
        return self._eval_numpy(th, jac)

    def _eval_compiled(self, th, jac, stacked=False):
        """The compiled path; None when F's argument leaves the table. stacked: return the
        Jacobian of complex input in its real (2 N, n_par) form (`_eval_kernel`)."""
        dt0, alpha, xi, c, dco = self.split(th)
        N = self.t.size
        m = np.empty(N, complex)
        S = np.empty(N, complex)
        Pd = np.empty(N, complex)
        Jr = (np.empty((N if self.real else 2 * N, self.n_par)) if jac else self._dummy_r)
        ok = _eval_kernel(self.t, float(self.t_ref), float(self.scale), float(dt0),
                          float(alpha), self.beta(th), self.slope,
                          np.ascontiguousarray(xi, dtype=float), _as_pairs(c),
                          np.ascontiguousarray(dco, dtype=float), self.real, self.kappa,
                          _tables(), _F_X, _F_H, 1.0 / _F_H, bool(jac), _as_pairs(m), Jr,
                          _as_pairs(S), _as_pairs(Pd))
        if not ok:
            return None
        if self.real:
            return m.real, (Jr if jac else None), S, Pd.real
        if jac and not stacked:
            Jr = Jr[:N] + 1j * Jr[N:]
        return m, (Jr if jac else None), S, Pd

    def linearise(self, th, y):
        """(r, cost, A, g) at th: the residual y - m, its sum of squares and the real normal
        equations A = Re J^H J, g = Re J^H r (the compiled path writes the Jacobian in its
        real stacked form and skips the complex one)."""
        out = self._eval_compiled(th, True, stacked=True) if self.fast and HAVE_NUMBA \
            else None
        if out is None:
            m, J, _, _ = self._eval_numpy(th, True)
            r = y - m
            A, g = _normal(J, r, self.real)
        else:
            m, Jr = out[0], out[1]
            r = y - m
            A, g = _gram(Jr, r if self.real else np.concatenate([r.real, r.imag]))
        return r, float(np.vdot(r, r).real), A, g

    def residual(self, th, y):
        """(r, cost) at th, without the Jacobian."""
        r = y - self.eval(th, jac=False)[0]
        return r, float(np.vdot(r, r).real)

    def _eval_numpy(self, th, jac=True):
        """The twin of `_eval_kernel` (and the exact-F path)."""
        K = self.K
        dt0, alpha, xi, c, dco = self.split(th)
        beta = self.beta(th)
        tau = self.t - self.t_ref - dt0
        x = alpha * tau + beta * tau * tau if self.slope else alpha * tau
        N = self.t.size
        S = np.zeros(N, complex)
        nb = int(self.slope)
        if jac:
            # dS/d(t0, alpha, xi_i, Re c_i, Im c_i[, beta])
            dS = np.empty((N, 2 + 3 * K + nb), complex)
            dS[:, 0] = 0.0
            dS[:, 1] = 0.0
            dxdt = alpha + 2.0 * beta * tau if self.slope else alpha
            dDs = np.zeros(N, complex)
        for i in range(K):
            xp, xm = x + xi[i], x - xi[i]
            G = self.F(xp) - self.F(xm)
            S += c[i] * G
            if jac:
                Dp, Dm = self.dF(xp), self.dF(xm)
                dD = c[i] * (Dp - Dm)
                dDs += dD
                dS[:, 2 + i] = c[i] * (Dp + Dm)
                dS[:, 2 + K + 2 * i] = G
                dS[:, 3 + K + 2 * i] = 1j * G
        if jac:
            dS[:, 0] = -dxdt * dDs
            dS[:, 1] = tau * dDs
            if nb:
                dS[:, -1] = tau * tau * dDs
        if self.kappa > 0.0:  # the code taper of the tails: S -> T(x) S
            T, dT = code_taper(x, self.kappa)
            if jac:
                g = S * dT
                dS *= T[:, None]
                dS[:, 0] += g * (-dxdt)
                dS[:, 1] += g * tau
                if nb:
                    dS[:, -1] += g * tau * tau
            S = T * S
        u = 1.0 + S
        V = self.V
        if self.real:
            p = _poly(V, dco)
            au = np.maximum(np.abs(u), 1e-12)
            m = p * au
            if not jac:
                return m, None, S, p
            Jp = (p / au)[:, None] * (np.conj(u)[:, None] * dS).real
            J = np.concatenate([Jp[:, :2 + 3 * K], V * au[:, None], Jp[:, 2 + 3 * K:]],
                               axis=1)
            return m, J, S, p
        d = dco[0::2] + 1j * dco[1::2]
        Pd = _poly(V, d)
        m = Pd * u
        if not jac:
            return m, None, S, Pd
        Vu = V * u[:, None]
        J = np.empty((N, self.n_par), complex)
        J[:, :2 + 3 * K] = Pd[:, None] * dS[:, :2 + 3 * K]
        e = 2 + 3 * K + self.n_dir
        J[:, 2 + 3 * K:e:2] = Vu
        J[:, 3 + 3 * K:e:2] = 1j * Vu
        if nb:
            J[:, -1] = Pd * dS[:, -1]
        return m, J, S, Pd


def _normal(J, r, real):
    """(A, g) = (Re J^H J, Re J^H r): the real normal equations of the complex residual."""
    if real:
        return _gram(J, r)
    Jr = np.concatenate([J.real, J.imag], axis=0)
    rr = np.concatenate([r.real, r.imag])
    return _gram(Jr, rr)


def _lm(fit, y, th, max_iter=40, t0_tol=1e-2, dec_tol=None):
    """Levenberg-Marquardt (Marquardt's diagonal scaling) on the real parameter vector.

    Stops when a step moves t0 by less than t0_tol of its current 1-sigma (from the normal
    matrix and the residual) and lowers the cost by less than 1e-6 of it (or, with dec_tol,
    by less than dec_tol noise variances, cost / N: for the intermediate fits, whose
    solution only starts the next stage), or when no step lowers the cost (a minimum to
    working precision)."""
    bounded = math.isfinite(fit.beta_bound(th))
    if bounded:  # a start beyond the stated acceleration limit: onto it
        th = th.copy()
        th[-1] = float(np.clip(th[-1], -fit.beta_bound(th), fit.beta_bound(th)))
    r, cost, A, g = fit.linearise(th, y)
    yy = float(np.vdot(y, y).real)
    lam = 1e-4
    converged = False
    n = y.size
    for _ in range(max_iter):
        dg = np.diag(A).copy()
        dg[dg <= 0] = 1.0
        accepted = False
        while lam < 1e10:
            try:
                step = np.linalg.solve(A + lam * np.diag(dg), g)
                if bounded and abs(th[-1] + step[-1]) > fit.beta_bound(th + step):
                    # the limit active: beta = s alpha g_max / 2 (s its side), the
                    # Gauss-Newton step on that surface (beta tied to alpha: th = th_0 +
                    # T p + e_beta d0, d0 the distance to it at the current alpha)
                    sc = math.copysign(0.5 * fit.g_max, th[-1] + step[-1])
                    d0 = sc * th[1] - th[-1]
                    T = np.eye(th.size)[:, :-1]
                    T[-1, 1] = sc
                    Ar = T.T @ A @ T
                    dr = np.diag(Ar).copy()
                    dr[dr <= 0] = 1.0
                    step = T @ np.linalg.solve(Ar + lam * np.diag(dr),
                                               T.T @ (g - A[:, -1] * d0))
                    step[-1] += d0
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            th_n = th + step
            if bounded:  # within the limit at the new alpha (the tied step lands on it, an
                # unconstrained one was checked at th + step: this only absorbs rounding)
                b_n = fit.beta_bound(th_n)
                th_n[-1] = min(max(th_n[-1], -b_n), b_n)
            if th_n[1] <= 0:  # alpha must stay positive
                lam *= 10
                continue
            r_n, cost_n = fit.residual(th_n, y)  # the Jacobian only once accepted
            if np.isfinite(cost_n) and cost_n <= cost:
                accepted = True
                break
            lam *= 10
        if not accepted:
            converged = True  # no descent direction left: at a minimum to working precision
            break
        dec = cost - cost_n
        th, cost = th_n, cost_n
        lam = max(lam / 10, 1e-12)
        try:
            var0 = np.linalg.inv(A + 1e-12 * np.diag(dg))[0, 0] * cost / max(n, 1)
        except np.linalg.LinAlgError:
            var0 = np.inf
        dec_ok = 1e-6 * cost if dec_tol is None else max(1e-6 * cost, dec_tol * cost / n)
        if (abs(step[0]) <= t0_tol * math.sqrt(max(var0, 0.0)) and dec <= dec_ok) \
                or cost <= 1e-24 * yy or dec <= 1e-12 * cost:  # (or a noiseless fit)
            converged = True
            break
        r, cost, A, g = fit.linearise(th, y)
    return th, cost, converged


def _cgram(A, r):
    """A^H A and A^H r of a complex (N, n) matrix, by row blocks (see `_gram`)."""
    N, n = A.shape
    if _BLAS_ONE_THREAD:
        Ah = A.conj().T
        return Ah @ A, Ah @ r
    step = max(int(5.0e4 // max(n * n, 1)), 64)
    G = np.zeros((n, n), complex)
    g = np.zeros(n, complex)
    for i in range(0, N, step):
        Ai = A[i:i + step]
        Ah = Ai.conj().T
        G += Ah @ Ai
        g += Ah @ r[i:i + step]
    return G, g


class _Linear:
    """Linear least squares of the additive model d(t) + sum_i c_i G(alpha (t - t0); xi_i)
    (complex data, complex coefficients) or p(t) + sum_i Re(c_i G_i) (real data) for fixed
    (t0, alpha), any subset of a list of half-lengths: the Gram matrix of the direct-path
    columns and of every G_i is formed once, each subset is a small solve."""

    def __init__(self, t, y, t0, scale, alpha, xis, deg, real, beta=0.0):
        self.deg, self.real = deg, real
        V = ((t - t0) / scale)[:, None] ** np.arange(deg + 1)[None, :]
        x = alpha * (t - t0) + beta * (t - t0) ** 2
        cols = [V]
        Gs = _G_fast(x[None, :], np.asarray(xis, float).reshape(1, -1))[0]  # (K, N)
        for G in Gs:
            cols.append(np.stack([G.real, -G.imag], axis=1) if real else G[:, None])
        A = np.concatenate(cols, axis=1)
        if real:
            self.G, self.g = _gram(A, y)
        else:
            self.G, self.g = _cgram(A, y.astype(complex))
        self.yy = float(np.vdot(y, y).real)
        self.w = 2 if real else 1  # columns per term
        self.A = A

    def _cols(self, idx):
        n0 = self.deg + 1
        cols = list(range(n0))
        for i in idx:
            cols.extend(range(n0 + self.w * i, n0 + self.w * (i + 1)))
        return np.array(cols)

    def solve(self, idx):
        """(coefficients over the direct columns then the terms idx, residual sum of
        squares)."""
        c = self._cols(idx)
        G, g = self.G[np.ix_(c, c)], self.g[c]
        sc = np.sqrt(np.where(np.abs(np.diag(G)) > 0, np.abs(np.diag(G)), 1.0))
        sol = np.linalg.lstsq(G / np.outer(sc, sc), g / sc, rcond=None)[0] / sc
        rss = self.yy - float(np.vdot(g, sol).real)
        return sol, max(rss, 0.0)

    def rss_many(self, subsets):
        """Residual sums of squares of many subsets of equal size, in one batched solve
        (a tiny ridge, 1e-10 of the diagonal, keeps near-degenerate subsets finite)."""
        C = np.array([self._cols(idx) for idx in subsets])
        G = self.G[C[:, :, None], C[:, None, :]]
        g = self.g[C]
        d = np.sqrt(np.abs(np.einsum("kii->ki", G)))
        d = np.where(d > 0, d, 1.0)
        Gs = G / (d[:, :, None] * d[:, None, :])
        Gs = Gs + 1e-10 * np.eye(Gs.shape[1])[None]
        sol = np.linalg.solve(Gs, (g / d)[..., None])[..., 0] / d
        rss = self.yy - np.einsum("ki,ki->k", g.conj(), sol).real
        return np.maximum(rss, 0.0)

    def start(self, idx):
        """Gains c (len(idx),) relative to the direct path, direct coefficients for `_Fit`,
        residual sum of squares."""
        sol, rss = self.solve(idx)
        n0 = self.deg + 1
        if self.real:
            p = sol[:n0].real
            p0 = p[0] if abs(p[0]) > 1e-12 else 1.0
            c = (sol[n0::2].real + 1j * sol[n0 + 1::2].real) / p0
            return c, p, rss
        d = sol[:n0]
        d0 = d[0] if abs(d[0]) > 1e-12 else 1.0
        c = sol[n0:] / d0
        return c, np.stack([d.real, d.imag], axis=1).ravel(), rss


def _linear_init(t, y, t_ref, scale, alpha, xis, deg, real, beta=0.0):
    """(c (K,), direct coefficients, residual sum of squares) of `_Linear` for all xis."""
    xis = np.atleast_1d(xis)
    return _Linear(t, y, t_ref, scale, alpha, xis, deg, real, beta).start(range(xis.size))


def _theta(alpha, xis, c, dco, beta=None):
    cc = np.stack([np.real(c), np.imag(c)], axis=1).ravel()
    tail = [] if beta is None else [beta]
    return np.concatenate([[0.0, alpha], np.asarray(xis, float), cc, dco, tail])


def _window(t, t_c, W):
    sel = np.abs(t - t_c) <= W
    if sel.sum() < 32:
        sel = np.zeros(t.size, bool)
        sel[np.argsort(np.abs(t - t_c))[:32]] = True
    return sel


def _fit_at(t, x, real, t0, alpha, xis, W, deg, fast=True, max_iter=25, t0_tol=0.1,
            beta=None, window=None, dec_tol=None):
    """Levenberg-Marquardt fit of the K = len(xis) model on t0 +- W (or on the samples in
    window = (t1, t2)) from (t0, alpha, xis), the gains and the direct path started by
    linear least squares (fast: tabulated F; t0_tol, dec_tol: `_lm`'s stop, in sigmas of
    t0 and in noise variances; dec_tol None for a final fit);
    beta: None (x = alpha tau) or the start of the chirp-rate slope (x = alpha tau +
    beta tau^2, beta fitted)."""
    if window is None:
        sel = _window(t, t0, W)
    else:
        sel = (t >= window[0]) & (t <= window[1])
    tw, yw = t[sel], x[sel]
    scale = max(0.5 * (tw[-1] - tw[0]), 1e-9)
    c, dco, _ = _linear_init(tw, yw, t0, scale, alpha, xis, deg, real,
                             0.0 if beta is None else beta)
    fit = _Fit(tw, t0, scale, len(xis), deg, real, fast, slope=beta is not None)
    th, cost, conv = _lm(fit, yw, _theta(alpha, xis, c, dco, beta), max_iter=max_iter,
                         t0_tol=t0_tol, dec_tol=dec_tol)
    return cost, fit, th, conv, tw, yw


def _decimation(alpha, W, lv_max, dt, tol=0.25):
    """Block length D for fits and scans on block means: the highest beat on the window,
    f_max = mu (W + l/v), times D dt at most tol (a block mean is then the sample at the
    block's centre to about sinc(pi tol), 10 %, at the band's edge; these stages only need to
    land in the final fit's basin); at most 8."""
    f_max = 0.5 * alpha ** 2 * (W + lv_max)
    return int(min(max(math.floor(tol / (f_max * dt)), 1), 8))


def _xi_scan(t, x, real, t0, alpha, xis, W, deg, rel_range=0.45, rel_step=0.06):
    """Each half-length in turn over exp(+-rel_range) (steps rel_step) with the others, t0 and
    alpha fixed, the gains and direct path by linear least squares (`_Linear`): the
    likelihood has local minima in xi (the interference of a term's two edge chirps)."""
    sel = _window(t, t0, W)
    tw, yw = t[sel], x[sel]
    xis = np.array(xis, float)
    rels = np.exp(np.arange(-rel_range, rel_range + 1e-9, rel_step))
    for i in range(xis.size):
        others = np.delete(xis, i)
        trial = xis[i] * rels
        ok = np.array([others.size == 0 or np.min(np.abs(np.log(v / others))) >= 0.1
                       for v in trial])
        trial = np.concatenate([[xis[i]], trial[ok]])
        lin = _Linear(tw, yw, t0, W, alpha, np.concatenate([others, trial]), deg, real)
        n_o = others.size
        rss = lin.rss_many([list(range(n_o)) + [n_o + k] for k in range(trial.size)])
        xis[i] = trial[int(np.argmin(rss))]
    return xis


# `_pair_scan` before the model's fits for a faint ridge or none: (range R of log alpha,
# steps a side, grid of half-lengths: 1 all of XI_PAIRS, 2 every other one)
PAIR_SCAN_FAINT = (0.2, 20, 1)
# ... and the same after the whole-range bank (no ridge, a faint one or a short one), whose
# alpha grid has steps of exp(0.4): in the gross failures of the A320 at 2 km, 35 dB-Hz the
# bank's best alpha was 1.5 to 2.5 x the truth (its one-term templates prefer a high
# alpha), out of reach of exp(+-0.2). exp(+-0.6) in 60 steps a side: the same window as
# PAIR_SCAN_FAINT, 3 x its alphas, in bands of PAIR_SCAN_BAND in log alpha, each on block
# means for its own highest beat. Session 7, 400 trials, RMSE / CRLB: L1 A320 2 km
# 35 dB-Hz 2.34 -> 2.23, B3I 2.07 -> 2.08, L1 plate 45 dB-Hz 2.35 -> 2.25, B3I plate
# 1.98 -> 1.92, at 1.27 to 1.30 x the time of bench_detect.py's plate set (A320 set, clear
# ridges, 0.97 to 1.00 x). Without the bands 1.57 x (2.22 / 2.07 / 2.19 / 1.94); 30 steps a
# side (a window 1 / sqrt(2) as long) 1.09 x but the B3I plate at 50 dB-Hz 1.40 -> 1.54 on
# 100 trials; two stages (every other half-length first, over exp(+-0.6)) worse everywhere.
PAIR_SCAN_WHOLE = (0.6, 60, 1)
PAIR_SCAN_BAND = 0.4  # `_pair_scan`'s bands of log alpha, each on its own block means
# ... and for a clear ridge with the slope fitted, the scan with the acceleration as a third
# axis: (R, alpha steps a side at most, grid, |acc / v| range (1/s), acc steps a side at most)
PAIR_SCAN_CLEAR = (0.03, 3, 2, 0.2, 6, 2.0)
PAIR_SCAN_CLEAR_CS = (0.03, 5, 2, 0.0, 0, 1.0)  # the same at constant speed
EDGE_S = 0.6  # a ridge this close to the record's ends (s) is also treated as faint
EDGE_S_REAL = 1.5  # |y|: a test's cell this close to an end (s) also starts the whole range
# a ridge followed over at least 4 cells starts a hypothesis of its own, and since session
# 6 one of 3 cells too when its z is at least RIDGE_SHORT_Z (the whole-range bank is tried
# as well while it has fewer than 4): at 3 cells the B3I A320 at 2 km, 35 dB-Hz had its
# ridge's chirp rate within 0.4 % (z 4.6) and was left to the whole-range bank, which ended
# at mu +21 %, 33 CRLB off; the plate's 3-cell ridges at 45 dB-Hz (z about 3) gain nothing
# from it and cost 17 % more time
RIDGE_MIN_CELLS = 4
RIDGE_SHORT_Z = 4.0
# `Detection.ambiguity_index` (sigma_fisher_s mu (t2 - t1)) above which the likelihood's
# threshold region begins and sigma_fisher_s understates the error (2 to 4 x beyond it, 1.2
# to 1.5 x below; measured over the slow suite's 2626 detections in session 4:
# docs/detection.md "Where the bound is not reached, and why"; docs/detection_history.md
# "Session 4")
AMBIGUITY_THRESHOLD = 0.18
# the final fit's profile along beta (`_beta_profile`): +- BETA_PROFILE_U units u =
# 1 / (alpha W^3) (0: none) in steps of BETA_PROFILE_STEP u, a walk ended
# BETA_PROFILE_STOP noise variances above the lowest cost met
BETA_PROFILE_U = 22
BETA_PROFILE_STEP = 0.5
BETA_PROFILE_STOP = 40.0
# the reported sigma takes in the final fit's side minima along beta (`_side_minima`)
SIDE_MINIMA = True
SIDE_MINIMA_NLL = 9.0  # minima less likely than the fit's by more (negative log-likelihood)
SIDE_MINIMA_FITS = 4  # at most this many of them (the most likely) confirmed and kept
SIDE_MINIMA_STEP = 1.0  # the walk's step (u) and its end above the lowest cost (noise
SIDE_MINIMA_STOP = 20.0  # variances); the range is BETA_PROFILE_U
# the whole-range bank's second start (session 9): at 35 dB-Hz its one-term objective can be
# flat over the chirp rate (L1 A320 at 2 km: 9.5 to 10.8 from 0.83 to 2.47 x the true
# alpha), and its best, at the top of the grid, is out of the joint scan's exp(+-0.6) reach
# of the truth; where the best alpha more than PAIR_SCAN_WHOLE's range from the bank's best
# reaches this fraction of its objective, it is refined as a hypothesis of its own (the
# common window picks). 0: never
WHOLE_SECOND_START = 0.9
SCAN_GROW = 1.5  # the window's growth from one continuation fit to the next after a scan


class _PairScan(NamedTuple):
    alpha: float  # of the best pair
    xi1: np.ndarray  # the best single half-length at alpha (1,)
    pair: np.ndarray  # the best pair (2,)
    beta: float = 0.0  # of the best pair
    alpha1: float = 0.0  # of the best single half-length over the whole grid
    beta1: float = 0.0
    single: np.ndarray = None  # that half-length (1,)
    drop: float = 0.0  # chi-square drop of the best pair against the best single term
    W: float = 0.0  # the scan's half-window (s)


def _pair_scan(x, t, dt, real, t0, alpha, deg, R, n_side, W_max, xs=1, g_max=0.0,
               n_g=0, q=1.0):
    """The joint scan of alpha and the half-lengths at t0: alpha over exp(+-R) in n_side
    steps a side, on the window t0 +- W_j where a step is half a cycle at the edge
    (W_j = sqrt(n_side / (2 alpha^2 R)), within [0.4 s, W_max]); at each alpha the best
    single half-length and the best pair of XI_PAIRS by linear least squares, the gains and
    the direct path free (`_pair_rss`, on block means where the band allows).
    g_max > 0: the acceleration as a third axis, x = alpha tau + beta tau^2, beta =
    alpha g / 2 with g = acc / v over +-g_max in steps of q / (alpha^2 W^3) (q = 1: the
    tau^3 phase pi alpha^2 g tau^3 / 2 a quarter cycle at the edge, q = 2 half a cycle), at
    most n_g a side: the window is then shortened to W = (n_g / (g_max alpha^2))^(1/3) (at
    least 0.4 s) where it would need more, and the alpha steps follow the window (q times
    the quarter-cycle step, n_side a side at most). `_PairScan.drop`: the chi-square drop
    (in variances of one real residual component) of the best pair over the best single
    term, both at their own grid points.
    Returns a `_PairScan`."""
    mu = 0.5 * alpha ** 2
    g_max = min(g_max, float(_ACCEL_RATIO.get()))  # the stated acceleration limit
    W = min(max(math.sqrt(n_side / (4.0 * mu * R)), 0.4), W_max)
    n_a, n_b = n_side, 0
    if g_max > 0.0:
        W = min(W, max((n_g / (g_max * alpha ** 2)) ** (1.0 / 3.0), 0.4))
        n_a = int(min(max(math.ceil(4.0 * mu * R * W ** 2 / q), 1), n_side))
        n_b = int(min(max(math.ceil(g_max * alpha ** 2 * W ** 3 / q), 1), n_g))
    ra = alpha * np.exp(np.linspace(-R, R, 2 * n_a + 1))
    gs = np.linspace(-g_max, g_max, 2 * n_b + 1) if n_b else np.zeros(1)
    xg, pidx = _XI_SCAN[xs]
    # a wide range in bands of log alpha at most PAIR_SCAN_BAND wide, each on block means
    # for its own highest beat; what compares across bands is the drop of the sum of squares
    # from the direct path's alone, times D (the signature's part of the cost of block means
    # of D samples times D is the samples', to the model's smoothing; the noise's part is
    # not, and cancels in the drop)
    n_band = max(int(math.ceil(2.0 * R / PAIR_SCAN_BAND - 1e-9)), 1)
    band = np.minimum((np.arange(ra.size) * n_band) // ra.size, n_band - 1)
    alphas = np.repeat(ra, gs.size)
    betas = 0.5 * alphas * np.tile(gs, ra.size)
    band_row = np.repeat(band, gs.size)  # bands are contiguous: rows stay in order
    rss1, rss2, Ds, blocks = [], [], [], {}
    for b in range(n_band):
        rb = ra[band == b]
        D = _decimation(rb[-1] * (1.0 + g_max * W), W, XI_GRID[-1] / alpha, dt)
        if D not in blocks:
            xb, tb = _block_mean(x, t, D) if D > 1 else (x, t)
            sel = _window(tb, t0, W)
            tw, yw = tb[sel], xb[sel]
            rss0 = 0.0  # one band: nothing to compare across, the drop's reference not needed
            if n_band > 1:
                V = ((tw - t0) / W)[:, None] ** np.arange(deg + 1)[None, :]
                r0 = yw - V @ np.linalg.lstsq(V.astype(yw.dtype), yw, rcond=None)[0]
                rss0 = float(np.sum(np.abs(r0) ** 2))
            blocks[D] = (tw, yw, rss0)
        tw, yw, rss0 = blocks[D]
        alphas_b, betas_b = alphas[band_row == b], betas[band_row == b]
        step = max(int(2.0e5 // (xg.size * tw.size)), 1)  # chunks that stay in cache
        for i in range(0, alphas_b.size, step):
            r1, r2 = _pair_rss(tw, yw, t0, W, alphas_b[i:i + step], xg, pidx, deg, real,
                               betas_b[i:i + step])
            rss1.append((r1 - rss0) * D)
            rss2.append((r2 - rss0) * D)
        Ds += [D] * alphas_b.size
    rss1, rss2 = np.concatenate(rss1), np.concatenate(rss2)
    a, k = np.unravel_index(int(np.argmin(rss2)), rss2.shape)
    k1 = int(np.argmin(rss1[a]))
    a1, j1 = np.unravel_index(int(np.argmin(rss1)), rss1.shape)
    n_par = (deg + 1) * (1 if real else 2) + 8  # direct path, two gains, alpha, xi, beta
    # one real component's variance, in block means of the chosen band
    tw_a, _, rss0_a = blocks[Ds[a]]
    unit = (rss2[a, k] / Ds[a] + rss0_a) / max(tw_a.size * (1 if real else 2) - n_par, 1)
    drop = float((rss1[a1, j1] - rss2[a, k]) / (unit * Ds[a])) if unit > 0 else math.inf
    return _PairScan(float(alphas[a]), xg[k1:k1 + 1], xg[list(pidx[k])], float(betas[a]),
                     float(alphas[a1]), float(betas[a1]), xg[j1:j1 + 1], drop, float(W))


# the half-length grids of `_pair_scan`: XI_PAIRS, or every other one; pairs at least a
# factor 2 apart (`_refine`'s pairs: 3 steps of XI_PAIRS, a factor 2.1)
_XI_SCAN = {xs: (XI_PAIRS[::xs], [(j, i) for i in range(XI_PAIRS[::xs].size)
                                  for j in range(i + -(-3 // xs), XI_PAIRS[::xs].size)])
            for xs in (1, 2)}


def _pair_rss(tw, yw, t0, scale, alphas, xis, pair_idx, deg, real, betas=None):
    """Residual sums of squares of the additive model (`_Linear`) at t0 for every alpha of
    alphas (nA,) (and chirp-rate slope of betas (nA,), x = alpha tau + beta tau^2): (rss of
    each single half-length of xis (nA, n_xi), rss of each pair of pair_idx (nA, n_pairs)),
    the gains and the direct polynomial by least squares, all alphas in one batch (a tiny
    ridge, 1e-10 of the diagonal, as `_Linear.rss_many`)."""
    tau = tw - t0
    nd = deg + 1
    V = (tau / scale)[:, None] ** np.arange(nd)[None, :]  # (N, nd)
    xa = alphas[:, None] * tau[None, :]  # (nA, N)
    if betas is not None:
        xa = xa + betas[:, None] * (tau ** 2)[None, :]
    G = _G_fast(xa, np.broadcast_to(xis, (xa.shape[0], xis.size)))  # (nA, nx, N)
    nA, nx = G.shape[0], G.shape[1]
    if real:
        # (nA, 2 nx, N): Re G_i, -Im G_i interleaved (Re(c G) = Re c Re G - Im c Im G)
        B = np.stack([G.real, -G.imag], axis=2).reshape(nA, 2 * nx, -1)
        BB = B @ B.transpose(0, 2, 1)
        BV = B @ V
        VV = V.T @ V
        gB, gV = B @ yw, V.T @ yw
        w = 2
    else:
        B = G.conj()
        BB = B @ G.transpose(0, 2, 1)
        BV = B @ V.astype(complex)
        VV = (V.T @ V).astype(complex)
        gB, gV = B @ yw, V.T @ yw
        w = 1
    n = nd + w * nx
    Gm = np.empty((nA, n, n), BB.dtype)
    Gm[:, :nd, :nd] = VV
    Gm[:, nd:, :nd] = BV
    Gm[:, :nd, nd:] = BV.conj().transpose(0, 2, 1)
    Gm[:, nd:, nd:] = BB
    g = np.empty((nA, n), BB.dtype)
    g[:, :nd] = gV
    g[:, nd:] = gB
    yy = float(np.vdot(yw, yw).real)

    def cols(idx):
        c = list(range(nd))
        for i in idx:
            c.extend(range(nd + w * i, nd + w * (i + 1)))
        return c

    out = []
    for subsets in ([[i] for i in range(nx)], pair_idx):
        C = np.array([cols(s) for s in subsets])  # (nS, m)
        Gs = Gm[:, C[:, :, None], C[:, None, :]]  # (nA, nS, m, m)
        gs = g[:, C]  # (nA, nS, m)
        d = np.sqrt(np.abs(np.einsum("akii->aki", Gs)))
        d = np.where(d > 0, d, 1.0)
        Gs = Gs / (d[..., :, None] * d[..., None, :]) + 1e-10 * np.eye(C.shape[1])
        sol = np.linalg.solve(Gs, (gs / d)[..., None])[..., 0] / d
        out.append(np.maximum(yy - np.einsum("aki,aki->ak", gs.conj(), sol).real, 0.0))
    return out[0], out[1]


def _beta_walk(fit, yw, th, cost, n_u=None, step=None, stop=None):
    """The cost along beta from th: beta stepped by step u to +-n_u u each way (u = 1 /
    (alpha W^3), W the half-span of the fit's samples), each point one Gauss-Newton step of
    the other parameters (beta held) from the last; a walk ends stop noise variances (cost
    / N) above the lowest cost met. Returns (best, path): best = (cost, th) the lowest point
    met (th itself when none is lower), path = [(k, th_k, cost_k)] every point with its
    offset k in u, th's own first (k = 0), then the negative side outwards, then the
    positive. A stated acceleration limit (`_Fit.beta_bound`) ends a side's walk where its
    next step would pass it."""
    n_u = BETA_PROFILE_U if n_u is None else n_u
    step = BETA_PROFILE_STEP if step is None else step
    stop = (BETA_PROFILE_STOP if stop is None else stop) * cost / max(yw.size, 1)
    W = 0.5 * (fit.t[-1] - fit.t[0])
    u = 1.0 / (th[1] * W ** 3)
    best = (cost, th)
    path = [(0.0, th, cost)]
    for sgn in (-1.0, 1.0):
        th_k = th.copy()
        for k in range(int(n_u / step)):
            th_k = th_k.copy()
            th_k[-1] += sgn * step * u
            if abs(th_k[-1]) > fit.beta_bound(th_k):
                break  # beyond the stated acceleration limit
            _, c_k, A, g = fit.linearise(th_k, yw)
            dg = np.diag(A)[:-1].copy()
            dg[dg <= 0] = 1.0
            try:
                dth = np.linalg.solve(A[:-1, :-1] + 1e-3 * np.diag(dg), g[:-1])
            except np.linalg.LinAlgError:
                break
            th_n = th_k.copy()
            th_n[:-1] += dth
            b_n = fit.beta_bound(th_n)  # alpha moved: beta kept within the limit there
            th_n[-1] = min(max(th_n[-1], -b_n), b_n)
            if th_n[1] > 0:
                c_n = fit.residual(th_n, yw)[1]
                if c_n < c_k:
                    th_k, c_k = th_n, c_n
            path.append((sgn * (k + 1) * step, th_k, c_k))
            if c_k < best[0]:
                best = (c_k, th_k)
            elif c_k > best[0] + stop:
                break  # out of the lattice's envelope
    return best, path


def _beta_profile(r, n_u=None, step=None):
    """The final fit's side minima along beta (the likelihood's minima sit 1 to 2 u apart,
    u = 1 / (alpha W^3)): the walk of `_beta_walk`; a full fit from its lowest point, kept
    when its cost is lower."""
    cost, fit, th, conv, tw, yw = r
    best, _ = _beta_walk(fit, yw, th, cost, n_u, step)
    if best[1] is th:
        return r
    th_n, c_n, conv_n = _lm(fit, yw, best[1], max_iter=25, t0_tol=0.01)
    return (c_n, fit, th_n, conv_n, tw, yw) if c_n < cost else r


def _side_minima(fit, yw, th, nll_unit, sigma_t0, dt):
    """The likelihood's side minima along beta around the final fit, and their weights.

    fit, yw: the final fit's model (with the slope; tabulated F) and samples, th its
    solution. The walk of `_beta_walk` from th, on block means of the window where its band
    allows (`_decimation`; the cost of block means of D samples times D is the samples'
    to the model's smoothing), and the local minima along its path within SIDE_MINIMA_NLL
    of th's likelihood. The SIDE_MINIMA_FITS most likely are each confirmed by a
    Levenberg-Marquardt fit from there (every parameter free, on the walk's block means),
    the others taken where the walk left them (their cost an upper bound: a weight on the
    low side). Each is kept when it is more than sigma_t0 / 2 from th's crossing time and
    from the others kept (a minimum of its own, with the samples' cost there), dropped when
    it falls back into th's basin (a bump of the walk's one-step profile). Weights: the
    likelihood relative to the lowest, exp(-(cost_k - cost_min) / nll_unit) (nll_unit:
    sigma^2 for complex samples, 2 sigma_A^2 for amplitude-only: the cost in units of the
    negative log-likelihood).
    Returns (t0_k, w_k): the minima's crossing times (s) and normalised weights, th's first."""
    cost = fit.residual(th, yw)[1]
    K = fit.K
    W = 0.5 * (fit.t[-1] - fit.t[0])
    Dw = _decimation(th[1], W, float(np.max(np.abs(th[2:2 + K]))) / th[1], dt)
    wfit, yb = fit, yw
    if Dw > 1:
        yb, tb = _block_mean(yw, fit.t, Dw)
        wfit = _Fit(tb, fit.t_ref, fit.scale, K, fit.deg, fit.real, fast=True, slope=True)
    _, path = _beta_walk(wfit, yb, th, wfit.residual(th, yb)[1] if Dw > 1 else cost,
                         step=SIDE_MINIMA_STEP, stop=SIDE_MINIMA_STOP)
    n_neg = sum(1 for p in path if p[0] < 0)
    # one line of points by beta: the negative side reversed, th's, the positive side
    line = path[1:1 + n_neg][::-1] + path[:1] + path[1 + n_neg:]
    c = np.array([p[2] for p in line]) * Dw
    lo = np.r_[True, c[1:] < c[:-1]]
    hi = np.r_[c[:-1] <= c[1:], True]
    t_m, c_m = [fit.t_ref + th[0]], [cost]
    cand = [i for i in np.flatnonzero(lo & hi)
            if i != n_neg and (c[i] - c[n_neg]) / nll_unit <= SIDE_MINIMA_NLL]
    for j, i in enumerate(sorted(cand, key=lambda i: c[i])):
        th_k, c_k = line[i][1], line[i][2]
        if j < SIDE_MINIMA_FITS:
            th_k, c_k, _ = _lm(wfit, yb, th_k, max_iter=8, t0_tol=0.3)
        if Dw > 1:  # the cost on the samples (on them, the walk's and the fit's own)
            c_k = fit.residual(th_k, yw)[1]
        t_k = fit.t_ref + th_k[0]
        if all(abs(t_k - u) > 0.5 * sigma_t0 for u in t_m):
            t_m.append(t_k)
            c_m.append(c_k)
    lw = -(np.array(c_m) - min(c_m)) / max(nll_unit, 1e-300)
    w = np.exp(lw)
    return np.array(t_m), w / w.sum()


def _refine(t, x, dt, real, t0_i, alpha_i, xi_i, half_w, deg, max_terms, chi2_sel,
            coarse_scan, search_s, slope=True, pair_scan=None):
    """The fit: K = 1 (and K = 2) signatures over t0 +- W; returns the chosen fit.

    W = min(half_w, 0.45 fs / mu) (the beat at the window's edge below 0.9 Nyquist), at least
    32 samples. A chirp-rate error dmu de-correlates the signature's tails (phase error
    pi dmu tau^2) long before it matters near t0, so the basin of the fit in alpha is narrow,
    and the likelihood has local minima in alpha and in the half-lengths. Steps:
    (1) for a faint or no ridge, `_alpha_scan` for each (range, step, window fraction, l/v
    factors) of coarse_scan (step None: half a cycle at the window's edge, 1 / (4 mu W^2),
    at most 25 per side) with templates of one term and a chirp (`_matched_filter`), which
    fit a one- or two-term signature at about the right alpha;
    then the joint scan of alpha and the half-lengths (`_pair_scan`; pair_scan: its
    (R, steps, grid), default PAIR_SCAN_FAINT; PAIR_SCAN_WHOLE after the whole-range bank);
    on block means (`_decimation`) over t0 +- W_b (W_b <= W, the beat at its edge <= 100 Hz):
    (2) Levenberg-Marquardt fits K = 1, and K = 2 from the best pair of XI_PAIRS (gains by
    linear least squares, at the start's and at the K = 1 solution's (t0, alpha)) refined by
    `_xi_scan`; K = 2 is kept when it lowers the chi-square by more than chi2_sel;
    (3) `_xi_scan`, then `_alpha_scan` with the chosen model over +-3 % on 0.4 W and over +-2
    of those steps on W (half-cycle steps), and Levenberg-Marquardt from the best point;
    (4) the final Levenberg-Marquardt fit on the samples themselves, on the tabulated F
    (`_detect` takes the cost and the information at its solution with the exact F); with
    the slope (an along-track acceleration), the best of the fit from (3)'s
    constant-speed solution and of continuations in the window (windows growing by 1.5,
    the slope free) from the model's fit on t0 +- W_b (faint ridge or none, or a window
    clipped by the record) and, for a clear ridge, from the joint scans of (1c); where
    those fits ended more than 1 u apart along beta (u = 1 / (alpha W^3), the spacing of
    the likelihood's side minima along beta) and the chosen model has K = 2, a walk along
    beta over +-22 u from the chosen fit (`_beta_profile`).
    """
    fs = 1.0 / dt

    def win(alpha, R=0.0):
        return max(min(half_w, 0.9 * 0.5 * fs / (0.5 * alpha ** 2 * math.exp(2 * R))),
                   32 * dt)

    def half_cycle(alpha, W):
        return 1.0 / (4.0 * 0.5 * alpha ** 2 * W ** 2)

    t0_c, alpha_c, xi_c = t0_i, alpha_i, np.atleast_1d(xi_i)
    step = 0.0
    for k, (R, step_k, frac, lvf) in enumerate(tuple(coarse_scan)):
        R = 2 * step if R is None else R
        W = max(frac * win(alpha_c, R), 32 * dt)
        step = max(half_cycle(alpha_c, W), R / 25) if step_k is None else step_k
        t0_c, alpha_c, xi_c, _ = _alpha_scan(x, t, dt, real, t0_c, alpha_c, xi_c, W, R,
                                             step, search_s if k == 0 else min(search_s, 0.01),
                                             lvf)
    # (1b) the joint scan of alpha and the half-lengths (`_pair_scan`): single-term
    # templates fit a two-term signature best at a wrong alpha, and the fits below are local
    # (for a faint ridge or none, after the coarse scans: alpha to some 10 %; it starts the
    # model's fits)
    if coarse_scan:
        R_ps, n_ps, xs_ps = PAIR_SCAN_FAINT if pair_scan is None else pair_scan
        ps = _pair_scan(x, t, dt, real, t0_c, alpha_c, deg, R_ps, n_ps,
                        max(min(half_w, win(alpha_c, R_ps)), 0.4), xs_ps)
        alpha_c, xi_c = ps.alpha, ps.xi1
        # the one-term fit starts from the best single half-length of the whole scan (its
        # own alpha): the pair's alpha, over the wider range the two-term signature needs,
        # misleads a one-term one
        start1 = (ps.alpha1, ps.single)
    else:
        start1 = (alpha_c, xi_c)
    # (1c) a clear ridge with the slope fitted: the scan with the acceleration a third axis
    # (`PAIR_SCAN_CLEAR`) and the same at constant speed on a longer window
    # (`PAIR_SCAN_CLEAR_CS`; on the short window alpha and acc trade off); they start the
    # slope's continuations (below). (A constant-speed scan alone misleads the fits of an
    # accelerating target: its model is wrong where the tau^3 phase is radians.)
    scans = []
    if slope and not coarse_scan and PAIR_SCAN_CLEAR is not None:
        for R_ps, n_ps, xs_ps, g_ps, ng_ps, q_ps in (PAIR_SCAN_CLEAR_CS, PAIR_SCAN_CLEAR):
            scans.append(_pair_scan(x, t, dt, real, t0_c, alpha_c, deg, R_ps, n_ps,
                                    max(min(half_w, win(alpha_c, R_ps)), 0.4), xs_ps, g_ps,
                                    ng_ps, q_ps))
    # the intermediate fits on t0 +- W_b, W_b <= W with the beat at its edge at most
    # 100 Hz (fast chirps: block means, and a wider basin), at least 0.5 s
    W = win(alpha_c)
    Wb = min(W, max(100.0 / (0.5 * alpha_c ** 2), 0.5))
    Db = _decimation(alpha_c, Wb, XI_GRID[-1] / alpha_c, dt)
    xb, tb = _block_mean(x, t, Db) if Db > 1 else (x, t)
    Wb = max(Wb, 32 * Db * dt)

    blocks = {Db: (tb, xb)}

    def _block_mean_cached(D):
        if D not in blocks:
            xD, tD = _block_mean(x, t, D)
            blocks[D] = (tD, xD)
        return blocks[D]

    def state(r):  # (cost, t0, alpha, xis) of a _fit_at result
        K = r[1].K
        return r[0], r[1].t_ref + r[2][0], r[2][1], np.abs(r[2][2:2 + K])

    # (2) the model: K = 1, or K = 2 from the best pair of the xi grid
    r1 = _fit_at(tb, xb, real, t0_c, start1[0], start1[1], Wb, deg, max_iter=15)
    n_eff = r1[5].size
    s2_1 = r1[0] / max(n_eff - (r1[1].n_par if real else r1[1].n_par / 2), 1)
    unit = s2_1 if real else s2_1 / 2  # the variance of one real residual component
    best = state(r1)
    if max_terms >= 2:
        best2 = None
        pairs = [(j, i) for i in range(XI_PAIRS.size) for j in range(i + 3, XI_PAIRS.size)]
        for (t_p, a_p) in ((t0_c, alpha_c), best[1:3]):
            sel = _window(tb, t_p, Wb)
            lin = _Linear(tb[sel], xb[sel], t_p, Wb, a_p, XI_PAIRS, deg, real)
            rss = lin.rss_many(pairs)
            k = int(np.argmin(rss))
            if best2 is None or rss[k] < best2[0]:
                best2 = (rss[k], t_p, a_p, XI_PAIRS[list(pairs[k])])
        x2 = _xi_scan(tb, xb, real, best2[1], best2[2], best2[3], Wb, deg)
        r2 = state(_fit_at(tb, xb, real, best2[1], best2[2], x2, Wb, deg))
        distinct = abs(math.log(r2[3][0] / r2[3][1])) > 0.1  # else K = 1 in disguise
        if distinct and ((unit > 0 and (best[0] - r2[0]) / unit > chi2_sel)
                         or (unit == 0 and r2[0] < best[0])):
            best = r2
    st2 = best  # the model's fit on t0 +- W_b: the start of the slope's continuation
    # (3) local minima in xi, then in alpha with the chosen model
    cost, t_1, a_1, xis = best
    x_0 = xis
    xis = _xi_scan(tb, xb, real, t_1, a_1, xis, Wb, deg)
    t_s, a_s, x_s = t_1, a_1, xis
    R = 0.03
    for frac in (0.4, 1.0):
        Wk = max(frac * win(a_s, R), 32 * dt)
        step = max(half_cycle(a_s, Wk), R / 25)
        t_s, a_s, x_s, _ = _alpha_scan(x, t, dt, real, t_s, a_s, x_s, Wk, R, step,
                                       min(search_s, 0.01), chirp_term=False)
        R = 2 * step
    moved = (abs(math.log(a_s / a_1)) > 0.5 * step or abs(t_s - t_1) > 2 * dt
             or np.any(np.abs(np.log(x_s / x_0)) > 1e-9))
    if moved:
        r = state(_fit_at(tb, xb, real, t_s, a_s, x_s, Wb, deg))
        if r[0] < cost:
            cost, t_1, a_1, xis = r
    else:
        xis = x_0
    if xis.size == 2 and abs(math.log(xis[0] / xis[1])) <= 0.1:
        xis = xis[:1]  # two terms merged into one: K = 1
    # (4) the final fit on the samples
    W = win(a_1)
    if not slope:
        cost, fit, th, conv, tw, yw = _fit_at(t, x, real, t_1, a_1, xis, W, deg, t0_tol=0.01,
                                              dec_tol=None)
    else:
        # the chirp-rate slope beta (an along-track acceleration: x = a s(t), s = v tau +
        # acc tau^2 / 2, beta = alpha acc / (2 v)): (a) from the constant-speed solution,
        # (b) a continuation in the window from the model's fit on t0 +- W_b (before the
        # full-window alpha scans, which a large beta misleads): windows growing by 1.5
        # from 0.3 s, each fit started from the last (the phase error of a beta error
        # grows as tau^3, so each step lands in the next one's basin)
        ra = _fit_at(t, x, real, t_1, a_1, xis, W, deg, beta=0.0, t0_tol=0.01,
                     dec_tol=None)
        # (b) (a faint ridge or none) from the model's fit on t0 +- W_b, the model's K as
        # chosen above, its half-lengths l / v carried to st2's alpha;
        # (c) (a clear ridge) from each scan (`_pair_scan`: at constant speed and with the
        # acceleration), from its window on, K = 2 from its best pair and K = 1 from its
        # best single term (not when the pair is already significant on the scan's window:
        # the chi-square drop only grows with the window)
        families = []
        for ps in scans:  # each scan's starts, a family
            fam = []
            if max_terms >= 2:
                fam.append((t0_c, ps.alpha, ps.beta, np.sort(ps.pair)[::-1].copy(),
                            ps.W / SCAN_GROW, SCAN_GROW))
            if max_terms < 2 or ps.drop <= chi2_sel:
                fam.append((t0_c, ps.alpha1, ps.beta1, ps.single.copy(), ps.W / SCAN_GROW,
                            SCAN_GROW))
            families.append(fam)
        if not families or t0_c - W < t[0] or t0_c + W > t[-1]:
            # (and for a clear ridge where the record's edge clips the window: the scans'
            # short windows then hold one side of the signature)
            families.insert(0, [(st2[1], st2[2], 0.0,
                                 np.asarray(xis, float) * (st2[2] / a_1), 0.3, 1.5)])
        finals = []
        for fam in families:
            ends = []
            for c_t, c_a, c_b, c_x, W_0, grow in fam:
                Ws = [W]
                while Ws[-1] / grow > W_0:
                    Ws.append(Ws[-1] / grow)
                for Wk in Ws[::-1]:
                    # block means where the window's band allows (`_decimation`)
                    Dk = _decimation(c_a, Wk, float(np.max(c_x)) / c_a, dt)
                    if Dk == 1 and Wk == W and len(Ws) > 1:
                        break  # on the samples themselves: the final fit's work
                    tk, xk = (t, x) if Dk == 1 else _block_mean_cached(Dk)
                    rk = _fit_at(tk, xk, real, c_t, c_a, c_x, Wk, deg, beta=c_b,
                                 max_iter=15, dec_tol=0.1)
                    Kk = rk[1].K
                    c_t, c_a = rk[1].t_ref + rk[2][0], rk[2][1]
                    c_x, c_b = np.abs(rk[2][2:2 + Kk]), rk[1].beta(rk[2])
                if c_x.size == 2 and abs(math.log(c_x[0] / c_x[1])) <= 0.1:
                    c_x = c_x[:1]  # two terms merged into one: K = 1
                ends.append((Dk, c_t, c_a, c_b, c_x))
            if len(ends) > 1:
                # a family's ends compared on one window (their mean t0 +- W, the block
                # means of the finest of their last blocks), the gains and the direct path
                # by linear least squares: the best K = 1 and the best K = 2, K = 2 kept
                # when it lowers the chi-square by more than chi2_sel
                Dc = min(e[0] for e in ends)
                tc_, xc_ = (t, x) if Dc == 1 else _block_mean_cached(Dc)
                sel = np.abs(tc_ - np.mean([e[1] for e in ends])) <= W
                tw_, yw_ = tc_[sel], xc_[sel]
                rss = np.array([_Linear(tw_, yw_, e[1], W, e[2], e[4], deg, real, e[3])
                                .solve(range(e[4].size))[1] for e in ends])
                Ks = np.array([e[4].size for e in ends])
                i1 = int(np.argmin(np.where(Ks == 1, rss, np.inf)))
                i2 = int(np.argmin(np.where(Ks == 2, rss, np.inf)))
                if Ks[i1] != 1:
                    k = i2
                elif Ks[i2] != 2:
                    k = i1
                else:
                    u2 = rss[i2] / max(tw_.size * (1 if real else 2) - 20, 1)
                    two = ((u2 > 0 and (rss[i1] - rss[i2]) / u2 > chi2_sel)
                           or (u2 == 0 and rss[i2] < rss[i1]))
                    k = i2 if two else i1
                ends = [ends[k]]
            e = ends[0]
            # (unless the continuation ended where an earlier one did)
            if not any(e[4].size == f[4].size and abs(e[1] - f[1]) < 2e-5
                       and abs(math.log(e[2] / f[2])) < 2e-4
                       and abs(e[3] - f[3]) < 2e-4 * f[2] for f in finals):
                finals.append(e)
        rbs = [_fit_at(t, x, real, c_t, c_a, c_x, W, deg, beta=c_b, t0_tol=0.01,
                       dec_tol=None) for _, c_t, c_a, c_b, c_x in finals]
        def better(r, rb):
            """r preferred to rb: the lower cost, a K = 2 fit only by more than chi2_sel."""
            if r[1].K == rb[1].K:
                return r[0] < rb[0]
            r2_, r1_ = (r, rb) if r[1].K == 2 else (rb, r)
            dof = r2_[5].size - (r2_[1].n_par if real else r2_[1].n_par / 2)
            u2 = r2_[0] / max(dof, 1) / (1 if real else 2)
            two = u2 > 0 and (r1_[0] - r2_[0]) / u2 > chi2_sel
            return (r is r2_) == two

        rb = rbs[0]
        for r in rbs[1:]:
            if better(r, rb):
                rb = r
        # the constant-speed start against the continuations: the same rule (a raw cost
        # comparison here once let a K = 2 fit win on any drop)
        r_s = rb if better(rb, ra) else ra
        if BETA_PROFILE_U:
            # (d) the fits ended at different minima along beta (more than 1 u apart,
            # u = 1 / (alpha W^3)): the likelihood's lattice of side minima along beta is
            # in play (measured for the two-term A320 signature; K = 1, the plate, not
            # profiled: there the walk costs some 30 % of the detector's time)
            b_f = [r[1].beta(r[2]) for r in rbs + [ra]]
            if r_s[1].K == 2 and max(b_f) - min(b_f) > 1.0 / (r_s[2][1] * W ** 3):
                r_s = _beta_profile(r_s)
        cost, fit, th, conv, tw, yw = r_s
    # the fit on the tabulated F; `_detect` takes the cost and the Fisher information at
    # its solution with the exact F. No polish: the tabulated F's error, below 8e-7 for
    # |x| < 35 and 5e-6 at 64, is 1e-5 of the noise at 45 dB-Hz; a polish with the exact F
    # moved t0 by 0.5 % of its sigma (median, 1.3 % at most, 24 channels of
    # paper_run.toml), the fit's own stop.
    return (cost, fit, th, conv), tw, yw


_RICE = {}


def _rice_mean(K):
    """E|y| / sigma of a Rician |y| = |A + w| (w complex Gaussian of variance sigma^2),
    K = A^2 / sigma^2: sqrt(pi / 4) L_1/2(-K), L_1/2 the Laguerre function, in scipy's
    exponentially scaled Bessel functions."""
    return math.sqrt(math.pi / 4.0) * ((1.0 + K) * i0e(0.5 * K) + K * i1e(0.5 * K))


def _rice_tables():
    """The tables of `_rice_K` and `_rice_var`: K = 0 and 1e-8 .. 1e8 (4002 points, a
    geometric step of 0.925 %), h = E|y| / sigma and v = var|y| / sigma^2 = 1 + K - h^2."""
    if "K" not in _RICE:
        K = np.concatenate([[0.0], np.geomspace(1e-8, 1e8, 4001)])
        h = _rice_mean(K)
        _RICE.update(K=K, h=h, v=1.0 + K - h * h)
    return _RICE


def _rice_K(r):
    """The inverse of `_rice_mean`: K for E|y| / sigma = r (any shape; 0 below sqrt(pi) / 2,
    the Rayleigh mean), by interpolation in `_rice_tables` (K to 6e-6 of itself), and
    beyond it (r > h(1e8) = 1e4, 80 dB a sample) the asymptote K = r^2 - 1/2."""
    T = _rice_tables()
    r = np.asarray(r, float)
    return np.where(r > T["h"][-1], r * r - 0.5, np.interp(r, T["h"], T["K"]))


def _rice_var(r):
    """var|y| / sigma^2 of a Rician |y| whose E|y| / sigma is r: from 1 - pi / 4 (Rayleigh,
    r <= sqrt(pi) / 2) to 1/2 (r beyond the table), interpolated in `_rice_tables`."""
    T = _rice_tables()
    return np.interp(r, T["h"], T["v"], right=0.5)


def _rice_corrected(sig2_c, m, p):
    """(complex noise variance, direct-path power) from a fit to |y| (amplitude-only), by
    the exact Rician moments: the least-squares fit of |y| estimates E|y| sample by sample
    (m, the fitted model; p, its direct path alone) and its residual variance sigma_A^2 =
    sig2_c / 2 the mean of var|y| = sigma^2 v(m / sigma) (`_rice_var`; v = 1 + K - (E|y| /
    sigma)^2, K = A^2 / sigma^2 the sample's own). sigma is the root of that equation
    (bracketed by the high-SNR and the Rayleigh limits of v, 1/2 and 1 - pi / 4); the
    direct path's power is the mean of sigma^2 K(p / sigma) (`_rice_K`). sig2_c not
    positive or not finite: returned as it is, with the mean of p^2; m or p not finite:
    NaN. (Before session 11 a second-order expansion, which left +0.4 dB in C/N0 at
    35 dB-Hz, 5 dB a sample.)"""
    m = np.abs(np.asarray(m, float))
    p = np.abs(np.asarray(p, float))
    if not (np.all(np.isfinite(m)) and np.all(np.isfinite(p))):
        return math.nan, math.nan
    s2A = 0.5 * float(sig2_c)
    if not (s2A > 0.0 and math.isfinite(s2A)):
        return float(sig2_c), float(np.mean(p ** 2))

    def excess(sig):
        return sig * sig * float(np.mean(_rice_var(m / sig))) - s2A

    lo, hi = math.sqrt(2.0 * s2A), math.sqrt(s2A / (1.0 - 0.25 * math.pi))
    f_lo, f_hi = excess(lo), excess(hi)
    if f_lo >= 0.0:  # at the bracket's ends to rounding (the interpolated table)
        sig = lo
    elif f_hi <= 0.0:
        sig = hi
    else:
        sig = brentq(excess, lo, hi, xtol=1e-12 * hi, rtol=1e-12)
    return sig * sig, float(np.mean(sig * sig * _rice_K(p / sig)))


def _common_window_rss(t, x, real, cands, half_w, deg):
    """(residual sums of squares, number of samples) of each hypothesis's final fit on one
    common window (the candidates' mean t0 +- (half_w + half their spread), clipped to the
    record), the gains and the direct path re-fitted by linear least squares at the fit's
    nonlinear parameters (t0, alpha, beta, half-lengths): the likelihoods of the hypotheses
    on the same samples.
    (Each fit's own window is shortened for a fast chirp, so its chi-square per degree of
    freedom is not comparable across hypotheses.)"""
    pars = []
    for ((_, fit, th, _), _, _), _, _ in cands:
        dt0, alpha, xi, _, _ = fit.split(th)
        pars.append((fit.t_ref + dt0, alpha, fit.beta(th), np.abs(xi)))
    t0s = np.array([p[0] for p in pars])
    sel = np.abs(t - t0s.mean()) <= half_w + 0.5 * np.ptp(t0s)
    tw, yw = t[sel], x[sel]
    scale = max(0.5 * (tw[-1] - tw[0]), 1e-9)
    out = []
    for t0, alpha, beta, xi in pars:
        lin = _Linear(tw, yw, t0, scale, alpha, xi, deg, real, beta)
        out.append(lin.solve(range(xi.size))[1])
    return np.array(out), int(tw.size)


# ---------------------------------------------------------------------------------------------
# the detector


def accel_over_v_limit(max_accel_mps2, speed_range_mps=SPEED_RANGE_MPS):
    """The |acc / v| limit (1/s) that `detect` fits to for a stated max_accel_mps2 (m/s^2)
    and speed range (m/s): max_accel_mps2 / speed_range_mps[0]; inf when max_accel_mps2 is
    None. Raises ValueError for a negative or non-finite acceleration or a lower speed that
    is not positive."""
    if max_accel_mps2 is None:
        return math.inf
    if not (isinstance(max_accel_mps2, numbers.Real) and not isinstance(max_accel_mps2, bool)
            and math.isfinite(float(max_accel_mps2)) and float(max_accel_mps2) >= 0.0):
        raise ValueError(f"max_accel_mps2 must be a finite number >= 0, got "
                         f"{max_accel_mps2!r}")
    if not (len(speed_range_mps) == 2 and float(speed_range_mps[0]) > 0.0):
        raise ValueError(f"max_accel_mps2 needs speed_range_mps with a lower speed > 0, "
                         f"got {speed_range_mps!r}")
    return float(max_accel_mps2) / float(speed_range_mps[0])


def _real(v):
    """A real number: Python's or numpy's, a 0-d numpy array too (not a bool)."""
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return v.dtype.kind in "iuf"
    return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))


def _positive(v):
    """A finite real number > 0 (`_real`)."""
    return _real(v) and math.isfinite(float(v)) and float(v) > 0.0


def _whole(v, least):
    """A real number that is a whole number >= least (`_real`; NaN is not)."""
    return _real(v) and math.isfinite(float(v)) and float(v) == int(v) and v >= least


def _check_parameters(p_fa, window_s, fit_half_window_s, speed_range_mps, distance_range_m,
                      chirp_rate_range_hzps, bit_period, model_select_chi2, ridge_min_z,
                      ridge_weak_z):
    """`detect`'s parameters, checked before any data is looked at (so that a channel of
    noise alone refuses them as a crossing's would), each ValueError naming the parameter."""
    if not (_real(p_fa) and 0.0 < p_fa <= 0.5):
        raise ValueError(f"p_fa must be a number in (0, 0.5], got {p_fa!r}")
    for name, v, zero_ok in (("window_s", window_s, False),
                             ("fit_half_window_s", fit_half_window_s, False),
                             ("ridge_min_z", ridge_min_z, False),
                             ("model_select_chi2", model_select_chi2, True),  # 0: always K = 2
                             ("ridge_weak_z", ridge_weak_z, True)):  # 0: always the faint one
        if not (_real(v) and math.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
            raise ValueError(f"{name} must be a {'non-negative' if zero_ok else 'positive'} "
                             f"finite number, got {v!r}")
    if fit_half_window_s < 0.1:  # (the fit needs the signature's chirp: 0.01 s was 67 sigma off)
        raise ValueError(f"fit_half_window_s {fit_half_window_s!r} s: expected at least 0.1 s")
    pairs = [("speed_range_mps", speed_range_mps), ("distance_range_m", distance_range_m)]
    if chirp_rate_range_hzps is not None:
        pairs.append(("chirp_rate_range_hzps", chirp_rate_range_hzps))
    for name, v in pairs:
        try:
            lo, hi = (float(x) for x in v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be (low, high), got {v!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise ValueError(f"{name} must be (low, high) with 0 < low < high, finite, got "
                             f"{v!r}")
    if bit_period is not None and not (_real(bit_period) and int(bit_period) == bit_period
                                       and bit_period >= 1):
        raise ValueError(f"bit_period must be a whole number of samples >= 1, got "
                         f"{bit_period!r}")


def detect(t_s, prompt, wavelength_m, t_int_s, p_fa=1e-3, amplitude_only=False, *,
           bit_period=None, secondary=None, window_s=WINDOW_S, dc_degree=2,
           chirp_rate_range_hzps=None, speed_range_mps=SPEED_RANGE_MPS,
           distance_range_m=(1e3, 3e4), fit_half_window_s=2.0, direct_degree=2,
           max_terms=2, model_select_chi2=25.0, ridge_min_z=8.0, ridge_weak_z=2.5,
           estimate=True, return_map=False, chirp_slope=True,
           code_chip_ratio=None, max_accel_mps2=None,
           accel_box_per_s=ACCEL_BOX_PER_S) -> Detection:
    """Detect a baseline crossing in one channel's prompt and estimate its time.

    t_s: (n,) float, s, uniform and increasing (spacing dt, normally T_int). prompt: (n,)
    complex (real |y| with amplitude_only=True; complex input is then reduced to |y|),
    normalised so the direct amplitude is about 1. wavelength_m: carrier wavelength (m), for
    the default chirp-rate range mu in [v_min^2 / (lambda d_max), v_max^2 / (lambda d_min)]
    (``speed_range_mps``, ``distance_range_m``; or give ``chirp_rate_range_hzps``) and for
    v2_over_d_mps2. t_int_s: coherent integration (s), for the reported C/N0. p_fa: stated
    false-alarm probability per channel, in (0, 0.5]. bit_period (samples per bit, e.g. 20) and
    secondary (+-1 chips): when either is given, `wipe_bits` runs first (complex input only;
    amplitude-only input needs no wipe-off). window_s: detection window (s), rounded to whole
    samples, fixed in advance so that the false-alarm rule is exact. dc_degree: degree of the
    record-wide polynomial (the direct path's slow drift) taken out of the window sums.
    fit_half_window_s: W of the fit window t0 +- W (s), cut to keep mu W < 0.45 / dt and to
    the record. direct_degree: degree of the direct-path polynomial in the fit. max_terms: 1
    or 2 signature terms. model_select_chi2: chi-square drop that K = 2 must bring.
    ridge_min_z: line-sum z-score above which the ridge's chirp rate is taken as within a few
    per cent; ridge_weak_z: above it (and below ridge_min_z) as within some 30 %, and the
    whole chirp-rate range is searched as well (the better fit is kept); below it only the
    whole range (noise alone gives z of 2 to 5). estimate: False stops after the test (detected,
    statistic, threshold, p_value only). return_map: attach the detection map.
    chirp_slope: fit x = alpha tau + beta tau^2 (an along-track acceleration, beta =
    alpha acc / (2 v)); its bound is the one with acc a nuisance (about 1.5 x the
    constant-speed bound); False: the speed known constant. code_chip_ratio: f_chip /
    f_carrier of the signal (e.g. 10.23 / 1268.52 for B3I): the fit then tapers the
    signature's tails by the scattered path's code decorrelation (`code_taper`), which on
    B3I reaches a chip within the fit window for fast or low targets; None: no taper.
    max_accel_mps2: a stated prior, |along-track acceleration| <= max_accel_mps2 (m/s^2;
    None: none). The blind fit measures acc / v, so the limit is |acc / v| <=
    max_accel_mps2 / speed_range_mps[0] (the lower speed is used as such even when
    chirp_rate_range_hzps is given; a target faster than it may accelerate up to
    max_accel_mps2 v / speed_range_mps[0]). Needs chirp_slope=True. A fit that ends on the
    limit says so (accel_at_limit).
    accel_box_per_s: without max_accel_mps2, the hypothesis space's |acc / v| (1/s; the
    acceleration scan's range, 0.2 / s by default; None: none). The search runs free of it;
    where its solution ends outside it (a faint signature's fit at an acceleration no
    scan tried), the detection is re-run held to it, as by a max_accel_mps2 of the same
    |acc / v|, and a fit that then ends on it says so (accel_at_limit). Inside it the
    result is the free search's, bit for bit.

    Returns a `Detection`; a channel without a significant signature gives detected=False and
    NaN time (never an exception). Raises ValueError naming the problem for bad input
    (shapes, NaN, non-uniform or non-increasing times, real prompt without amplitude_only,
    parameters out of range).
    """
    _check_parameters(p_fa, window_s, fit_half_window_s, speed_range_mps, distance_range_m,
                      chirp_rate_range_hzps, bit_period, model_select_chi2, ridge_min_z,
                      ridge_weak_z)
    if code_chip_ratio is not None and not (0.0 <= float(code_chip_ratio) < 1.0):
        raise ValueError(f"code_chip_ratio must be in [0, 1), got {code_chip_ratio!r}")
    if max_accel_mps2 is not None and not chirp_slope:
        raise ValueError("max_accel_mps2 limits the fitted acceleration: it needs "
                         "chirp_slope=True")
    if accel_box_per_s is not None and not (_real(accel_box_per_s)
                                            and float(accel_box_per_s) > 0.0):  # (NaN too)
        raise ValueError(f"accel_box_per_s must be a number > 0 (1/s) or None, got "
                         f"{accel_box_per_s!r}")
    g_max = accel_over_v_limit(max_accel_mps2, speed_range_mps)
    box = (float(accel_box_per_s) if accel_box_per_s is not None and max_accel_mps2 is None
           and chirp_slope and estimate else math.inf)
    token = _TAPER_KAPPA.set(0.0 if code_chip_ratio is None else 0.25 * float(code_chip_ratio))
    token_g = _ACCEL_RATIO.set(g_max)
    try:
        def run():
            return _detect(t_s, prompt, wavelength_m, t_int_s, p_fa, amplitude_only,
                           bit_period=bit_period, secondary=secondary, window_s=window_s,
                           dc_degree=dc_degree, chirp_rate_range_hzps=chirp_rate_range_hzps,
                           speed_range_mps=speed_range_mps,
                           distance_range_m=distance_range_m,
                           fit_half_window_s=fit_half_window_s, direct_degree=direct_degree,
                           max_terms=max_terms, model_select_chi2=model_select_chi2,
                           ridge_min_z=ridge_min_z, ridge_weak_z=ridge_weak_z,
                           estimate=estimate, return_map=return_map,
                           chirp_slope=chirp_slope)
        det = run()
        if det.detected and abs(det.accel_over_v_per_s) > box:
            _ACCEL_RATIO.set(box)  # (reset with token_g below)
            det = run()
        return det
    finally:
        _ACCEL_RATIO.reset(token_g)
        _TAPER_KAPPA.reset(token)


NOISE_FLOOR_EPS = 2  # a map whose mean cell is below (this x the input's rounding, its
# dtype's eps)^2 of the prompt's power per sample has no noise to test against, only the
# rounding (whose own power is eps^2 / 6, 24 x lower): nothing is detected (complex64:
# 5.7e-14, about 160 dB-Hz at 1 ms; complex128: 2e-31)


def _detect(t_s, prompt, wavelength_m, t_int_s, p_fa, amplitude_only, *, bit_period,
            secondary, window_s, dc_degree, chirp_rate_range_hzps, speed_range_mps,
            distance_range_m, fit_half_window_s, direct_degree, max_terms, model_select_chi2,
            ridge_min_z, ridge_weak_z, estimate, return_map, chirp_slope):
    kind = np.asarray(prompt).dtype
    eps = float(np.finfo(kind).eps) if kind.kind in "fc" else float(np.finfo(float).eps)
    t, x, dt = _check_inputs(t_s, prompt, wavelength_m, t_int_s, amplitude_only)
    # the prompt is normalised to a direct amplitude of about 1 (docs/FORMAT.md); one far
    # from it (a receiver's raw correlator output) is brought there by a power of two,
    # exactly, so that the fits' absolute floors (1e-12 on the direct path's coefficient)
    # do not bite: a prompt at 1e-14 had given a "converged" fit with a sigma of 1e11 s.
    # Inside [2^-20, 2^20] nothing is touched (bit for bit as before).
    rms = math.sqrt(float(np.mean(np.abs(x) ** 2)))
    scale = 1.0
    if rms > 0.0 and not (2.0 ** -20 <= rms <= 2.0 ** 20):
        scale = 2.0 ** round(math.log2(rms))
        x = x / scale
    if max_terms not in (1, 2):
        raise ValueError(f"max_terms must be 1 or 2, got {max_terms!r}")
    if int(direct_degree) < 0 or int(dc_degree) < 0:
        raise ValueError("direct_degree and dc_degree must be >= 0")
    if (bit_period is not None or secondary is not None) and not amplitude_only:
        x, _ = wipe_bits(x, 20 if bit_period is None else bit_period, secondary)
    real = bool(amplitude_only)
    n_w = int(round(window_s / dt))
    if n_w < 8:
        raise ValueError(f"window_s {window_s} s holds fewer than 8 samples (the time "
                         f"axis' spacing is {dt:g} s)")
    if x.size // n_w < int(dc_degree) + 4:
        raise ValueError(f"record of {x.size} samples holds fewer than dc_degree + 4 = "
                         f"{int(dc_degree) + 4} detection windows of {n_w}")

    # stage 1: the exact max-cell test
    tc, f, P, cells = _detection_map(x, t, dt, n_w, real, int(dc_degree))
    M = cells.size
    mean = float(cells.mean())
    if mean <= (NOISE_FLOOR_EPS * eps) ** 2 * n_w * float(np.mean(np.abs(x) ** 2)):
        # no noise to measure (a noiseless prompt without a target: the residual is the
        # input's rounding, whose structure the max-cell test took for a signature, p = 0
        # on every pair): nothing detected
        mean = 0.0
    stat = float(cells.max() / mean) if mean > 0 else 0.0
    p_val = max_cell_p_value(stat, M) if mean > 0 else 1.0
    eta = max_cell_threshold(p_fa, M)
    used = np.ones(f.size, bool)
    if real:
        used[(n_w + 1) // 2:] = False
    tf = TFMap(tc, f, P / mean if mean > 0 else P, used) if return_map else None
    det = Detection(detected=bool(p_val <= p_fa), statistic=stat, threshold=eta,
                    p_value=p_val, p_fa=float(p_fa), n_cells=int(M), tf_map=tf,
                    direct_phase_span_rad=math.nan if real else direct_phase_span_rad(x, n_w))
    if not det.detected or not estimate:
        return det

    # stage 2: ridge, searched around the detection map's strongest cell (the test's cell)
    Pu = P[:, used]
    t_centre = float(tc[int(np.unravel_index(np.argmax(Pu), Pu.shape)[0])])
    if chirp_rate_range_hzps is None:
        mu_range = (speed_range_mps[0] ** 2 / (wavelength_m * distance_range_m[1]),
                    speed_range_mps[1] ** 2 / (wavelength_m * distance_range_m[0]))
    else:
        mu_range = tuple(float(v) for v in chirp_rate_range_hzps)
    # chirp rates the record can show: at least 2 bins of a 0.6 s window within 3 s,
    # below 0.45 fs within 0.3 s
    mu_lo = max(mu_range[0], 2.0 / 0.6 / min(3.0, (t[-1] - t[0]) / 3))
    mu_hi = min(mu_range[1], 0.45 / dt / 0.3)
    if not mu_lo < mu_hi:
        raise ValueError(f"chirp-rate range {mu_range} Hz/s is outside what this record "
                         f"can resolve ({mu_lo:.3g} .. {mu_hi:.3g})")
    t0_r, mu_r, T_w, z_r, n_r = _ridge(x, t, dt, real, (mu_lo, mu_hi), t_centre, 1.5)
    det.coarse_time_s, det.coarse_chirp_rate_hzps, det.ridge_z = t0_r, mu_r, z_r

    # stage 3: matched-filter bank, from the hypotheses the ridge allows: around a clear
    # ridge; around a faint one and, as well, over the whole chirp-rate range (signatures
    # whose energy is mostly in the shadow's dip); over the whole range alone without one.
    # The faint and whole-range banks try every half-length of XI_PAIRS (steps of 1.28):
    # where the dip carries the energy it fixes l / v = xi / alpha, and a coarser grid
    # (XI_GRID[::2], steps of 2.66, used before) matched it best at the alpha where one of
    # its few xi gave the dip's width: the 40 x 5 m plate at 7 km was taken at alpha x 3.1
    # to 3.6 (xi 2.5) or x 1.3 to 1.4 (xi 0.94) in 12 of its 18 outliers at 45 dB-Hz (L1),
    # each 5 to 25 noise variances less likely than the fit from the truth.
    hyps = []
    if z_r >= ridge_weak_z and (n_r >= RIDGE_MIN_CELLS
                                or (n_r == RIDGE_MIN_CELLS - 1 and z_r >= RIDGE_SHORT_Z)):
        alpha_r = math.sqrt(2.0 * mu_r)
        # the ridge may follow one edge's chirp, l / v (below 0.2 s) off the centre
        search = min(2 * T_w + XI_GRID[-1] / alpha_r, 2 * T_w + 0.2)
        # a ridge within EDGE_S of the record's ends is cut on one side: its chirp rate
        # is then no better than a faint ridge's (the A320 at 7 km 0.3 s from the start:
        # mu +11 % at z 13); both hypotheses are tried
        at_edge = min(t0_r - t[0], t[-1] - t0_r) < EDGE_S
        if z_r >= ridge_min_z:  # the ridge's chirp rate is within a few per cent
            hyps.append((alpha_r * ALPHA_GRID, XI_GRID[::2], search, t0_r, (), None))
        if z_r < ridge_min_z or at_edge:  # a faint ridge: its chirp rate to some 30 %
            hyps.append((alpha_r * np.array([0.9, 1.0, 1.1]), XI_PAIRS, search, t0_r,
                         ((0.2, 0.015, 1.0, (0.9, 1.0, 1.1)), (0.04, None, 1.0, (1.0,))),
                         None))
    # |y| near the record's ends: the one arm of the ridge's V that the record holds fits a
    # mirrored V of several times the chirp rate a second from the crossing (|f| has no sign);
    # the whole-range bank, about the test's strongest cell, is tried as well
    edge_real = real and min(t_centre - t[0], t[-1] - t_centre) < EDGE_S_REAL
    if z_r < ridge_min_z or n_r < RIDGE_MIN_CELLS or edge_real:
        # alpha steps of exp(0.4): the first scan of `_refine` covers exp(+-0.45)
        alphas = np.geomspace(math.sqrt(2 * mu_lo), math.sqrt(2 * mu_hi),
                              max(int(math.ceil(math.log(mu_hi / mu_lo) / 0.8)) + 1, 2))
        hyps.append((alphas, XI_PAIRS, 2.0 * n_w * dt, t_centre,
                     ((0.45, 0.03, 1.0, (0.9, 1.0, 1.1)), (0.04, None, 1.0, (1.0,))),
                     PAIR_SCAN_WHOLE))

    # stage 4: refinement of each hypothesis; the highest likelihood on a common window
    cands = []
    t0_m, alpha_m = t_centre, math.sqrt(2.0 * mu_r)
    for alphas, xis_mf, search, centre, coarse_scan, pair_scan in hyps:
        half_mf = min(fit_half_window_s, 1.0, 0.9 * 0.5 / dt / (0.5 * alphas[-1] ** 2))
        sets = [(a, xi) for a in alphas for xi in xis_mf if xi / a <= search + half_mf]
        # a wide bank (alpha steps of 10 % or more) on block means (`_alpha_scan`'s rule)
        rel = math.log(alphas[1] / alphas[0]) if alphas.size > 1 else 0.0
        Dm = (_bank_decimation(alphas[-1], half_mf, 1.25 * XI_GRID[-1] / alphas[-1], rel, dt)
              if rel >= 0.09 else 1)
        xm_, tm_ = _block_mean(x, t, Dm) if Dm > 1 else (x, t)
        if pair_scan is PAIR_SCAN_WHOLE and WHOLE_SECOND_START:
            # the whole-range bank alpha by alpha: its best, and a second start where the
            # bank is flat (`WHOLE_SECOND_START`)
            per = []
            for a in alphas:
                sa = [st for st in sets if st[0] == a]
                if sa:
                    per.append(_matched_filter(xm_, tm_, Dm * dt, real, centre, sa, search,
                                               half_mf))
            per.sort(key=lambda r: -r[3])
            starts = per[:1]
            far = [r for r in per[1:] if abs(math.log(r[1] / per[0][1])) > pair_scan[0]]
            if far and far[0][3] >= WHOLE_SECOND_START * per[0][3]:
                starts.append(far[0])
        else:
            starts = [_matched_filter(xm_, tm_, Dm * dt, real, centre, sets, search,
                                      half_mf)]
        for t0_m, alpha_m, xi_m, _ in starts:
            try:
                res = _refine(t, x, dt, real, t0_m, alpha_m, xi_m, fit_half_window_s,
                              int(direct_degree), max_terms, model_select_chi2, coarse_scan,
                              0.03, slope=bool(chirp_slope), pair_scan=pair_scan)
            except (np.linalg.LinAlgError, ValueError, FloatingPointError):
                continue
            cands.append((res, t0_m, alpha_m))
    best = None
    if len(cands) == 1:
        best = (0.0,) + cands[0]
    elif cands:
        rss, n_common = _common_window_rss(t, x, real, cands, fit_half_window_s,
                                           int(direct_degree))
        # the same model selection as within a hypothesis (`_refine`): a two-term
        # signature must lower the chi-square by more than model_select_chi2 (in variances
        # of one real residual component) to win over a one-term one
        unit = float(np.min(rss)) / max(n_common * (1 if real else 2), 1)
        Ks = np.array([c[0][0][1].K for c in cands])
        scores = rss + (Ks - 1) * float(model_select_chi2) * unit
        k = int(np.argmin(scores))
        best = (scores[k],) + cands[k]
    try:
        if best is None:
            raise ValueError("no hypothesis could be fitted")
        _, ((_, fit, th, conv), tw, yw), t0_m, alpha_m = best  # fit: the tabulated F's
        exact = _Fit(tw, fit.t_ref, fit.scale, fit.K, fit.deg, real, slope=fit.slope)
        m, J, S, Pd = exact.eval(th)
        r = yw - m
        cost = float(np.vdot(r, r).real)
        at_limit = bool(fit.slope and math.isfinite(fit.g_max)
                        and abs(th[-1]) >= fit.beta_bound(th) * (1.0 - 1e-9))
        n_free = fit.n_par - int(at_limit)
        dof = tw.size - (n_free if real else n_free / 2)
        s2 = cost / max(dof, 1.0)  # sigma_A^2 (real) or sigma^2 (complex)
        A, _ = _normal(J, np.zeros(tw.size), real)
        if at_limit:  # beta tied to alpha on the limit: the information of that model
            T = np.eye(fit.n_par)[:, :-1]
            T[-1, 1] = math.copysign(0.5 * fit.g_max, th[-1]) if th[-1] != 0 else 0.0
            A = T.T @ A @ T
        sc = np.sqrt(np.where(np.diag(A) > 0, np.diag(A), 1.0))
        inv = np.linalg.pinv(A / np.outer(sc, sc)) / np.outer(sc, sc)
        var_t0 = (s2 if real else s2 / 2.0) * inv[0, 0]
        dt0, alpha, xi, c, _ = fit.split(th)
        t0 = fit.t_ref + dt0
        ok = bool(np.isfinite(t0) and np.isfinite(var_t0) and alpha > 0
                  and abs(t0 - t0_m) < 1.0)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        ok = False
    if not ok:
        det.time_s = float(t0_m)
        det.alpha_per_s = float(alpha_m)
        det.chirp_rate_hzps = 0.5 * alpha_m ** 2
        det.v2_over_d_mps2 = det.chirp_rate_hzps * wavelength_m
        det.converged = False
        return det
    sig2_c = 2.0 * s2 if real else s2  # complex-equivalent noise variance
    # the record's noise level from the detection map's median non-DC cell (chi-square check)
    med = np.median(P[:, 1:][:, used[1:]]) / math.log(2.0) / n_w
    noise_rec = 2.0 * med if real else med
    S_fit = Pd * S
    c = np.where(xi < 0, -c, c)  # G is odd in xi
    xi = np.abs(xi)
    order = np.argsort(-xi)
    det.time_s = float(t0)
    var_t0 = max(var_t0, 0.0)
    det.sigma_fisher_s = float(math.sqrt(var_t0))
    var_side = 0.0
    if fit.slope and SIDE_MINIMA:
        # the likelihood's side minima along beta, in the sigma (`_side_minima`)
        t_k, w_k = _side_minima(fit, yw, th, sig2_c, det.sigma_fisher_s, dt)
        var_side = float(np.sum(w_k * (t_k - t0) ** 2))
        det.side_minima_weight = float(1.0 - w_k[0])
        det.minima_time_s, det.minima_weight = t_k, w_k
    det.sigma_s = float(math.sqrt(var_t0 + var_side))
    det.alpha_per_s = float(alpha)
    det.chirp_rate_hzps = float(0.5 * alpha ** 2)
    det.v2_over_d_mps2 = det.chirp_rate_hzps * wavelength_m
    noise_c, direct_p = sig2_c, float(np.mean(np.abs(Pd) ** 2))
    if real:
        noise_c, direct_p = _rice_corrected(sig2_c, m, Pd.real)
    with np.errstate(divide="ignore"):
        det.snr_db = (float(10 * np.log10(np.sum(np.abs(S_fit) ** 2) / noise_c))
                      if noise_c > 0 else math.inf)
        det.cn0_dbhz = (float(10 * np.log10(direct_p / (noise_c * t_int_s)))
                        if noise_c > 0 else math.inf)
    det.noise_var = float(noise_c) * scale ** 2  # (in the input's own units)
    det.fit_window_s = (float(tw[0]), float(tw[-1]))
    det.n_terms = int(fit.K)
    det.half_lengths_s = xi[order] / alpha
    det.gains = c[order]
    det.converged = bool(conv)
    det.chi2_dof = float(sig2_c / noise_rec) if noise_rec > 0 else math.nan
    det.beta_per_s2 = float(fit.beta(th))
    det.accel_at_limit = at_limit
    det.accel_over_v_per_s = float(2.0 * det.beta_per_s2 / alpha)
    det.ambiguity_index = float(det.sigma_fisher_s * det.chirp_rate_hzps * (tw[-1] - tw[0]))
    return det
