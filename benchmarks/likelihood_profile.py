"""The likelihood's shape along t0 on a noiseless record, run by hand (not a test).

For a noiseless record of the slow test's kind (`detect_oracle.record` without the noise),
the cost of the best fit with the crossing time held at t0 + h: every other parameter of
the detector's model (the chirp rate, the half-lengths, the gains, the direct path) re-fitted
by Gauss-Newton, the chirp-rate slope beta taken from a lattice of steps of 1 u over +-24 u
(u = 1 / (alpha W^3), the spacing of the likelihood's side minima along beta), the lowest
kept. In noise variances of the stated C/N0, against the bound's quadratic h^2 / 2 (h in
units of the bound on t0 +- 2 s with the acceleration a nuisance, `detect_oracle.bound`).
Where the profile grows more slowly than the quadratic, the noise's own fluctuations make
minima there nearly as likely as the truth's (docs/detection_history.md, "Session 5").

    python benchmarks/likelihood_profile.py --signal gps-l1ca --target A320 --d-km 2 --cn0 35
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import detect_oracle as O  # noqa: E402
from fsrsim import detection as D  # noqa: E402
from fsrsim import signals  # noqa: E402


def held_fit(fit, y, th, free, n_iter=12):
    """Gauss-Newton on the parameters `free` (the others held) from th; (th, cost)."""
    for _ in range(n_iter):
        _, c, A, g = fit.linearise(th, y)
        Af = A[np.ix_(free, free)]
        dg = np.diag(Af).copy()
        dg[dg <= 0] = 1.0
        th_n = th.copy()
        th_n[free] += np.linalg.solve(Af + 1e-6 * np.diag(dg), g[free])
        if fit.residual(th_n, y)[1] >= c:
            break
        th = th_n
    return th, fit.residual(th, y)[1]


def profile(signal="gps-l1ca", target="A320", d_km=2.0, cn0=35.0, v=200.0, W=2.0,
            h_max=12.0, h_step=0.25, n_u=24):
    """(h in CRLB, cost in noise variances, the lattice's beta offset in u of each h)."""
    rects, half_m = O.TARGETS[target]
    lam = signals.get(signal).wavelength_m
    d = d_km * 1e3
    alpha = math.sqrt(2.0 / (lam * d)) * v
    crlb = O.bound(rects, lam, d, cn0, v, 0.0, W)
    s2 = 1.0 / (10 ** (cn0 / 10) * O.T_INT)
    t = np.arange(10000) * O.T_INT
    t0 = 5.0
    y = 1 + D.planform_field(t, t0, rects, lam, d, v, 0.0, 0.0)
    _, fit, th, _, _, yw = D._fit_at(t, y, False, t0, alpha, np.array(half_m) * alpha / v,
                                     W, 2, beta=0.0, window=(t0 - W, t0 + W), max_iter=60,
                                     t0_tol=1e-4)
    u = 1.0 / (th[1] * W ** 3)
    free = [i for i in range(th.size) if i not in (0, th.size - 1)]
    hs = np.arange(-h_max, h_max + h_step / 2, h_step)
    ks = np.arange(-n_u, n_u + 0.5, 1.0)
    cost = np.full((hs.size, ks.size), np.inf)
    for j, k in enumerate(ks):
        for side in (hs >= 0, hs <= 0):  # continuation outwards from h = 0
            idx = np.flatnonzero(side)
            idx = idx if hs[idx[-1]] > 0 else idx[::-1]
            th_c = th.copy()
            th_c[-1] = th[-1] + k * u
            for i in idx:
                th_c = th_c.copy()
                th_c[0] = th[0] + hs[i] * crlb
                th_c, c = held_fit(fit, yw, th_c, free)
                cost[i, j] = min(cost[i, j], c / s2)
    return hs, cost.min(axis=1), ks[cost.argmin(axis=1)]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--signal", default="gps-l1ca", choices=("gps-l1ca", "bds-b3i"))
    ap.add_argument("--target", default="A320", choices=sorted(O.TARGETS))
    ap.add_argument("--d-km", type=float, default=2.0)
    ap.add_argument("--cn0", type=float, default=35.0, help="dB-Hz")
    a = ap.parse_args(argv)
    hs, c, k = profile(a.signal, a.target, a.d_km, a.cn0)
    print(f"{a.signal} {a.target} {a.d_km:g} km {a.cn0:g} dB-Hz: the noiseless profile along "
          "t0 (noise variances)")
    print("   h (CRLB)   cost   h^2/2   beta (u)")
    for h, ci, ki in zip(hs, c, k):
        if h >= 0 and abs(h - round(h)) < 1e-9:
            print(f"   {h:8.0f} {ci:6.2f} {h * h / 2:7.2f}   {ki:+.0f}")


if __name__ == "__main__":
    main()
