"""The fused synthesis + correlation kernel: its numpy twin, and closed forms."""

import numpy as np
import pytest

from fsrsim import codes, synth

FS = 4.092e6
N = 4092


def _blocks(n=6, **kw):
    return synth.static_blocks(n, 1023, 1.023e6, FS, **kw)


NEEDS_NUMBA = pytest.mark.skipif(not synth.HAVE_NUMBA,
                                 reason="without numba the kernel is the twin")


@NEEDS_NUMBA
@pytest.mark.parametrize("cn0", [None, 40.0])
def test_kernel_matches_numpy_twin(cn0):
    code = codes.bipolar("gps-l1ca", 3).astype(float)
    b = _blocks(5, code0_chips=100.3, doppler_hz=1234.5, phase0_cycles=0.2,
                bits=[1, -1, 1, 1, -1], scatter_amp=0.3 - 0.1j, scatter_delay_chips=0.15,
                scatter_doppler_hz=7.0, replica_code_error_chips=0.1,
                replica_doppler_error_hz=20.0)
    b[:, 4] = 40.0  # a Doppler rate (Hz/s), which the sub-block anchors must carry
    a = synth.correlate(code, FS, N, b, cn0_dbhz=cn0, seed=9, channel=2)
    t = synth.correlate_numpy(code, FS, N, b, cn0_dbhz=cn0, seed=9, channel=2)
    # the kernel works in float32 within 512-sample sub-blocks (float64 twin): the sincos
    # polynomial's 2e-7 and float32 rounding of the samples (noise sigma 20 at 40 dB-Hz)
    # give about 2e-7 of the unit peak; 1e-6 bounds it, 5 orders under the noise (0.1)
    np.testing.assert_allclose(a, t, rtol=0, atol=1e-6)


@NEEDS_NUMBA
@pytest.mark.parametrize("signal, prn, fs", [("bds-b3i", 30, 20.46e6),
                                             ("bds-b1i", 12, 4.092e6)])
def test_kernel_matches_numpy_twin_beidou(signal, prn, fs):
    """B3I at 2 samples a chip and B1I at 2.0 (chip rate 2.046 MHz): several sub-blocks
    per code period, with the scattered path's own code phase and Doppler."""
    code = codes.bipolar(signal, prn).astype(float)
    L = code.size
    chip = 10.23e6 if signal == "bds-b3i" else 2.046e6
    n = int(round(fs * L / chip))
    b = synth.static_blocks(3, L, chip, fs, code0_chips=1000.3, doppler_hz=-2222.0,
                            bits=[1, 1, -1], scatter_amp=0.2 + 0.3j, scatter_delay_chips=0.35,
                            scatter_doppler_hz=-41.0, replica_code_error_chips=-0.2,
                            replica_doppler_error_hz=3.0)
    b[:, 4] = -25.0
    a = synth.correlate(code, fs, n, b, cn0_dbhz=45.0, seed=3, channel=1)
    t = synth.correlate_numpy(code, fs, n, b, cn0_dbhz=45.0, seed=3, channel=1)
    np.testing.assert_allclose(a, t, rtol=0, atol=1e-6)


def test_sincos_polynomial():
    """The kernels' float32 sincos of 2 pi x: within 5e-7 of numpy's (float64) over 20
    cycles either side of zero (float32 polynomial evaluation: a few ulp), and equal to its
    numpy twin to float32 rounding."""
    x = np.linspace(-20, 20, 400001).astype(np.float32)
    s, c = synth.sincos2pi(x)
    xd = x.astype(float)
    assert np.max(np.abs(s - np.sin(2 * np.pi * xd))) < 5e-7
    assert np.max(np.abs(c - np.cos(2 * np.pi * xd))) < 5e-7
    s2, c2 = synth.sincos2pi_numpy(x)
    np.testing.assert_allclose(s, s2, rtol=0, atol=3e-7)
    np.testing.assert_allclose(c, c2, rtol=0, atol=3e-7)


def test_noiseless_prompt_and_sampled_triangle():
    """Aligned replica: P = bit exactly; E = L = 1 - 2 d p (p transitions per chip) at 4
    samples per chip with d = 0.5 chip = 2 samples (the sampled correlation in closed form;
    sample instants kept off the chip boundaries, where floor() breaks ties either way)."""
    c = codes.bipolar("gps-l1ca", 1).astype(float)
    out = synth.correlate(c, FS, N, _blocks(3, code0_chips=17.1, bits=[1, -1, 1]))
    # float32 sums of +-1 are exact; the sincos polynomial gives cos(0) = 1 - 1e-7
    np.testing.assert_allclose(out[:, 1], [1, -1, 1], atol=3e-7)
    p = np.sum(c != np.roll(c, 1)) / 1023
    np.testing.assert_allclose(out[0, 0].real, 1 - 2 * 0.5 * p, atol=3e-7)
    np.testing.assert_allclose(out[0, 2].real, 1 - 2 * 0.5 * p, atol=3e-7)


def test_prompt_noise_variance_is_one_over_cn0_t():
    """w ~ CN(0, 1 / (C/N0 T)) on the prompt (DESIGN.md section 2): 1500 blocks, 4 sigma."""
    c = codes.bipolar("gps-l1ca", 5).astype(float)
    n = 1500
    b = _blocks(n, scatter_amp=0.0)
    b[:, 5] = 0.0  # signal off: noise alone
    out = synth.correlate(c, FS, N, b, cn0_dbhz=40.0, seed=1)
    var = np.mean(np.abs(out[:, 1]) ** 2)
    want = 1.0 / (10**4 * 1e-3)
    assert abs(var / want - 1) < 4 * np.sqrt(1.0 / n)
    # the noise is keyed by the absolute block index: the same whatever the chunking
    again = synth.correlate(c, FS, N, b[700:720], cn0_dbhz=40.0, seed=1, block0=700)
    np.testing.assert_array_equal(again, out[700:720])
    other = synth.correlate(c, FS, N, b[700:720], cn0_dbhz=40.0, seed=1, channel=1,
                            block0=700)
    assert abs(np.corrcoef(other[:, 1].real, out[700:720, 1].real)[0, 1]) < 0.8


def _synth_to_recording_and_acquire(tmp_path):
    """Samples from the kernel equal the twin's; streamed to an int16 recording in 1 ms
    blocks, `fsr acquire` finds the PRN at the synthesised Doppler and code phase."""
    from pipeline import cli, recordings

    code = codes.bipolar("gps-l1ca", 7).astype(float)
    fs, n = 4.092e6, 4092
    # chip 0 at sample 1234.4 (off the sample grid: no floor() ties at chip boundaries)
    b = _blocks(8, code0_chips=-1234.4 / 4.0, doppler_hz=2345.0, phase0_cycles=0.3,
                scatter_amp=0.2j, scatter_delay_chips=0.1)
    a = synth.synthesize(code, fs, n, b, cn0_dbhz=48.0, seed=4)
    t = synth.synthesize_numpy(code, fs, n, b, cn0_dbhz=48.0, seed=4)
    # float32 arithmetic in the kernel (noise sigma 8 a sample): a few ulp of each sample
    np.testing.assert_allclose(a, t, rtol=1e-6, atol=1e-6)
    rec = tmp_path / "rec.dat"
    blocks = (synth.synthesize(code, fs, n, b[m:m + 1], 48.0, 4, 0, m) for m in range(8))
    # per-sample noise sigma 8 at 48 dB-Hz; sum-of-uniforms noise is bounded by 13.9: no clip
    assert recordings.write(rec, blocks, "int16", full_scale=16.0) == 8 * n
    # within half a quantisation step in each component
    np.testing.assert_allclose(recordings.read(rec, "int16") * (16.0 / 32767), a,
                               atol=np.sqrt(2) * 0.5 * 16.0 / 32767 + 1e-6)
    rc = cli.main(["acquire", str(rec), "--signal", "gps-l1ca", "--sample-rate-hz", str(fs),
                   "--format", "int16", "--prn", "7,8", "--json"])
    return rc


def test_closed_loop_acquisition(tmp_path, capsys):
    """Synthesise, stream to int16, acquire: the PRN at its Doppler and code phase."""
    import json

    rc = _synth_to_recording_and_acquire(tmp_path)
    s = json.loads(capsys.readouterr().out)
    assert rc == 0 and [d["prn"] for d in s["satellites"]] == [7]
    d = s["satellites"][0]
    assert abs(d["doppler_hz"] - 2345.0) <= 250  # half the 500 Hz step of a 1 ms search
    assert abs(d["code_phase_samples"] - 1234.4) <= 1


def test_sample_correlator_matches_twin_and_the_fused_model():
    """Correlating synthesised samples equals the twin; without noise it equals the fused
    synthesis + correlation of the same block (the two routes to E, P, L)."""
    code = codes.bipolar("gps-l1ca", 3).astype(float)
    b = _blocks(1, code0_chips=-100.3, doppler_hz=1234.0, phase0_cycles=0.1,
                scatter_amp=0.2 + 0.1j, scatter_delay_chips=0.2, scatter_doppler_hz=30.0)
    rep = (-100.2, 1.023e6, 0.15, 1230.0)
    for cn0 in (None, 45.0):
        x = synth.synthesize(code, FS, N, b, cn0_dbhz=cn0, seed=1)
        a = synth.correlate_samples(x, FS, code, rep)
        t = synth.correlate_samples_numpy(x, FS, code, rep)
        np.testing.assert_allclose(a, t, rtol=0, atol=1e-6)
    fused = synth.correlate(code, FS, N, np.concatenate([b[:, :12], [rep]], axis=1))[0]
    x = synth.synthesize(code, FS, N, b)
    np.testing.assert_allclose(synth.correlate_samples(x, FS, code, rep), fused, atol=1e-6)


def test_same_output_for_any_thread_count():
    import numba

    code = codes.bipolar("gps-l1ca", 9).astype(float)
    b = _blocks(8, code0_chips=5.3, doppler_hz=900.0, scatter_amp=0.1)
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = synth.correlate(code, FS, N, b, cn0_dbhz=40.0, seed=2)
        s1 = synth.synthesize(code, FS, N, b, cn0_dbhz=40.0, seed=2)
        numba.set_num_threads(max(2, old))
        two = synth.correlate(code, FS, N, b, cn0_dbhz=40.0, seed=2)
        s2 = synth.synthesize(code, FS, N, b, cn0_dbhz=40.0, seed=2)
    finally:
        numba.set_num_threads(old)
    np.testing.assert_array_equal(one, two)
    np.testing.assert_array_equal(s1, s2)


def test_sample_correlator_near_a_code_epoch():
    """Chip 0 within a sample of the block start, where the early tap reaches the end of the
    compiled kernel's code buffer: kernel and twin agree (no read past the buffer)."""
    code = codes.bipolar("gps-l1ca", 4).astype(float)
    rng = np.random.default_rng(3)
    x = (rng.standard_normal(N) + 1j * rng.standard_normal(N)).astype(np.complex64)
    for c0 in (-0.01, -0.2, 1022.9, 2045.95):
        rep = (c0, 1.023e6, 0.0, 10.0)
        np.testing.assert_allclose(synth.correlate_samples(x, FS, code, rep),
                                   synth.correlate_samples_numpy(x, FS, code, rep), atol=1e-6)


def test_noise_counters_of_a_minute_of_two_receivers_never_meet():
    """Sample k of a block draws from the counter key + (k + 1) gamma (a Weyl sequence from
    the block's 64-bit key). Two blocks' counters meet only if their keys differ by a
    multiple of gamma smaller than the block: so the keys times gamma^-1 (mod 2^64), sorted,
    must be more than one block (20460 samples, B3I) apart. Checked exactly for a minute of
    blocks of two channels (the 32-bit counters before it had 47 % of a minute of B3I
    samples on counters another block also used, and two receivers sharing shifted noise)."""
    g = synth.GAMMA64
    ginv = pow(g, -1, 1 << 64)
    keys = [synth._block_key_numpy(7, ch, np.arange(60000)) for ch in (11, 12)]
    pos = sorted((int(k) * ginv) % (1 << 64) for kk in keys for k in kk)
    gaps = np.diff(np.array(pos, dtype=object))
    assert min(gaps) > 20460
    # the kernel draws exactly these: its noise equals the twin's (signal off)
    blocks = synth.static_blocks(3, 1023, 1.023e6, FS, bits=np.zeros(3))
    a = synth.synthesize(codes.bipolar("gps-l1ca", 1), FS, N, blocks, 40.0, seed=7,
                         channel=11, block0=59997)
    t = synth.synthesize_numpy(codes.bipolar("gps-l1ca", 1), FS, N, blocks, 40.0, seed=7,
                               channel=11, block0=59997)
    np.testing.assert_allclose(a, t, rtol=1e-6, atol=1e-6)


def test_synthesize_amplitude_and_accumulation():
    """amplitude scales the signal and not the noise; out= adds into a receiver's samples
    (what fsr record does for several satellites): both against the unscaled calls and the
    twin's noise."""
    code = codes.bipolar("gps-l1ca", 4).astype(float)
    b = _blocks(3, code0_chips=50.3, doppler_hz=-900.0, scatter_amp=0.1j,
                scatter_delay_chips=0.2)
    sig = synth.synthesize(code, FS, N, b)
    silent = b.copy()
    silent[:, 5] = 0.0
    noise = synth.synthesize_numpy(code, FS, N, silent, 40.0, seed=3, channel=5, block0=10)
    x = synth.synthesize(code, FS, N, b, 40.0, seed=3, channel=5, block0=10, amplitude=0.3)
    np.testing.assert_allclose(x, 0.3 * sig + noise, rtol=1e-6, atol=1e-6)
    other = synth.synthesize(codes.bipolar("gps-l1ca", 9).astype(float), FS, N, b)
    y = synth.synthesize(codes.bipolar("gps-l1ca", 9).astype(float), FS, N, b,
                         amplitude=0.5, out=x.copy())
    np.testing.assert_allclose(y, x + 0.5 * other, rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="out must be"):
        synth.synthesize(code, FS, N, b, out=np.zeros(3, np.complex64))


@pytest.mark.parametrize("code0, delay", [(700.3, 0.0), (700.3, 2.45), (1.3, 2.45)])
def test_synthesize_changes_sign_at_each_paths_code_epoch(code0, delay):
    """period_signs (fsr record): the direct path's samples take the sign of the code
    period before the epoch (chip 1023 of the block's phase) and the next one's after it,
    the scattered path its own, delay chips later (and the period before the block's when
    its phase at the start is negative: 1.3 - 2.45). Against the closed form: the samples
    of a path alone over its carrier and code chip are exactly its signs; kernel and twin
    agree (noise included)."""
    code = codes.bipolar("gps-l1ca", 5).astype(float)
    signs = np.array([[1.0, -1.0, 1.0], [-1.0, 1.0, 1.0], [1.0, 1.0, -1.0]])
    t = np.arange(N) / FS
    for path in ("direct", "scattered"):
        b = _blocks(3, code0_chips=code0, doppler_hz=800.0, scatter_delay_chips=delay,
                    scatter_amp=0.5 if path == "scattered" else 0.0, scatter_doppler_hz=30.0)
        x = synth.synthesize(code, FS, N, b, period_signs=signs)
        if path == "scattered":  # less the direct path alone
            b0 = b.copy()
            b0[:, 6:8] = 0.0
            x = x - synth.synthesize(code, FS, N, b0, period_signs=signs)
        for m in range(3):
            if path == "direct":
                tau = code0 + 1.023e6 * t
                w = np.exp(2j * np.pi * (b[m, 2] + 800.0 * t))
            else:
                tau = code0 - delay + 1.023e6 * t
                w = 0.5 * np.exp(2j * np.pi * (b[m, 10] + 830.0 * t))
            rel = np.floor(tau / 1023) - np.floor(code0 / 1023)  # -1, 0, 1
            want = signs[m][rel.astype(int) + 1]
            got = x[m * N:(m + 1) * N] / (w * code[np.floor(tau).astype(int) % 1023])
            ok = np.abs(np.mod(tau, 1.0) - 0.5) < 0.45  # (away from chip edges: float32)
            np.testing.assert_allclose(got[ok], want[ok], atol=1e-5)
            assert set(np.unique(rel[ok])) == ({-1, 0} if code0 - delay < 0 and path ==
                                               "scattered" else {0, 1})
    b = _blocks(3, code0_chips=code0, doppler_hz=800.0, scatter_delay_chips=delay,
                scatter_amp=0.4 - 0.2j, scatter_doppler_hz=30.0)
    a = synth.synthesize(code, FS, N, b, 40.0, seed=2, period_signs=signs)
    tw = synth.synthesize_numpy(code, FS, N, b, 40.0, seed=2, period_signs=signs)
    np.testing.assert_allclose(a, tw, rtol=0, atol=1e-3)
    # the default, one sign a block, is period_signs all the block's bit
    np.testing.assert_array_equal(synth.synthesize(code, FS, N, b),
                                  synth.synthesize(code, FS, N, b,
                                                   period_signs=np.ones((3, 3))))
    with pytest.raises(ValueError, match="period_signs must be"):
        synth.synthesize(code, FS, N, b, period_signs=np.ones((2, 3)))


@pytest.mark.parametrize("numba_path", [True, False])
def test_the_compiled_path_and_its_twin_refuse_alike(monkeypatch, numba_path):
    """Without numba the wrappers had skipped the checks (NaN block parameters, a spacing of
    2 chips, a negative code rate: accepted and garbage), block0 -1 wrapped to a uint64 key
    in the kernel and overflowed in the twin, a complex amplitude worked in one path only,
    -750 dB-Hz gave NaN samples (the float32 noise scale overflowed); and with period_signs
    a scattered path leading the direct one across an epoch had taken the wrong period's
    sign (every sample off by twice its amplitude). One rule now, before either path."""
    if numba_path and not synth.HAVE_NUMBA:
        pytest.skip("numba not installed")
    monkeypatch.setattr(synth, "HAVE_NUMBA", numba_path)
    code = codes.bipolar("gps-l1ca", 7).astype(float)
    b = _blocks(2, code0_chips=100.3, scatter_amp=0.5, scatter_delay_chips=0.1)
    synth.synthesize(code, FS, N, b)  # (the good case runs)
    bad_b = b.copy()
    bad_b[0, 3] = np.nan
    for call, word in (
            (lambda: synth.synthesize(code, FS, N, b, block0=-1), "block0"),
            (lambda: synth.correlate(code, FS, N, b, block0=-1), "block0"),
            (lambda: synth.correlate(code, FS, N, b, spacing_chips=2.0), "spacing"),
            (lambda: synth.correlate(code, FS, N, bad_b), "non-finite"),
            (lambda: synth.synthesize(code, FS, N, bad_b), "non-finite"),
            (lambda: synth.synthesize(code, FS, N, b, amplitude=1j), "amplitude"),
            (lambda: synth.synthesize(code, FS, N, b, cn0_dbhz=-750.0), "cn0_dbhz"),
            (lambda: synth.correlate_samples(np.zeros(N, np.complex64), FS, code,
                                             (0.0, -1.023e6, 0.0, 0.0)), "code rate")):
        with pytest.raises(ValueError, match=word):
            call()
    lead = _blocks(2, code0_chips=1022.7864, scatter_amp=0.5, scatter_delay_chips=-0.3)
    with pytest.raises(ValueError, match="lead"):
        synth.synthesize(code, FS, N, lead, period_signs=np.ones((2, 3)))
