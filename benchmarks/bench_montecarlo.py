"""Monte Carlo throughput: vectorised trials against a straightforward per-trial loop.

Run by hand (not a test): ``python benchmarks/bench_montecarlo.py [--full]``.
Both sides run the paper's estimator (eqs. 1-10) on Table 3 with Table 3's errors, in this
process, one after the other, so the ratio is measured in one run on one machine.

The loop is what one would write first: per trial, draw the errors, fit the plane, build
C and F, call numpy.linalg.lstsq, map back to 3-D. The vectorised side is
fsrsim.montecarlo.run_chunk over chunks of 4096 trials on one core (the paper's method
through the compiled kernel of fsrsim.kernels), and the command's own path with two worker
processes (what `fsr montecarlo --workers 2` does, the bound and the summaries included).
--full also times the loop at 10^6 trials (minutes); otherwise the loop is timed at 2000
and 20000 trials, and its rate does not depend on the count.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fsrsim import montecarlo as mc  # noqa: E402
from pipeline.config import load  # noqa: E402


def loop_paper(net, tr, err, n, seed):
    """The straightforward per-trial implementation of the paper's estimator."""
    rng = np.random.default_rng(seed)
    tc = tr.crossing_time_s
    pairs = [(i, k) for i in range(tc.shape[0]) for k in range(tc.shape[1])]
    out = np.empty((n, 9))
    for j in range(n):
        t = tc + err.crossing_time_s * rng.standard_normal(tc.shape)
        rx = net.rx_pos_m + err.receiver_pos_m * rng.standard_normal(net.rx_pos_m.shape)
        tx = net.tx_pos_m + err.transmitter_pos_m * rng.standard_normal(net.tx_pos_m.shape)
        o = rx[0]
        D = rx[1:] - o
        ex = np.linalg.svd(D)[2][0]
        ex = ex if ex @ D.sum(0) > 0 else -ex
        u = tx - o
        u = u / np.linalg.norm(u, axis=1)[:, None]
        w = u - np.outer(u @ ex, ex)
        ey = np.linalg.svd(w)[2][0]
        ey = ey if ey @ w.sum(0) > 0 else -ey

        def xy(q):
            d = q - o
            x = d @ ex
            r = d - x * ex
            return x, np.sign(r @ ey) * np.linalg.norm(r)

        t0 = min(t[i, k] for i, k in pairs)
        C, F = [], []
        for i, k in pairs:
            xt, yt = xy(tx[i])
            xr, yr = xy(rx[k])
            tau = t[i, k] - t0
            dy, dx = yt - yr, xr - xt
            C.append([dy, dx, dy * tau, dx * tau, 0.5 * dy * tau**2, 0.5 * dx * tau**2])
            F.append(xr * yt - xt * yr)
        X = np.linalg.lstsq(np.array(C), np.array(F), rcond=None)[0]
        out[j, 0:3] = o + X[0] * ex + X[1] * ey
        out[j, 3:6] = X[2] * ex + X[3] * ey
        out[j, 6:9] = X[4] * ex + X[5] * ey
    return out


def vectorised(net, tr, err, n, seed, methods=("paper",)):
    outs = []
    for c, m in enumerate(mc.chunk_sizes(n)):
        outs.append(mc.run_chunk(net, tr, err, list(methods), "ca", seed, c, m)[methods[0]][0])
    return np.concatenate(outs)


def timed(fn, *a):
    """Result and wall time; short runs are repeated and the median time is kept."""
    t0 = time.perf_counter()
    r = fn(*a)
    dt = time.perf_counter() - t0
    if dt < 1.0:
        reps = [dt]
        for _ in range(max(2, min(9, int(1.0 / max(dt, 1e-3))))):
            t0 = time.perf_counter()
            fn(*a)
            reps.append(time.perf_counter() - t0)
        dt = float(np.median(reps))
    return r, dt


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="also the loop at 10^6 trials")
    args = ap.parse_args()
    sc = load(ROOT / "data" / "scenarios" / "paper_table3.toml")
    net, tgt, err = sc.network(), sc.target(), sc.error_model()
    tr = mc.truth(net, tgt, sc.duration_s)
    vectorised(net, tr, err, 100, 0)  # warm up
    rows = []
    for n in (2000, 10**6):
        r, dt = timed(vectorised, net, tr, err, n, 1)
        rows.append(("vectorised paper", n, n / dt, r))
    # the command's own path (pipeline.montecarlo.run): chunks over a pool of 2 processes
    import tomllib

    from pipeline import montecarlo as mcstage

    raw = tomllib.loads(sc.text)
    for n in (2000, 10**6):
        _, dt = timed(mcstage.run, sc, raw, n, 1, None, "paper", "ca", 2, False)
        rows.append(("fsr montecarlo, 2 workers", n, n / dt, None))
    loops = (2000, 20000, 10**6) if args.full else (2000, 20000)
    for n in loops:
        r, dt = timed(loop_paper, net, tr, err, n, 1)
        rows.append(("per-trial loop paper", n, n / dt, r))
    for m in ("gls", "mlplane", "line3d"):
        _, dt = timed(vectorised, net, tr, err, 20000, 1, (m,))
        rows.append((f"vectorised {m}", 20000, 20000 / dt, None))
    loop_rate = np.median([r[2] for r in rows if r[0].startswith("per-trial")])
    print(f"{'implementation':<27} {'trials':>9} {'trials/s':>12} {'x loop':>8}")
    for name, n, rate, _ in rows:
        print(f"{name:<27} {n:>9} {rate:>12.0f} {rate / loop_rate:>8.1f}")
    # same statistics from both implementations (different random streams)
    v = [r for r in rows if r[0] == "vectorised paper" and r[1] == 10**6][0][3]
    lp = [r for r in rows if r[0].startswith("per-trial") and r[1] == 20000][0][3]
    rv = np.sqrt(np.mean((v - tr.theta) ** 2, axis=0))[:3]
    rl = np.sqrt(np.mean((lp - tr.theta) ** 2, axis=0))[:3]
    print(f"RMSE x0 y0 z0: vectorised (10^6) {np.round(rv, 2)}, loop (20000) {np.round(rl, 2)}")


if __name__ == "__main__":
    main()
