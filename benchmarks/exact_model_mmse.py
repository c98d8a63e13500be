"""The best any estimator can do on the bound's own model, run by hand (not a test).

`benchmarks/exact_model_ml.py` is maximum likelihood on the model behind the criterion's
bound (u = 1 + S(t; t0, acc), everything else known). Maximum likelihood is not the best
estimator in the threshold region; the posterior mean is, for the mean squared error
averaged over a prior. This tool draws the unknowns from a stated prior and computes, on
the same trials,

* the posterior mean of t0 (the MMSE estimator: no estimator has a smaller mean squared
  error averaged over this prior; the RMSE reported is that of err / CRLB per trial, and
  the bound varies by some 6 % over the prior, so for that figure it is optimal only
  approximately). Its result depends on the prior's width in acc (--accel-range-u):
  a narrower prior is knowledge the bound, which has acc free, does not have;
* the posterior's maximum (maximum likelihood over the prior's box, on the grid);
* the detector (`fsrsim.detection.detect`, defaults, blind: it knows neither the planform
  nor the speed).

The problem: a 10 s record at 1 kHz, t0 ~ U(5 - 0.25, 5 + 0.25) s, acc ~ U(-A, A) with
A = --accel-range-u (default 12) x u, u = 2 v / (alpha^2 W^3) the spacing of the
likelihood's minima along acc (W = 2 s, alpha = v sqrt(2 / (lambda d))); the observation
is the fixed window [3, 7] s, so that it does not depend on the unknowns. Errors are in
units of each trial's bound on that window with the acceleration a nuisance
(`crossing_time_crlb`), the RMSE of err / CRLB reported with its 90 % bootstrap interval.

The posterior on a grid: acc in steps of u / --acc-steps-per-u (default 8) over the prior;
at each acc, t0 at every shift of the prior in steps of dt / --upsample (default 16): the
template S(t; 0, acc) shifted by t0 is the signal at t0, so the log-likelihood
(2 Re <y - 1, S> - |S|^2) / sigma^2 over all t0 is one FFT cross-correlation on the sample
grid, band-limited (the signature's Doppler stays below the 500 Hz Nyquist on the window)
and upsampled (scipy.signal.resample, the Fourier method); |S|^2 over the window the same
way.

    python benchmarks/exact_model_mmse.py --signal gps-l1ca --target plate --d-km 7 --cn0 45
"""

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.signal import resample  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fsrsim import detection as D  # noqa: E402
from fsrsim import signals  # noqa: E402
import detect_oracle as O  # noqa: E402

T_INT = 1e-3
WIN = (3.0, 7.0)
T0_PRIOR = (4.75, 5.25)


def loglik_grid(t, y, rects, lam, d, v, accs, s2, up=16):
    """log-likelihood (up to a constant) on the grid (acc, t0): t0 over T0_PRIOR in steps
    of dt / up. Returns (t0 grid (n_t,), L (n_acc, n_t))."""
    dt = float(t[1] - t[0])
    sel = (t >= WIN[0] - 1e-9) & (t <= WIN[1] + 1e-9)
    tw, r = t[sel], y[sel] - 1.0
    n = tw.size
    # lags k: the template's origin at t0 = T0_PRIOR[0] - margin + k dt
    margin = 32
    k0 = int(math.floor((T0_PRIOR[0] - tw[0]) / dt)) - margin
    n_lag = int(math.ceil((T0_PRIOR[1] - T0_PRIOR[0]) / dt)) + 2 * margin
    rel = np.arange(-(k0 + n_lag), n - k0 + 1) * dt  # every t - t0 the lags need
    nf = 1 << int(math.ceil(math.log2(n + rel.size)))
    R = np.fft.fft(r, nf)
    box = np.fft.fft(np.ones(n), nf)
    t0s = tw[0] + (k0 + np.arange(n_lag * up) / up) * dt
    keep = (t0s >= T0_PRIOR[0]) & (t0s <= T0_PRIOR[1])
    L = np.empty((len(accs), int(keep.sum())))
    for i, acc in enumerate(accs):
        S = D.planform_field(rel, 0.0, rects, lam, d, v, 0.0, acc)
        # <r, S(. - t0)> at t0 = tw[0] + k dt is sum_m r_m conj(S_rel[m - k + off]), off the
        # index of relative time 0 in rel: a linear convolution of r with the reversed
        # conjugated template, whose lag k sits at index rel.size - 1 - off + k
        off = k0 + n_lag
        full = np.fft.ifft(R * np.fft.fft(np.conj(S[::-1]), nf))
        Ef = np.fft.ifft(box * np.fft.fft((np.abs(S) ** 2)[::-1], nf)).real
        base = rel.size - 1 - off
        c = full[base + k0: base + k0 + n_lag]
        e = Ef[base + k0: base + k0 + n_lag]
        cu = resample(c, c.size * up)  # band-limited (Fourier) upsampling
        eu = resample(e, e.size * up)
        L[i] = ((2.0 * cu.real - eu) / s2)[keep]
    return t0s[keep], L


def evaluate(signal="gps-l1ca", target="plate", d_km=7.0, cn0=45.0, trials=100, seed=1,
             v=200.0, range_u=12.0, steps_per_u=8, up=16, detector=True):
    d = d_km * 1e3
    rects, _ = O.TARGETS[target]
    lam = signals.get(signal).wavelength_m
    s2 = 1.0 / (10 ** (cn0 / 10) * T_INT)
    alpha = math.sqrt(2.0 / (lam * d)) * v
    u = 2.0 * v / (alpha ** 2 * 2.0 ** 3)
    A = range_u * u
    accs = np.linspace(-A, A, int(round(2 * range_u * steps_per_u)) + 1)
    rng = np.random.default_rng(seed)
    t = np.arange(10000) * T_INT
    out = {k: [] for k in ("mmse", "map", "det", "crlb", "acc")}
    c0 = time.process_time()
    for _ in range(trials):
        t0 = rng.uniform(*T0_PRIOR)
        acc = rng.uniform(-A, A)
        y = 1 + D.planform_field(t, t0, rects, lam, d, v, 0.0, acc)
        y = y + math.sqrt(s2 / 2) * (rng.standard_normal(t.size)
                                     + 1j * rng.standard_normal(t.size))
        model = lambda tt, tc, a=acc: D.planform_field(tt, tc, rects, lam, d, v, 0.0, a)  # noqa
        crlb = D.crossing_time_crlb(model, t, cn0, T_INT, t0_s=t0, window_s=WIN,
                                    nuisance=(acc,), nuisance_steps=(1e-3,))
        tg, L = loglik_grid(t, y, rects, lam, d, v, accs, s2, up)
        w = np.exp(L - L.max())
        out["mmse"].append((float(np.sum(w * tg[None, :]) / np.sum(w)) - t0) / crlb)
        i, j = np.unravel_index(np.argmax(L), L.shape)
        out["map"].append((tg[j] - t0) / crlb)
        out["crlb"].append(crlb)
        out["acc"].append(acc / u)
        if detector:
            det = D.detect(t, y, lam, T_INT)
            out["det"].append((det.time_s - t0) / crlb if det.detected else np.nan)
    r = {k: np.array(x, float) for k, x in out.items()}
    r.update(u=u, A=A, ms=1e3 * (time.process_time() - c0) / max(trials, 1))
    return r


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--signal", default="gps-l1ca", choices=("gps-l1ca", "bds-b3i"))
    ap.add_argument("--target", default="plate", choices=sorted(O.TARGETS))
    ap.add_argument("--d-km", type=float, default=7.0)
    ap.add_argument("--cn0", type=float, default=45.0, help="dB-Hz")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--v", type=float, default=200.0)
    ap.add_argument("--accel-range-u", type=float, default=12.0)
    ap.add_argument("--acc-steps-per-u", type=int, default=8)
    ap.add_argument("--upsample", type=int, default=16)
    ap.add_argument("--no-detector", action="store_true")
    a = ap.parse_args(argv)
    r = evaluate(a.signal, a.target, a.d_km, a.cn0, a.trials, a.seed, a.v, a.accel_range_u,
                 a.acc_steps_per_u, a.upsample, not a.no_detector)
    br = np.random.default_rng(1)
    print(f"{a.signal} {a.target} {a.d_km:g} km {a.cn0:g} dB-Hz, v {a.v:g} m/s, seed "
          f"{a.seed}: {a.trials} trials, t0 ~ U(+-0.25 s), acc ~ U(+-{r['A']:.2f} m/s^2) (+-"
          f"{a.accel_range_u:g} u, u {r['u']:.3f} m/s^2); CRLB on [3, 7] s "
          f"{np.mean(r['crlb']) * 1e3:.3f} ms mean ({r['ms']:.0f} ms of CPU a trial)")
    mid = np.abs(r["acc"]) <= 0.5 * a.accel_range_u
    for name in ("mmse", "map", "det"):
        e = r[name]
        ok = np.isfinite(e)
        if not ok.any():
            continue
        rm, lo, hi = O.rmse_interval(e[ok], br)
        rc = float(np.sqrt(np.mean(e[ok & mid] ** 2))) if (ok & mid).any() else math.nan
        print(f"  {name:5s} RMSE/CRLB {rm:.2f} (90 % {lo:.2f} .. {hi:.2f}), bias/CRLB "
              f"{np.mean(e[ok]):+.2f}, beyond 3 CRLB {int(np.sum(np.abs(e[ok]) > 3))} of "
              f"{int(ok.sum())}; the prior's central half of acc: {rc:.2f} "
              f"({int((ok & mid).sum())} trials)")


if __name__ == "__main__":
    main()
