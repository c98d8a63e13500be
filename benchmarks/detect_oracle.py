"""The detector against the likelihood itself, run by hand (not a test).

Where the detector misses the Cramer-Rao bound, is it the search (the detector's minimum is
less likely than one it did not find) or the likelihood (its minimum is at least as likely
as the one next to the truth, so a maximum-likelihood estimator errs there too)? Per trial:

* the detector (`fsrsim.detection.detect`, defaults);
* the fit from the truth: the model of the silhouette (K = 2 for the A320-like planform,
  K = 1 for the plate) fitted by Levenberg-Marquardt on t0 +- 2 s, started at the true
  t0, chirp rate, half-lengths and acceleration, the acceleration free
  (`fsrsim.detection._fit_at`). Not an estimator: it is started in the right basin;
* the detector's solution re-fitted on that same window, so that the two costs compare;
* the oracle: the more likely of the two. A global maximum-likelihood estimator picks a
  minimum at least as likely as the oracle's; where the detector's minimum is the more
  likely one, it does not pick the truth's either. So the oracle's error is the ML
  estimator's as far as these two minima tell (exact when no third minimum is more likely).

Errors are in units of the bound on t0 +- 2 s (or --fit-w, the detector's window too) with the acceleration a nuisance (as in
docs/detection.md). A percentile bootstrap over the trials (2000 resamples) gives the 90 %
interval of each RMSE / CRLB. "outliers": errors beyond 3 CRLB; "dcost": the detector's
cost minus the truth's, in noise variances (negative: the detector's is more likely).

The trials are those of the slow test (`tests/test_detection.py`, `_monte_carlo`): the same
seed (by default int(10 C/N0 + d) as there) gives the same records in the same order.

    python benchmarks/detect_oracle.py --signal gps-l1ca --target A320 --d-km 2 --cn0 35
    python benchmarks/detect_oracle.py --signal bds-b3i --target plate --d-km 7 --cn0 50 -v
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fsrsim import detection as D  # noqa: E402
from fsrsim import signals  # noqa: E402

T_INT = 1e-3
FIT_W = 2.0
TARGETS = {"A320": (D.A320_RECTS, (18.8, 2.5)),  # rectangles, along-track half-lengths (m)
           "plate": (D.PLATE_40X5_RECTS, (20.0,))}


def record(rng, rects, lam, d, cn0, t0, v, acc):
    """The slow test's record (`tests/test_detection.py`, `simulate` without bits): the
    same draws in the same order."""
    t = np.arange(10000) * T_INT
    u = 1 + D.planform_field(t, t0, rects, lam, d, v, 0.0, acc)
    s2 = 1.0 / (10 ** (cn0 / 10) * T_INT)
    w = np.sqrt(s2 / 2) * (rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    return t, u + w


def bound(rects, lam, d, cn0, v, acc, fit_w=FIT_W, amplitude_only=False):
    """The bound on t0 +- fit_w with the along-track acceleration a nuisance."""
    tw = np.arange(-8.0, 8.0, T_INT)

    def model(tt, t0, a=acc):
        return D.planform_field(tt, t0, rects, lam, d, v, 0.0, a)
    return D.crossing_time_crlb(model, tw, cn0, T_INT, amplitude_only=amplitude_only,
                                window_s=fit_w, nuisance=(acc,),
                                nuisance_steps=(1e-3,))


def rmse_interval(e, rng, n_boot=2000):
    """RMSE and its 90 % percentile-bootstrap interval."""
    e = np.asarray(e, float)
    if e.size == 0:
        return math.nan, math.nan, math.nan
    idx = rng.integers(0, e.size, (n_boot, e.size))
    boot = np.sqrt(np.mean(e[idx] ** 2, axis=1))
    return float(np.sqrt(np.mean(e ** 2))), *np.percentile(boot, [5, 95])


def evaluate(signal="gps-l1ca", target="A320", d_km=2.0, cn0=35.0, trials=100, seed=None,
             v=200.0, accel=0.0, fit_w=FIT_W, amplitude_only=False, verbose=False,
             max_accel=None, min_speed=None, accel_range=0.0):
    """One point: dict of per-detected-trial arrays, in units of the bound (det, truth,
    oracle, sigma), the cost differences (dcost, noise variances), pd, the bound crlb_s,
    seed and the CPU time a trial (ms).

    max_accel, min_speed: the detector's stated prior (`detect`'s max_accel_mps2 and the
    lower end of speed_range_mps); the fit from the truth then keeps the same limit.
    accel_range > 0: each trial's acceleration drawn from U(accel +- accel_range) (after its
    t0; the default draws are the slow test's), its error in units of its own bound."""
    d = d_km * 1e3
    seed = int(cn0 * 10 + d) if seed is None else seed
    rects, half_m = TARGETS[target]
    lam = signals.get(signal).wavelength_m
    alpha = math.sqrt(2.0 / (lam * d)) * v
    xis = np.array(half_m) * alpha / v
    beta = alpha * accel / (2.0 * v)
    W, amp = fit_w, amplitude_only
    crlb = bound(rects, lam, d, cn0, v, accel, W, amp)
    s2 = 1.0 / (10 ** (cn0 / 10) * T_INT)
    prior = {}
    if min_speed is not None:
        prior["speed_range_mps"] = (float(min_speed), D.SPEED_RANGE_MPS[1])
    if max_accel is not None:
        prior["max_accel_mps2"] = float(max_accel)
    g_max = D.accel_over_v_limit(prior.get("max_accel_mps2"),
                                 prior.get("speed_range_mps", D.SPEED_RANGE_MPS))
    rng = np.random.default_rng(seed)
    e_det, e_tru, e_orc, dcost, sig = [], [], [], [], []
    n_det = 0
    c0 = time.process_time()
    for k in range(trials):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        acc_k, crlb_k, beta_k = accel, crlb, beta
        if accel_range > 0:
            acc_k = accel + rng.uniform(-accel_range, accel_range)
            crlb_k = bound(rects, lam, d, cn0, v, acc_k, W, amp)
            beta_k = alpha * acc_k / (2.0 * v)
        t, y = record(rng, rects, lam, d, cn0, t0, v, acc_k)
        if amp:
            y = np.abs(y)
        det = D.detect(t, y, lam, T_INT, fit_half_window_s=W, amplitude_only=amp, **prior)
        if not det.detected:
            continue
        n_det += 1
        win = (t0 - W, t0 + W)
        tok = D._ACCEL_RATIO.set(g_max)  # the fits keep the detector's limit
        try:
            rt = D._fit_at(t, y, amp, t0, alpha, xis, W, 2, beta=beta_k, window=win,
                           max_iter=40, t0_tol=0.01)
            rd = D._fit_at(t, y, amp, det.time_s, det.alpha_per_s,
                           det.half_lengths_s * det.alpha_per_s, W, 2,
                           beta=det.beta_per_s2, window=win, max_iter=40, t0_tol=0.01)
        finally:
            D._ACCEL_RATIO.reset(tok)
        et = (rt[1].t_ref + rt[2][0] - t0) / crlb_k
        ed = (det.time_s - t0) / crlb_k
        dc = (rd[0] - rt[0]) / (s2 / 2 if amp else s2)  # one real component's variance
        e_det.append(ed)
        sig.append(det.sigma_s / crlb_k)
        e_tru.append(et)
        e_orc.append(ed if dc < 0 else et)
        dcost.append(dc)
        if verbose and abs(ed) > 3:
            mu_rel = det.alpha_per_s ** 2 / alpha ** 2 - 1
            print(f"trial {k:3d}: detector {ed:+7.2f} CRLB, from the truth {et:+7.2f}, "
                  f"dcost {dc:+7.1f}; detector mu {mu_rel:+.3f} rel, acc/v "
                  f"{det.accel_over_v_per_s:+.3f} /s, K {det.n_terms}, l/v "
                  f"{np.round(det.half_lengths_s, 4).tolist()} s, ridge z {det.ridge_z:.1f}")
    ms = 1e3 * (time.process_time() - c0) / max(trials, 1)
    out = {k: np.array(v_) for k, v_ in (("det", e_det), ("truth", e_tru), ("oracle", e_orc),
                                         ("dcost", dcost), ("sigma", sig))}
    out.update(pd=n_det / max(trials, 1), crlb_s=crlb, seed=seed, ms=ms)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--signal", default="gps-l1ca", choices=("gps-l1ca", "bds-b3i"))
    ap.add_argument("--target", default="A320", choices=sorted(TARGETS))
    ap.add_argument("--d-km", type=float, default=2.0)
    ap.add_argument("--cn0", type=float, default=35.0, help="dB-Hz")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=None,
                    help="default int(10 cn0 + d_m), the slow test's")
    ap.add_argument("--v", type=float, default=200.0, help="speed across the baseline, m/s")
    ap.add_argument("--accel", type=float, default=0.0, help="along-track, m/s^2")
    ap.add_argument("--fit-w", type=float, default=FIT_W,
                    help="the detector's fit half-window (s), and the bound's (default 2)")
    ap.add_argument("--amplitude-only", action="store_true",
                    help="|y| for the detector and the fits, against the bound of |y| (the "
                         "slow test's seed is then int(10 cn0 + d_m) + 1)")
    ap.add_argument("--max-accel", type=float, default=None,
                    help="the detector's stated limit on |acc| (m/s^2; default none)")
    ap.add_argument("--min-speed", type=float, default=None,
                    help="the detector's stated lower speed (m/s; default 30)")
    ap.add_argument("--accel-range", type=float, default=0.0,
                    help="draw each trial's acceleration from U(accel +- this) (m/s^2)")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every outlier")
    a = ap.parse_args(argv)
    r = evaluate(a.signal, a.target, a.d_km, a.cn0, a.trials, a.seed, a.v, a.accel, a.fit_w,
                 a.amplitude_only, a.verbose, a.max_accel, a.min_speed, a.accel_range)
    e_det, dcost, sig = r["det"], r["dcost"], r["sigma"]
    out = np.abs(e_det) > 3
    br = np.random.default_rng(1)
    print(f"{a.signal} {a.target} {a.d_km:g} km {a.cn0:g} dB-Hz, v {a.v:g} m/s, acc "
          f"{a.accel:g}" + (f" +- {a.accel_range:g}" if a.accel_range > 0 else "")
          + " m/s^2" + (f", stated |acc| <= {a.max_accel:g} m/s^2" if a.max_accel is not None
                        else "")
          + (f", speed >= {a.min_speed:g} m/s" if a.min_speed is not None else "")
          + f", seed {r['seed']}: {a.trials} trials, pd {r['pd']:.2f}, "
          f"CRLB on t0 +- {a.fit_w:g} s {r['crlb_s'] * 1e3:.3f} ms ({r['ms']:.0f} ms of CPU "
          f"a trial)")
    for name, e in (("detector", e_det), ("from the truth", r["truth"]),
                    ("oracle", r["oracle"])):
        rm, lo, hi = rmse_interval(e, br)
        print(f"  {name:15s} RMSE/CRLB {rm:.2f} (90 % {lo:.2f} .. {hi:.2f}), bias/CRLB "
              f"{np.mean(e) if e.size else math.nan:+.2f}")
    if sig.size:
        print(f"  the detector's sigma_s: RMS {np.sqrt(np.mean(sig ** 2)):.2f} CRLB; RMSE / RMS "
              f"sigma_s {np.sqrt(np.mean(e_det ** 2) / np.mean(sig ** 2)):.2f}; |error| within "
              f"2 sigma_s in {np.mean(np.abs(e_det) <= 2 * sig):.2f} (Gaussian 0.95)")
    print(f"  outliers beyond 3 CRLB: {int(out.sum())}, the detector's more likely in "
          f"{int(np.sum(dcost[out] < 0))}; dcost {np.round(np.sort(dcost[out]), 1).tolist()}")


if __name__ == "__main__":
    main()
