"""Closed loop on synthetic data: synthesise with known Doppler, Doppler rate, code delay,
data bits and C/N0; track from an acquisition-sized error; compare with the truth."""

import numpy as np
import pytest

from fsrsim import codes, synth, tracking

FS, N, L, FC, FL1, T = 4.092e6, 4092, 1023, 1.023e6, 1575.42e6, 1e-3


def _run(cn0, n_ms=1500, f0=1500.0, fdot=20.0, c0=-300.37, phi0=0.37, bit_offset=7):
    code = codes.bipolar("gps-l1ca", 11).astype(float)
    rng = np.random.default_rng(1)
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
        return synth.correlate(code, FS, N, row, cn0_dbhz=cn0, seed=3, block0=m)[0]

    # start from acquisition-sized errors: 150 Hz (a 500 Hz grid's reach) and 0.2 chip
    r = tracking.track(corr, n_ms, T, L, FC, FL1, f0 + 150.0, c0 + 0.2)
    return r, truth, bits, bit_offset


@pytest.mark.parametrize("cn0", [35.0, 40.0, 45.0, 50.0])
def test_closed_loop(cn0):
    r, truth, bits, off = _run(cn0)
    n = r.prompt.size
    assert abs(r.doppler_hz[-50:].mean() - truth(n - 25)[3]) < 3.0  # Hz
    code_err = np.array([r.code_phase_chips[m] - truth(m)[0] for m in range(600, n)])
    code_err = (code_err + L / 2) % L - L / 2  # the replica's phase is folded into a period
    assert np.sqrt(np.mean(code_err**2)) < 0.1  # chips
    assert r.bit_start_ms == off
    start = 200 + ((r.bit_start_ms - 200) % 20)
    tb = np.array([bits[(m + 20 - off) // 20] for m in range(start, start + 20 * r.bits.size,
                                                              20)])
    agree = np.mean(r.bits == tb)
    assert max(agree, 1 - agree) == 1.0  # every bit, up to the Costas loop's sign
    assert r.cn0_dbhz.size >= 1
    if cn0 >= 40:
        assert np.all(np.abs(r.cn0_dbhz - cn0) < 1.0), r.cn0_dbhz
    else:
        assert np.all(np.abs(r.cn0_dbhz - cn0) < 2.0), r.cn0_dbhz


def test_cn0_estimator_on_known_prompt():
    """NWPR on an ideal prompt: unit amplitude, bits, noise of variance 1/(C/N0 T)."""
    rng = np.random.default_rng(2)
    n = 20 * 400
    s = np.repeat(np.where(rng.random(n // 20) < 0.5, -1, 1), 20).astype(complex)
    for cn0 in (35.0, 45.0):
        sig = np.sqrt(1 / (10 ** (cn0 / 10) * T))
        w = sig / np.sqrt(2) * (rng.standard_normal(n) + 1j * rng.standard_normal(n))
        assert abs(tracking.cn0_nwpr(s + w, T) - cn0) < 0.5


def test_closed_loop_beidou_b3i_with_nh20():
    """BeiDou B3I (MEO, D1): every block's sign is the data bit times the NH20 chip. The
    tracker finds the NH20 phase, wipes it, and recovers every bit and the C/N0."""
    from fsrsim.signals import NH20

    fs, n, L3, fc3, fcar = 20.46e6, 20460, 10230, 10.23e6, 1268.52e6
    code = codes.bipolar("bds-b3i", 30).astype(float)
    n_ms, f0, fdot, c0, off, cn0 = 1400, -800.0, 10.0, -5000.3, 13, 45.0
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

    r = tracking.track(corr, n_ms, T, L3, fc3, fcar, f0 + 120.0, c0 + 0.2,
                       secondary=NH20)
    assert r.bit_start_ms == off
    start = 200 + ((off - 200) % 20)
    tb = bits[[(m + 20 - off) // 20 for m in range(start, start + 20 * r.bits.size, 20)]]
    agree = np.mean(r.bits == tb)
    assert max(agree, 1 - agree) == 1.0
    assert r.cn0_dbhz.size >= 1 and np.all(np.abs(r.cn0_dbhz - cn0) < 1.0), r.cn0_dbhz
