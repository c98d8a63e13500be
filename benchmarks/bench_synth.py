"""Synthesis + E/P/L correlation throughput (Msamples/s), run by hand (not a test).

``python benchmarks/bench_synth.py``: one thread, for GPS L1 C/A at 4.092 Msps and BeiDou
B3I at 20.46 Msps (direct + scattered path + noise at 45 dB-Hz, E/P/L against a replica
with errors), one and two threads (prange over blocks), against the per-block numpy twin, a
straightforward whole-array numpy implementation (every sample in complex128 at once) and
this machine's compute-bound rate for a tight complex multiply-accumulate loop, all measured
in this run (medians of 7 rounds; 1 s of GPS, 0.2 s of B3I). Then, each in a fresh process: the peak memory (VmHWM)
of correlating 1, 10 and 60 s of GPS L1 C/A (flat in the length: no sample is ever held),
and the time a new process takes to import the kernels and run them once from the compile
cache.
"""

import subprocess
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fsrsim import codes, synth  # noqa: E402


@numba.njit(cache=True, fastmath=True)
def _cmac(xr, xi, yr, yi, reps):
    acc_r = acc_i = 0.0
    for _ in range(reps):
        for k in range(xr.size):
            acc_r += xr[k] * yr[k] - xi[k] * yi[k]
            acc_i += xr[k] * yi[k] + xi[k] * yr[k]
    return acc_r, acc_i


def median_rate(fn, n_samples, rounds=5):
    fn()
    rates = []
    for _ in range(rounds):
        t = time.perf_counter()
        fn()
        rates.append(n_samples / (time.perf_counter() - t) / 1e6)
    return float(np.median(rates))


def interleaved(fns, n_samples, rounds=7):
    """Median Msps of each (name -> (threads, fn)), the variants timed in turn round after
    round (PERFORMANCE.md: the machine is shared; interleaving keeps a busy spell from
    landing on one variant); also the median of the per-round ratios to the first."""
    for threads, fn in fns.values():
        numba.set_num_threads(threads)
        fn()
    rates = {k: [] for k in fns}
    for _ in range(rounds):
        for k, (threads, fn) in fns.items():
            numba.set_num_threads(threads)
            t = time.perf_counter()
            fn()
            rates[k].append(n_samples / (time.perf_counter() - t) / 1e6)
    numba.set_num_threads(1)
    first = next(iter(fns))
    med = {k: float(np.median(v)) for k, v in rates.items()}
    ratio = {k: float(np.median(np.array(v) / np.array(rates[first]))) for k, v in rates.items()}
    return med, ratio


def whole_array_numpy(code, fs, n, blocks, cn0_dbhz, seed=0):
    """The straightforward implementation: every sample of every block in complex128
    arrays at once (direct + scattered path, numpy noise), then E/P/L by reshape-sum."""
    L = code.size
    nb = blocks.shape[0]
    t = np.tile(np.arange(n) / fs, nb)
    b = np.repeat(np.arange(nb), n)
    p = blocks[b]
    c = lambda tau: code[np.floor(tau).astype(np.int64) % L]  # noqa: E731
    th_d = 2 * np.pi * (p[:, 2] + p[:, 3] * t + 0.5 * p[:, 4] * t * t)
    th_s = 2 * np.pi * (p[:, 10] + p[:, 11] * t + 0.5 * p[:, 4] * t * t)
    x = p[:, 5] * (c(p[:, 0] + p[:, 1] * t) * np.exp(1j * th_d)
                   + (p[:, 6] + 1j * p[:, 7]) * c(p[:, 8] + p[:, 9] * t) * np.exp(1j * th_s))
    sigma = np.sqrt(fs / 10 ** (cn0_dbhz / 10))
    rng = np.random.default_rng(seed)
    x = x + sigma / np.sqrt(2) * (rng.standard_normal(x.size) + 1j * rng.standard_normal(x.size))
    x = x * np.exp(-2j * np.pi * (p[:, 14] + p[:, 15] * t))
    tau = p[:, 12] + p[:, 13] * t
    return np.stack([(x * c(tau + d)).reshape(nb, n).sum(axis=1) / n
                     for d in (0.5, 0.0, -0.5)], axis=1)


_CHILD = r"""
import sys, time
t0 = time.perf_counter()
import numpy as np
from fsrsim import codes, synth
code = codes.bipolar("gps-l1ca", 3).astype(float)
secs = float(sys.argv[1])
n_blocks = int(secs * 1000)
chunk = 1000
for b0 in range(0, n_blocks, chunk):  # the block parameters streamed in 1 s chunks too
    b = synth.static_blocks(min(chunk, n_blocks - b0), 1023, 1.023e6, 4.092e6,
                            code0_chips=3.3, doppler_hz=1000.0, scatter_amp=0.1)
    synth.correlate(code, 4.092e6, 4092, b, cn0_dbhz=45.0, block0=b0)
    synth.synthesize(code, 4.092e6, 4092, b[:1], cn0_dbhz=45.0)
    if b0 == 0:
        first = time.perf_counter() - t0
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1]
print(first, int(hwm) / 1024)
"""


def child(secs):
    """(seconds to import and run the kernels once, peak RSS in MiB) in a new process."""
    root = str(Path(__file__).resolve().parents[1])
    r = subprocess.run([sys.executable, "-c", _CHILD, str(secs)], capture_output=True,
                       text=True, check=True, cwd=root,
                       env={"PYTHONPATH": root, "PATH": "/usr/bin:/bin"})
    first, mib = r.stdout.split()
    return float(first), float(mib)


def main():
    rows = []
    x = np.random.default_rng(0).standard_normal((4, 4096))
    mac = median_rate(lambda: _cmac(x[0], x[1], x[2], x[3], 2000), 4096 * 2000)
    for signal, prn, fs, L, fc in (("gps-l1ca", 3, 4.092e6, 1023, 1.023e6),
                                   ("bds-b3i", 30, 20.46e6, 10230, 10.23e6)):
        code = codes.bipolar(signal, prn).astype(float)
        n = int(round(fs * L / fc))
        n_blocks = 1000 if signal == "gps-l1ca" else 200
        b = synth.static_blocks(n_blocks, L, fc, fs, code0_chips=3.3, doppler_hz=1000.0,
                                scatter_amp=0.1 + 0.05j, scatter_delay_chips=0.1,
                                replica_code_error_chips=0.05, replica_doppler_error_hz=5.0)
        run = lambda: synth.correlate(code, fs, n, b, cn0_dbhz=45.0)  # noqa: E731
        med, ratio = interleaved({"1": (1, run), "2": (2, run)}, n_blocks * n)
        k, k2, r2 = med["1"], med["2"], ratio["2"]
        npy = median_rate(lambda: synth.correlate_numpy(code, fs, n, b[:4], cn0_dbhz=45.0),
                          4 * n, rounds=3)
        whole = median_rate(lambda: whole_array_numpy(code, fs, n, b, 45.0), n_blocks * n,
                            rounds=3)
        rows.append((signal, fs, k, k2, r2, npy, whole))
    print(f"compute-bound complex multiply-accumulate, 1 thread: {mac:.0f} M/s")
    print(f"{'signal':<10} {'fs (Msps)':>9} {'1 thread':>9} {'2 threads':>10} {'x1':>5} "
          f"{'twin':>7} {'x twin':>7} {'whole':>7} {'x whole':>8}   (Msps)")
    for signal, fs, k, k2, r2, npy, whole in rows:
        print(f"{signal:<10} {fs / 1e6:>9.3f} {k:>9.1f} {k2:>10.1f} {r2:>5.2f} "
              f"{npy:>7.1f} {k / npy:>7.1f} {whole:>7.1f} {k / whole:>8.1f}")
    print("x1: the median over rounds of (2 threads / 1 thread) in the same round; twin: the "
          "per-block numpy twin (fsrsim.synth.correlate_numpy); whole: every sample of the run "
          "in complex128 arrays at once")
    child(0.01)  # fill the compile cache
    for secs in (1, 10, 60):
        first, mib = child(secs)
        print(f"new process, GPS L1 C/A {secs:>3} s correlated: peak RSS {mib:6.1f} MiB; import "
              f"+ first call from the cache {first:.2f} s")


if __name__ == "__main__":
    main()
