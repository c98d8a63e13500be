"""Closed loop on synthetic data: synthesise with known Doppler, Doppler rate, code delay,
data bits and C/N0; track from an acquisition-sized error; compare with the truth."""

import contextlib

import numpy as np
import pytest

from fsrsim import codes, synth, tracking
from fsrsim.kernels import HAVE_NUMBA

FS, N, L, FC, FL1, T = 4.092e6, 4092, 1023, 1.023e6, 1575.42e6, 1e-3
CODE = codes.bipolar("gps-l1ca", 11).astype(float)

# tolerances against the truth (measured values in docs/signals.md)
DOPPLER_TOL_HZ = 2.0  # mean NCO frequency over the last 50 ms
CODE_RMS_TOL = 0.1  # chips, from block 600 on
LOCK_BY_MS = 1500  # first block of the phase-locked bit-sync segment at the latest


@contextlib.contextmanager
def _one_thread():
    """The closed loop correlates one block per call: numba's parallel kernel on 2 threads
    only adds synchronisation (on a loaded 2-core machine, 2.6 ms per call against 32 us)."""
    if not HAVE_NUMBA:
        yield
        return
    import numba

    n = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(n)


def _run(cn0, seed, n_ms=3000, f0=1500.0, fdot=20.0, c0=-300.37, phi0=0.37, bit_offset=7):
    """GPS L1 C/A PRN 11, Doppler f0 + fdot t, code delay c0, 50 bit/s data with edges at
    bit_offset (mod 20), noise seed and bits from `seed`; the tracker starts 150 Hz (a
    500 Hz grid's reach) and 0.2 chip off."""
    rng = np.random.default_rng(seed)
    bits = np.where(rng.random(n_ms // 20 + 2) < 0.5, -1.0, 1.0)

    def truth(m):
        t = m * T
        fd = f0 + fdot * t
        return (c0 + FC / FL1 * (f0 * t + 0.5 * fdot * t * t), FC * (1 + fd / FL1),
                (phi0 + f0 * t + 0.5 * fdot * t * t) % 1.0, fd,
                bits[(m + 20 - bit_offset) // 20])

    def corr(m, rep):
        cd, rd, pd, fd, b = truth(m)
        row = np.array([[cd, rd, pd, fd, fdot, b, 0, 0, cd, rd, pd, fd, *rep]])
        return synth.correlate(CODE, FS, N, row, cn0_dbhz=cn0, seed=seed, block0=m)[0]

    with _one_thread():
        r = tracking.track(corr, n_ms, T, L, FC, FL1, f0 + 150.0, c0 + 0.2)
    return r, truth, bits, bit_offset


def _metrics(r, truth, bits, off):
    n = r.prompt.size
    doppler_err = r.doppler_hz[-50:].mean() - truth(n - 25)[3]
    code_err = np.array([r.code_phase_chips[m] - truth(m)[0] for m in range(600, n)])
    code_err = (code_err + L / 2) % L - L / 2  # the replica's phase is folded into a period
    s = r.bits_first_ms
    tb = np.array([bits[(m + 20 - off) // 20] for m in range(s, s + 20 * r.bits.size, 20)])
    agree = np.mean(r.bits == tb) if r.bits.size else 0.0
    return dict(doppler_err=doppler_err, code_rms=np.sqrt(np.mean(code_err**2)),
                bits_right=max(agree, 1 - agree), n_bits=r.bits.size)


def _check(cn0, seed):
    r, truth, bits, off = _run(cn0, seed)
    k = _metrics(r, truth, bits, off)
    info = dict(k, cn0=r.cn0_dbhz, first=r.bits_first_ms, coh=r.coherent_start_ms)
    assert r.bit_start_ms == off, info
    assert r.bits_first_ms <= LOCK_BY_MS, info  # phase locked and synchronised in time
    assert 0 <= r.coherent_start_ms <= LOCK_BY_MS + 40, info  # whole-bit integration
    assert r.coherent_ms == 20
    assert k["bits_right"] == 1.0, info  # every bit, up to the Costas loop's sign: no slip
    assert abs(k["doppler_err"]) < DOPPLER_TOL_HZ, info
    assert k["code_rms"] < CODE_RMS_TOL, info
    assert np.all(r.locked[-500:]), info  # the lock detector agrees at the end
    assert r.cn0_dbhz.size >= 1
    assert np.all(np.abs(r.cn0_dbhz - cn0) < (1.0 if cn0 >= 40 else 2.0)), info
    return info


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("cn0", [30.0, 35.0, 40.0, 45.0, 50.0])
def test_closed_loop(cn0, seed):
    _check(cn0, seed)


@pytest.mark.slow
@pytest.mark.parametrize("cn0", [30.0, 35.0, 40.0, 45.0, 50.0])
def test_closed_loop_many_seeds(cn0):
    """30 more noise seeds (and bit sequences) per C/N0; prints the measured table."""
    rows = [(seed, _check(cn0, seed)) for seed in range(4, 34)]
    for seed, k in rows:
        print(f"{cn0:.0f} dB-Hz seed {seed:2d}: bits {k['bits_right']:.3f} of {k['n_bits']}, "
              f"Doppler {k['doppler_err']:+.2f} Hz, code RMS {k['code_rms']:.4f} chip, "
              f"C/N0 error {np.round(k['cn0'] - cn0, 2)} dB, locked from {k['first']} ms")


def test_lock_lost_in_a_fade_and_regained():
    """The signal vanishes for 1 s (40 dB-Hz): the lock detector drops, the tracker goes back
    to the wide pull-in PLL, locks and synchronises again, and tracks to the end."""
    n_ms, fade, f0, fdot, c0, off, seed = 3500, (1200, 2200), 1500.0, 20.0, -300.37, 7, 2
    bits = np.where(np.random.default_rng(seed).random(n_ms // 20 + 2) < 0.5, -1.0, 1.0)

    def truth(m):
        t = m * T
        fd = f0 + fdot * t
        b = bits[(m + 20 - off) // 20] * (0.0 if fade[0] <= m < fade[1] else 1.0)
        return (c0 + FC / FL1 * (f0 * t + 0.5 * fdot * t * t), FC * (1 + fd / FL1),
                (0.37 + f0 * t + 0.5 * fdot * t * t) % 1.0, fd, b)

    def corr(m, rep):
        cd, rd, pd, fd, b = truth(m)
        row = np.array([[cd, rd, pd, fd, fdot, b, 0, 0, cd, rd, pd, fd, *rep]])
        return synth.correlate(CODE, FS, N, row, cn0_dbhz=40.0, seed=seed, block0=m)[0]

    with _one_thread():
        r = tracking.track(corr, n_ms, T, L, FC, FL1, f0 + 150.0, c0 + 0.2)
    assert np.all(r.locked[1000:1200]) and np.mean(r.locked[fade[0] + 300:fade[1]]) < 0.2
    assert fade[1] < r.coherent_start_ms < fade[1] + 600  # synchronised again
    assert r.bit_start_ms == off and np.all(r.locked[-500:])
    assert abs(r.doppler_hz[-50:].mean() - truth(n_ms - 25)[3]) < DOPPLER_TOL_HZ
    k0 = (r.coherent_start_ms - r.bits_first_ms) // 20  # bits from the new lock on
    s = r.bits_first_ms + 20 * k0
    tb = np.array([bits[(m + 20 - off) // 20] for m in range(s, s + 20 * (r.bits.size - k0),
                                                              20)])
    agree = np.mean(r.bits[k0:] == tb)
    assert max(agree, 1 - agree) == 1.0


def test_short_record_runs_pull_in_only():
    """A recording shorter than the pull-in (as ingest meets): one prompt per block, no bits
    and no C/N0 window, no error."""
    def corr(m, rep):
        row = np.array([[0.0, FC, 0.0, 0.0, 0.0, 1.0, 0, 0, 0.0, FC, 0.0, 0.0, *rep]])
        return synth.correlate(CODE, FS, N, row, cn0_dbhz=45.0, seed=5, block0=m)[0]

    with _one_thread():
        r = tracking.track(corr, 4, T, L, FC, FL1, 20.0, 0.1, tracking.LoopConfig(pull_in_ms=4))
    assert r.prompt.shape == (4,) and r.doppler_hz.shape == (4,)
    assert r.bits.size == 0 and r.cn0_dbhz.size == 0 and r.coherent_start_ms == -1
    assert np.all(np.abs(r.prompt) > 0.5)


def test_cn0_estimator_on_known_prompt():
    """NWPR and the quadrature estimator on an ideal prompt: unit amplitude, bits, noise of
    variance 1/(C/N0 T); with amplitude steps inside bits, only the quadrature one stays."""
    rng = np.random.default_rng(2)
    n = 20 * 400
    s = np.repeat(np.where(rng.random(n // 20) < 0.5, -1, 1), 20).astype(complex)
    dips = np.ones(n)
    dips[rng.choice(n, n // 50, replace=False)] = 0.5  # 2 % of the blocks at half amplitude
    for cn0 in (35.0, 45.0, 50.0):
        sig = np.sqrt(1 / (10 ** (cn0 / 10) * T))
        w = sig / np.sqrt(2) * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
        assert abs(tracking.cn0_nwpr(s + w, T) - cn0) < 0.5
        assert abs(tracking.cn0_quadrature(s + w, T) - cn0) < 0.5
        x = s * dips * np.exp(0.7j) + w  # any carrier phase
        p_true = 10 * np.log10(np.mean(np.abs(s * dips) ** 2) / (sig**2 * T))
        assert abs(tracking.cn0_quadrature(x, T) - p_true) < 0.5
        if cn0 >= 50:  # the NWPR counts the steps as noise: biased low
            assert tracking.cn0_nwpr(x, T) < p_true - 1.0


def test_closed_loop_beidou_b3i_with_nh20():
    """BeiDou B3I (MEO, D1): every block's sign is the data bit times the NH20 chip. The
    tracker finds the NH20 phase once phase locked, wipes it, integrates over whole bits and
    recovers every bit and the C/N0."""
    from fsrsim.signals import NH20

    fs, n, L3, fc3, fcar = 20.46e6, 20460, 10230, 10.23e6, 1268.52e6
    code = codes.bipolar("bds-b3i", 30).astype(float)
    n_ms, f0, fdot, c0, off, cn0 = 1800, -800.0, 10.0, -5000.3, 13, 45.0
    rng = np.random.default_rng(4)
    bits = np.where(rng.random(n_ms // 20 + 2) < 0.5, -1.0, 1.0)
    nh = 1.0 - 2.0 * np.array(NH20, float)

    def truth(m):
        t = m * T
        fd = f0 + fdot * t
        sign = bits[(m + 20 - off) // 20] * nh[(m - off) % 20]
        return (c0 + fc3 / fcar * (f0 * t + 0.5 * fdot * t * t), fc3 * (1 + fd / fcar),
                (0.1 + f0 * t + 0.5 * fdot * t * t) % 1.0, fd, sign)

    def corr(m, rep):
        cd, rd, pd, fd, b = truth(m)
        row = np.array([[cd, rd, pd, fd, fdot, b, 0, 0, cd, rd, pd, fd, *rep]])
        return synth.correlate(code, fs, n, row, cn0_dbhz=cn0, seed=8, block0=m)[0]

    with _one_thread():
        r = tracking.track(corr, n_ms, T, L3, fc3, fcar, f0 + 120.0, c0 + 0.2,
                           secondary=NH20)
    assert r.bit_start_ms == off
    assert r.coherent_start_ms > 0 and r.coherent_ms == 20
    start = r.bits_first_ms
    tb = bits[[(m + 20 - off) // 20 for m in range(start, start + 20 * r.bits.size, 20)]]
    agree = np.mean(r.bits == tb)
    assert r.bits.size >= 60 and max(agree, 1 - agree) == 1.0
    assert abs(r.doppler_hz[-50:].mean() - truth(n_ms - 25)[3]) < DOPPLER_TOL_HZ
    assert r.cn0_dbhz.size >= 1 and np.all(np.abs(r.cn0_dbhz - cn0) < 1.0), r.cn0_dbhz


# BeiDou: B3I and B1I MEO PRNs (D1: 50 bit/s with NH20 at 1 kbit/s) and a GEO PRN (D2,
# 500 bit/s, no NH). The tracker starts from an acquisition-sized error drawn per seed:
# Doppler within +-250 Hz (half of a 1 ms grid's 500 Hz step) and code within +-0.3 chip.
BDS_FS = {"bds-b3i": 20.46e6, "bds-b1i": 4.092e6}  # 2 samples per chip
BDS_LOCK_BY_MS = 1500


def _run_bds(signal, prn, cn0, seed, n_ms=3000, f0=-800.0, fdot=10.0, c0=-5000.3, phi0=0.1,
             off=13, fs=None, df_max=250.0):
    """Doppler f0 + fdot t, code delay c0 chips, data bits (and, on MEO PRNs, the NH20) with
    edges at off (mod the bit period); bits, noise and the starting errors from `seed`."""
    from fsrsim.signals import get

    sig = get(signal)
    fs = fs or BDS_FS[signal]
    n, L, fc, fcar = int(round(fs * T)), sig.code_length, sig.chip_rate_hz, sig.carrier_hz
    code = codes.bipolar(signal, prn).astype(float)
    sec = sig.secondary_code(prn)
    bp = int(round(sig.bit_period_s(prn) / T))
    nh = 1.0 - 2.0 * np.array(sec, float) if sec else np.ones(1)
    rng = np.random.default_rng(seed)
    bits = np.where(rng.random(n_ms // bp + 2) < 0.5, -1.0, 1.0)
    df0, dc0 = rng.uniform(-df_max, df_max), rng.uniform(-0.3, 0.3)
    off %= bp

    def truth(m):
        t = m * T
        fd = f0 + fdot * t
        sign = bits[(m + bp - off) // bp] * nh[(m - off) % nh.size]
        return (c0 + fc / fcar * (f0 * t + 0.5 * fdot * t * t), fc * (1 + fd / fcar),
                (phi0 + f0 * t + 0.5 * fdot * t * t) % 1.0, fd, sign)

    def corr(m, rep):
        cd, rd, pd, fd, b = truth(m)
        row = np.array([[cd, rd, pd, fd, fdot, b, 0, 0, cd, rd, pd, fd, *rep]])
        return synth.correlate(code, fs, n, row, cn0_dbhz=cn0, seed=seed, block0=m)[0]

    with _one_thread():
        r = tracking.track(corr, n_ms, T, L, fc, fcar, f0 + df0, c0 + dc0, bit_period=bp,
                           secondary=sec)
    m = np.arange(1000, n_ms)
    code_err = np.array([r.code_phase_chips[k] - truth(k)[0] for k in m])
    code_err = (code_err + L / 2) % L - L / 2
    s = r.bits_first_ms
    tb = bits[[(k + bp - off) // bp for k in range(s, s + bp * r.bits.size, bp)]]
    agree = np.mean(r.bits == tb) if r.bits.size else 0.0
    errors = int(min(np.sum(r.bits != tb), np.sum(r.bits != -tb)))  # up to the Costas sign
    return r, dict(off=off, doppler_err=r.doppler_hz[-50:].mean() - truth(n_ms - 25)[3],
                   code_rms=np.sqrt(np.mean(code_err**2)), bits_right=max(agree, 1 - agree),
                   bit_errors=errors, n_bits=r.bits.size, cn0=r.cn0_dbhz, first=s,
                   coh=r.coherent_start_ms, start=(round(df0, 1), round(dc0, 3)))


def _check_bds(signal, prn, cn0, seed, **kw):
    r, k = _run_bds(signal, prn, cn0, seed, **kw)
    assert r.bit_start_ms == k["off"], k  # NH (bit) edge found
    assert r.bits_first_ms <= BDS_LOCK_BY_MS, k
    assert 0 <= r.coherent_start_ms <= BDS_LOCK_BY_MS + 40 and r.coherent_ms == 20, k
    assert k["bits_right"] == 1.0, k
    assert abs(k["doppler_err"]) < DOPPLER_TOL_HZ, k
    assert k["code_rms"] < CODE_RMS_TOL, k
    assert np.all(r.locked[-500:]), k
    assert r.cn0_dbhz.size >= 1
    assert np.all(np.abs(r.cn0_dbhz - cn0) < (1.0 if cn0 >= 40 else 2.0)), k
    return k


@pytest.mark.parametrize("signal, prn, cn0, seed", [
    ("bds-b3i", 30, 30.0, 1), ("bds-b3i", 30, 50.0, 2), ("bds-b1i", 20, 30.0, 3)])
def test_closed_loop_beidou_meo_nh_search(signal, prn, cn0, seed):
    """MEO D1 from 30 dB-Hz: the joint NH-phase and frequency search (stage 0) finds the
    NH20 phase from 1 ms prompts before any lock; then the loops integrate NH-wiped sums
    like GPS and every bit, the Doppler, the code and the C/N0 agree with the truth."""
    _check_bds(signal, prn, cn0, seed, f0=-800.0 if signal == "bds-b3i" else 2500.0,
               fdot=10.0 if signal == "bds-b3i" else -30.0)


def test_nh_search_finds_phase_and_frequency():
    """On a synthetic 1 ms prompt (NH20 and bits, 30 dB-Hz, 180 Hz of residual frequency,
    200 ms): the NH offset exactly and the frequency within 5 Hz, over 20 seeds."""
    from fsrsim.signals import NH20

    nh = 1.0 - 2.0 * np.array(NH20, float)
    m = np.arange(200)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        off, df = int(rng.integers(20)), rng.uniform(-400, 400)
        bits = np.where(rng.random(12) < 0.5, -1.0, 1.0)
        sig = bits[(m + 20 - off) // 20] * nh[(m - off) % 20] * np.exp(
            2j * np.pi * (df * m * T + rng.random()))
        w = (rng.standard_normal(m.size) + 1j * rng.standard_normal(m.size)) / np.sqrt(2)
        o, f, _ = tracking.nh_search(sig + w * np.sqrt(1 / (1e3 * T)), NH20, T)
        assert o == off and abs(f - df) < 5.0, (seed, o, off, f, df)


@pytest.mark.parametrize("cn0", [40.0, 50.0])
def test_closed_loop_beidou_geo_d2(cn0):
    """GEO D2 (2 ms bits, no NH), near zero Doppler, sampled at 25 Msps (an exact 2 samples
    per chip with a static code phase leaves the DLL a dead zone): the squared prompts'
    frequency and the bit edges by power (stage 0), then whole-bit sums: every bit right."""
    k = _run_bds("bds-b3i", 3, cn0, 5, **D2)[1]
    assert k["bits_right"] == 1.0 and k["n_bits"] > 1300, k
    assert abs(k["doppler_err"]) < DOPPLER_TOL_HZ and k["code_rms"] < CODE_RMS_TOL, k
    assert np.all(np.abs(k["cn0"] - cn0) < 1.0), k


D2 = dict(f0=20.0, fdot=0.5, off=1, fs=25e6, df_max=200.0)  # squaring's reach: +-250 Hz


@pytest.mark.slow
@pytest.mark.parametrize("cn0", [35.0, 40.0, 45.0, 50.0])
def test_closed_loop_beidou_geo_d2_many_seeds(cn0):
    """33 seeds per C/N0: the bit error count within the coherent-BPSK bound at 1 dB less
    (Q(sqrt(2 Eb/N0)), Eb = C T_bit: tracking and estimation losses), 4 sigma above it;
    the Doppler, code and C/N0 as for D1."""
    from scipy.special import erfc

    rows = [(seed, _run_bds("bds-b3i", 3, cn0, seed, **D2)) for seed in range(1, 34)]
    n_bits = sum(k["n_bits"] for _, (r, k) in rows)
    errors = sum(k["bit_errors"] for _, (r, k) in rows)
    pb = 0.5 * erfc(np.sqrt(10 ** ((cn0 - 1.0) / 10) * 2e-3))
    bound = n_bits * pb + 4 * np.sqrt(n_bits * pb) + 1
    for seed, (r, k) in rows:
        print(f"D2 {cn0:.0f} dB-Hz seed {seed:2d}: start {k['start']}, {k['bit_errors']} "
              f"errors of {k['n_bits']}, Doppler {k['doppler_err']:+.2f} Hz, code RMS "
              f"{k['code_rms']:.4f}, C/N0 error {np.round(k['cn0'] - cn0, 2)}, locked from "
              f"{k['first']} ms")
        assert r.bit_start_ms == k["off"] and np.all(r.locked[-500:]), k
        assert abs(k["doppler_err"]) < DOPPLER_TOL_HZ and k["code_rms"] < CODE_RMS_TOL, k
        assert np.all(np.abs(k["cn0"] - cn0) < (1.0 if cn0 >= 40 else 2.0)), k
    ce = np.concatenate([k["cn0"] - cn0 for _, (r, k) in rows])
    print(f"SUMMARY D2 {cn0:.0f}: {errors} bit errors of {n_bits} (bound {bound:.1f}, BPSK "
          f"at C/N0 - 1 dB {n_bits * pb:.2f}), max |Doppler err| "
          f"{max(abs(k['doppler_err']) for _, (r, k) in rows):.2f} Hz, max code RMS "
          f"{max(k['code_rms'] for _, (r, k) in rows):.4f}, C/N0 err {ce.min():+.2f} .. "
          f"{ce.max():+.2f} (mean {ce.mean():+.2f}), latest lock "
          f"{max(k['first'] for _, (r, k) in rows)} ms")
    assert errors <= bound


@pytest.mark.slow
@pytest.mark.parametrize("signal, prn", [("bds-b3i", 30), ("bds-b1i", 20)])
@pytest.mark.parametrize("cn0", [30.0, 35.0, 40.0, 45.0, 50.0])
def test_closed_loop_beidou_meo_many_seeds(signal, prn, cn0):
    """33 noise seeds (bits, starting errors) per C/N0 and signal; prints the table rows."""
    kw = dict(f0=-800.0, fdot=10.0) if signal == "bds-b3i" else dict(f0=2500.0, fdot=-30.0)
    rows = [(seed, _check_bds(signal, prn, cn0, seed, **kw)) for seed in range(1, 34)]
    for seed, k in rows:
        print(f"{signal} {cn0:.0f} dB-Hz seed {seed:2d}: start {k['start']}, bits "
              f"{k['bits_right']:.3f} of {k['n_bits']}, Doppler {k['doppler_err']:+.2f} Hz, "
              f"code RMS {k['code_rms']:.4f} chip, C/N0 error {np.round(k['cn0'] - cn0, 2)} "
              f"dB, locked from {k['first']} ms")
    dop = np.array([k["doppler_err"] for _, k in rows])
    crms = np.array([k["code_rms"] for _, k in rows])
    ce = np.concatenate([k["cn0"] - cn0 for _, k in rows])
    print(f"SUMMARY {signal} {cn0:.0f}: runs {len(rows)}, max |Doppler err| "
          f"{np.max(np.abs(dop)):.2f} Hz, max code RMS {crms.max():.4f}, C/N0 err "
          f"{ce.min():+.2f} .. {ce.max():+.2f} (mean {ce.mean():+.2f}), latest lock "
          f"{max(k['first'] for _, k in rows)} ms")


def test_smoothed_carrier_takes_each_blocks_duration():
    """smoothed_carrier with each block's duration (blocks cut at the code epochs, a sample
    apart in length): the tracked phase it smooths is the integral of the Doppler over the
    blocks as they were (a fixed step had left up to 4 mrad, a review found); with equal
    durations it is the scalar call's."""
    from fsrsim.tracking import smoothed_carrier

    rng = np.random.default_rng(1)
    n = 4000
    T = 1e-3 + rng.choice([-1.0, 0.0, 1.0], n) / 8.1838e6
    f = 700.0 + 0.5 * np.sin(np.arange(n) / 300.0) + 0.05 * rng.standard_normal(n)
    np.testing.assert_allclose(smoothed_carrier(f, np.full(n, 1e-3), 100),
                               smoothed_carrier(f, 1e-3, 100), rtol=0, atol=1e-12)
    rot = smoothed_carrier(f, T, 100)
    # the rotation undoes (smoothed - tracked): the tracked phase integrates f over T
    phi = np.concatenate([[0.0], np.cumsum(f[:-1] * T[:-1])]) + 0.5 * f * T
    from scipy.signal import savgol_filter

    w = int(round(2.0 / np.mean(T))) | 1
    sm = savgol_filter(phi[100:], w, 3, mode="interp")
    np.testing.assert_allclose(rot[100:], np.exp(-2j * np.pi * (sm - phi[100:])), atol=1e-9)
