"""The detector across its threshold band, C/N0 by C/N0, run by hand (not a test).

The slow efficiency test (`tests/test_detection.py::test_efficiency_thorough`) measures the
detector every 5 dB-Hz. This tool runs the same trials (`benchmarks/detect_oracle.py`'s
`record`: 10 s at 1 kHz, v 200 m/s, the crossing at 5 +- 0.5 s, seed int(10 C/N0 + d_m) as
the slow test's) at any C/N0, against the same bound (t0 on +- 2 s, the along-track
acceleration a nuisance), and prints per C/N0: pd, RMSE / CRLB, bias / CRLB, the median
ambiguity index, RMSE / RMS(sigma_s), and the RMSE / CRLB of the detections whose ambiguity
index is below `AMBIGUITY_THRESHOLD` (with their count). What it showed (session 17):
docs/detection.md, "Between the grid's points".

    python benchmarks/threshold_band.py --signal gps-l1ca --target A320 --d-km 2 \
        --cn0 34,35,36,37,38

``--no-box``: the detector's free search (`detect(..., accel_box_per_s=None)`), as before
session 19's hypothesis box; the same records, so the two runs pair trial by trial (the
box's effect: docs/detection.md, "Between the grid's points").
"""

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from fsrsim import detection as D  # noqa: E402
from fsrsim import signals  # noqa: E402
import detect_oracle as O  # noqa: E402


def point(signal, target, d_km, cn0, trials=100, v=200.0, W=O.FIT_W,
          box=D.ACCEL_BOX_PER_S):
    """dict of the point's figures (units of the bound), as the slow test draws its trials;
    box: the detector's accel_box_per_s (None: the free search)."""
    d = d_km * 1e3
    rects, _ = O.TARGETS[target]
    lam = signals.get(signal).wavelength_m
    crlb = O.bound(rects, lam, d, cn0, v, 0.0, W)
    rng = np.random.default_rng(int(cn0 * 10 + d))
    e, amb, sig = [], [], []
    for _ in range(trials):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y = O.record(rng, rects, lam, d, cn0, t0, v, 0.0)
        det = D.detect(t, y, lam, O.T_INT, fit_half_window_s=W, accel_box_per_s=box)
        if det.detected:
            e.append((det.time_s - t0) / crlb)
            amb.append(det.ambiguity_index)
            sig.append(det.sigma_s / crlb)
    e, amb, sig = np.array(e), np.array(amb), np.array(sig)
    low = amb < D.AMBIGUITY_THRESHOLD
    rms = (lambda x: float(np.sqrt(np.mean(x ** 2))) if x.size else float("nan"))
    return dict(pd=e.size / trials, crlb_ms=crlb * 1e3, rmse=rms(e),
                bias=float(np.mean(e)) if e.size else float("nan"),
                amb=float(np.median(amb)) if e.size else float("nan"),
                rmse_sigma=rms(e) / rms(sig) if e.size else float("nan"),
                rmse_low=rms(e[low]), n_low=int(low.sum()), beyond5=int(np.sum(np.abs(e) > 5)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--signal", default="gps-l1ca", choices=("gps-l1ca", "bds-b3i"))
    ap.add_argument("--target", default="A320", choices=sorted(O.TARGETS))
    ap.add_argument("--d-km", type=float, default=2.0)
    ap.add_argument("--cn0", default="34,35,36,37,38", help="dB-Hz, comma-separated")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--no-box", action="store_true",
                    help="the free search: no hypothesis box on |acc / v| (before session 19)")
    a = ap.parse_args(argv)
    box = None if a.no_box else D.ACCEL_BOX_PER_S
    print(f"{a.signal} {a.target} {a.d_km:g} km, {a.trials} trials a point (the slow test's "
          "seeds); units of the bound on t0 +- 2 s with the acceleration a nuisance; "
          + ("the free search" if box is None else f"the box |acc / v| <= {box:g} / s"))
    print(" C/N0   pd  CRLB(ms)  RMSE  bias  >5CRLB  med.amb  RMSE/RMS(sig)  "
          f"RMSE(amb<{D.AMBIGUITY_THRESHOLD}) n   criterion")
    for c in (float(x) for x in a.cn0.split(",")):
        t1 = time.time()
        r = point(a.signal, a.target, a.d_km, c, a.trials, box=box)
        ok = ("pd < 0.9" if r["pd"] < 0.9 else "met" if r["rmse"] <= 1.5
              and abs(r["bias"]) <= 1 / 3 else "unmet")
        print(f"{c:5.1f} {r['pd']:5.2f} {r['crlb_ms']:8.3f} {r['rmse']:5.2f} {r['bias']:+5.2f}"
              f" {r['beyond5']:6d} {r['amb']:8.3f} {r['rmse_sigma']:14.2f} "
              f"{r['rmse_low']:12.2f} {r['n_low']:3d}   {ok} ({time.time() - t1:.0f} s)",
              flush=True)


if __name__ == "__main__":
    main()
