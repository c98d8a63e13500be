"""The detector on many realisations of the paper's own scenario, run by hand (not a test).

``python benchmarks/paper_ensemble.py``: `data/scenarios/paper_run.toml` (B3I, 7 km,
350 m/s, the A320-like planform, 45 dB-Hz, correlator fidelity) simulated at --runs seeds
(`fsr simulate --seed 100..`; six channels each), every channel detected as `fsr detect`
does it (data bits wiped, the code taper fitted for B3I), in this process with one BLAS
thread. It prints, over all the channels:

* the CPU time a channel, the figure behind the speed criterion for the paper's scenario
  (one seed's six channels, as `bench_detect.py` times them, can be cheaper or dearer
  than the ensemble's: the seed of `paper_run.toml` is cheap);
* the crossing-time error against the truth: RMSE, RMS of sigma_s and of sigma_fisher_s,
  RMSE / RMS(sigma_s), the fraction within 1 and 2 sigma_s, mean(err^2 / sigma_s^2), and
  the mean side-minima weight. That is the sigma's calibration in the threshold region,
  the check a change to the side minima (`_side_minima`) or to the walks along beta needs
  (docs/detection_history.md "Speed, session by session", session 11).

``--compare OLD.py`` runs another ``fsrsim/detection.py`` on the same channels too (as
`bench_detect.py --compare`), the two interleaved channel by channel so that the time
ratio is taken in one machine state, and prints both and the ratio.
``--cn0 C`` sets the scenario's C/N0 (dB-Hz).

    python benchmarks/paper_ensemble.py --runs 30
    python benchmarks/paper_ensemble.py --runs 12 --compare /tmp/old_detection.py
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_detect import detect_channel, load, paper_channels  # noqa: E402
from fsrsim import detection as D  # noqa: E402


def channels(runs, cn0):
    """`bench_detect.paper_channels` at seeds 100 .. 100 + runs - 1, all in one list."""
    return [c for s in range(runs) for c in paper_channels(100 + s, cn0)]


def run(mods, chans):
    """{name: (CPU seconds, errors, sigma_s, sigma_fisher_s, side-minima weights)} of each
    module's detect, interleaved channel by channel (the same machine state for each)."""
    acc = {k: ([0.0], [], [], [], []) for k in mods}
    for c in chans:
        for k, mod in mods.items():
            c0 = time.process_time()
            d = detect_channel(c, mod)
            cpu, err, sig, sig_f, side = acc[k]
            cpu[0] += time.process_time() - c0
            if d.detected and math.isfinite(d.time_s):
                err.append(d.time_s - c["t0"])
                sig.append(d.sigma_s)
                sig_f.append(d.sigma_fisher_s)
                side.append(d.side_minima_weight)
    return {k: (v[0][0],) + tuple(np.array(x) for x in v[1:]) for k, v in acc.items()}


def report(name, n_chan, res):
    cpu, e, s, sf, w = res
    rmse, rs = math.sqrt(np.mean(e ** 2)), math.sqrt(np.mean(s ** 2))
    print(f"{name:8s} {e.size}/{n_chan} detected; cpu {cpu:.1f} s, {cpu / n_chan * 1e3:.0f} ms "
          f"a channel ({6 * cpu / n_chan:.2f} s for six); RMSE {rmse * 1e3:.3f} ms, "
          f"RMS(sigma_s) {rs * 1e3:.3f}, RMS(sigma_fisher) "
          f"{math.sqrt(np.mean(sf ** 2)) * 1e3:.3f}, RMSE/RMS(sigma_s) {rmse / rs:.3f}, "
          f"|err| <= sigma_s {np.mean(np.abs(e) <= s):.3f}, <= 2 sigma_s "
          f"{np.mean(np.abs(e) <= 2 * s):.3f}, mean(err^2/sigma_s^2) "
          f"{np.mean(e ** 2 / s ** 2):.3f}, side-minima weight {np.mean(w):.3f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12, help="seeds (six channels each)")
    ap.add_argument("--cn0", type=float, default=None, help="C/N0 (dB-Hz; default the "
                    "scenario's, 45)")
    ap.add_argument("--compare", help="another fsrsim/detection.py on the same channels")
    a = ap.parse_args()
    if a.runs < 1:
        ap.error("--runs: expected 1 or more")
    chans = channels(a.runs, a.cn0)
    mods = {"new": D}
    if a.compare:
        mods["compared"] = load(a.compare)
    run(mods, chans[:1])  # warm-up: tables, compiled kernels
    res = run(mods, chans)
    for k, r in res.items():
        report(k, len(chans), r)
    if a.compare:
        print(f"cpu ratio new / compared: {res['new'][0] / res['compared'][0]:.2f}")


if __name__ == "__main__":
    main()
