"""The maximum-likelihood estimator of the bound's own model, run by hand (not a test).

The criterion's bound (`crossing_time_crlb` on t0 +- 2 s, the along-track acceleration a
nuisance) is the Fisher information of a model in which everything but the crossing time
t0 and the acceleration is known: the planform, the speed, the Fresnel distance, the
scattered path's gain and the direct path (u = 1 + S(t; t0, acc), `planform_field`). This
tool is the maximum-likelihood estimator of that very model, with a wide search, on the
slow test's records (`benchmarks/detect_oracle.py`, `record`: the same seed gives the same
trials). No estimator that knows less (the detector knows neither the planform nor the
speed) is expected to do better than this one in the threshold region: where its RMSE is
above 1.5 x the CRLB, the criterion is out of reach of maximum likelihood itself.

The search, per trial, on t0 +- 2 s about the true t0 (the bound's window):
* a Gauss-Newton fit of (t0, acc) from the truth (the local solution);
* a walk along acc from there, +-N u each way in steps of u / 2 (u = 2 v / (alpha^2 W^3),
  the spacing of the likelihood's minima along acc; alpha = v sqrt(2 / (lambda d))), t0
  fitted at each step from the last (the likelihood's valley of t0 against acc);
* a scan of t0 over +-15 CRLB in steps of CRLB / 2 at the local acc (side lobes in t0);
* a Gauss-Newton polish of the most likely point met.
"edge" counts the trials whose most likely point lies at the walk's last step: there the
likelihood still rises along the valley (at the L1 plate, 45 dB-Hz, 2 of 200 trials at
both +-25 and +-40 u), so their ML point is further out; a lower estimate of the RMSE sets
their errors to 0.

    python benchmarks/exact_model_ml.py --signal gps-l1ca --target plate --d-km 7 --cn0 45
"""

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fsrsim import signals  # noqa: E402
from fsrsim.scatter import fresnel_F  # noqa: E402
import detect_oracle as O  # noqa: E402

T_INT = 1e-3


def field(t, t0, rects, lam, d, v, acc):
    """S = `planform_field` (miss 0) and its derivatives along t0 and acc (closed form:
    dF/dx = exp(-j pi x^2 / 2) for F = C - j S)."""
    tau = t - t0
    xc = v * tau + 0.5 * acc * tau * tau
    a = math.sqrt(2.0 / (lam * d))
    S = np.zeros(t.size, complex)
    dx = np.zeros(t.size, complex)
    for x1, x2, y1, y2, sg in rects:
        u1, u2 = a * (x1 + xc), a * (x2 + xc)
        Fy = complex(fresnel_F(a * y2) - fresnel_F(a * y1))
        S += -0.5j * sg * (fresnel_F(u2) - fresnel_F(u1)) * Fy
        dx += -0.5j * sg * a * (np.exp(-0.5j * math.pi * u2 * u2)
                                - np.exp(-0.5j * math.pi * u1 * u1)) * Fy
    return S, -dx * (v + acc * tau), dx * 0.5 * tau * tau


def _cost(y, S):
    r = y - 1.0 - S
    return float(np.vdot(r, r).real)


def fit_t0(t, y, model, t0, acc, it=6):
    """Gauss-Newton on t0 at a held acc. Returns (t0, cost)."""
    for _ in range(it):
        S, d0, _ = model(t, t0, acc)
        step = np.vdot(d0, y - 1.0 - S).real / np.vdot(d0, d0).real
        t0 += step
        if abs(step) < 1e-8:
            break
    return t0, _cost(y, model(t, t0, acc)[0])


def fit_both(t, y, model, t0, acc, it=12):
    """Gauss-Newton on (t0, acc). Returns (t0, acc, cost)."""
    for _ in range(it):
        S, d0, da = model(t, t0, acc)
        G = np.stack([d0, da], 1)
        st = np.linalg.solve((G.conj().T @ G).real, (G.conj().T @ (y - 1.0 - S)).real)
        t0, acc = t0 + st[0], acc + st[1]
        if abs(st[0]) < 1e-9:
            break
    return t0, acc, _cost(y, model(t, t0, acc)[0])


def evaluate(signal="gps-l1ca", target="A320", d_km=2.0, cn0=35.0, trials=100, seed=None,
             v=200.0, accel=0.0, n_walk=25, W=2.0):
    """Per-trial errors (units of the bound) of the exact-model ML and of the local fit from
    the truth, the cost of the ML point below the local one (complex noise variances), which
    trials ended at the walk's edge (their likelihood still rising there: the ML point lies
    further along the valley, where t0 is further off), the bound and the CPU time a
    trial."""
    d = d_km * 1e3
    seed = int(cn0 * 10 + d) if seed is None else seed
    rects, _ = O.TARGETS[target]
    lam = signals.get(signal).wavelength_m
    crlb = O.bound(rects, lam, d, cn0, v, accel, W)
    s2 = 1.0 / (10 ** (cn0 / 10) * T_INT)
    alpha = math.sqrt(2.0 / (lam * d)) * v
    u = 2.0 * v / (alpha ** 2 * W ** 3)

    def model(tt, t0, acc):
        return field(tt, t0, rects, lam, d, v, acc)

    rng = np.random.default_rng(seed)
    e_ml, e_loc, gain, edge = [], [], [], []
    c0 = time.process_time()
    for _ in range(trials):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y = O.record(rng, rects, lam, d, cn0, t0, v, accel)
        sel = np.abs(t - t0) <= W
        tw, yw = t[sel], y[sel]
        tl, al, cl = fit_both(tw, yw, model, t0, accel)
        best = (cl, tl, al, 0)
        for sgn in (-1.0, 1.0):
            tk = tl
            for j in range(1, 2 * n_walk + 1):
                tk, ck = fit_t0(tw, yw, model, tk, al + sgn * 0.5 * j * u)
                if ck < best[0]:
                    best = (ck, tk, al + sgn * 0.5 * j * u, j)
        for off in np.arange(-15.0, 15.01, 0.5) * crlb:
            tk, ck = fit_t0(tw, yw, model, tl + off, al, it=4)
            if ck < best[0]:
                best = (ck, tk, al, 0)
        edge.append(best[3] == 2 * n_walk)
        tb, ab, cb = fit_both(tw, yw, model, best[1], best[2])
        if not cb <= best[0]:
            tb, cb = best[1], best[0]
        e_ml.append((tb - t0) / crlb)
        e_loc.append((tl - t0) / crlb)
        gain.append((cl - cb) / s2)
    return dict(ml=np.array(e_ml), local=np.array(e_loc), gain=np.array(gain),
                edge=np.array(edge, bool),
                crlb_s=crlb, seed=seed, ms=1e3 * (time.process_time() - c0) / max(trials, 1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--signal", default="gps-l1ca", choices=("gps-l1ca", "bds-b3i"))
    ap.add_argument("--target", default="A320", choices=sorted(O.TARGETS))
    ap.add_argument("--d-km", type=float, default=2.0)
    ap.add_argument("--cn0", type=float, default=35.0, help="dB-Hz")
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--seed", type=int, default=None,
                    help="default int(10 cn0 + d_m), the slow test's")
    ap.add_argument("--v", type=float, default=200.0, help="speed across the baseline, m/s")
    ap.add_argument("--accel", type=float, default=0.0, help="along-track, m/s^2")
    ap.add_argument("--n-walk", type=int, default=25, help="the walk's half-range in u")
    a = ap.parse_args(argv)
    r = evaluate(a.signal, a.target, a.d_km, a.cn0, a.trials, a.seed, a.v, a.accel, a.n_walk)
    br = np.random.default_rng(1)
    print(f"{a.signal} {a.target} {a.d_km:g} km {a.cn0:g} dB-Hz, v {a.v:g} m/s, acc "
          f"{a.accel:g} m/s^2, seed {r['seed']}: {a.trials} trials, CRLB on t0 +- 2 s "
          f"{r['crlb_s'] * 1e3:.3f} ms ({r['ms']:.0f} ms of CPU a trial)")
    for name, e in (("exact-model ML", r["ml"]), ("local, from truth", r["local"])):
        rm, lo, hi = O.rmse_interval(e, br)
        print(f"  {name:18s} RMSE/CRLB {rm:.2f} (90 % {lo:.2f} .. {hi:.2f}), bias/CRLB "
              f"{np.mean(e):+.2f}, beyond 3 CRLB {int(np.sum(np.abs(e) > 3))}")
    e0 = np.where(r["edge"], 0.0, r["ml"])
    rm, lo, hi = O.rmse_interval(e0, br)
    print(f"  ML point more likely than the local one by > 1 noise variance in "
          f"{int(np.sum(r['gain'] > 1))} trials; at the walk's edge: {int(r['edge'].sum())} "
          f"(RMSE/CRLB with their errors set to 0, a lower estimate: {rm:.2f}, 90 % "
          f"{lo:.2f} .. {hi:.2f})")


if __name__ == "__main__":
    main()
