"""Crossing-time detection speed, run by hand (not a test).

``python benchmarks/bench_detect.py``: `fsrsim.detection.detect` on six channels of 10 s at
1 kHz (the paper's scenario size: 2 transmitters x 3 receivers), C/N0 45 dB-Hz, crossing
near the middle of each record, data bits (GPS) or NH code and bits (BeiDou B3I) wiped by
the detector. Four sets: A320-like planform at 2 to 10 km, the paper-scale 40 x 5 m plate
at 7 km, noise only, and the paper's own scenario (`data/scenarios/paper_run.toml`
simulated: B3I, 7 km, 350 m/s, the A320-like planform; its six channels as `fsr detect`
gets them from the correlations file, with the code taper it fits for B3I). Medians of 3
rounds after one warm-up (which also builds the tabulated Fresnel integral), wall clock
and process CPU time, and the ratio to the 1 s target. BLAS is held to one thread
(OPENBLAS_NUM_THREADS=1, set before numpy loads): the detector's products are small, and
threaded BLAS only adds overhead on a shared machine.

``python benchmarks/bench_detect.py --compare OLD.py``: also runs another version of
``fsrsim/detection.py`` (e.g. ``git show HEAD:fsrsim/detection.py > /tmp/old.py``) on the
same channels, interleaved round by round, and prints the ratios (same machine state).

``python benchmarks/bench_detect.py --prior``: the same, the detector without and with the
stated prior of docs/detection_history.md "Session 9" (max_accel_mps2=3,
speed_range_mps=(150, 350)) on the same channels.

``python benchmarks/bench_detect.py --workers N``: the paper's six channels as `fsr detect`
runs them (`data/scenarios/paper_run.toml` simulated to a correlations file, then
`pipeline.detect.detect_all`), in this process against a pool of N processes (0: one per
core; the pool's start included), wall clock, interleaved round by round; the detections
are checked equal. The plain run ends with this line for ``--workers 0`` (the default of
`fsr detect`): the speed criterion of docs/detection.md ("Speed") is read from its last
two lines.

``python benchmarks/bench_detect.py --profile``: where the time goes on the paper's six
channels in one process (cProfile; each stage's share, calls included, and its time a
call).
"""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import functools  # noqa: E402
import importlib.util  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fsrsim import detection as D  # noqa: E402
from fsrsim import signals  # noqa: E402

T_INT = 1e-3
NH = 1 - 2 * np.array(signals.NH20, float)


def channel(rng, rects, sig, d_m, cn0, target=True):
    lam = signals.get(sig).wavelength_m
    t = np.arange(10000) * T_INT
    t0 = 5.0 + rng.uniform(-0.5, 0.5)
    u = 1 + (D.planform_field(t, t0, rects, lam, d_m, 200.0) if target else 0.0)
    off = int(rng.integers(20))
    b = rng.choice([-1.0, 1.0], t.size // 20 + 2)[(np.arange(t.size) + off) // 20]
    if sig.startswith("bds"):
        b = b * NH[(np.arange(t.size) + off) % 20]
    s2 = 1 / (10 ** (cn0 / 10) * T_INT)
    w = np.sqrt(s2 / 2) * (rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    return dict(t=t, y=b * u + w, lam=lam, secondary=NH if sig.startswith("bds") else None,
                t0=t0)


def detect_channel(c, mod=D):
    """mod's detect on one `channel` dict (its code taper where it has one)."""
    taper = {} if c.get("ratio") is None else dict(code_chip_ratio=c["ratio"])
    return mod.detect(c["t"], c["y"], c["lam"], T_INT, bit_period=20,
                      secondary=c["secondary"], **taper)


def run(chans, mod=D):
    return [detect_channel(c, mod) for c in chans]


def load(path):
    """Another version of fsrsim/detection.py as the module fsrsim._detection_compare."""
    spec = importlib.util.spec_from_file_location("fsrsim._detection_compare", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def bench(name, chans, mods, rounds=3):
    """Median wall and CPU time of each module on chans, rounds interleaved."""
    for mod in mods.values():
        run(chans, mod)  # warm-up (tables, compiled kernels)
    wall = {k: [] for k in mods}
    cpu = {k: [] for k in mods}
    dets = {}
    for _ in range(rounds):
        for k, mod in mods.items():
            w0, c0 = time.perf_counter(), time.process_time()
            dets[k] = run(chans, mod)
            wall[k].append(time.perf_counter() - w0)
            cpu[k].append(time.process_time() - c0)
    res = {}
    for k in mods:
        w, c = float(np.median(wall[k])), float(np.median(cpu[k]))
        errs = [1e3 * (d.time_s - ch["t0"]) for d, ch in zip(dets[k], chans) if d.detected]
        print(f"{k:8s} {name:34s} {len(chans)} channels: wall {w * 1e3:6.0f} ms, cpu "
              f"{c * 1e3:6.0f} ms ({c * 1e3 / len(chans):5.0f} ms/channel cpu), "
              f"{w / 1.0:.2f} x the 1 s target; detected "
              f"{sum(d.detected for d in dets[k])}/{len(chans)}"
              + (f", |error| <= {max(abs(e) for e in errs):.3f} ms" if errs else ""))
        res[k] = (w, c)
    if len(mods) == 2:
        (_, (w1, c1)), (_, (w2, c2)) = res.items()
        (k1, k2) = mods
        print(f"{'':8s} {name:34s} ratio {k1} / {k2}: wall {w1 / w2:.2f}, cpu {c1 / c2:.2f}")
    return res


def paper_correlations(seed=None, cn0=None):
    """data/scenarios/paper_run.toml simulated (`fsr simulate`) and read back: the
    correlations dict of the paper's six channels (B3I, 7 km, 350 m/s, 45 dB-Hz; seed: the
    root seed, default the scenario's; cn0: C/N0 in dB-Hz, default the scenario's)."""
    import tempfile

    from pipeline import cli, h5io

    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        corr = Path(tmp) / "c.h5"
        args = ["simulate", str(root / "data/scenarios/paper_run.toml"), "-o", str(corr),
                "--quiet"]
        if seed is not None:
            args += ["--seed", str(seed)]
        if cn0 is not None:
            args += ["--set", f"signal.cn0_dbhz={cn0}"]
        assert cli.main(args) == 0
        return h5io.read_correlations(corr)


def paper_channels(seed=None, cn0=None):
    """The paper's six channels as `channel` dicts (the NH code already wiped in the file,
    the data bits left for the detector, as `fsr detect` has them), with the code taper
    `fsr detect` fits for a known signal (code_chip_ratio: B3I's f_chip / f_carrier; the
    simulated channels' correlator fidelity has the code decorrelation in them); seed, cn0:
    `paper_correlations`'."""
    c = paper_correlations(seed, cn0)
    lam = float(c["attrs"]["wavelength_m"])
    t = np.asarray(c["t_s"], float)
    name = c["attrs"]["signal"]
    ratio = signals.get(name.decode() if isinstance(name, bytes) else name).code_carrier_ratio
    return [dict(t=t, y=np.asarray(c["prompt"][n, k]), lam=lam, secondary=None,
                 t0=float(c["truth"]["crossing_time_s"][n, k]), ratio=ratio)
            for n in range(c["prompt"].shape[0]) for k in range(c["prompt"].shape[1])]


def bench_workers(workers, rounds=3):
    """`pipeline.detect.detect_all` on paper_run.toml's six channels: in-process against a
    pool of `workers` processes (median wall clock of `rounds`, interleaved)."""
    from pipeline import detect as detstage

    c = paper_correlations()
    n = int(np.sum(c["valid"]))
    detstage.detect_all(c)  # warm-up (tables, compiled kernels), in this process
    wall = {1: [], workers: []}
    same = True
    for _ in range(rounds):
        dets = {}
        for w in (1, workers):
            w0 = time.perf_counter()
            dets[w] = detstage.detect_all(c, workers=w)[0]
            wall[w].append(time.perf_counter() - w0)
        same = same and all(np.array_equal(np.asarray(dets[1][k]), np.asarray(dets[workers][k]),
                                           equal_nan=np.asarray(dets[1][k]).dtype.kind == "f")
                            for k in dets[1])
    w1, wn = float(np.median(wall[1])), float(np.median(wall[workers]))
    print(f"paper_run.toml, {n} channels, {os.cpu_count()} cores: one process {w1 * 1e3:.0f} ms, "
          f"--workers {workers} {wn * 1e3:.0f} ms (wall, medians of {rounds}); ratio "
          f"{wn / w1:.2f}; detections the same: {same}")


# the stages `--profile` reports, each with its share of the detections' time
PROFILE_STAGES = ("_detect", "_ridge", "_matched_filter", "_alpha_scan", "_pair_scan",
                  "_refine", "_fit_at", "_beta_profile", "_side_minima", "_beta_walk", "_lm",
                  "linearise", "residual", "_eval_kernel_py", "_gram", "_G_kernel_py")


def profile_paper(rounds=3):
    """cProfile of the paper's six channels in one process: each stage's cumulative time
    (its calls included) as a share of the whole, and the time per call."""
    import cProfile
    import pstats

    chans = paper_channels()
    run(chans)  # warm-up: the compiled kernels and the tables
    pr = cProfile.Profile()
    pr.enable()
    for _ in range(rounds):
        run(chans)
    pr.disable()
    stats = pstats.Stats(pr).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    total = sum(v[3] for k, v in stats.items() if k[2] == "_detect")
    print(f"paper_run.toml, six channels, one process: {total / rounds:.3f} s a run under "
          f"the profiler ({rounds} runs)")
    for name in PROFILE_STAGES:
        rows = [v for k, v in stats.items() if k[2] == name and "detection" in k[0]]
        if not rows:
            continue
        n, ct = sum(v[1] for v in rows), sum(v[3] for v in rows)
        print(f"  {name:<16} {100 * ct / total:5.1f} %  {n / rounds:7.1f} calls a run  "
              f"{1e3 * ct / max(n, 1):7.3f} ms a call")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--compare", help="another fsrsim/detection.py to time on the same data")
    which.add_argument("--prior", action="store_true",
                       help="time the detector with the stated prior against it without")
    which.add_argument("--workers", type=int, default=None,
                       help="time fsr detect's pool of N processes (0: one per core) "
                       "against one process on the paper's scenario")
    which.add_argument("--profile", action="store_true",
                       help="where the time goes: cProfile of the paper's six channels in "
                       "one process (3 rounds after a warm-up), the detector's stages")
    args = ap.parse_args()
    if args.profile:
        return profile_paper()
    if args.workers is not None:
        if args.workers < 0 or args.workers == 1:
            ap.error("--workers: 0 (one per core) or 2 and more (one process is the baseline)")
        return bench_workers(args.workers)
    mods = {"new": D}
    if args.compare:
        mods["compared"] = load(args.compare)
    elif args.prior:
        class _Prior:  # the detector with the stated prior (|acc| <= 3 m/s^2 from 150 m/s)
            detect = staticmethod(functools.partial(D.detect, max_accel_mps2=3.0,
                                                    speed_range_mps=(150.0, 350.0)))
        mods["prior"] = _Prior
    rng = np.random.default_rng(2022)
    a320 = [channel(rng, D.A320_RECTS, s, d, 45.0) for s, d in
            (("gps-l1ca", 2e3), ("gps-l1ca", 7e3), ("gps-l1ca", 10e3),
             ("bds-b3i", 2e3), ("bds-b3i", 7e3), ("bds-b3i", 10e3))]
    plate = [channel(rng, D.PLATE_40X5_RECTS, s, 7e3, 45.0) for s in
             ("gps-l1ca", "gps-l1ca", "gps-l1ca", "bds-b3i", "bds-b3i", "bds-b3i")]
    noise = [channel(rng, D.A320_RECTS, s, 7e3, 45.0, target=False) for s in
             ("gps-l1ca",) * 3 + ("bds-b3i",) * 3]
    print(f"numpy {np.__version__}, OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}, "
          f"numba kernels: {D.HAVE_NUMBA}")
    bench("A320-like, 2/7/10 km, L1 and B3I", a320, mods)
    bench("40 x 5 m plate, 7 km, L1 and B3I", plate, mods)
    bench("noise only (no crossing)", noise, mods)
    bench("paper_run.toml: B3I 7 km 350 m/s", paper_channels(), mods)
    if len(mods) == 1:  # and as `fsr detect` runs them by default: a process per core
        bench_workers(0)


if __name__ == "__main__":
    main()
