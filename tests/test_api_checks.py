"""The library's public functions on input a researcher plausibly passes from a notebook
(found by a review helper in session 18): each had given a silent wrong answer, an obscure
numpy error or a ZeroDivisionError; now a ValueError (or GeometryError) naming what is
wrong, or the right answer."""

import math

import numpy as np
import pytest

from fsrsim import acquisition as A
from fsrsim import codes, detection as D, signals, synth, tracking
from fsrsim import scene as S
from fsrsim import simulate as sim
from fsrsim.estimators import GeometryError, estimate, single

L1 = signals.get("gps-l1ca").wavelength_m


def _record(cn0=45.0, seed=1, bits=True):
    t = (np.arange(10000) + 0.5) * 1e-3
    s = D.planform_field(t, 5.0, D.A320_RECTS, L1, 7000.0, 200.0)
    rng = np.random.default_rng(seed)
    sigma = math.sqrt(1 / (10 ** (cn0 / 10) * 1e-3))
    b = np.repeat(rng.choice([-1.0, 1.0], t.size // 20 + 1), 20)[: t.size] if bits else 1.0
    w = sigma / math.sqrt(2) * (rng.standard_normal(t.size) + 1j * rng.standard_normal(t.size))
    return t, b * (1 + s) + w


@pytest.mark.parametrize("bits", [True, False])
def test_detect_does_not_depend_on_the_prompts_scale(bits):
    """A prompt at 1e-14 of the normalised amplitude had given a "converged" fit with a
    sigma of 1e11 s (1e-12 without bits: not converged): the fits' absolute floors. The
    prompt is now brought to about 1 by a power of two: the same time and sigma at 1e-14,
    1e-12 and 1e8 as at 1 (to 1e-9 relative), and noise_var in the input's units."""
    t, y = _record(bits=bits)
    kw = dict(bit_period=20) if bits else {}
    ref = D.detect(t, y, L1, 1e-3, **kw)
    assert ref.detected and ref.converged
    for scale in (1e-14, 1e-12, 1e8):
        d = D.detect(t, y * scale, L1, 1e-3, **kw)
        assert d.detected and d.converged, scale
        assert d.time_s == pytest.approx(ref.time_s, rel=1e-9, abs=1e-9), scale
        assert d.sigma_s == pytest.approx(ref.sigma_s, rel=1e-6), scale
        assert d.noise_var == pytest.approx(ref.noise_var * scale ** 2, rel=1e-6), scale


def test_detect_takes_a_float32_time_axis_and_names_a_coarse_one():
    """float32 times of a 10 s record are uniform to 1e-6 s; they were refused as "not
    uniform". Where float32 cannot hold the spacing (|t| = 1e5 s: 7.8 ms steps against
    1 ms), the message says so; a dropped sample is still refused."""
    t, y = _record()
    t32 = t.astype(np.float32)
    d = D.detect(t32, y, L1, 1e-3, bit_period=20)
    ref = D.detect(t, y, L1, 1e-3, bit_period=20)
    assert d.detected and abs(d.time_s - ref.time_s) < 0.05 * ref.sigma_s
    with pytest.raises(ValueError, match="not uniform"):
        D.detect(np.delete(t32, 5000), np.delete(y, 5000), L1, 1e-3)
    with pytest.raises(ValueError, match="float32.*too coarse.*float64"):
        D.detect((1e5 + t).astype(np.float32), y, L1, 1e-3)


def test_wipe_bits_on_a_record_of_few_bits_and_its_arguments():
    """Fewer bits than smooth_bits (5) had crashed in numpy's broadcasting; an empty prompt
    was reported as a bad bit period; a bit period of 20.7 was taken as 20."""
    y = np.repeat([1.0, -1.0, 1.0, -1.0], 20).astype(complex) * np.exp(0.2j)
    _, signs = D.wipe_bits(y, 20)
    assert signs[::20].tolist() == [1, -1, 1, -1]
    with pytest.raises(ValueError, match="prompt is empty"):
        D.wipe_bits(np.zeros(0, complex), 20)
    with pytest.raises(ValueError, match="bit_period must be a whole number"):
        D.wipe_bits(y, 20.7)
    with pytest.raises(ValueError, match="t_int_s must be a finite time > 0"):
        D.samples_per_bit(0.02, 0.0)
    assert D.samples_per_bit(0.02, 1e-3) == 20


def test_signature_and_planform_field_check_their_arguments():
    """zip had silently dropped a half-length without a gain; a negative distance gave NaN
    and a zero wavelength a ZeroDivisionError."""
    t = np.linspace(-1, 1, 5)
    with pytest.raises(ValueError, match="same length"):
        D.signature(t, 0.0, 8.0, xi=[1.0, 2.0], c=[0.5])
    np.testing.assert_allclose(D.signature(t, 0.0, 8.0, [1.0, 2.0], [0.5, 0.25]),
                               D.signature(t, 0.0, 8.0, [1.0], [0.5])
                               + D.signature(t, 0.0, 8.0, [2.0], [0.25]), rtol=1e-12)
    for kw, name in (({"wavelength_m": L1, "d_m": -7000.0}, "d_m"),
                     ({"wavelength_m": 0.0, "d_m": 7000.0}, "wavelength_m")):
        with pytest.raises(ValueError, match=name):
            D.planform_field(t, 0.0, D.A320_RECTS, v_mps=200.0, **kw)


def test_bound_and_pd_refuse_what_detect_refuses():
    """crossing_time_crlb had returned NaN for a NaN C/N0 or a negative t_int_s and inf for
    t_int_s = 0; a 3-element window had failed to unpack; detection_probability took
    dc_degree = -1 (pd 1.0), which detect refuses."""
    t = (np.arange(10000) + 0.5) * 1e-3
    m = D.planform_model(D.A320_RECTS, L1, 7000.0, 200.0)
    assert D.crossing_time_crlb(m, t, 45.0, 1e-3, t0_s=5.0) > 0
    for kw, words in (({"cn0_dbhz": math.nan}, "cn0_dbhz"), ({"t_int_s": -1e-3}, "t_int_s"),
                      ({"t_int_s": 0.0}, "t_int_s"), ({"direct_degree": -1}, "direct_degree"),
                      ({"window_s": (1.0, 2.0, 3.0)}, "window_s")):
        args = dict(cn0_dbhz=45.0, t_int_s=1e-3, t0_s=5.0)
        args.update(kw)
        with pytest.raises(ValueError, match=words):
            D.crossing_time_crlb(m, t, **args)
    s = 1 + D.planform_field(t, 5.0, D.A320_RECTS, L1, 7000.0, 200.0)
    with pytest.raises(ValueError, match="dc_degree"):
        D.detection_probability(t, s, 1e-3, 30.0, dc_degree=-1)


def test_max_cell_law_arguments_and_its_threshold_at_small_p_fa():
    """n_cells of 0, -5 or 2.5 and a NaN statistic had given a ZeroDivisionError, p = 1
    or a truncation; the threshold's absolute tolerance left p_fa 2.4 % off at M = 2,
    p_fa = 1e-9, where P(g > eta / 2) = 2 - eta exactly (Fisher's law for two cells)."""
    for M in (0, -5, 2.5):
        with pytest.raises(ValueError, match="n_cells"):
            D.max_cell_p_value(5.0, M)
    with pytest.raises(ValueError, match="n_cells"):
        D.max_cell_threshold(0.01, 2.5)
    with pytest.raises(ValueError, match="statistic"):
        D.max_cell_p_value(math.nan, 100)
    for p_fa in (1e-9, 1e-3):
        eta = D.max_cell_threshold(p_fa, 2)
        assert 2.0 - eta == pytest.approx(p_fa, rel=1e-6)
        assert D.max_cell_p_value(eta, 2) == pytest.approx(p_fa, rel=1e-6)


def test_acquisition_refuses_nan_samples_a_bad_rate_and_no_prns():
    """One NaN sample had hidden every satellite (metric NaN, detected False); a sample
    rate in MHz, 0 or NaN gave a ZeroDivisionError; prns=[] searched all 32."""
    fs = 2.046e6
    n = int(fs * 5e-3)
    rng = np.random.default_rng(0)
    x = 0.3 * A.sampled_code("gps-l1ca", 7, fs, n, 300.0) * np.exp(
        2j * np.pi * 1500 * np.arange(n) / fs)
    x = (x + (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.sqrt(2)).astype(
        np.complex64)
    r = A.search(x, fs, "gps-l1ca", 7)
    assert r.detected and abs(r.doppler_hz - 1500.0) <= 250.0
    y = x.copy()
    y[5] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite.*index 5"):
        A.search(y, fs, "gps-l1ca", 7)
    for bad in (2.046, 0.0, math.nan):
        with pytest.raises(ValueError, match="fs_hz"):
            A.search(x, bad, "gps-l1ca", 7)
    with pytest.raises(ValueError, match="prns is empty"):
        A.acquire(x, fs, "gps-l1ca", prns=[])


def test_simulate_refuses_a_nan_cn0_and_a_zero_integration():
    """A NaN C/N0 at correlator fidelity had given prompts that were all NaN; t_int_s = 0
    a ZeroDivisionError."""
    sc = S.Scene(np.array([[100e3, 200e3, 20200e3]]), np.zeros((1, 3)),
                 np.array([[0, 0, 0.0]]), np.array([-500.0, 0, 2000.0]),
                 np.array([200.0, 0, 0]), np.zeros(3), S.a320_planform(), L1)
    with pytest.raises(ValueError, match="cn0_dbhz nan"):
        sim.simulate(sc, sim.SimSpec("gps-l1ca", (math.nan,), (5,), 1e-3, 6.0, 1),
                     ["T1"], ["R1"])
    with pytest.raises(ValueError, match="t_int_s 0.0"):
        sim.check_spec(sim.SimSpec("gps-l1ca", (45.0,), (5,), 0.0, 6.0, 1))
    sim.check_spec(sim.SimSpec("gps-l1ca", (math.inf,), (5,), 1e-3, 6.0, 1))  # no noise


def test_synth_refuses_a_logic_code():
    """codes.chips (0/1) passed where codes.bipolar belongs had given half the correlation
    without a word."""
    B = synth.static_blocks(2, 1023, 1.023e6, 4.092e6, code0_chips=100.0)
    assert synth.correlate(codes.bipolar("gps-l1ca", 1), 4.092e6, 4092, B)[0, 1] == \
        pytest.approx(1.0, abs=1e-5)
    for f in (synth.correlate, synth.synthesize):
        with pytest.raises(ValueError, match=r"\+-1 chips \(0/1 logic chips: use codes"
                                             r"\.bipolar"):
            f(codes.chips("gps-l1ca", 1), 4.092e6, 4092, B)


def test_cn0_estimators_refuse_nan_and_bad_windows():
    """One NaN sample had given -inf dB-Hz ("no signal"), M = 0 a ZeroDivisionError."""
    rng = np.random.default_rng(0)
    p = np.repeat(rng.choice([-1.0, 1.0], 1000), 20) + 0.1 * (
        rng.standard_normal(20000) + 1j * rng.standard_normal(20000))
    # 1 / (0.02 x 1e-3) = 50 000 (47.0 dB-Hz)
    assert tracking.cn0_quadrature(p, 1e-3) == pytest.approx(47.0, abs=0.2)
    q = p.copy()
    q[3] = np.nan
    for f in (tracking.cn0_nwpr, tracking.cn0_quadrature):
        with pytest.raises(ValueError, match="NaN"):
            f(q, 1e-3)
        with pytest.raises(ValueError, match="M must be"):
            f(p, 1e-3, M=0)
        with pytest.raises(ValueError, match="T_s"):
            f(p, 0.0)


def test_equal_crossing_times_are_named():
    """Every crossing at the same instant had been reported as a zero column of the design
    ("baselines perpendicular to the ground and parallel")."""
    TX = np.array([[100e3, 200e3, 20200e3], [200e3, 300e3, 20200e3]])
    RX = np.array([[0, 0, 0], [400, 400, 10], [800, 800, -10.0]])
    for method in ("paper", "gls"):
        with pytest.raises(GeometryError, match="every crossing time is the same"):
            estimate(single(TX, RX, np.full((2, 3), 1.0), 3e-4, 5.0, 1e3), method)
