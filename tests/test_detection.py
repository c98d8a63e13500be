"""Crossing-time detector and its Cramer-Rao bound (fsrsim.detection).

Every check has an independent truth: PHYSICS.md section 2.2's numbers for the bound, a
closed-form derivative, the noiseless signature, the simulated bits and codes, Fisher's
exact null distribution and binomial Monte Carlo bands from the sample size.
Monte Carlo tolerances: with n trials, a sample mean of errors with standard deviation s has
a standard error s / sqrt(n) (4 of them allowed); the efficiency criterion itself,
RMSE <= 1.5 CRLB, is the specification and is asserted as such (an efficient estimator
exceeds it with n = 30 trials with probability P(chi2_30 / 30 > 2.25) < 1e-4).
The long validations are marked slow (pytest -m slow) and their numbers are in
docs/detection.md.
"""

import dataclasses
import math

import numpy as np
import pytest

from fsrsim import detection as D
from fsrsim import signals

L1 = signals.get("gps-l1ca").wavelength_m
B3 = signals.get("bds-b3i").wavelength_m
NH = 1 - 2 * np.array(signals.NH20, float)  # +-1 chips
T_INT = 1e-3
V = 200.0
FIT_W = 2.0  # the detector's default fit half-window (s); every bound here is on t0 +- FIT_W

CRLB_RTOL = 0.03  # PHYSICS.md 2.2 quotes three significant figures


def sigma2(cn0):
    return 1.0 / (10 ** (cn0 / 10) * T_INT)


def simulate(rng, rects, lam, d, cn0, t0, *, bits=False, nh=False, phase=None, miss=0.0,
             record_s=10.0, noise=True, v=V, accel=0.0):
    """One channel: y_m = b_m e^{j phi} [1 + S(t_m)] + w_m (DESIGN.md section 2); the
    target at v (m/s) at t0, accelerating along the track at accel (m/s^2)."""
    t = np.arange(int(round(record_s / T_INT))) * T_INT
    u = 1 + D.planform_field(t, t0, rects, lam, d, v, miss, accel)
    if phase is not None:
        u = u * np.exp(1j * phase(t))
    b = np.ones(t.size)
    if bits:
        off = int(rng.integers(20))
        data = rng.choice([-1.0, 1.0], t.size // 20 + 2)
        b = data[(np.arange(t.size) + off) // 20]
        if nh:
            b = b * NH[(np.arange(t.size) + off) % 20]
    w = np.sqrt(sigma2(cn0) / 2) * (rng.standard_normal(t.size)
                                     + 1j * rng.standard_normal(t.size))
    return t, b * u + (w if noise else 0.0), b


def bound(rects, lam, d, cn0, amplitude_only=False, accel_free=True, v=V, accel=0.0,
          window=None):
    """The bound on t0 +- FIT_W (or on window = (t1, t2) relative to t0); accel_free: with
    the along-track acceleration a nuisance, as the detector (chirp_slope=True) fits it:
    about 1.5 x the bound with the speed known constant."""
    tw = np.arange(-8.0, 8.0, T_INT)
    model = lambda tt, t0, a=accel: D.planform_field(tt, t0, rects, lam, d, v, 0.0, a)  # noqa
    return D.crossing_time_crlb(model, tw, cn0, T_INT, amplitude_only=amplitude_only,
                                window_s=FIT_W if window is None else window,
                                nuisance=(accel,) if accel_free else (),
                                nuisance_steps=(1e-3,) if accel_free else None)


# ---------------------------------------------------------------------------------------------
# the bound


@pytest.mark.parametrize("rects, d, cn0, amp, expected_ms", [
    (D.A320_RECTS, 10e3, 45.0, False, 0.354),
    (D.A320_RECTS, 2e3, 45.0, False, 0.092),
    (D.A320_RECTS, 10e3, 40.0, False, 0.630),
    (D.PLATE_40X10_RECTS, 10e3, 45.0, False, 1.09),
    (D.A320_RECTS, 10e3, 45.0, True, 0.501),
    (D.A320_RECTS, 2e3, 45.0, True, 0.129),
])
def test_crlb_reproduces_physics_sanity_numbers(rects, d, cn0, amp, expected_ms):
    # PHYSICS.md 2.2: L1, 200 m/s, 1 kHz, +-3 s window, t0 alone
    t = np.arange(-3.0, 3.0, 1e-3)
    got = D.crossing_time_crlb(D.planform_model(rects, L1, d, V), t, cn0, T_INT,
                               amplitude_only=amp)
    assert got * 1e3 == pytest.approx(expected_ms, rel=CRLB_RTOL)


def test_crlb_matches_closed_form_derivative():
    # single rectangle S = c G(alpha tau; xi): dS/dt0 = -alpha c [F'(x + xi) - F'(x - xi)],
    # F'(x) = exp(-j pi x^2 / 2); var(t0) = 1 / (2 C/N0 T sum |dS/dt0|^2)
    a = np.sqrt(2 / (L1 * 7e3))
    alpha, xi = a * V, a * 20.0
    c = -0.5j * 0.2
    t = np.arange(-2.0, 2.0, 1e-3)
    x = alpha * t
    dF = lambda z: np.exp(-0.5j * np.pi * z ** 2)  # noqa: E731
    ds = -alpha * c * (dF(x + xi) - dF(x - xi))
    cn0 = np.array([35.0, 45.0])
    closed = 1 / np.sqrt(2 * 10 ** (cn0 / 10) * T_INT * np.sum(np.abs(ds) ** 2))
    model = lambda tt, t0: D.signature(tt, t0, alpha, [xi], [c])  # noqa: E731
    got = D.crossing_time_crlb(model, t, cn0, T_INT)
    np.testing.assert_allclose(got, closed, rtol=1e-6)
    # the window option: +-1 s of the same samples is the bound of the shorter record
    np.testing.assert_allclose(D.crossing_time_crlb(model, t, 45.0, T_INT, window_s=1.0),
                               D.crossing_time_crlb(model, t[np.abs(t) <= 1.0], 45.0, T_INT),
                               rtol=1e-12)


def test_crlb_nuisances_decouple_for_a_symmetric_silhouette():
    # G is even in tau: t0 is orthogonal to speed, miss distance and the direct path's
    # polynomial (only its odd terms couple, through the shadow's mean): a few 1e-3 at most
    t = np.arange(-FIT_W, FIT_W + 1e-9, 1e-3)
    model = D.planform_model(D.A320_RECTS, L1, 7e3, V, miss_m=3.0)
    alone = D.crossing_time_crlb(model, t, 45.0, T_INT)
    full = D.crossing_time_crlb(model, t, 45.0, T_INT, nuisance=(V, 3.0), direct_degree=2)
    assert alone <= full <= 1.005 * alone
    # amplitude-only loses the quadrature information: about sqrt(2) (PHYSICS.md 2.2)
    amp = D.crossing_time_crlb(model, t, 45.0, T_INT, amplitude_only=True)
    assert 1.2 < amp / alone < 1.6


# ---------------------------------------------------------------------------------------------
# the false-alarm rule


def test_max_cell_p_value_is_fishers_exact_law():
    # Fisher's g = max / sum of M iid exponentials, Monte Carlo with 20000 draws, M = 40;
    # the band is 4 binomial sigmas of the sample size
    rng = np.random.default_rng(11)
    M, n = 40, 20000
    e = rng.exponential(size=(n, M))
    stat = e.max(axis=1) / e.mean(axis=1)
    for p in (0.2, 0.05, 0.01):
        eta = D.max_cell_threshold(p, M)
        rate = np.mean(stat > eta)
        assert abs(rate - p) < 4 * np.sqrt(p * (1 - p) / n)
        assert D.max_cell_p_value(eta, M) == pytest.approx(p, rel=1e-8)
    # for many cells the law tends to independent exponentials of known mean
    M = 10000
    eta = D.max_cell_threshold(1e-3, M)
    assert 1 - (1 - np.exp(-eta)) ** M == pytest.approx(1e-3, rel=0.02)


def test_max_cell_law_at_half_and_few_cells():
    """Closed form for M = 2: g = max / sum of two exponentials is uniform on [1/2, 1], so
    P(max / mean > s) = 2 - s for s in [1, 2] (threshold 1.5 at p_fa 0.5); and p_fa 0.5 for
    M = 5 and 39 against a Monte Carlo (4 binomial sigmas). Above a first series term of
    1/2 the independent-cells form had been used: 0.77, 0.60 and 0.51 there."""
    assert D.max_cell_threshold(0.5, 2) == pytest.approx(1.5, abs=1e-9)
    for s_ in (1.0, 1.2, 1.7, 1.99):
        assert D.max_cell_p_value(s_, 2) == pytest.approx(2.0 - s_, abs=1e-12)
    rng = np.random.default_rng(12)
    n = 40000
    for M in (5, 39):
        e = rng.exponential(size=(n, M))
        rate = np.mean(e.max(axis=1) / e.mean(axis=1) > D.max_cell_threshold(0.5, M))
        assert abs(rate - 0.5) < 4 * np.sqrt(0.25 / n), (M, rate)


def _noise_channel(rng, cn0, bits, nh, amplitude_only):
    t = np.arange(10000) * T_INT
    b = np.ones(t.size)
    if bits:
        off = int(rng.integers(20))
        b = rng.choice([-1.0, 1.0], t.size // 20 + 2)[(np.arange(t.size) + off) // 20]
        if nh:
            b = b * NH[(np.arange(t.size) + off) % 20]
    y = b * np.exp(1j * rng.uniform(0, 2 * np.pi)) + np.sqrt(sigma2(cn0) / 2) * (
        rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    return t, (np.abs(y) if amplitude_only else y)


@pytest.mark.parametrize("amplitude_only, n", [(False, 300), (True, 200)])
def test_false_alarm_rate_matches_p_fa(amplitude_only, n):
    # noise-only channels (a direct path of random phase, data bits and NH code wiped by
    # the detector, C/N0 30 to 50 dB-Hz): the rate of detections is p_fa within 3 binomial
    # sigmas of n channels
    rng = np.random.default_rng(2024 + amplitude_only)
    p_fa = 0.1
    hits = 0
    for k in range(n):
        cn0 = rng.uniform(30, 50)
        bits, nh = (k % 3 > 0), (k % 3 == 2)
        t, y = _noise_channel(rng, cn0, bits, nh, amplitude_only)
        det = D.detect(t, y, L1, T_INT, p_fa=p_fa, amplitude_only=amplitude_only,
                       bit_period=20 if bits else None, secondary=NH if nh else None,
                       estimate=False)
        hits += det.detected
    band = 3 * np.sqrt(p_fa * (1 - p_fa) / n)
    print(f"\nfalse alarms: {hits} of {n} at p_fa {p_fa} (band +-{band:.4f})")
    assert abs(hits / n - p_fa) <= 3 * np.sqrt(p_fa * (1 - p_fa) / n)


@pytest.mark.parametrize("rects, d, cn0, amplitude_only, seed", [
    (D.A320_RECTS, 2e3, 31.0, False, 31),        # predicted 0.58
    (D.PLATE_40X5_RECTS, 7e3, 40.0, False, 40),  # predicted 0.93
    (D.A320_RECTS, 2e3, 33.0, True, 33),         # |y| at 3 dB a sample: 0.45 (Rician; 0.80
])                                               # with |1 + S| as the signal)
def test_detection_probability_is_the_tests_monte_carlo(rects, d, cn0, amplitude_only, seed):
    """`detection_probability` from the noiseless signal against the detected fraction of
    the detector's own test (estimate=False) on n noisy records of the same signal, within
    4 binomial sigmas of n; and with no target it is the stated p_fa (Fisher's exact law,
    to 0.2 %)."""
    n = 200
    t = np.arange(10000) * T_INT
    u = 1 + D.planform_field(t, 5.0, rects, L1, d, V)
    p = D.detection_probability(t, u, T_INT, cn0, amplitude_only=amplitude_only)
    assert 0.1 < p < 0.99, p  # (a point where the band is informative)
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(n):
        w = np.sqrt(sigma2(cn0) / 2) * (rng.standard_normal(t.size)
                                         + 1j * rng.standard_normal(t.size))
        y = np.abs(u + w) if amplitude_only else u + w
        hits += D.detect(t, y, L1, T_INT, amplitude_only=amplitude_only,
                         estimate=False).detected
    print(f"\npd predicted {p:.3f}, measured {hits / n:.3f} ({n} records)")
    assert abs(hits / n - p) <= 4 * math.sqrt(p * (1 - p) / n)
    p0 = D.detection_probability(t, np.ones(t.size, complex), T_INT, cn0,
                                 amplitude_only=amplitude_only)
    assert p0 == pytest.approx(1e-3, rel=2e-3)
    # an array of C/N0 gives one probability each, rising with C/N0
    ps = D.detection_probability(t, u, T_INT, [cn0 - 3, cn0, cn0 + 3],
                                 amplitude_only=amplitude_only)
    assert ps.shape == (3,) and ps[1] == pytest.approx(p, rel=1e-12)
    assert ps[0] < p < ps[2]


def test_detection_probability_takes_a_real_amplitude():
    """|y| given as a real signal with amplitude_only is the same as the complex signal
    (it had been refused: "prompt is real: pass amplitude_only=True", which it was)."""
    t = np.arange(10000) * T_INT
    u = 1 + D.planform_field(t, 5.0, D.A320_RECTS, L1, 2e3, V)
    a = D.detection_probability(t, u, T_INT, 33.0, amplitude_only=True)
    b = D.detection_probability(t, np.abs(u), T_INT, 33.0, amplitude_only=True)
    assert a == pytest.approx(b, rel=1e-12) and 0.1 < a < 0.9


def test_detection_probability_refuses_bad_input():
    t = np.arange(2000) * T_INT
    u = np.ones(t.size, complex)
    for kw, match in (({"cn0_dbhz": math.nan}, "cn0_dbhz"), ({"p_fa": 0.7}, "p_fa"),
                      ({"window_s": 2.0}, "window_s"), ({"t_int_s": -1.0}, "t_int_s")):
        args = {**dict(t_s=t, signal=u, t_int_s=T_INT, cn0_dbhz=40.0), **kw}
        with pytest.raises(ValueError, match=match):
            D.detection_probability(**args)


def test_noise_only_channel_is_a_result_not_an_exception():
    rng = np.random.default_rng(5)
    t, y = _noise_channel(rng, 40.0, False, False, False)
    det = D.detect(t, y, L1, T_INT, p_fa=1e-6)
    assert not det.detected
    assert np.isnan(det.time_s) and np.isnan(det.sigma_s)
    assert det.statistic < det.threshold and det.p_value > 1e-6


# ---------------------------------------------------------------------------------------------
# bits and secondary code


@pytest.mark.parametrize("nh, phase", [(False, None), (True, None),
                                       (True, lambda t: 0.3 + 0.8 * t)])
def test_wipe_bits_at_30_dbhz_recovers_the_signs(nh, phase):
    # 30 dB-Hz (0 dB per sample) with the shadow of an A320 at 2 km in the record, and a
    # residual carrier phase ramping 8 rad over the 10 s: every sign right (each bit has
    # 13 dB on its 20 ms coherent sum; the bit error rate is about 1e-10)
    rng = np.random.default_rng(3 + nh)
    t, y, b = simulate(rng, D.A320_RECTS, B3 if nh else L1, 2e3, 30.0, 5.0, bits=True, nh=nh,
                       phase=phase)
    wiped, signs = D.wipe_bits(y, 20, NH if nh else None)
    assert signs.dtype == np.int8 and signs.shape == b.shape
    if phase is None:
        np.testing.assert_array_equal(signs, b)
    else:  # the phase is unknown: the signs are defined up to one global sign
        assert np.all(signs == b) or np.all(signs == -b)
    np.testing.assert_allclose(wiped, y * signs)


def test_wipe_bits_rejects_a_code_that_does_not_fit_the_bit():
    y = np.ones(100, complex)
    with pytest.raises(ValueError, match="multiple of the secondary code"):
        D.wipe_bits(y, 20, np.ones(7))
    with pytest.raises(ValueError, match="real"):
        D.wipe_bits(np.ones(100), 20)


# ---------------------------------------------------------------------------------------------
# the detector: noiseless, efficiency, amplitude-only, residual phase


@pytest.mark.parametrize("rects, lam, d, nh", [(D.A320_RECTS, L1, 7e3, False),
                                               (D.A320_RECTS, B3, 2e3, True),
                                               (D.PLATE_40X5_RECTS, L1, 7e3, False)])
def test_noiseless_crossing_recovered_far_below_the_bound(rects, lam, d, nh):
    rng = np.random.default_rng(1)
    t0 = 5.123456
    t, y, b = simulate(rng, rects, lam, d, 45.0, t0, bits=True, nh=nh, noise=False)
    det = D.detect(t, y, lam, T_INT, bit_period=20, secondary=NH if nh else None)
    assert det.detected and det.converged
    crlb = bound(rects, lam, d, 45.0)
    assert abs(det.time_s - t0) < 1e-3 * crlb
    mu = V ** 2 / (lam * d)
    assert det.chirp_rate_hzps == pytest.approx(mu, rel=1e-5)
    assert det.v2_over_d_mps2 == pytest.approx(V ** 2 / d, rel=1e-5)
    # the half-lengths in time are those of the silhouette: l / v
    expected = [0.094, 0.0125] if rects is D.A320_RECTS else [0.1]
    np.testing.assert_allclose(det.half_lengths_s, expected, rtol=1e-4)
    # and the bits were wiped right
    np.testing.assert_array_equal(D.wipe_bits(y, 20, NH if nh else None)[1], b)


@pytest.mark.parametrize("off", [0.5, 0.4, 0.3, 0.2, 0.1, 0.0])
@pytest.mark.parametrize("at_end", [False, True])
def test_noiseless_crossing_near_the_record_edge(off, at_end):
    # a crossing 0 to 0.5 s from the record's start or end (A320, 7 km, L1): the ridge is
    # cut on one side, its chirp rate off by 3 to 24 %; the fit window is clipped to the
    # record, and so are the matched filter's (`_matched_filter_clipped`; before it, with
    # windows shrunk to what the record held about the search's centre, 0.3 s and nearer
    # were lost by 0.2 to 0.4 s). Recovered to 1e-3 of the bound on the clipped window
    rng = np.random.default_rng(3)
    t0 = 10.0 - off if at_end else off
    t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 50.0, t0, noise=False)
    det = D.detect(t, y, L1, T_INT)
    assert det.detected and det.converged
    w = det.fit_window_s
    assert (w[1] >= t[-1] - 1e-9) if at_end else (w[0] <= t[0] + 1e-9)  # clipped
    crlb = bound(D.A320_RECTS, L1, 7e3, 50.0, window=(w[0] - t0, w[1] - t0))
    assert abs(det.time_s - t0) < 1e-3 * crlb


@pytest.mark.parametrize("d, off, at_end", [(2e3, 0.1, True), (2e3, 0.1, False),
                                            (7e3, 0.5, True), (7e3, 0.0, False)])
def test_noiseless_amplitude_only_crossing_near_the_record_edge(d, off, at_end):
    # |y| (amplitude_only): with the record holding one arm of the ridge's V, a mirrored V
    # of 3 to 5 x the chirp rate about 1 s inwards matched it (|f| has no sign) at z 47 to
    # 57, and only the clear ridge's hypothesis ran: about 1 s off (A320 L1, 2 km 0.1 s and
    # 7 km 0.5 s from an end). The whole-range bank now runs too where the test's strongest
    # cell is within EDGE_S_REAL of an end. Truth: the noiseless t0, to 1e-6 s
    t0 = 10.0 - off if at_end else off
    t, y, _ = simulate(np.random.default_rng(3), D.A320_RECTS, L1, d, 50.0, t0, noise=False)
    det = D.detect(t, np.abs(y), L1, T_INT, amplitude_only=True)
    assert det.detected and abs(det.time_s - t0) < 1e-6, det.time_s - t0


def test_crossing_near_the_record_edge_has_an_honest_sigma():
    # 20 records, the crossing 0.2 s from the start or the end (A320, 7 km, L1, 45 dB-Hz).
    # On a one-sided window the speed, the gains and the direct path no longer decouple
    # from t0: the bound with them free is 2 to 3 times the acceleration-only one, and the
    # detector's sigma_s (its fit's inverse Fisher information) says so. Truth: the
    # simulated t0; RMSE / RMS(sigma_s) of 20 Gaussian errors is within 1 +- 0.4
    # (2.5 standard deviations of sqrt(chi2_20 / 20)); no error beyond 5 sigma_s.
    rng = np.random.default_rng(11)
    err, sig = [], []
    for k in range(20):
        t0 = 9.8 if k % 2 else 0.2
        t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 45.0, t0)
        det = D.detect(t, y, L1, T_INT)
        assert det.detected and det.converged
        err.append(det.time_s - t0)
        sig.append(det.sigma_s)
    err, sig = np.array(err), np.array(sig)
    assert np.all(np.abs(err) < 5 * sig)
    assert np.sqrt(np.mean(err ** 2) / np.mean(sig ** 2)) == pytest.approx(1.0, abs=0.4)


def test_clipped_matched_filter_equals_the_projection_inside_the_record():
    # `_matched_filter_clipped` (masked windows, the local mean in the basis) against
    # `_matched_filter` (the mean-free basis, whole windows) where nothing is clipped:
    # the same objective at every candidate, so the same maximum (Frisch-Waugh)
    rng = np.random.default_rng(5)
    for real in (False, True):
        t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 45.0, 5.0)
        x = np.abs(y) if real else y
        a = math.sqrt(2.0 / (L1 * 7e3)) * V
        sets = [(a * r, xi) for r in (0.95, 1.0, 1.05) for xi in (0.3, 1.0)]
        sets += [(a, np.array([2.0, 0.3]))]
        ref = D._matched_filter(x, t, T_INT, real, 5.0, sets, 0.1, 1.0)
        i_c = int(round(5.0 / T_INT))
        got = D._matched_filter_clipped(x, t, T_INT, real, i_c, sets, 100, 1000, True)
        assert got[0] == ref[0] and got[1] == ref[1]
        np.testing.assert_array_equal(np.atleast_1d(got[2]), np.atleast_1d(ref[2]))
        assert got[3] == pytest.approx(ref[3], rel=1e-7)


def _monte_carlo(rects, lam, d, cn0, n, seed, amplitude_only=False, phase=None,
                 chirp_slope=True, v=V, accel=0.0, index=None):
    """(errors, reported sigma_s, pd, sigma_fisher_s) over the detected trials; index: a
    list that takes each detection's ambiguity index."""
    rng = np.random.default_rng(seed)
    err, sig, sig_f, hits = [], [], [], 0
    for _ in range(n):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)  # the middle of the 10 s record, not known
        t, y, _ = simulate(rng, rects, lam, d, cn0, t0, phase=phase, v=v, accel=accel)
        det = D.detect(t, np.abs(y) if amplitude_only else y, lam, T_INT,
                       amplitude_only=amplitude_only, chirp_slope=chirp_slope)
        if det.detected:
            hits += 1
            err.append(det.time_s - t0)
            sig.append(det.sigma_s)
            sig_f.append(det.sigma_fisher_s)
            if index is not None:
                index.append(det.ambiguity_index)
    return np.array(err), np.array(sig), hits / n, np.array(sig_f)


def _assert_efficient(err, sig, crlb, n):
    # sig: the local sigma (sigma_fisher_s)
    rmse = np.sqrt(np.mean(err ** 2))
    assert rmse <= 1.5 * crlb, f"RMSE {rmse:.3g} s > 1.5 CRLB {crlb:.3g} s"
    # bias: the specification CRLB / 3 plus 4 standard errors of the mean of n trials
    assert abs(np.mean(err)) <= crlb / 3 + 4 * rmse / np.sqrt(n)
    # the local 1-sigma is the fit's inverse Fisher information: the bound, to 10 %
    assert np.sqrt(np.mean(sig ** 2)) == pytest.approx(crlb, rel=0.1)


@pytest.mark.parametrize("rects, lam, d, cn0, seed", [
    (D.A320_RECTS, L1, 7e3, 45.0, 10),
    (D.A320_RECTS, B3, 10e3, 42.0, 11),
])
def test_efficiency_fast(rects, lam, d, cn0, seed):
    n = 24
    err, sig, pd, sig_f = _monte_carlo(rects, lam, d, cn0, n, seed)
    assert pd == 1.0
    _assert_efficient(err, sig_f, bound(rects, lam, d, cn0), n)


def test_efficiency_fast_constant_speed_known():
    # chirp_slope=False: the speed known to be constant, the bound on t0 alone
    n = 16
    err, sig, pd, sig_f = _monte_carlo(D.A320_RECTS, L1, 7e3, 45.0, n, 12,
                                       chirp_slope=False)
    assert pd == 1.0
    _assert_efficient(err, sig_f, bound(D.A320_RECTS, L1, 7e3, 45.0, accel_free=False), n)


def test_ambiguity_index_is_sigma_times_the_doppler_span():
    # ambiguity_index = sigma_s mu (t2 - t1): against the bound, the true chirp rate
    # v^2 / (lambda d) and the +-2 s window (the reported sigma is the bound to 10 %,
    # `_assert_efficient`); A320 at 2 km, L1: about 0.07 at 45 dB-Hz, 0.22 at 35 (the
    # likelihood's threshold region, above AMBIGUITY_THRESHOLD)
    mu = V ** 2 / (L1 * 2e3)
    for cn0, seed in ((45.0, 3), (35.0, 4)):
        rng = np.random.default_rng(seed)
        t, y, _ = simulate(rng, D.A320_RECTS, L1, 2e3, cn0, 5.1)
        det = D.detect(t, y, L1, T_INT)
        expected = bound(D.A320_RECTS, L1, 2e3, cn0) * mu * 2 * FIT_W
        assert det.ambiguity_index == pytest.approx(expected, rel=0.15)
        assert (det.ambiguity_index > D.AMBIGUITY_THRESHOLD) == (cn0 < 40)


def test_sigma_takes_in_the_side_minima_in_the_threshold_region():
    # A320 at 2 km, L1, 35 dB-Hz: the likelihood's threshold region (ambiguity index
    # about 0.22), where side minima along the chirp-rate slope are nearly as likely as the
    # fit's and the fit's inverse Fisher information alone understates the error (by 1.7
    # to 1.9 on 100 trials, docs/detection.md). Truth: the simulated t0. With the side
    # minima's spread in sigma_s, RMSE / RMS(sigma_s) of 30 trials is within 1 +- 0.35
    # (2.5 standard deviations of sqrt(chi2_30 / 30) for Gaussian errors) and the errors
    # are within 2 sigma_s in at least 80 % (Gaussian 95 %); sigma_s >= sigma_fisher_s.
    # (Measured on these 29 detections: 1.03 and 0.93; with sigma_fisher_s 1.57 and 0.83.)
    # chi2_dof, the fit's noise over the record's (the detection map's median cell), is
    # 1 for a model that fits: within 0.1 (about 4.5 standard deviations of the two noise
    # estimates' ratio, from 4000 samples and about 10^4 cells). These faint-ridge records
    # run several hypotheses, whose comparison once overwrote the map's window length.
    n = 30
    rng = np.random.default_rng(2351)
    err, sig, sig_f, w, chi2 = [], [], [], [], []
    for _ in range(n):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y, _ = simulate(rng, D.A320_RECTS, L1, 2e3, 35.0, t0)
        det = D.detect(t, y, L1, T_INT)
        if not det.detected:  # pd about 0.99 here
            continue
        err.append(det.time_s - t0)
        sig.append(det.sigma_s)
        sig_f.append(det.sigma_fisher_s)
        w.append(det.side_minima_weight)
        chi2.append(det.chi2_dof)
    err, sig, sig_f, w = map(np.array, (err, sig, sig_f, w))
    assert err.size >= 27
    np.testing.assert_allclose(chi2, 1.0, atol=0.1)
    assert np.all(sig >= sig_f) and np.all((w >= 0) & (w <= 1))
    assert np.any(w > 0.1)
    ratio = np.sqrt(np.mean(err ** 2) / np.mean(sig ** 2))
    assert ratio == pytest.approx(1.0, abs=0.35), ratio
    assert np.mean(np.abs(err) <= 2 * sig) >= 0.8


def test_sigma_is_the_fisher_one_without_side_minima():
    # 50 dB-Hz, A320 at 7 km (ambiguity index about 0.05): no side minimum within
    # SIDE_MINIMA_NLL of the fit's, so sigma_s is its inverse Fisher information exactly
    rng = np.random.default_rng(5)
    for _ in range(3):
        t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 50.0, 5.0 + rng.uniform(-0.5, 0.5))
        det = D.detect(t, y, L1, T_INT)
        assert det.side_minima_weight < 1e-4
        assert det.sigma_s == pytest.approx(det.sigma_fisher_s, rel=1e-4)


def test_faint_plate_chirp_rate_is_not_an_alias_of_the_half_length_grid():
    # The 40 x 5 m plate at 7 km, L1, 45 dB-Hz: a faint ridge (z 2 to 4), the energy in
    # the shadow's dip, whose width fixes l / v = xi / alpha. With a bank of 5 half-lengths
    # (steps of 2.66) the detector took alpha where one of them gave the dip's width:
    # x 3.1 to 3.8 (xi = 2.5) or x 1.2 to 1.4 (xi = 0.94) in 9 of these 30 records. With
    # the 17 of XI_PAIRS it is 1 of 30. Truth: the chirp rate of the simulation; allowed:
    # 3 of 30 off by more than 15 % in alpha (the previous bank fails by 6).
    lam, d, cn0 = L1, 7e3, 45.0
    rng = np.random.default_rng(31)
    alpha = math.sqrt(2.0 / (lam * d)) * V
    off = 0
    for _ in range(30):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y, _ = simulate(rng, D.PLATE_40X5_RECTS, lam, d, cn0, t0)
        det = D.detect(t, y, lam, T_INT)
        assert det.detected
        off += abs(math.log(det.alpha_per_s / alpha)) > 0.15
    assert off <= 3, f"{off} of 30 chirp rates off by more than 15 % in alpha"


def test_whole_range_bank_reaches_the_chirp_rate_of_a_faint_a320():
    # The A320 at 2 km, L1, 35 dB-Hz: five records (seed 2350, trials 116, 135, 157, 180 and
    # 313 of the 400 of docs/detection_history.md) whose ridge was faint or short, so that the
    # whole-range bank started the fit. Its alpha (steps of exp(0.4)) landed at 1.5 to 2.5 x
    # the truth, and the joint scan of alpha and the half-lengths over exp(+-0.2) could not
    # reach the truth: all five ended at alpha x 1.35 to 2.3 (mu +0.8 to +3.7 x), 3 to 11 CRLB
    # off. Over exp(+-0.6) (`PAIR_SCAN_WHOLE`) four of the five end within 4 % of the true
    # alpha. Truth: the chirp rate of the simulation; allowed: 1 of 5 off by more than 15 % in
    # alpha (the previous scan: 5).
    lam, d, cn0 = L1, 2e3, 35.0
    rng = np.random.default_rng(2350)
    alpha = math.sqrt(2.0 / (lam * d)) * V
    wanted, off = {116, 135, 157, 180, 313}, 0
    for k in range(max(wanted) + 1):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y, _ = simulate(rng, D.A320_RECTS, lam, d, cn0, t0)
        if k in wanted:
            det = D.detect(t, y, lam, T_INT)
            assert det.detected
            off += abs(math.log(det.alpha_per_s / alpha)) > 0.15
    assert off <= 1, f"{off} of 5 chirp rates off by more than 15 % in alpha"


def test_whole_range_bank_second_start_where_the_bank_is_flat():
    # The A320 at 2 km, L1, 35 dB-Hz, with the stated prior (|acc| <= 3 m/s^2 from 150 m/s):
    # trials 180 and 296 of seed 2350 (docs/detection_history.md "Session 9"), where the
    # whole-range bank's one-term objective is flat over the chirp rate (9.5 to 10.8 from
    # 0.83 to 2.47 x the true alpha) and its best, the top of the grid, is out of the joint
    # scan's reach: one start ended 9.7 and -10.9 CRLB off, one-term fits 40 and 34 noise
    # variances less likely than the fit from the truth. The second start
    # (`WHOLE_SECOND_START`) ends both within 2 CRLB (measured 1.51 and 1.75) with two
    # terms. Truth: the simulation's crossing time, the bound on t0 +- 2 s
    lam, d, cn0 = L1, 2e3, 35.0
    crlb = bound(D.A320_RECTS, lam, d, cn0)
    rng = np.random.default_rng(2350)
    for k in range(297):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y, _ = simulate(rng, D.A320_RECTS, lam, d, cn0, t0)
        if k in (180, 296):
            det = D.detect(t, y, lam, T_INT, max_accel_mps2=3.0,
                           speed_range_mps=(150.0, 350.0))
            assert det.detected and det.n_terms == 2
            assert abs(det.time_s - t0) < 2.0 * crlb, (k, (det.time_s - t0) / crlb)


def test_noiseless_accelerating_crossing():
    # 50 m/s^2 along the track at 350 m/s (the paper's scenario), 7 km: x = alpha tau +
    # beta tau^2, beta = alpha acc / (2 v); the crossing is the centre's, t0
    rng = np.random.default_rng(2)
    t0 = 4.871234
    for rects, lam in ((D.A320_RECTS, L1), (D.A320_RECTS, B3)):
        t, y, _ = simulate(rng, rects, lam, 7e3, 45.0, t0, noise=False, v=350.0, accel=50.0)
        det = D.detect(t, y, lam, T_INT)
        assert det.detected
        crlb = bound(rects, lam, 7e3, 45.0, v=350.0, accel=50.0)
        assert abs(det.time_s - t0) < 1e-2 * crlb
        assert det.accel_over_v_per_s == pytest.approx(50.0 / 350.0, rel=1e-3)


def test_amplitude_only_reaches_its_own_bound():
    n = 16
    err, sig, pd, sig_f = _monte_carlo(D.A320_RECTS, L1, 7e3, 45.0, n, 21,
                                       amplitude_only=True)
    assert pd == 1.0
    crlb_amp = bound(D.A320_RECTS, L1, 7e3, 45.0, amplitude_only=True)
    assert crlb_amp > bound(D.A320_RECTS, L1, 7e3, 45.0)
    _assert_efficient(err, sig_f, crlb_amp, n)


@pytest.mark.parametrize("cn0, n_min, tol_db", [(35.0, 5, 0.15), (40.0, 10, 0.1)])
def test_amplitude_only_cn0_is_rice_corrected(cn0, n_min, tol_db):
    """|y| = |u + w| is Rician: the fit's 2 var|y| underestimates sigma^2 and its p^2
    overestimates |u|^2 (`_rice_corrected`: the exact moments). Truth: the simulated C/N0
    (L1 A320 at 2 km, 10 records a point; at 35 dB-Hz, 5 dB a sample, about two in three
    detected amplitude-only): the reported C/N0's mean within tol_db of it (its scatter,
    0.14 dB a record at 35 and 0.08 at 40: 2.4 to 4 standard errors), noise_var within 3 %.
    The 35 dB-Hz point tells the exact correction from the second order; at 40 the two
    differ by less than tol_db.
    Measured on 2 x 20 records: -0.02 / +0.00 dB at 35, -0.04 / -0.04 dB at 40; the
    second-order correction before it +0.42 / +0.43 and +0.03 / +0.04, without any +1.17
    and +0.28 (session 6)."""
    rng = np.random.default_rng(7 if cn0 == 40.0 else 8)
    bias, nv = [], []
    for _ in range(10):
        t, y, _ = simulate(rng, D.A320_RECTS, L1, 2e3, cn0, 5.0 + rng.uniform(-0.5, 0.5))
        det = D.detect(t, np.abs(y), L1, T_INT, amplitude_only=True)
        if det.detected and math.isfinite(det.cn0_dbhz):
            bias.append(det.cn0_dbhz - cn0)
            nv.append(det.noise_var / sigma2(cn0))
    assert len(bias) >= n_min
    assert abs(np.mean(bias)) < tol_db, np.mean(bias)
    assert np.mean(nv) == pytest.approx(1.0, abs=0.03)


def test_rice_moments_are_exact():
    # `_rice_mean` and `_rice_var` against scipy.stats.rice (b = A / sigma_r, sigma_r^2 =
    # sigma^2 / 2), at the table's nodes and between them (30, 250), and the inverse
    # `_rice_K`; `_rice_corrected` on a constant amplitude returns the sigma^2 and A^2 whose
    # moments they are (the Rayleigh limit K = 0 too)
    from scipy import stats
    for K in (0.0, 0.3, 3.16, 10.0, 30.0, 100.0, 250.0):
        sr = math.sqrt(0.5)  # sigma = 1
        if K == 0.0:  # Rayleigh (scipy's rice warns at b = 0)
            mean, var = sr * math.sqrt(math.pi / 2), (4 - math.pi) / 2 * sr ** 2
        else:
            mean, var = stats.rice.stats(math.sqrt(K) / sr, scale=sr, moments="mv")
        mean, var = float(mean), float(var)
        assert D._rice_mean(K) == pytest.approx(mean, rel=1e-10)
        assert D._rice_var(mean) == pytest.approx(var, rel=1e-5)
        assert D._rice_K(mean) == pytest.approx(K, rel=1e-5, abs=1e-9)
        s2, A2 = 0.02, 0.02 * K  # sigma^2 = 0.02: E|y| and var|y| scale with sigma
        m = np.full(100, math.sqrt(s2) * mean)
        got_s2, got_A2 = D._rice_corrected(2 * s2 * var, m, m)
        assert got_s2 == pytest.approx(s2, rel=1e-5)
        assert got_A2 == pytest.approx(A2, rel=1e-4, abs=1e-12)
    # a shadow: half the samples at K = 1 and half at K = 30 (sigma^2 = 0.02), the direct
    # path at K = 30: the mean of the two variances gives sigma^2 back, p gives A^2
    h1, h30 = D._rice_mean(1.0), D._rice_mean(30.0)
    v1, v30 = 1 + 1.0 - h1 ** 2, 1 + 30.0 - h30 ** 2
    m = math.sqrt(0.02) * np.r_[np.full(50, h1), np.full(50, h30)]
    got_s2, got_A2 = D._rice_corrected(0.02 * (v1 + v30), m, np.full(100, math.sqrt(0.02) * h30))
    assert got_s2 == pytest.approx(0.02, rel=1e-5)
    assert got_A2 == pytest.approx(0.6, rel=1e-4)
    # beyond the table (100 dB a sample): the asymptote, the power of a unit direct path
    assert D._rice_K(D._rice_mean(1e10)) == pytest.approx(1e10, rel=1e-9)
    assert D._rice_corrected(1e-10, np.ones(10), np.ones(10))[1] == pytest.approx(1.0, rel=1e-6)
    # not finite: NaN, not an exception
    assert all(math.isnan(v) for v in D._rice_corrected(0.02, np.r_[1.0, np.nan], np.ones(2)))


def test_residual_direct_phase_is_absorbed():
    # a slowly varying direct phase (0.5 rad offset, 0.05 rad/s drift, 0.2 rad wander at
    # 0.05 Hz): the fit's direct-path polynomial takes it; the bound is the one with the
    # direct path known (the extra nuisance costs < 0.5 %, test above)
    n = 12
    phase = lambda t: 0.5 + 0.05 * t + 0.2 * np.sin(2 * np.pi * 0.05 * t)  # noqa: E731
    err, sig, pd, sig_f = _monte_carlo(D.A320_RECTS, L1, 7e3, 45.0, n, 31, phase=phase)
    assert pd == 1.0
    _assert_efficient(err, sig_f, bound(D.A320_RECTS, L1, 7e3, 45.0), n)


def test_detection_map_on_request():
    rng = np.random.default_rng(4)
    t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 45.0, 5.0)
    det = D.detect(t, y, L1, T_INT, return_map=True, estimate=False)
    m = det.tf_map
    assert m.power.shape == (m.t_s.size, m.f_hz.size)
    assert m.power[:, m.used].size == det.n_cells
    # the strongest cell is the test's statistic, near the crossing
    i, _ = np.unravel_index(np.argmax(m.power[:, m.used]), m.power[:, m.used].shape)
    assert m.power[:, m.used].max() == pytest.approx(det.statistic)
    assert abs(m.t_s[i] - 5.0) < 0.5


# ---------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize("mutate, match", [
    (lambda t, y: (t, np.where(np.arange(y.size) == 7, np.nan, y)), "NaN"),
    (lambda t, y: (t[::-1], y), "increasing"),
    (lambda t, y: (t * (1 + 1e-3 * np.sin(t)), y), "uniform"),
    (lambda t, y: (t, y[:-1]), "shape"),
    (lambda t, y: (t, y.real), "amplitude_only"),
    (lambda t, y: (t, y.reshape(2, -1)), "1-D"),
    (lambda t, y: (t[:32], y[:32]), "too few"),
])
def test_bad_input_raises_a_named_error(mutate, match):
    rng = np.random.default_rng(0)
    t, y = _noise_channel(rng, 45.0, False, False, False)
    tt, yy = mutate(t, y)
    with pytest.raises(ValueError, match=match):
        D.detect(tt, yy, L1, T_INT)


def test_bad_parameters_raise():
    rng = np.random.default_rng(0)
    t, y = _noise_channel(rng, 45.0, False, False, False)
    with pytest.raises(ValueError, match="p_fa"):
        D.detect(t, y, L1, T_INT, p_fa=0.0)
    with pytest.raises(ValueError, match="wavelength_m"):
        D.detect(t, y, -1.0, T_INT)
    with pytest.raises(ValueError, match="t_int_s"):
        D.detect(t, y, L1, 2e-3)


@pytest.mark.parametrize("kw, match", [
    (dict(window_s=math.inf), "window_s"), (dict(window_s=math.nan), "window_s"),
    (dict(p_fa="0.01"), "p_fa"), (dict(fit_half_window_s=0.0), "fit_half_window_s"),
    (dict(fit_half_window_s=0.01), "fit_half_window_s"),
    (dict(fit_half_window_s=math.nan), "fit_half_window_s"),
    (dict(distance_range_m=(0.0, 3e4)), "distance_range_m"),
    (dict(distance_range_m=(1e3, -3e4)), "distance_range_m"),
    (dict(speed_range_mps=(350.0, 30.0)), "speed_range_mps"),
    (dict(speed_range_mps=(math.nan, 350.0)), "speed_range_mps"),
    (dict(chirp_rate_range_hzps=(math.nan, 100.0)), "chirp_rate_range_hzps"),
    (dict(bit_period=20.7), "bit_period"), (dict(ridge_weak_z=-1.0), "ridge_weak_z"),
])
def test_bad_parameters_are_named_on_any_channel(kw, match):
    """Refused before the data is looked at, on a channel of noise alone too (these had
    given an OverflowError, a ZeroDivisionError or a TypeError, a message naming no
    parameter, a silent wrong answer (fit_half_window_s 0.01: 67 sigma off; bit_period 20.7
    cut to 20), or nothing at all where the test did not fire)."""
    rng = np.random.default_rng(0)
    t, y = _noise_channel(rng, 45.0, False, False, False)
    with pytest.raises(ValueError, match=match):
        D.detect(t, y, L1, T_INT, **kw)


def test_parameters_as_numpy_scalars_and_zero_thresholds_pass():
    """0-d numpy arrays and numpy scalars are numbers; a model-selection drop of 0 and a
    weak-ridge z of 0 are meaningful (always two terms, always the faint hypothesis)."""
    rng = np.random.default_rng(0)
    t, y = _noise_channel(rng, 45.0, False, False, False)
    for kw in (dict(p_fa=np.array(1e-3), window_s=np.array(0.256),
                    fit_half_window_s=np.float32(2.0), ridge_min_z=np.array(8.0)),
               dict(model_select_chi2=0.0, ridge_weak_z=0.0)):
        assert not D.detect(t, y, L1, T_INT, **kw).detected


def test_direct_phase_span_flags_a_residual_doppler():
    """A residual Doppler fd on the direct path turns its phase by 2 pi fd T over the
    record's detection windows (T = 9.984 s here): reported within 0.1 rad of that at
    45 dB-Hz, above DIRECT_PHASE_SPAN_RAD from 0.03 Hz (where noise alone is detected at
    p_fa 0.01 in 20 of 20 channels, measured), below it without one; NaN for |y|."""
    rng = np.random.default_rng(4)
    t, y = _noise_channel(rng, 45.0, False, False, False)
    T = 39 * 256 * T_INT
    for fd in (0.0, 0.03, 0.05):
        d = D.detect(t, y * np.exp(2j * np.pi * fd * t), L1, T_INT, estimate=False)
        assert abs(d.direct_phase_span_rad - 2 * np.pi * fd * (T - 256 * T_INT)) < 0.1, fd
        assert (d.direct_phase_span_rad > D.DIRECT_PHASE_SPAN_RAD) == (fd > 0), fd
    d = D.detect(t, np.abs(y), L1, T_INT, amplitude_only=True, estimate=False)
    assert np.isnan(d.direct_phase_span_rad)


def test_uniform_time_axis_checked_at_gps_times():
    """A dropped sample (one 2 ms step) is refused on a time axis at 1e9 s as at 0 (the
    tolerance had been 1e-12 |t|, a whole millisecond there); the axis itself passes."""
    rng = np.random.default_rng(0)
    t, y = _noise_channel(rng, 45.0, False, False, False)
    for t0 in (0.0, 1e9):
        tt = t + t0
        D.detect(tt, y, L1, T_INT, estimate=False)
        tt = tt.copy()
        tt[500:] += T_INT
        with pytest.raises(ValueError, match="uniform"):
            D.detect(tt, y, L1, T_INT, estimate=False)


def test_bad_acceleration_limit_raises():
    rng = np.random.default_rng(0)
    t, y = _noise_channel(rng, 45.0, False, False, False)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="max_accel_mps2"):
            D.detect(t, y, L1, T_INT, max_accel_mps2=bad)
    with pytest.raises(ValueError, match="speed_range_mps"):
        D.detect(t, y, L1, T_INT, max_accel_mps2=3.0, speed_range_mps=(0.0, 350.0))
    with pytest.raises(ValueError, match="max_accel_mps2"):
        D.detect(t, y, L1, T_INT, max_accel_mps2="3")
    with pytest.raises(ValueError, match="chirp_slope"):
        D.detect(t, y, L1, T_INT, max_accel_mps2=3.0, chirp_slope=False)


@pytest.mark.parametrize("real, side", [(False, 1.0), (False, -1.0), (True, 1.0)])
def test_acceleration_limit_bounds_the_fit_and_is_optimal_on_it(real, side):
    # A noiseless K = 1 signature with x = alpha tau + beta tau^2, beta = alpha g / 2, fitted
    # with |acc / v| limited to half the truth's g: Levenberg-Marquardt ends on the limit
    # (beta = alpha g_max / 2 to 1e-9) at the minimum of the cost on it, which scipy's
    # least_squares finds independently on the model with beta tied to alpha there (t0 to
    # 1e-4 of its 1-sigma at 45 dB-Hz, the cost to 1e-6). On t0 +- 0.5 s the truth is
    # 0.26 u from the limit (u = 1 / (alpha W^3), the spacing of the likelihood's side
    # minima along beta): one basin
    from scipy.optimize import least_squares

    t = np.arange(4500, 5501) * T_INT
    t0, alpha, xi, g = 5.0, 14.5, 1.5, 0.04 * side
    fit = D._Fit(t, t0, 0.5, 1, 2, real, slope=True)
    direct = [1.0, 0, 0] if real else [1.0, 0, 0, 0, 0, 0]
    th_true = D._theta(alpha, [xi], [0.3 + 0.1j], direct, 0.5 * alpha * g)
    y = fit.eval(th_true, jac=False)[0]
    start = th_true.copy()
    start[0] += 2e-3
    start[1] *= 1.002
    start[-1] = 0.0
    tok = D._ACCEL_RATIO.set(0.5 * abs(g))
    try:
        f2 = D._Fit(t, t0, 0.5, 1, 2, real, slope=True)
        th, cost, _ = D._lm(f2, y, start, max_iter=200, t0_tol=1e-6)
    finally:
        D._ACCEL_RATIO.reset(tok)
    c = 0.25 * g  # the limit on the truth's side
    assert th[-1] == pytest.approx(c * th[1], rel=1e-9)

    def res(p):
        m = fit.eval(np.r_[p, c * p[1]], jac=False)[0]
        return np.r_[(y - m).real, (y - m).imag]

    ref = least_squares(res, start[:-1], x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    sigma_t0 = D.crossing_time_crlb(lambda tt, tc: D.signature(tt, tc, alpha, [xi],
                                                               [0.3 + 0.1j]),
                                    t - t0, 45.0, T_INT, window_s=0.5)
    assert abs(th[0] - ref.x[0]) < 1e-4 * sigma_t0
    assert cost == pytest.approx(2 * ref.cost, rel=1e-6)
    assert cost > 1e-6 * float(np.vdot(y, y).real) / y.size  # the limit binds: no exact fit


def test_acceleration_limit_inactive_gives_the_unlimited_detection():
    # a clear A320 at 7 km, 45 dB-Hz, accelerating at 2 m/s^2 at 250 m/s (acc / v 0.008 /s)
    # with the limit stated well above it (3 m/s^2 from 150 m/s: 0.02 /s): the limit never
    # binds, so the time is the unlimited detection's (within 0.05 of its sigma: the
    # limited search visits fewer acceleration steps) and the fit's acc / v is inside it
    rng = np.random.default_rng(31)
    for _ in range(3):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 45.0, t0, v=250.0, accel=2.0)
        free = D.detect(t, y, L1, T_INT)
        lim = D.detect(t, y, L1, T_INT, max_accel_mps2=3.0, speed_range_mps=(150.0, 350.0))
        assert free.detected and lim.detected
        assert abs(lim.accel_over_v_per_s) <= 0.9 * 0.02 and not lim.accel_at_limit
        assert abs(lim.time_s - free.time_s) <= 0.05 * free.sigma_fisher_s
        assert abs(free.time_s - t0) < 4 * free.sigma_s


def test_acceleration_limit_binds_on_a_target_beyond_it():
    # the same A320 at 50 m/s^2 and 350 m/s (acc / v 0.143 /s) with the limit stated at
    # 3 m/s^2 from 150 m/s (0.02 /s): the fit's acc / v is held on the limit, not beyond
    rng = np.random.default_rng(32)
    t0 = 5.0 + rng.uniform(-0.5, 0.5)
    t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 45.0, t0, v=350.0, accel=50.0)
    free = D.detect(t, y, L1, T_INT)
    lim = D.detect(t, y, L1, T_INT, max_accel_mps2=3.0, speed_range_mps=(150.0, 350.0))
    assert free.accel_over_v_per_s == pytest.approx(50.0 / 350.0, rel=0.05)
    assert lim.accel_over_v_per_s == pytest.approx(0.02, rel=1e-6)
    assert lim.accel_at_limit and not free.accel_at_limit


def _slow_record(rects, lam, d, cn0, k):
    """Trial k of the slow test's Monte Carlo at (d, cn0) (`_monte_carlo`'s seed and draws,
    no bits): (t, y, t0)."""
    rng = np.random.default_rng(int(cn0 * 10 + d))
    for _ in range(k + 1):
        t0 = 5.0 + rng.uniform(-0.5, 0.5)
        t, y, _ = simulate(rng, rects, lam, d, cn0, t0)
    return t, y, t0


def test_the_hypothesis_box_holds_a_search_that_ends_beyond_it():
    # The faint plate at 7 km, L1, 49 dB-Hz (constant speed), trial 56 of the slow test's
    # records: the free search (accel_box_per_s=None) ends at acc / v -0.285 / s, 57 m/s^2,
    # outside the acceleration scan's 0.2 / s, 7.2 CRLB early. By default it is re-run held
    # to the box, exactly as a stated max_accel_mps2 of 6 m/s^2 from 30 m/s (0.2 / s), and
    # ends inside it, within 2 CRLB of the truth (measured -0.89 CRLB, acc / v -0.001).
    # Trial 3, whose free search ends inside the box, is the free search's bit for bit.
    # (On the slow test's 100 records this took the point from 1.72 to 1.52 CRLB;
    # docs/detection.md, "Between the grid's points".)
    lam = L1
    crlb = bound(D.PLATE_40X5_RECTS, lam, 7e3, 49.0)
    t, y, t0 = _slow_record(D.PLATE_40X5_RECTS, lam, 7e3, 49.0, 56)
    free = D.detect(t, y, lam, T_INT, accel_box_per_s=None)
    held = D.detect(t, y, lam, T_INT)
    assert free.detected and abs(free.accel_over_v_per_s) > 0.2  # (the record's premise)
    assert abs(free.time_s - t0) > 5 * crlb
    assert abs(held.accel_over_v_per_s) <= 0.2 * (1 + 1e-9)
    assert abs(held.time_s - t0) < 2 * crlb
    same = D.detect(t, y, lam, T_INT, max_accel_mps2=6.0)
    assert (held.time_s, held.sigma_s, held.accel_at_limit) == \
        (same.time_s, same.sigma_s, same.accel_at_limit)
    t, y, t0 = _slow_record(D.PLATE_40X5_RECTS, lam, 7e3, 49.0, 3)
    free, held = (D.detect(t, y, lam, T_INT, accel_box_per_s=b) for b in (None, 0.2))
    assert abs(free.accel_over_v_per_s) < 0.2
    for f in dataclasses.fields(D.Detection):
        a, b = getattr(held, f.name), getattr(free, f.name)
        assert a is b if a is None else np.array_equal(a, b, equal_nan=True), f.name
    for bad in (0.0, -0.2, math.nan, "0.2", True):
        with pytest.raises(ValueError, match="accel_box_per_s"):
            D.detect(t, y, lam, T_INT, accel_box_per_s=bad)


def test_acceleration_limit_of_zero_is_the_constant_speed_fit():
    # max_accel_mps2=0 holds beta at 0 on the limit: the fit, its sigma (the information
    # of the model with beta tied there, the degrees of freedom without beta) and its time
    # are the constant-speed fit's (chirp_slope=False) where both end at the same minimum,
    # a clear A320 at 7 km, 50 dB-Hz
    rng = np.random.default_rng(33)
    t0 = 5.0 + rng.uniform(-0.5, 0.5)
    t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 50.0, t0)
    cs = D.detect(t, y, L1, T_INT, chirp_slope=False)
    z = D.detect(t, y, L1, T_INT, max_accel_mps2=0.0)
    assert z.accel_at_limit and z.beta_per_s2 == 0.0
    assert abs(z.time_s - cs.time_s) <= 1e-3 * cs.sigma_fisher_s
    assert z.sigma_fisher_s == pytest.approx(cs.sigma_fisher_s, rel=1e-3)


# ---------------------------------------------------------------------------------------------
# slow: the thorough Monte Carlo (numbers in docs/detection.md)

SLOW_CASES = [("gps-l1ca", "A320", 2e3), ("gps-l1ca", "A320", 7e3), ("gps-l1ca", "A320", 10e3),
              ("gps-l1ca", "plate", 7e3), ("bds-b3i", "A320", 2e3), ("bds-b3i", "A320", 7e3),
              ("bds-b3i", "A320", 10e3), ("bds-b3i", "plate", 7e3)]


# where the detector is claimed efficient (C/N0 from, dB-Hz; None: nowhere up to 50 dB-Hz),
# from the measured table in docs/detection.md (below: the search's and the ambiguity's
# threshold, explained there)
CLAIMED_FROM = {("gps-l1ca", "A320", 2e3): 40.0, ("gps-l1ca", "A320", 7e3): 40.0,
                ("gps-l1ca", "A320", 10e3): 40.0, ("gps-l1ca", "plate", 7e3): 50.0,
                ("bds-b3i", "A320", 2e3): 40.0, ("bds-b3i", "A320", 7e3): 40.0,
                ("bds-b3i", "A320", 10e3): 40.0, ("bds-b3i", "plate", 7e3): 50.0}


@pytest.mark.slow
@pytest.mark.parametrize("sig, name, d", SLOW_CASES)
def test_efficiency_thorough(sig, name, d):
    # 100 trials per C/N0 (run with -s for the table); efficiency asserted where claimed,
    # the detection probability everywhere
    rects = D.A320_RECTS if name == "A320" else D.PLATE_40X5_RECTS
    lam = signals.get(sig).wavelength_m
    claimed = CLAIMED_FROM[(sig, name, d)]
    n = 100
    for cn0 in (30.0, 35.0, 40.0, 45.0, 50.0):
        amb = []
        err, sig_s, pd, sig_f = _monte_carlo(rects, lam, d, cn0, n, int(cn0 * 10 + d),
                                             index=amb)
        crlb = bound(rects, lam, d, cn0)
        if err.size:
            rmse = np.sqrt(np.mean(err ** 2))
            n_out = int(np.sum(np.abs(err) > 5 * crlb))
            print(f"\n{sig} {name} {d / 1e3:.0f} km {cn0:.0f} dB-Hz: pd {pd:.2f} CRLB "
                  f"{crlb * 1e3:.3f} ms RMSE/CRLB {rmse / crlb:.2f} bias/CRLB "
                  f"{np.mean(err) / crlb:+.2f} sigma_fisher/CRLB "
                  f"{np.sqrt(np.mean(sig_f ** 2)) / crlb:.2f} RMSE/RMS(sigma_s) "
                  f"{rmse / np.sqrt(np.mean(sig_s ** 2)):.2f} |err| <= 2 sigma_s "
                  f"{np.mean(np.abs(err) <= 2 * sig_s):.2f} |err| > 5 CRLB: {n_out} "
                  f"median ambiguity index {np.median(amb):.3f}")
        else:
            print(f"\n{sig} {name} {d / 1e3:.0f} km {cn0:.0f} dB-Hz: pd {pd:.2f}")
        # the detected fraction against the test's probability from the noiseless signal
        # (`detection_probability`, over the trials' crossing times), 4 binomial sigmas (at
        # least 0.04): a detection that regressed fails here, not silently below pd 0.9
        p_pred = _predicted_pd(rects, lam, d, cn0)
        assert abs(pd - p_pred) <= 4 * math.sqrt(max(p_pred * (1 - p_pred), 0.01) / n), \
            f"pd {pd:.2f}, predicted {p_pred:.2f}"
        if claimed is not None and cn0 >= claimed:
            _assert_efficient(err, sig_f, crlb, err.size)


def _predicted_pd(rects, lam, d, cn0, n_t0=64):
    """The max-cell test's detection probability averaged over crossing times spread
    evenly over the slow tests' 5 +- 0.5 s (`detection_probability`)."""
    t = np.arange(int(round(10.0 / T_INT))) * T_INT
    t0s = 4.5 + (np.arange(n_t0) + 0.5) / n_t0
    return float(np.mean([D.detection_probability(
        t, 1 + D.planform_field(t, t0, rects, lam, d, V), T_INT, cn0) for t0 in t0s]))


ACCEL_CASES = [("gps-l1ca", "A320", 7e3, 350.0, 50.0), ("bds-b3i", "A320", 7e3, 350.0, 50.0),
               ("gps-l1ca", "A320", 7e3, 250.0, 2.0), ("bds-b3i", "A320", 7e3, 250.0, 2.0),
               ("gps-l1ca", "plate", 7e3, 350.0, 50.0)]


# where the accelerating cases are claimed efficient (C/N0 from, dB-Hz; None: nowhere up to
# 50 dB-Hz), from the measured table in docs/detection.md ("Along-track acceleration": at
# 45 dB-Hz the B3I 350 m/s one's likelihood; the L1 A320's side minima along beta are
# handled by the final fit's walk along beta)
ACCEL_CLAIMED_FROM = {("gps-l1ca", "A320", 350.0): 45.0, ("bds-b3i", "A320", 350.0): 50.0,
                      ("gps-l1ca", "A320", 250.0): 45.0, ("bds-b3i", "A320", 250.0): 45.0,
                      ("gps-l1ca", "plate", 350.0): None}


@pytest.mark.slow
@pytest.mark.parametrize("sig, name, d, v, acc", ACCEL_CASES)
def test_accelerating_thorough(sig, name, d, v, acc):
    # along-track acceleration: against the bound with the acceleration a nuisance;
    # asserted where claimed (pd >= 0.9 and efficient there)
    rects = D.A320_RECTS if name == "A320" else D.PLATE_40X5_RECTS
    lam = signals.get(sig).wavelength_m
    n = 40
    for cn0 in (45.0, 50.0):
        err, sig_s, pd, sig_f = _monte_carlo(rects, lam, d, cn0, n, int(cn0 * 10 + acc),
                                             v=v, accel=acc)
        crlb = bound(rects, lam, d, cn0, v=v, accel=acc)
        c0 = bound(rects, lam, d, cn0, v=v, accel=acc, accel_free=False)
        rmse = np.sqrt(np.mean(err ** 2))
        print(f"\n{sig} {name} {d / 1e3:.0f} km v {v:.0f} a {acc:.0f} {cn0:.0f} dB-Hz: pd "
              f"{pd:.2f} CRLB(a free) {crlb * 1e3:.3f} ms (a known {c0 * 1e3:.3f}) RMSE/CRLB "
              f"{rmse / crlb:.2f} bias/CRLB {np.mean(err) / crlb:+.2f} sigma_fisher/CRLB "
              f"{np.sqrt(np.mean(sig_f ** 2)) / crlb:.2f} RMSE/RMS(sigma_s) "
              f"{rmse / np.sqrt(np.mean(sig_s ** 2)):.2f}")
        claimed = ACCEL_CLAIMED_FROM[(sig, name, v)]
        if claimed is not None and cn0 >= claimed:  # (the claim: detected, and efficient)
            assert pd >= 0.9, f"pd {pd:.2f} where claimed"
            _assert_efficient(err, sig_f, crlb, err.size)


@pytest.mark.slow
@pytest.mark.parametrize("sig, d", [("gps-l1ca", 7e3), ("bds-b3i", 2e3)])
def test_amplitude_only_thorough(sig, d):
    lam = signals.get(sig).wavelength_m
    n = 60
    for cn0 in (40.0, 45.0, 50.0):
        err, sig_s, pd, sig_f = _monte_carlo(D.A320_RECTS, lam, d, cn0, n,
                                             int(cn0 * 10 + d) + 1, amplitude_only=True)
        crlb = bound(D.A320_RECTS, lam, d, cn0, amplitude_only=True)
        rmse = np.sqrt(np.mean(err ** 2))
        print(f"\n|y| {sig} A320 {d / 1e3:.0f} km {cn0:.0f} dB-Hz: pd {pd:.2f} CRLB(|y|) "
              f"{crlb * 1e3:.3f} ms RMSE/CRLB {rmse / crlb:.2f} bias/CRLB "
              f"{np.mean(err) / crlb:+.2f} RMSE/RMS(sigma_s) "
              f"{rmse / np.sqrt(np.mean(sig_s ** 2)):.2f}")
        if cn0 >= 45.0:
            _assert_efficient(err, sig_f, crlb, err.size)


def _bench_tool(name):
    import importlib.util
    import sys
    from pathlib import Path
    bench = Path(__file__).resolve().parents[1] / "benchmarks"
    saved = list(sys.path)  # the tools put the repository and benchmarks/ on the path
    sys.path.insert(0, str(bench))  # exact_model_ml imports detect_oracle
    try:
        spec = importlib.util.spec_from_file_location(name, bench / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
    finally:
        sys.path[:] = saved
    return mod


@pytest.mark.slow
@pytest.mark.parametrize("sig, name, d_km, cn0", [("gps-l1ca", "A320", 2.0, 35.0),
                                                  ("bds-b3i", "A320", 2.0, 35.0),
                                                  ("gps-l1ca", "plate", 7.0, 45.0),
                                                  ("bds-b3i", "plate", 7.0, 45.0)])
def test_search_close_to_the_likelihood_oracle(sig, name, d_km, cn0):
    # where the criterion is unmet (the likelihood's threshold region;
    # docs/detection_history.md, "Session 4"): the fit from the truth is efficient (the
    # bound is right locally: 0.99 to 1.12 measured; allowed 1.3, over 2.5 standard errors
    # of 100 trials above), and the
    # detector is within 1.35 x the oracle, the more likely of its minimum and the truth's
    # (measured 1.14 to 1.24: the search's loss on top of the likelihood's threshold).
    # The reported sigma takes the side minima in (session 5): RMSE / RMS(sigma_s) within
    # 0.7 to 1.5 (measured 1.12 to 1.33; with the local sigma alone 1.87 to 2.20) and at
    # least 80 % of the errors within 2 sigma_s (measured 0.84 to 0.91)
    r = _bench_tool("detect_oracle").evaluate(sig, name, d_km, cn0, trials=100)
    rmse = {k: float(np.sqrt(np.mean(r[k] ** 2))) for k in ("det", "truth", "oracle")}
    calib = rmse["det"] / float(np.sqrt(np.mean(r["sigma"] ** 2)))
    cover = float(np.mean(np.abs(r["det"]) <= 2 * r["sigma"]))
    print(f"\noracle {sig} {name} {d_km:g} km {cn0:g} dB-Hz: pd {r['pd']:.2f} detector "
          f"{rmse['det']:.2f} from the truth {rmse['truth']:.2f} oracle {rmse['oracle']:.2f} "
          f"RMSE/RMS(sigma_s) {calib:.2f} within 2 sigma_s {cover:.2f}")
    assert r["pd"] >= 0.9
    assert rmse["truth"] <= 1.3
    assert rmse["det"] <= 1.35 * rmse["oracle"]
    assert 0.7 <= calib <= 1.5 and cover >= 0.8


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["gps-l1ca", "bds-b3i"])
def test_stated_acceleration_prior_at_the_a320_threshold_points(sig):
    # The A320 at 2 km, 35 dB-Hz (pd >= 0.9, the criterion unmet without a prior): with an
    # airliner's stated prior, |acc| <= 3 m/s^2 from 150 m/s (`detect`'s max_accel_mps2;
    # docs/detection_history.md "Session 9"), on the slow test's records (acc = 0, inside it):
    # the fit from the truth, with the same limit, is still efficient (allowed 1.3 as in
    # `test_search_close_to_the_likelihood_oracle`); the oracle (the more likely of the
    # detector's minimum and the truth's) meets the criterion, RMSE <= 1.5 CRLB (measured
    # 1.47 and 1.37 on these 100, the L1 one close to the line; 1.44 and 1.29 on 400); the
    # detector is within 1.35 x the oracle (1.03 and 1.10 here, 1.28 and 1.17 on 400: the
    # search's loss) and at least 10 % better than without the prior on the same records
    # (1.52 against 1.83, 1.51 against 2.04); the fit from the truth 1.11 and 1.09
    O = _bench_tool("detect_oracle")
    r = O.evaluate(sig, "A320", 2.0, 35.0, trials=100, max_accel=3.0, min_speed=150.0)
    free = O.evaluate(sig, "A320", 2.0, 35.0, trials=100)
    rmse = {k: float(np.sqrt(np.mean(r[k] ** 2))) for k in ("det", "truth", "oracle")}
    rmse_free = float(np.sqrt(np.mean(free["det"] ** 2)))
    print(f"\nstated prior {sig} A320 2 km 35 dB-Hz: pd {r['pd']:.2f} detector "
          f"{rmse['det']:.2f} (without the prior {rmse_free:.2f}) from the truth "
          f"{rmse['truth']:.2f} oracle {rmse['oracle']:.2f}")
    assert r["pd"] >= 0.9
    assert rmse["truth"] <= 1.3
    assert rmse["oracle"] <= 1.5
    assert rmse["det"] <= 1.35 * rmse["oracle"]
    assert rmse["det"] <= 0.9 * rmse_free


def test_exact_model_ml_tool_field_and_derivatives():
    # benchmarks/exact_model_ml.py's closed-form field is `planform_field` and its
    # derivatives along t0 and acc are the central differences' (to 1e-6 relative)
    ml = _bench_tool("exact_model_ml")
    t = np.arange(3000, 7000) * T_INT
    for rects, d, acc in ((D.A320_RECTS, 2e3, 0.0), (D.PLATE_40X5_RECTS, 7e3, 3.0)):
        S, d0, da = ml.field(t, 5.0, rects, L1, d, V, acc)
        np.testing.assert_allclose(S, D.planform_field(t, 5.0, rects, L1, d, V, 0.0, acc),
                                   rtol=0, atol=1e-12)
        h0, ha = 1e-6, 1e-4
        n0 = (ml.field(t, 5.0 + h0, rects, L1, d, V, acc)[0]
              - ml.field(t, 5.0 - h0, rects, L1, d, V, acc)[0]) / (2 * h0)
        na = (ml.field(t, 5.0, rects, L1, d, V, acc + ha)[0]
              - ml.field(t, 5.0, rects, L1, d, V, acc - ha)[0]) / (2 * ha)
        assert np.max(np.abs(d0 - n0)) <= 1e-6 * np.max(np.abs(d0))
        assert np.max(np.abs(da - na)) <= 1e-6 * np.max(np.abs(da))


def test_exact_model_mmse_tool_grid_likelihood():
    # benchmarks/exact_model_mmse.py's log-likelihood over (acc, t0) from one FFT
    # cross-correlation a step of acc, upsampled: against (2 Re <y - 1, S> - |S|^2) / sigma^2
    # computed directly on the window, to 0.05 (nats; measured 0.02 off the sample grid
    # where the upsampling interpolates, 1e-9 on it); its maximum at the truth's grid point
    mm = _bench_tool("exact_model_mmse")
    rects, d, cn0 = D.PLATE_40X5_RECTS, 7e3, 45.0
    s2 = sigma2(cn0)
    t = np.arange(10000) * T_INT
    rng = np.random.default_rng(3)
    y = 1 + D.planform_field(t, 5.0123, rects, L1, d, V, 0.0, 1.5)
    y = y + np.sqrt(s2 / 2) * (rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    accs = np.array([-2.0, 0.0, 1.5])
    tg, L = mm.loglik_grid(t, y, rects, L1, d, V, accs, s2, 16)
    assert tg[0] >= mm.T0_PRIOR[0] and tg[-1] <= mm.T0_PRIOR[1]
    sel = (t >= mm.WIN[0] - 1e-9) & (t <= mm.WIN[1] + 1e-9)
    tw, r = t[sel], y[sel] - 1
    for i, a in enumerate(accs):
        for j in list(np.linspace(0, tg.size - 1, 9).astype(int)) + [int(np.argmin(
                np.abs(tg - 5.0123)))]:
            S = D.planform_field(tw, tg[j], rects, L1, d, V, 0.0, a)
            ell = (2 * np.vdot(S, r).real - np.vdot(S, S).real) / s2
            assert abs(L[i, j] - ell) <= 0.05, (a, tg[j], L[i, j], ell)
    i, j = np.unravel_index(np.argmax(L), L.shape)
    assert accs[i] == 1.5 and abs(tg[j] - 5.0123) < 5e-3


@pytest.mark.slow
def test_ml_of_the_bounds_own_model_misses_the_criterion_at_the_l1_plate():
    # where the criterion is unmet (the L1 plate at 7 km, 45 dB-Hz, pd 1.00): the
    # maximum-likelihood estimator of the bound's own model (planform, speed, distance,
    # gain and direct path known; t0 and the acceleration unknown; global search), on the
    # slow test's records, misses 1.5 CRLB by itself: measured 1.74 (90 % bootstrap 1.59 to
    # 1.88, the edge trials below counted as 0) on 200 trials, asserted: the interval's
    # lower end above 1.5. Its local fit from
    # the truth is efficient (measured 1.00; asserted <= 1.2, 3.5 standard errors of 200
    # trials above 1): the bound is right locally, the threshold is the likelihood's.
    # Trials whose most likely point is at the walk's end (2 of 200 measured, at +-25 and
    # +-40 u alike: the likelihood still rising along the valley) count with error 0, a
    # lower estimate of what a wider search gives (measured 1.74 with them and without).
    ml = _bench_tool("exact_model_ml")
    r = ml.evaluate("gps-l1ca", "plate", 7.0, 45.0, trials=200)
    e = np.where(r["edge"], 0.0, r["ml"])
    rm, lo, hi = ml.O.rmse_interval(e, np.random.default_rng(1))
    local = float(np.sqrt(np.mean(r["local"] ** 2)))
    print(f"\nexact-model ML, L1 plate 7 km 45 dB-Hz: RMSE/CRLB {rm:.2f} (90 % {lo:.2f} .. "
          f"{hi:.2f}; edge trials as 0), local from the truth {local:.2f}, at the walk's "
          f"edge {int(r['edge'].sum())}")
    assert lo > 1.5
    assert local <= 1.2
    assert r["edge"].sum() <= 6  # 3 %: a search wide enough for all but a few


@pytest.mark.slow
def test_false_alarm_rate_thorough():
    rng = np.random.default_rng(77)
    n, p_fa = 3000, 0.01
    hits = 0
    for k in range(n):
        t, y = _noise_channel(rng, rng.uniform(30, 50), k % 2 == 1, False, False)
        hits += D.detect(t, y, L1, T_INT, p_fa=p_fa, bit_period=20 if k % 2 else None,
                         estimate=False).detected
    band = 3 * np.sqrt(p_fa * (1 - p_fa) / n)
    print(f"\nfalse alarms: {hits} of {n} at p_fa {p_fa} (band +-{band:.4f})")
    assert abs(hits / n - p_fa) <= 3 * np.sqrt(p_fa * (1 - p_fa) / n)


def test_code_taper_of_the_tails():
    """The scattered path's code decorrelation: tau = kappa x^2 chips, kappa = f_chip /
    (4 f_carrier), against the excess path rho^2 / (2 d) over a chip c / f_chip computed
    directly; the taper's derivative against finite differences."""
    from fsrsim import signals

    sg = signals.get("bds-b3i")
    kappa = 0.25 * sg.chip_rate_hz / sg.carrier_hz
    lam, d = sg.wavelength_m, 7000.0
    rho = np.array([0.0, 300.0, 600.0, 650.0])
    x = rho * np.sqrt(2.0 / (lam * d))
    tau = rho**2 / (2 * d) / (signals.C_MPS / sg.chip_rate_hz)
    T, dT = D.code_taper(x, kappa)
    np.testing.assert_allclose(T, np.maximum(0.0, 1.0 - tau), rtol=1e-12, atol=1e-15)
    h = 1e-6
    num = (D.code_taper(x + h, kappa)[0] - D.code_taper(x - h, kappa)[0]) / (2 * h)
    np.testing.assert_allclose(dT[:3], num[:3], rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="code_chip_ratio"):
        D.detect(np.arange(100) * 1e-3, np.ones(100, complex), lam, 1e-3,
                         code_chip_ratio=2.0)


# ---------------------------------------------------------------------------------------------
# compiled kernels against their numpy twins


@pytest.mark.skipif(not D.HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("real", [False, True])
@pytest.mark.parametrize("K, slope, kappa", [(1, False, 0.0), (2, True, 0.0), (2, True, 2e-3)])
def test_compiled_fit_model_matches_its_numpy_twin(real, K, slope, kappa):
    # `_eval_kernel` (model, S, direct path, Jacobian, normal equations) against the
    # vectorised `_Fit._eval_numpy` on the same tabulated F: equal to rounding (1e-12)
    rng = np.random.default_rng(40 + K + 2 * real)
    t = np.arange(0.0, 4.0, T_INT)
    tok = D._TAPER_KAPPA.set(kappa)
    try:
        fit = D._Fit(t, 2.0, 2.0, K, 2, real, fast=True, slope=slope)
    finally:
        D._TAPER_KAPPA.reset(tok)
    th = np.concatenate([[0.01, 14.0], rng.uniform(0.2, 1.5, K), 0.1 * rng.normal(size=2 * K),
                         rng.normal(size=3 if real else 6), [0.3] if slope else []])
    got, want = fit._eval_compiled(th, True), fit._eval_numpy(th, True)
    for g, w in zip(got, want):
        assert g.shape == w.shape and g.dtype == w.dtype
        np.testing.assert_allclose(g, w, rtol=0, atol=1e-12 * np.max(np.abs(w)))
    # without the Jacobian (every trial step's path, `_hermite_F`): the same model, S and
    # direct path as with it, to the last bit, and the twin's to rounding
    got0, want0 = fit._eval_compiled(th, False), fit._eval_numpy(th, False)
    assert got0[1] is None and want0[1] is None
    for k in (0, 2, 3):
        np.testing.assert_array_equal(got0[k], got[k])
        np.testing.assert_allclose(got0[k], want0[k], rtol=0,
                                   atol=1e-12 * np.max(np.abs(want0[k])))
    # an argument of F beyond the table (alpha 40 /s: |x| up to 80): the kernel refuses and
    # `eval` falls back to the twin
    th_far = th.copy()
    th_far[1] = 40.0
    assert fit._eval_compiled(th_far, False) is None
    np.testing.assert_array_equal(fit.eval(th_far, jac=False)[0],
                                  fit._eval_numpy(th_far, False)[0])

    y = want[0] + 0.01
    r1, c1, A1, g1 = fit.linearise(th, y)
    fit.fast = False  # the twin path (same tabulated F: `fit.F` is fixed at construction)
    r2, c2, A2, g2 = fit.linearise(th, y)
    assert c1 == pytest.approx(c2, rel=1e-12)
    np.testing.assert_allclose(A1, A2, rtol=0, atol=1e-12 * np.max(np.abs(A2)))
    np.testing.assert_allclose(g1, g2, rtol=0, atol=1e-12 * np.max(np.abs(g2)))


@pytest.mark.skipif(not D.HAVE_NUMBA, reason="numba not installed")
def test_compiled_fresnel_table_matches_its_numpy_twin_and_the_exact_F():
    # inside the table the compiled look-up against its twin: the same look-ups and
    # arithmetic, so equal to the last bit (both signs, +-0, the table's last interval)
    tab, args = D._tables(), (D._F_X, D._F_H, 1.0 / D._F_H)
    edge = np.nextafter(D._F_X, 0.0)
    x = np.concatenate([np.linspace(-63.999, 63.999, 40001), [0.0, -0.0, edge, -edge]])
    for which in (0, 1):
        got = np.empty(x.size, complex)
        assert D._interp_kernel(x, tab, *args, which, D._as_pairs(got))
        np.testing.assert_array_equal(got, D._interp_numpy(which, x))
        np.testing.assert_array_equal(got, (D._F_fast, D._dF_fast)[which](x))
        sub = np.r_[np.arange(0, x.size - 4, 700), np.arange(x.size - 4, x.size)]
        py = np.empty((sub.size, 2))  # the kernel's source, run by the interpreter
        assert D._interp_kernel_py(x[sub], tab, *args, which, py)
        np.testing.assert_array_equal(py[:, 0] + 1j * py[:, 1], got[sub])
    # beyond the table (|x| >= 64, or not a number) the kernel refuses; `_F_fast` then
    # falls back to the twin, which takes the exact F there
    for bad in (D._F_X, -D._F_X, 70.0, np.nan, np.inf):
        assert not D._interp_kernel(np.array([1.0, bad]), tab, *args, 0, np.empty((2, 2)))
    wide = np.linspace(-70.0, 70.0, 20001)
    out = np.abs(wide) >= D._F_X
    np.testing.assert_array_equal(D._F_fast(wide)[out], D._F(wide[out]))
    np.testing.assert_array_equal(D._F_fast(wide)[~out], D._interp_numpy(0, wide[~out]))

    # the table's own error against the closed forms: cubic Hermite interpolation between
    # nodes h = 1/256 apart, F's error below h^4 max|d4F/dx4| / 384, whose leading term
    # for |x| >~ 1 is h^4 (pi |x|)^3 / 384 (4.9e-6 at |x| = 64, 8.1e-7 at 35; measured
    # 0.999 of it at |x| = 10); E's likewise h^4 (pi |x|)^4 / 384 (9.5e-6 at 20)

    x = np.linspace(-63.99, 63.99, 400001)
    h = D._F_H
    for lim in (64.0, 35.0, 10.0):
        inside = np.abs(x) < lim
        bound = h ** 4 * (np.pi * lim) ** 3 / 384
        err = np.abs(D._F_fast(x[inside]) - D._F(x[inside]))
        assert err.max() <= bound
        assert err.max() >= 0.5 * bound  # the bound is tight: the interpolation is cubic
    inside = np.abs(x) < 20.0
    assert np.abs(D._dF_fast(x[inside]) - D._dF(x[inside])).max() <= h ** 4 * (
        np.pi * 20.0) ** 4 / 384


@pytest.mark.skipif(not D.HAVE_NUMBA, reason="numba not installed")
def test_compiled_template_kernel_matches_its_numpy_twin():
    # `_G_kernel` (G = F(x + xi) - F(x - xi) in one pass, the searches' templates) against
    # `_G_numpy` (two `_F_fast` calls) on the same table: the same look-ups and arithmetic,
    # so equal to the last bit; beyond the table (|x +- xi| >= 64) the twin with the exact F
    rng = np.random.default_rng(41)
    xa = np.sort(rng.uniform(-40.0, 40.0, (5, 700)), axis=1)
    xis = rng.uniform(0.05, 3.0, (5, 4))
    tab, args = D._tables(), (D._F_X, D._F_H, 1.0 / D._F_H)
    got = np.empty((5, 4, 700), complex)
    assert D._G_kernel(xa, xis, tab, *args, D._as_pairs(got))  # the compiled path
    np.testing.assert_array_equal(got, D._G_numpy(xa, xis))
    np.testing.assert_array_equal(D._G_fast(xa, xis), got)
    np.testing.assert_array_equal(D._G_fast(xa[:1, :10], xis[:1, :2]),  # small: the twin
                                  got[:1, :2, :10])
    py = np.empty((2, 4, 50), complex)  # the kernel's source, run by the interpreter
    assert D._G_kernel_py(xa[:2, :50].copy(), xis[:2], tab, *args, D._as_pairs(py))
    np.testing.assert_array_equal(py, got[:2, :, :50])
    # one argument beyond the table, on either side: the kernel refuses (False), the twin
    for x_out, xi in ((D._F_X - 0.5, 1.0), (-D._F_X + 0.5, 1.0)):  # x + xi, x - xi out
        edge = np.array([[0.0, x_out]])
        assert not D._G_kernel(edge, np.array([[xi]]), tab, *args, np.empty((1, 1, 2, 2)))
    # each row its own half-lengths, against the table-free closed form to the table's error
    # (two look-ups at |x| <= 43: 2 h^4 (pi 43)^3 / 384 = 3e-6)
    want = D._F(xa[:, None, :] + xis[:, :, None]) - D._F(xa[:, None, :] - xis[:, :, None])
    np.testing.assert_allclose(got, want, rtol=0, atol=3e-6)
    # some arguments beyond the table: the twin, the exact F there (two look-ups near
    # |x| = 64, 2 x 4.9e-6, inside)
    wide = xa * 1.7
    np.testing.assert_array_equal(D._G_fast(wide, xis), D._G_numpy(wide, xis))
    np.testing.assert_allclose(D._G_fast(wide, xis), D._F(wide[:, None, :] + xis[:, :, None])
                               - D._F(wide[:, None, :] - xis[:, :, None]), rtol=0, atol=1e-5)


def test_matched_filter_direct_lags_equal_the_fft_correlation():
    # at most 64 lags the correlation is a matrix product, above it an FFT: same objective
    rng = np.random.default_rng(8)
    t = np.arange(10000) * T_INT
    for real in (False, True):
        y = 1 + D.planform_field(t, 5.01, D.A320_RECTS, L1, 7e3, V) + 0.1 * (
            rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
        y = np.abs(y) if real else y
        a = np.sqrt(2 / (L1 * 7e3)) * V
        sets = [(a * r, np.array([a * 0.094 * r])) for r in np.linspace(0.98, 1.02, 7)]
        direct = D._matched_filter(y, t, T_INT, real, 5.0, sets, 0.030, 1.5)  # 61 lags
        fft = D._matched_filter(y, t, T_INT, real, 5.0, sets, 0.0325, 1.5)  # 66 lags
        assert direct[:2] == fft[:2]
        assert direct[3] == pytest.approx(fft[3], rel=1e-9)


@pytest.mark.parametrize("real", [False, True])
def test_batched_pair_scan_equals_the_linear_fits(real):
    # `_pair_rss` (all alphas and half-length subsets in one batch) against `_Linear`'s
    # per-alpha least squares on the same samples: the same residual sums of squares
    rng = np.random.default_rng(9)
    t = np.arange(4000) * T_INT
    y = 1 + D.planform_field(t, 2.0, D.A320_RECTS, L1, 2e3, V) + 0.1 * (
        rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    y = np.abs(y) if real else y
    a = np.sqrt(2 / (L1 * 2e3)) * V
    alphas = a * np.array([0.97, 1.0, 1.02])
    xg, pidx = D._XI_SCAN[1]
    sel = np.abs(t - 2.0) <= 0.6
    rss1, rss2 = D._pair_rss(t[sel], y[sel], 2.0, 0.6, alphas, xg, pidx, 2, real)
    for k, al in enumerate(alphas):
        lin = D._Linear(t[sel], y[sel], 2.0, 0.6, al, xg, 2, real)
        np.testing.assert_allclose(rss2[k], lin.rss_many([list(p) for p in pidx]), rtol=1e-7)
        np.testing.assert_allclose(rss1[k], lin.rss_many([[i] for i in range(xg.size)]),
                                   rtol=1e-7)
    # and the scan lands on the true chirp rate (to its step) and the wing's half-length
    ps = D._pair_scan(y, t, T_INT, real, 2.0, 1.05 * a, 2, 0.1, 10, 2.0)
    assert abs(np.log(ps.alpha / a)) <= 0.01 and ps.beta == 0.0
    assert np.min(np.abs(np.log(ps.pair / ps.alpha / np.array([[0.094], [0.0125]])))) < 0.15


@pytest.mark.parametrize("real", [False, True])
def test_pair_scan_with_the_acceleration_axis(real):
    # the chirp-rate slope beta (x = alpha tau + beta tau^2) in `_pair_rss` against
    # `_Linear` with the same beta; and the scan with g = acc / v as a third axis finds an
    # A320 at 7 km, 350 m/s, 50 m/s^2 (g = 0.143 /s) to its step, and its two half-lengths
    rng = np.random.default_rng(19)
    t = np.arange(4000) * T_INT
    v, acc = 350.0, 50.0
    y = 1 + D.planform_field(t, 2.0, D.A320_RECTS, L1, 7e3, v, 0.0, acc) + 0.05 * (
        rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    y = np.abs(y) if real else y
    a = np.sqrt(2 / (L1 * 7e3)) * v
    alphas = a * np.array([0.99, 1.0, 1.01])
    betas = 0.5 * alphas * np.array([0.0, 0.1, 0.143])
    xg, pidx = D._XI_SCAN[2]
    sel = np.abs(t - 2.0) <= 0.5
    rss1, rss2 = D._pair_rss(t[sel], y[sel], 2.0, 0.5, alphas, xg, pidx, 2, real, betas)
    for k, (al, be) in enumerate(zip(alphas, betas)):
        lin = D._Linear(t[sel], y[sel], 2.0, 0.5, al, xg, 2, real, be)
        np.testing.assert_allclose(rss2[k], lin.rss_many([list(p) for p in pidx]), rtol=1e-7)
        np.testing.assert_allclose(rss1[k], lin.rss_many([[i] for i in range(xg.size)]),
                                   rtol=1e-7)
    R, n_a, xs, g_max, n_g, q = D.PAIR_SCAN_CLEAR
    ps = D._pair_scan(y, t, T_INT, real, 2.0, 1.01 * a, 2, R, n_a, 2.0, xs, g_max, n_g, q)
    g_step = q / (ps.alpha ** 2 * ps.W ** 3)
    assert abs(2 * ps.beta / ps.alpha - acc / v) <= g_step
    assert abs(np.log(ps.alpha / a)) <= R / n_a
    assert ps.drop > 25.0  # two terms
    lv = ps.pair / ps.alpha
    if real:  # |y| on 0.5 s: the wing (the fuselage's term is weak without the quadrature)
        assert np.min(np.abs(np.log(lv / (2.5 / v)))) < 0.35
    else:
        np.testing.assert_allclose(np.sort(lv), [2.5 / v, 18.8 / v], rtol=0.35)


def test_noiseless_prompt_without_a_target_is_not_detected():
    """A prompt of the direct path alone and no noise (1 + 0j, or a constant phase; complex
    and |y|): nothing is detected. Before, the residual was the input's rounding (1e-16 to
    1e-8), whose structure the max-cell test took for a signature: p = 0, detected on every
    pair, at 5 ms (found by a review helper, through a third party's clean test file)."""
    t = np.arange(10000) * T_INT
    for y in (np.ones(t.size, np.complex64), np.exp(0.3j) * np.ones(t.size),
              np.exp(0.3j) * np.ones(t.size, np.complex64)):
        d = D.detect(t, y, L1, T_INT)
        assert not d.detected and d.p_value == 1.0
    assert not D.detect(t, np.ones(t.size), L1, T_INT, amplitude_only=True).detected
    # a noiseless record with a target is still detected, at its crossing, down to one of
    # 1e-6 of the A320's field in complex128 and 1e-5 in complex64 (above their rounding)
    rng = np.random.default_rng(4)
    tt, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 45.0, 5.2, noise=False)
    d = D.detect(tt, y, L1, T_INT)
    assert d.detected and abs(d.time_s - 5.2) < 1e-6
    S = D.planform_field(tt, 5.2, D.A320_RECTS, L1, 7e3, V)
    for scale, kind in ((1e-6, np.complex128), (1e-5, np.complex64)):
        d = D.detect(tt, (1 + scale * S).astype(kind), L1, T_INT)
        assert d.detected and abs(d.time_s - 5.2) < 1e-6, (scale, kind)


def test_a_bit_longer_than_the_record_is_one_bit():
    """wipe_bits / bit_alignment with a bit period beyond the record (a file's bit_period_s
    of 1e6 s: 1e9 samples, whose alignments had been looped over, a hang): one bit, the same
    as a bit of the record's length."""
    rng = np.random.default_rng(5)
    t, y, _ = simulate(rng, D.A320_RECTS, L1, 7e3, 45.0, 5.0)
    assert D.bit_alignment(y, 10 ** 9) == 0
    w1, s1 = D.wipe_bits(y, 10 ** 9)
    w2, s2 = D.wipe_bits(y, y.size)
    np.testing.assert_array_equal(s1, s2)


def test_bound_of_an_integrating_correlator():
    """planform_model(t_int_s=T): S averaged over each interval, as a correlator integrating
    T outputs. Against an independent average (the trapezoid rule on 0.02 ms steps over
    each interval) to 1e-3 of the peak; at 1 ms the bound is within 1 % of the point model's
    (the instants are right there), at 20 ms it is above it (the fast tails are integrated
    away: 1.5 to 2 x for the A320 at 10 km, a review measured 1.70). The point model's bound
    does not depend on T at all."""
    t0 = 0.0
    for T, lo, hi in ((1e-3, 0.99, 1.01), (20e-3, 1.5, 2.0)):
        t = np.arange(-3.0, 3.0, T) + T / 2
        m = D.planform_model(D.A320_RECTS, L1, 10e3, V, t_int_s=T)
        fine = np.linspace(-0.5, 0.5, int(round(T / 2e-5)) + 1) * T
        S = D.planform_field((t[:, None] + fine[None, :]).ravel(), t0, D.A320_RECTS, L1, 10e3,
                             V).reshape(t.size, -1)
        w = np.full(fine.size, fine[1] - fine[0])  # (the trapezoid rule, numpy 1.26 too)
        w[[0, -1]] *= 0.5
        ref = S @ w / T
        got = m(t, t0)
        assert np.max(np.abs(got - ref)) < 1e-3 * np.max(np.abs(ref))
        point = D.crossing_time_crlb(D.planform_model(D.A320_RECTS, L1, 10e3, V), t, 45.0, T)
        mean = D.crossing_time_crlb(m, t, 45.0, T)
        assert lo < mean / point < hi, mean / point
    with pytest.raises(ValueError, match="t_int_s"):
        D.planform_model(D.A320_RECTS, L1, 10e3, V, t_int_s=0.0)
