"""Acquisition on the real recordings of ../shared (skipped when absent) and on noise."""

import contextlib
import json

import numpy as np
import pytest

from fsrsim.acquisition import search, threshold
from fsrsim.kernels import HAVE_NUMBA
from pipeline import cli

from conftest import ROOT

REC = ROOT.parent / "shared" / "data" / "recordings"
needs_rec = pytest.mark.skipif(not REC.is_dir(), reason="../shared/data/recordings absent")


def _load(name):
    return np.fromfile(REC / name, np.complex64)


@needs_rec
def test_synthetic_gps_prn1_at_its_doppler_and_delay():
    """README of the recordings: PRN 1, Doppler 1680 Hz, code delay 131 us = 524 samples."""
    x = _load("GPS_L1_CA_ID_1_Fs_4Msps_2ms.dat")
    r = search(x, 4e6, "gps-l1ca", 1, doppler_max_hz=5000, doppler_step_hz=50)
    assert r.detected and r.metric > 50 * r.threshold
    assert abs(r.doppler_hz - 1680) <= 25  # half the grid step
    assert abs(r.code_phase_samples - 524) <= 1
    # another PRN sees only the cross-correlation of this very strong signal (no noise in
    # the file): far below PRN 1's peak, though it can cross a threshold set for noise
    assert search(x, 4e6, "gps-l1ca", 2, doppler_max_hz=5000).metric < 0.02 * r.metric


@needs_rec
def test_gsoc_real_sky_gps(capsys):
    """The GSoC capture: four satellites far above the grid's noise, most PRNs below it."""
    rc = cli.main(["acquire", str(REC / "GSoC_CTTC_capture_2012_07_26_4Msps_4ms.dat"),
                   "--signal", "gps-l1ca", "--sample-rate-hz", "4e6", "--doppler-max-hz",
                   "20000", "--json"])
    s = json.loads(capsys.readouterr().out)
    assert rc == 0
    strong = {d["prn"] for d in s["satellites"] if d["metric"] > 2.5 * s["threshold"]}
    assert {29, 25, 31, 12} <= strong
    assert len(s["satellites"]) <= 8
    m = [d["metric"] for d in s["satellites"]]
    assert m == sorted(m, reverse=True)


@needs_rec
def test_beidou_b3i_real_sky():
    """The B3I recording (50 Msps): PRNs 32, 23, 59 and 25 stand far above the noise (a
    wrong code or G2 table would leave them at the noise floor); PRNs 40 and 50 do not."""
    x = _load("BdsB3IStr01_fs50e6_if0_4ms.dat")
    for prn in (32, 23, 59, 25):
        r = search(x, 50e6, "bds-b3i", prn, doppler_max_hz=3000, n_noncoh=2)
        assert r.detected and r.metric > 4 * r.threshold, r
    for prn in (40, 50):
        assert not search(x, 50e6, "bds-b3i", prn, doppler_max_hz=3000, n_noncoh=2).detected


def test_false_alarm_rate_matches_stated():
    """Noise only, one sample per chip and Doppler bins 1/T apart (independent cells): the
    fraction of grids with a false alarm matches p_fa within its binomial band (4 sigma)."""
    rng = np.random.default_rng(5)
    n, p_fa, fs = 400, 0.1, 1.023e6
    hits = 0
    for _ in range(n):
        x = (rng.standard_normal(2 * 1023) + 1j * rng.standard_normal(2 * 1023)) / np.sqrt(2)
        r = search(x, fs, "gps-l1ca", 7, doppler_max_hz=5000, doppler_step_hz=1000,
                   n_noncoh=2, p_fa=p_fa)
        hits += r.detected
    band = 4 * np.sqrt(n * p_fa * (1 - p_fa))
    assert abs(hits - n * p_fa) < band, hits
    assert threshold(1e-3, 1000, 1) == pytest.approx(-np.log(1 - (1 - 1e-3) ** 1e-3), rel=1e-9)


@pytest.mark.parametrize("content, args, words", [
    (b"", [], "empty"),
    (b"\x00" * 13, [], "whole number"),
    (b"\x00" * 80, ["--sample-rate-hz", "1e6"], "chip rate"),
    (b"\x00" * 80, ["--prn", "40"], "no PRN 40"),
    (b"\x00" * 80, ["--signal", "gps-l5"], "unknown signal"),
    (b"\x00" * 80, ["--format", "int4"], "unknown sample format"),
    (b"\x00" * 80, [], "less than one code period"),
    (b"\x00" * 80, ["--prn", "1,,2"], "--prn"),
    (b"\x00" * 80, ["--max-periods", "-1"], "--max-periods"),
    (b"\x00" * 80, ["--doppler-max-hz", "nan"], "--doppler-max-hz"),
    (b"\x00" * 80, ["--doppler-max-hz", "-5"], "--doppler-max-hz"),
    (b"\x00" * 80, ["--p-fa", "0"], "--p-fa"),
    (b"\x00" * 80, ["--p-fa", "1.5"], "--p-fa"),
    (b"\x00" * 80, ["--sample-rate-hz", "inf"], "finite rate"),
])
def test_acquire_bad_input(tmp_path, capsys, content, args, words):
    f = tmp_path / "rec.dat"
    f.write_bytes(content)
    base = {"--signal": "gps-l1ca", "--sample-rate-hz": "4e6"}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    argv = ["acquire", str(f)] + [x for kv in base.items() for x in kv]
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc == 2 and words in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.dat"]


@needs_rec
def test_ingest_gsoc_to_correlations_file(tmp_path, capsys):
    """One recording, one receiver: the acquired satellites tracked into a correlations file
    of the DESIGN.md schema, prompts normalised to the direct amplitude."""
    import h5py

    st = tmp_path / "stations.toml"
    st.write_text('[[receiver]]\nid = "CTTC"\npos_m = [0.0, 0.0, 0.0]\n\n'
                  '[[transmitter]]\nid = "G29"\npos_m = [1e6, 2e6, 2.0e7]\n')
    out = tmp_path / "corr.h5"
    rc = cli.main(["ingest", str(REC / "GSoC_CTTC_capture_2012_07_26_4Msps_4ms.dat"),
                   "--signal", "gps-l1ca", "--sample-rate-hz", "4e6", "--stations", str(st),
                   "--doppler-max-hz", "20000", "-o", str(out), "--json"])
    s = json.loads(capsys.readouterr().out)
    assert rc == 0 and {"G29", "G25", "G31", "G12"} <= set(s["satellites"])
    with h5py.File(out) as f:
        assert f.attrs["schema"] == "fsrsim/correlations"
        assert f.attrs["source"].startswith("recording:GSoC")
        ids = [x.decode() for x in f["geometry/tx_id"][()]]
        P = f["correlations/prompt"][()]
        # blocks from each satellite's code epoch: the three whole code periods of 4 ms,
        # centred half a period after the epoch; the common axis 1 ms apart
        assert P.shape == (len(ids), 1, 3)
        np.testing.assert_allclose(np.diff(f["correlations/t_s"][()]), 1e-3, rtol=1e-4)
        tp = f["correlations/t_pair_s"][()]
        assert np.all((tp[:, 0, 0] >= 0.5e-3) & (tp[:, 0, 0] < 1.5e-3 + 1e-6))
        # (each block ends at the tracked replica's next epoch: a sample more or less while
        # the code loop pulls in)
        np.testing.assert_allclose(np.diff(tp, axis=2), 1e-3, rtol=0, atol=1.01 / 4e6)
        i = ids.index("G29")
        # (normalised by the direct amplitude, the rms less the noise: mean |P| within the
        # noise's 1 % of 1 on these three prompts at about 50 dB-Hz)
        assert np.mean(np.abs(P[i, 0])) == pytest.approx(1.0, rel=0.01)
        assert np.all(np.abs(P[i, 0]) > 0.8)
        assert f["correlations/cn0_dbhz"][i, 0] > 45  # the strongest satellite
        np.testing.assert_array_equal(f["geometry/tx_pos_m"][i], [1e6, 2e6, 2.0e7])
        assert np.all(np.isnan(f["geometry/tx_pos_m"][ids.index("G25")]))
        # how the recording was read (session 19: the command line alone had said it)
        pv = f["provenance"].attrs
        assert (pv["sample_rate_hz"], pv["sample_format"], bool(pv["swap_iq"])) == \
            (4e6, "gr_complex", False)
        assert list(pv["recording_bytes"]) == [16000 * 8]
    rc = cli.main(["inspect", str(out)])
    assert rc == 0


def test_ingest_bad_input(tmp_path, capsys):
    rec = tmp_path / "r.dat"
    rec.write_bytes(b"\x00" * 8 * 4000 * 2)
    st = tmp_path / "st.toml"
    st.write_text('[[receiver]]\nid = "A"\npos_m = [0.0, 0.0, 0.0]\n')
    two = tmp_path / "two.toml"
    two.write_text(st.read_text() + '\n[[receiver]]\nid = "B"\npos_m = [1.0, 0.0, 0.0]\n')
    bad = tmp_path / "bad.toml"
    bad.write_text('[[receiver]]\nid = "A"\npos_m = [0.0, 0.0]\n')
    base = ["ingest", str(rec), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6", "-o",
            str(tmp_path / "c.h5")]
    for stations, words in ((two, "2 [[receiver]] tables for 1 recordings"),
                            (bad, "pos_m"), (tmp_path / "none.toml", "none.toml: no such file")):
        rc = cli.main(base + ["--stations", str(stations)])
        assert rc == 2 and words in capsys.readouterr().err
    assert not (tmp_path / "c.h5").exists()
    # a gr_complex recording with a NaN sample (at 1.5 ms, inside the acquisition's head)
    # -> exit 2 naming the sample, no output (before, it could crash the process: a NaN
    # replica indexed the code table)
    x = np.random.default_rng(1).standard_normal(2 * 4000 * 400).astype(np.float32)
    x[2 * 6000] = np.nan
    nan_rec = tmp_path / "nan.dat"
    x.tofile(nan_rec)
    rc = cli.main(["ingest", str(nan_rec), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6",
                   "--format", "gr_complex", "--stations", str(st), "-o",
                   str(tmp_path / "c.h5")])
    assert rc == 2 and "sample 6000 is not finite" in capsys.readouterr().err
    assert not (tmp_path / "c.h5").exists()


def test_ingest_of_a_recording_with_no_signal(tmp_path, capsys):
    """Nothing acquired is a result: a valid file with no channels."""
    rec = tmp_path / "zeros.dat"
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((4092 * 4, 2)) * 0.5).astype(np.float32)
    rec.write_bytes(x.tobytes())
    st = tmp_path / "st.toml"
    st.write_text('[[receiver]]\nid = "A"\npos_m = [0.0, 0.0, 0.0]\n')
    out = tmp_path / "c.h5"
    rc = cli.main(["ingest", str(rec), "--signal", "gps-l1ca", "--sample-rate-hz", "4.092e6",
                   "--stations", str(st), "-o", str(out), "--json"])
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    assert rc == 0 and s["channels"] == 0 and out.exists()
    assert "--format" in cap.err and "--sample-rate-hz" in cap.err  # the warning's hint
    assert cli.main(["inspect", str(out)]) == 0


@contextlib.contextmanager
def _one_thread():
    """One block per correlate call: numba's parallel kernel on 2 threads only adds
    synchronisation (as in tests/test_tracking.py)."""
    if not HAVE_NUMBA:
        yield
        return
    import numba

    k = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(k)


def _b3i_blocks(n_blocks, f0, fdot, c0, sign):
    """Block parameters of synthetic B3I: Doppler f0 + fdot t, code delay c0 chips (code
    Doppler included), the sign (bits times NH20) per block; the replica rows unused."""
    from fsrsim.signals import get

    sig, T = get("bds-b3i"), 1e-3
    t = np.arange(n_blocks) * T
    b = np.zeros((n_blocks, 16))
    b[:, 0] = c0 + sig.chip_rate_hz / sig.carrier_hz * (f0 * t + 0.5 * fdot * t * t)
    b[:, 1] = sig.chip_rate_hz * (1 + (f0 + fdot * t) / sig.carrier_hz)
    b[:, 2] = (0.1 + f0 * t + 0.5 * fdot * t * t) % 1.0
    b[:, 3] = f0 + fdot * t
    b[:, 4] = fdot
    b[:, 5] = sign
    b[:, 8:12] = b[:, 0:4]
    b[:, 12:16] = b[:, 0:4]
    return b


def test_b3i_code_doppler_compensated_in_noncoherent_sums():
    """200 ms non-coherent at 4.8 kHz (B3I, 20.46 Msps, 40 dB-Hz): the code drifts 15
    samples; compensated, the peak stays at the true code phase (10000.6 samples) and is
    more than twice the uncompensated one."""
    from fsrsim import codes, synth

    fs, n = 20.46e6, 20460
    code = codes.bipolar("bds-b3i", 30).astype(float)
    x = synth.synthesize(code, fs, n, _b3i_blocks(200, 4800.0, 10.0, -5000.3, np.ones(200)),
                         cn0_dbhz=40.0, seed=3)
    kw = dict(doppler_max_hz=0.0, doppler_center_hz=4800.0, n_noncoh=200)
    on = search(x, fs, "bds-b3i", 30, **kw)
    off = search(x, fs, "bds-b3i", 30, code_doppler=False, **kw)
    assert abs(on.code_phase_samples - 10000.6) <= 1
    assert on.metric > 2 * off.metric


def test_b3i_acquire_then_track_at_30_dbhz():
    """Closed loop from acquisition: B3I MEO (NH20 and bits) at 30 dB-Hz. One 1 ms code
    period is 0 dB, far below any grid threshold; 200 periods non-coherently detect it
    (measured in docs/signals.md: 12 of 12 seeds at 200 ms, 10 of 12 at 100 ms). The
    acquisition's Doppler and code phase start the tracker, which finds the NH20 phase and
    recovers every bit."""
    from fsrsim import codes, synth, tracking
    from fsrsim.signals import NH20, get

    sig, fs, n, T = get("bds-b3i"), 20.46e6, 20460, 1e-3
    n_ms, f0, fdot, c0, off, seed, cn0 = 3000, -800.0, 10.0, -5000.3, 13, 7, 30.0
    code = codes.bipolar("bds-b3i", 30).astype(float)
    rng = np.random.default_rng(seed)
    bits = np.where(rng.random(n_ms // 20 + 2) < 0.5, -1.0, 1.0)
    m = np.arange(n_ms)
    sign = bits[(m + 20 - off) // 20] * (1.0 - 2.0 * np.array(NH20, float))[(m - off) % 20]
    blocks = _b3i_blocks(n_ms, f0, fdot, c0, sign)
    x = synth.synthesize(code, fs, n, blocks[:200], cn0_dbhz=cn0, seed=seed)
    a = search(x, fs, "bds-b3i", 30, doppler_max_hz=2000.0, n_noncoh=200)
    assert a.detected and abs(a.doppler_hz - f0) <= 250.0, a
    assert abs(a.code_phase_samples - 10000.6) <= 1.0, a

    def corr(k, rep):  # the same signal and noise as the samples (synth's counter noise)
        row = blocks[k:k + 1].copy()
        row[0, 12:16] = rep
        return synth.correlate(code, fs, n, row, cn0_dbhz=cn0, seed=seed, block0=k)[0]

    c_start = -a.code_phase_samples * sig.chip_rate_hz / fs
    with _one_thread():
        r = tracking.track(corr, n_ms, T, sig.code_length, sig.chip_rate_hz, sig.carrier_hz,
                           a.doppler_hz, c_start, secondary=NH20)
    assert r.bit_start_ms == off and r.coherent_ms == 20 and np.all(r.locked[-500:])
    tb = bits[[(k + 20 - off) // 20 for k in range(r.bits_first_ms,
                                                    r.bits_first_ms + 20 * r.bits.size, 20)]]
    assert r.bits.size > 100 and abs(np.mean(r.bits == tb) - 0.5) == 0.5
    assert abs(r.doppler_hz[-50:].mean() - (f0 + fdot * (n_ms - 25) * T)) < 2.0
    assert np.all(np.abs(r.cn0_dbhz - cn0) < 2.0), r.cn0_dbhz


def test_cross_correlation_images_of_a_strong_satellite_are_dropped():
    """PRN 19 at 60 dB-Hz leaks into the other C/A grids at the codes' cross-correlation
    level (-24 dB at equal Doppler, up to about -18 dB at others), above the noise threshold:
    without the guard several PRNs are 'detected'; with it only the strong one and a real
    satellite 18 dB weaker (PRN 7 at 42 dB-Hz, another Doppler and code phase) remain."""
    from fsrsim import codes, synth
    from fsrsim.acquisition import acquire, cross_correlation

    fs, n = 4.092e6, 4092
    x = synth.synthesize(codes.bipolar("gps-l1ca", 1), fs, n,
                         synth.static_blocks(10, 1023, 1.023e6, fs, bits=np.zeros(10)),
                         cn0_dbhz=10 * np.log10(fs), seed=2)  # unit noise variance
    for prn, cn0, f, c0 in ((19, 60.0, 0.0, 393.0), (7, 42.0, 2000.0, 100.25)):
        b = synth.static_blocks(10, 1023, 1.023e6, fs, code0_chips=c0, doppler_hz=f)
        x += np.complex64(np.sqrt(10 ** (cn0 / 10) / fs)) * synth.synthesize(
            codes.bipolar("gps-l1ca", prn), fs, n, b)
    found, res = acquire(x, fs, "gps-l1ca", doppler_max_hz=5e3)
    assert [r.prn for r in found] == [19, 7]
    assert found[1].doppler_hz == 2000.0
    raw = [r.prn for r in res if r.detected]
    assert len(raw) > 2  # the images the guard removed
    # the dropped ones are explained by PRN 19 (and 7): twice the power they put into the
    # cell taken away, the metric falls below the threshold; PRN 7's does not
    s = found[:2]
    for r in res:
        if r.detected:
            leak = sum(cross_correlation("gps-l1ca", fs, a, r) * (a.metric - 1) for a in s
                       if a.prn != r.prn)
            assert (r.metric - 2 * leak > r.threshold) == (r.prn in (19, 7)), r
    # the same Gold code aligned with itself: rho^2 = 1
    assert cross_correlation("gps-l1ca", fs, s[0], s[0]) == pytest.approx(1.0, abs=1e-12)


@needs_rec
def test_ingest_refines_the_doppler_of_a_strong_signal(tmp_path, capsys):
    """A strong signal (PRN 1 at 1680 Hz, 80 dB-Hz, 4 ms, as the bundled synthetic file
    but long enough for more than one whole code period from its epoch): the prompt's phase
    must not turn between its intervals (truth: constant phase). The coarse 500 Hz grid
    finds 1500 Hz; the 50 Hz refinement 1700 Hz. When the refinement was compared with the
    coarse cell by their metrics (of different grids), it was thrown away, and the prompt
    of the bundled file turned 1.06 rad per ms (169 Hz); at 1700 Hz it turns 2 pi 20 Hz 1 ms
    = 0.13. (The bundled file's 2 ms hold one whole period from the epoch at 524 samples
    since the blocks start at the epoch, session 14.)"""
    import h5py

    st = tmp_path / "stations.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n')
    rec = tmp_path / "strong.dat"
    _gps_record(4e6, 4, k0_s=131e-6, fd=1680.0, cn0=80.0, prn=1).tofile(rec)
    out = tmp_path / "c.h5"
    rc = cli.main(["ingest", str(rec), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6",
                   "--format", "gr_complex", "--stations", str(st), "--prn", "1",
                   "-o", str(out)])
    capsys.readouterr()
    assert rc == 0
    with h5py.File(out) as f:
        P = f["correlations/prompt"][0, 0]
    assert P.size == 3
    assert np.all(np.abs(np.angle(P[1:] / P[:-1])) < 0.2)


def _gps_record(fs, n_ms, k0_s=3e-4, fd=1500.0, cn0=38.0, prn=7, seed=0):
    """GPS C/A sampled at fs from the chip index of each sample's time (any rate: no whole
    number of samples per code period needed), code Doppler included, unit noise."""
    from fsrsim import codes

    c = codes.bipolar("gps-l1ca", prn)
    t = np.arange(int(fs * n_ms * 1e-3)) / fs
    chip = np.floor((t - k0_s) * 1.023e6 * (1 + fd / 1575.42e6)).astype(np.int64) % 1023
    rng = np.random.default_rng(seed)
    a = np.sqrt(10 ** (cn0 / 10) / fs)
    return (a * c[chip] * np.exp(2j * np.pi * fd * t) + (rng.standard_normal(t.size) + 1j *
            rng.standard_normal(t.size)) / np.sqrt(2)).astype(np.complex64)


def test_fractional_samples_per_code_period():
    """At 16.3676 MHz (16367.6 samples a code period, a common front-end rate) the blocks
    slip 0.4 samples a period against the code; uncompensated, 100 non-coherent blocks
    smeared the peak (-3.9 dB, the code phase 31 samples, 1.9 chips, off). Truth: the code
    phase 3e-4 s x fs = 4910.3 samples, to 1.5 samples; the metric within 0.5 dB of the
    same signal at 16.368 MHz (a whole 16368 samples a period)."""
    x = {fs: _gps_record(fs, 100) for fs in (16.368e6, 16.3676e6)}
    # (within a coherent block of 20 periods the replica tiled period by period slipped
    # too, -1.07 dB and 2.3 samples off: sampled over the block now. Its 25 Hz Doppler
    # steps are searched over 1400 +- 250 Hz, the truth off the centre: 21 bins, not the
    # 241 of +- 3 kHz, which took 40 s at these block sizes)
    for n_coh, n_noncoh, centre, span in ((1, 100, 0.0, 3000.0), (20, 5, 1400.0, 250.0)):
        r = {fs: search(x[fs], fs, "gps-l1ca", 7, doppler_max_hz=span,
                        doppler_center_hz=centre, n_coh=n_coh, n_noncoh=n_noncoh)
             for fs in x}
        frac = r[16.3676e6]
        assert frac.detected and abs(frac.code_phase_samples - 3e-4 * 16.3676e6) <= 1.5, n_coh
        assert abs(frac.doppler_hz - 1500.0) <= 250.0 / n_coh
        assert 10 * np.log10(frac.metric / r[16.368e6].metric) > -0.5, n_coh


def test_search_takes_whole_floats_as_counts():
    x = _gps_record(4.092e6, 4)
    a, b = (search(x, 4.092e6, "gps-l1ca", 7, n_coh=k, n_noncoh=2) for k in (2, 2.0))
    assert (a.code_phase_samples, a.doppler_hz, a.metric) == (b.code_phase_samples,
                                                              b.doppler_hz, b.metric)


@pytest.mark.parametrize("kw, words", [(dict(n_coh=0), "n_coh"), (dict(n_noncoh=0), "n_noncoh"),
                                       (dict(doppler_step_hz=-500.0), "doppler_step_hz"),
                                       (dict(n_coh=1.5), "n_coh")])
def test_search_refuses_bad_parameters(kw, words):
    with pytest.raises(ValueError, match=words):
        search(np.ones(8184, np.complex64), 4.092e6, "gps-l1ca", 1, **kw)


def test_synth_refuses_a_non_finite_cn0_and_empty_blocks():
    """A NaN C/N0 gave noise-free samples from the compiled kernels (NaN from the twins);
    n_per_block 0, all-zero correlations."""
    from fsrsim import codes, synth

    code = codes.bipolar("bds-b3i", 30).astype(float)
    b = _b3i_blocks(2, 100.0, 0.0, 0.0, np.ones(2))
    for fn in (synth.correlate, synth.synthesize, synth.correlate_numpy,
               synth.synthesize_numpy):
        with pytest.raises(ValueError, match="cn0_dbhz nan"):
            fn(code, 20.46e6, 20460, b, cn0_dbhz=float("nan"))
    for fn in (synth.correlate, synth.synthesize):
        with pytest.raises(ValueError, match="n_per_block"):
            fn(code, 20.46e6, 0, b, cn0_dbhz=40.0)
    # the noise key is 32-bit (seed 2^32 had given seed 0's noise, -1 that of 2^32 - 1)
    for fn in (synth.correlate, synth.synthesize, synth.correlate_numpy,
               synth.synthesize_numpy):
        for kw in (dict(seed=2 ** 32), dict(seed=-1), dict(channel=2 ** 32 + 5)):
            with pytest.raises(ValueError, match="expected an integer in"):
                fn(code, 20.46e6, 20460, b, cn0_dbhz=40.0, **kw)


def _nh_record(signal, prn, fs, n_ms, k0_s, fd, cn0, seed=0, chunk=1 << 21):
    """A BeiDou MEO signal sampled at fs from each sample's chip and code-period index (an
    independent generator: no synth kernel), the NH20 chip and a data bit (20 periods)
    changing at the satellite's code epochs, the first epoch at k0_s; unit noise. Made
    `chunk` samples at a time (a long record's float64 temporaries stay small)."""
    from fsrsim import codes, signals

    sig = signals.get(signal)
    c = codes.bipolar(signal, prn)
    n = int(fs * n_ms * 1e-3)
    rng = np.random.default_rng(seed)
    bits = rng.choice([-1.0, 1.0], int(n / fs / sig.code_period_s) // 20 + 3)
    nh = 1.0 - 2.0 * np.asarray(signals.NH20, float)
    a = np.sqrt(10 ** (cn0 / 10) / fs)
    out = np.empty(n, np.complex64)
    for i0 in range(0, n, chunk):
        t = np.arange(i0, min(n, i0 + chunk)) / fs
        chips = np.floor((t - k0_s) * sig.chip_rate_hz * (1 + fd / sig.carrier_hz)).astype(
            np.int64)
        period = np.floor_divide(chips, sig.code_length)
        s = nh[np.mod(period, 20)] * bits[np.floor_divide(period, 20) + 1]
        out[i0:i0 + t.size] = (a * s * c[np.mod(chips, sig.code_length)]
                               * np.exp(2j * np.pi * fd * t)
                               + (rng.standard_normal(t.size) + 1j
                                  * rng.standard_normal(t.size)) / np.sqrt(2))
    return out


@pytest.mark.parametrize("e", [0.0, 0.5, 0.77])
def test_ingest_cuts_its_blocks_at_the_code_epochs(tmp_path, capsys, e):
    """B3I (NH20 and bits at the satellite's code epochs), the first epoch at a fraction e
    of the first millisecond: every block is one code period from an epoch, so no prompt
    sums two NH chips' signs (blocks cut from sample 0 summed 1 - e of one and e of the
    next on the 9 NH transitions in 20: |P| near 0 at e = 0.5, up to 7 dB of C/N0 lost), and
    the pair's interval centres (/correlations/t_pair_s) are the epochs plus half a period,
    to a sample, whatever e. 60 dB-Hz, 0.3 s: the prompt's 1 ms noise is 0.03 (before,
    blocks cut from sample 0: min |P| 0.0 to 0.1 at e = 0.5)."""
    import h5py

    # 16 Msps: 1.56 samples a chip (at a whole number a chip the sampled correlation is a
    # staircase in the code phase: |P| halves while the code Doppler carries a chip edge
    # between the signal's and the replica's, a sample apart, at any such rate)
    fs = 16e6
    k0_s = e * 1e-3 + 0.37 / fs  # (off the sample grid: an epoch on a sample puts samples
    # on chip edges, where the generator's rounding and the replica's may differ)
    rec = tmp_path / "b3i.dat"
    _nh_record("bds-b3i", 30, fs, 300, k0_s, -800.0, 60.0).tofile(rec)
    st = tmp_path / "stations.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n')
    out = tmp_path / "c.h5"
    rc = cli.main(["ingest", str(rec), "--signal", "bds-b3i", "--sample-rate-hz", str(fs),
                   "--format", "gr_complex", "--stations", str(st), "--prn", "30",
                   "--doppler-max-hz", "2000", "-o", str(out)])
    capsys.readouterr()
    assert rc == 0
    with h5py.File(out) as f:
        P = np.abs(f["correlations/prompt"][0, 0])
    # after the DLL's pull-in (the acquisition's code phase is a sample's: up to 0.3 chip
    # at 1.6 samples a chip), the second half of the record
    assert P.size >= 290
    late = P[150:] / np.mean(P[150:])
    assert np.min(late) > 0.85, np.sort(late)[:5]
    with h5py.File(out) as f:
        tp = f["correlations/t_pair_s"][0, 0]
        t = f["correlations/t_s"][()]
    # the epochs, compressed by the code Doppler (-800 Hz: 6.3e-7), plus half a period
    period = 1e-3 / (1 - 800.0 / 1268.52e6)
    m0 = np.rint((tp[0] - k0_s) / period - 0.5)
    want = k0_s + (m0 + 0.5 + np.arange(tp.size)) * period
    np.testing.assert_allclose(tp, want, rtol=0, atol=1.0 / fs)
    np.testing.assert_allclose(t, tp, rtol=0, atol=1.0 / fs)  # (one pair: its own line)


def test_epoch_blocks_at_a_fractional_rate_keep_the_lock():
    """B1I PRN 20 (NH20, bits) at 8.1838 Msps: 8183.8 samples a code period, so the epochs
    walk 0.2 samples a block through any fixed grid (blocks cut from sample 0 summed both
    NH signs more and more: a 20 s record lost phase lock from 17.2 to 19.2 s and returned
    no C/N0 window). Blocks from the epochs (ingest's `_EpochBlocks`) are 8183 or 8184
    samples, their centres a true code period apart (code Doppler in), and the track stays
    locked with each 1 s C/N0 within 0.7 dB of the 45 dB-Hz simulated (4 s here; an
    independent per-sample generator, the samples made as the blocks ask for them)."""
    import math

    from fsrsim import codes, signals, tracking
    from pipeline.ingest import _EpochBlocks

    fs, fd, cn0, dur = 8.1838e6, 700.0, 45.0, 4.0
    sig = signals.get("bds-b1i")
    L = sig.code_length
    k0 = 0.05 * 8184 + 0.37
    code = codes.bipolar("bds-b1i", 20).astype(float)
    rate = sig.chip_rate_hz * (1 + fd / sig.carrier_hz)
    nh = 1.0 - 2.0 * np.asarray(sig.secondary_code(20), float)
    bits = np.random.default_rng(3).choice([-1.0, 1.0], 400)
    amp = math.sqrt(10 ** (cn0 / 10) / fs)

    class Samples:
        size = int(dur * fs)

        def __getitem__(self, sl):
            nn = np.arange(sl.start, min(sl.stop, self.size), dtype=np.float64)
            ph = (nn - k0) * rate / fs
            p = np.floor(ph / L).astype(np.int64)
            x = (amp * code[np.floor(ph).astype(np.int64) % L] * nh[p % 20] * bits[p // 20 + 1]
                 * np.exp(2j * np.pi * fd * nn / fs))
            r = np.random.default_rng(int(sl.start) + 10)
            x = x + (r.standard_normal(nn.size) + 1j * r.standard_normal(nn.size)) / math.sqrt(2)
            return x.astype(np.complex64)

    x = Samples()
    k = int(math.ceil(k0))
    n = int((x.size - k) / (fs * 1e-3 * (1 + 1e-4)))
    blk = _EpochBlocks(x, fs, code, L, k, n)
    r = tracking.track(blk, n, sig.code_period_s, L, sig.chip_rate_hz, sig.carrier_hz, fd + 30.0,
                       (k - k0) * sig.chip_rate_hz / fs, tracking.LoopConfig(), bit_period=20,
                       block_s=8184 / fs, secondary=sig.secondary_code(20))
    assert set(np.unique(blk.n)) == {8183, 8184}
    # (the centres are on samples: a sample over the record, 3e-8 relative)
    np.testing.assert_allclose(np.mean(np.diff(blk.centres_s())), L / rate, rtol=1 / (fs * dur))
    assert np.all(r.locked[1000:])
    assert len(r.cn0_dbhz) >= 2 and np.all(np.abs(np.asarray(r.cn0_dbhz) - cn0) < 0.7), r.cn0_dbhz
    assert np.mean(np.abs(r.prompt[1000:])) == pytest.approx(amp, rel=0.02)


def test_ingest_leaves_out_a_channel_that_never_locks_and_swap_iq_recovers_it(tmp_path, capsys):
    """A spectrally inverted recording (Q negated, as a high-side mixer delivers; int8):
    B3I PRN 30 at -2000 Hz is acquired at the mirrored +2000 Hz, and the code loop's carrier
    aid then drifts 32 chips/s the wrong way, so the track never phase-locks. It was written
    as a valid channel (C/N0 -3.8 dB-Hz, exit 0, no word); it is left out with a warning
    naming the satellite and --swap-iq. With --swap-iq the same file gives the channel,
    tracked, at the simulated C/N0 (50 dB-Hz) within 1 dB."""
    import h5py

    fs = 12e6
    x = _nh_record("bds-b3i", 30, fs, 1700, 0.3e-3 + 0.37 / fs, -2000.0, 50.0)
    scale = 127 / 6.0
    iq = np.empty(2 * x.size, np.int8)
    iq[0::2] = np.clip(np.rint(x.real * scale), -127, 127)
    iq[1::2] = np.clip(np.rint(-x.imag * scale), -127, 127)  # Q negated: inverted
    rec = tmp_path / "inv.dat"
    iq.tofile(rec)
    del x, iq
    st = tmp_path / "stations.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n')
    args = ["ingest", str(rec), "--signal", "bds-b3i", "--sample-rate-hz", str(fs), "--format",
            "int8", "--stations", str(st), "--prn", "30", "--doppler-max-hz", "3000"]
    rc = cli.main(args + ["-o", str(tmp_path / "a.h5"), "--json"])
    o, err = capsys.readouterr()
    assert rc == 0
    assert "C30 acquired (Doppler 2050 Hz) but never phase-locked" in err and "--swap-iq" in err
    assert json.loads(o)["channels"] == 0 and "no satellite above" not in err
    rc = cli.main(args + ["--swap-iq", "-o", str(tmp_path / "b.h5"), "--json"])
    o, err = capsys.readouterr()
    assert rc == 0 and "warning" not in err, err
    with h5py.File(tmp_path / "b.h5") as f:
        assert [v.decode() for v in f["geometry/tx_id"][()]] == ["C30"]
        assert bool(f["correlations/valid"][0, 0])
        assert abs(float(f["correlations/cn0_dbhz"][0, 0]) - 50.0) < 1.0


def test_an_approaching_satellite_ingested_is_detected(tmp_path, capsys):
    """A satellite approaching at +4 kHz (B3I): its code periods arrive 3.2 ppm faster than
    the nominal 1 ms, so its pair's interval centres are 3.2 ppm apart less than t_int_s;
    fsr detect runs on it (it refused any spacing more than 1e-6 below t_int_s: every
    satellite above 1.3 kHz at B3I, a review found). And a satellite acquired in a record
    without a whole code period after its epoch is left out with a warning naming it
    (silently before)."""
    fs = 12e6
    rec = tmp_path / "b3i.dat"
    # 2.4 s: 1.7 s after the track settles, the detector's 6 windows of 0.256 s
    x = _nh_record("bds-b3i", 30, fs, 2400, 0.2e-3 + 0.37 / fs, 4000.0, 50.0)
    iq = np.empty(2 * x.size, np.int8)  # (int8: 58 MB, not 230)
    iq[0::2] = np.clip(np.rint(x.real * 127 / 6.0), -127, 127)
    iq[1::2] = np.clip(np.rint(x.imag * 127 / 6.0), -127, 127)
    iq.tofile(rec)
    del x, iq
    st = tmp_path / "stations.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n')
    out = tmp_path / "c.h5"
    args = ["--signal", "bds-b3i", "--sample-rate-hz", str(fs), "--format", "int8",
            "--stations", str(st), "--prn", "30", "--doppler-max-hz", "5000"]
    assert cli.main(["ingest", str(rec), *args, "-o", str(out)]) == 0
    import h5py

    with h5py.File(out) as f:
        tp = f["correlations/t_pair_s"][0, 0]
    np.testing.assert_allclose(np.mean(np.diff(tp)), 1e-3 / (1 + 4000.0 / 1268.52e6),
                               rtol=2 / (fs * tp.size * 1e-3))
    rc = cli.main(["detect", str(out), "-o", str(tmp_path / "d.h5"), "--quiet"])
    capsys.readouterr()
    assert rc == 0
    short = tmp_path / "short.dat"
    x = _nh_record("bds-b3i", 30, fs, 1.5, 0.7e-3 + 0.37 / fs, 4000.0, 60.0)  # (1.5 ms)
    iq = np.empty(2 * x.size, np.int8)
    iq[0::2] = np.clip(np.rint(x.real * 127 / 6.0), -127, 127)
    iq[1::2] = np.clip(np.rint(x.imag * 127 / 6.0), -127, 127)
    iq.tofile(short)
    rc = cli.main(["ingest", str(short), *args, "-o", str(tmp_path / "s.h5")])
    err = capsys.readouterr().err
    assert rc == 0 and "C30 acquired, but the recording holds no whole code period" in err
    assert "no satellite above" not in err


@pytest.mark.parametrize("fs", [1.6368e6, 4e6, 5e6, 16.3676e6, 4.0925e6])
def test_fine_code_phase_between_the_samples(fs):
    """The code epoch between the samples from the peak cell's neighbours: GPS C/A at
    45 dB-Hz, 10 ms, the epoch at 20 fractions of a sample (an independent generator,
    `_gps_record`). The triangle's inversion is within 0.15 sample rms and 0.3 at worst
    (measured 0.06 to 0.10 and 0.14 to 0.17); the whole-sample cell is 0.29 rms (a uniform
    error of a sample: 1 / sqrt(12)) and misses by up to half a sample. Near a whole
    number of samples a chip (16.3676 Msps: 15.9996; 4.0925 Msps: 4.0005) the replica's
    chips start unevenly after their edges, and the cell is offset by that lag's departure
    from half a sample: the estimate had been +0.34 and -0.29 sample off on average."""
    err = []
    for j, frac in enumerate(np.linspace(0.0, 0.95, 20)):
        k = 300.0 + frac
        r = search(_gps_record(fs, 10, k0_s=k / fs, cn0=45.0, seed=j), fs, "gps-l1ca", 7,
                   doppler_max_hz=3000.0)
        assert r.detected and abs(r.code_phase_samples - k) <= 1.0
        err.append(r.code_phase_fine_samples - k)
    err = np.array(err)
    assert np.sqrt(np.mean(err ** 2)) < 0.15 and np.max(np.abs(err)) < 0.3, err
    assert abs(np.mean(err)) < 0.1, err


@pytest.mark.parametrize("fs", [4.092e6, 4.0920004e6, 4.0919996e6])
def test_fine_code_phase_at_whole_samples_a_chip(fs):
    """At 4 samples a chip (4.092 Msps, unfiltered), and within 1 / n_chips of it (a clock
    0.1 ppm off either way), the chip edges keep one phase of the sample grid over the 10 ms,
    and the sampled correlation does not move while the epoch crosses a sample: the
    estimate is that sample's middle, within half a sample of the truth at every fraction.
    (Just above a whole rate the replica's chips start a sample late, so the cell is a
    sample less: the fine phase had been a sample off there, rms 1.03 at 0.1 ppm. At
    10 ppm, 4.09204 Msps, the edges walk 0.4 sample over the 10 ms: between the regimes,
    errors up to 0.63 sample.)"""
    err = []
    for j, frac in enumerate(np.linspace(0.05, 0.95, 10)):
        k = 300.0 + frac
        r = search(_gps_record(fs, 10, k0_s=k / fs, cn0=45.0, seed=j), fs, "gps-l1ca", 7,
                   doppler_max_hz=3000.0)
        err.append(r.code_phase_fine_samples - k)
    assert np.max(np.abs(err)) <= 0.5 + 0.02, err
    assert abs(np.mean(err)) < 0.1, err  # (uniform over the sample: mean 0)


@needs_rec
def test_fine_code_phase_of_the_noiseless_recording():
    """The bundled synthetic file has no noise and its code delay is a whole number of
    samples (131 us at 4 Msps): the fine code phase is on a sample, to 0.01."""
    r = search(_load("GPS_L1_CA_ID_1_Fs_4Msps_2ms.dat"), 4e6, "gps-l1ca", 1,
               doppler_max_hz=5000, doppler_step_hz=50)
    assert abs(r.code_phase_fine_samples - r.code_phase_samples) < 0.01


def test_tracking_starts_aligned_from_the_fine_code_phase():
    """GPS C/A at 1.6368 Msps (1.6 samples a chip), 45 dB-Hz: the replica started from the
    fine code phase, the first 20 ms of prompt are within 6 % of the settled |P| on
    average (a code error of e chips costs e: measured 0.96; from the whole-sample cell,
    as before, 0.89, 0.80 at worst)."""
    import math

    from fsrsim import codes, signals, tracking
    from pipeline.ingest import _EpochBlocks

    fs, sig = 1.6368e6, signals.get("gps-l1ca")
    n_per, n_ch = 1637, 300
    ratio = []
    for j, frac in enumerate(np.linspace(0.05, 0.95, 6)):
        k = 300.0 + frac
        x = _gps_record(fs, n_ch + 10, k0_s=k / fs, cn0=45.0, seed=j)
        a = search(x[:10 * n_per], fs, "gps-l1ca", 7, doppler_max_hz=3000.0)
        a = search(x[:10 * n_per], fs, "gps-l1ca", 7, doppler_max_hz=300.0,
                   doppler_step_hz=50.0, doppler_center_hz=a.doppler_hz)
        k0 = int(math.ceil(a.code_phase_fine_samples - 1e-9))
        blk = _EpochBlocks(x, fs, codes.bipolar("gps-l1ca", 7).astype(float), 1023, k0, n_ch)
        r = tracking.track(blk, n_ch, 1e-3, 1023, sig.chip_rate_hz, sig.carrier_hz,
                           a.doppler_hz, (k0 - a.code_phase_fine_samples) / 1.6,
                           tracking.LoopConfig(pull_in_ms=200), bit_period=20,
                           block_s=n_per / fs)
        p = np.abs(r.prompt)
        ratio.append(np.mean(p[:20]) / np.mean(p[200:]))
    assert np.mean(ratio) > 0.94 and np.min(ratio) > 0.88, ratio


def test_ingest_acquisition_periods_reach_fainter_satellites(tmp_path, capsys):
    """GPS C/A at 33 dB-Hz: ingest's default 10 code periods of acquisition find it in
    about 1 of 20 records (measured 0/20 at 32, 2/20 at 34, 20/20 at 38 dB-Hz), 100
    periods always (20/20 from 32 dB-Hz, 17/20 at 30); the option is checked."""
    import h5py

    rec = tmp_path / "g.dat"
    _gps_record(4e6, 300, cn0=33.0, seed=3).tofile(rec)
    st = tmp_path / "st.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n')
    base = ["ingest", str(rec), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6",
            "--stations", str(st), "--prn", "7", "--doppler-max-hz", "3000"]
    assert cli.main(base + ["-o", str(tmp_path / "a.h5")]) == 0
    with h5py.File(tmp_path / "a.h5") as f:
        assert f["geometry/tx_id"].size == 0
    assert "no satellite above the acquisition threshold" in capsys.readouterr().err
    assert cli.main(base + ["--acquisition-periods", "100", "-o", str(tmp_path / "b.h5")]) == 0
    with h5py.File(tmp_path / "b.h5") as f:
        assert [x.decode() for x in f["geometry/tx_id"][()]] == ["G07"]
    capsys.readouterr()
    assert cli.main(base + ["--acquisition-periods", "0", "-o", str(tmp_path / "c.h5")]) == 2
    assert "--acquisition-periods" in capsys.readouterr().err
    assert not (tmp_path / "c.h5").exists()


@pytest.mark.parametrize("cn0", [30.0, 36.0, 45.0])
def test_direct_amplitude_takes_the_noise_out(cn0):
    """Prompts of a unit direct path in complex noise of variance 1 / (C/N0 T): the
    amplitude ingest normalises by is 1 within 4 standard errors (20000 prompts, about
    0.6 % at 30 dB-Hz), from the C/N0 or, without one, from the prompts' moments; the
    mean |P| it used had the Rician excess (1.28 at 30 dB-Hz: written amplitudes of
    0.78)."""
    from pipeline.ingest import direct_amplitude

    rng = np.random.default_rng(int(cn0))
    n, T = 20000, 1e-3
    ct = 10 ** (cn0 / 10) * T
    bits = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    p = bits * np.exp(0.3j) + (rng.standard_normal(n) + 1j * rng.standard_normal(n)) \
        * np.sqrt(0.5 / ct)
    a = direct_amplitude(p, cn0, T)
    se = np.sqrt((1 + 1 / ct) / ct / n) / 2 + 1e-4  # (the rms's standard error, roughly)
    assert abs(a - 1.0) < 4 * se, (a, se)
    # without a C/N0 (a record too short to track one): the moments' own estimate (M2M4),
    # noisier: its spread over 200 seeds of 20000 prompts is 0.010 at 30 dB-Hz, 0.0027 at
    # 36, 0.0008 at 45 (mean 1.0005 to 1.0001); 4 of those
    tol = {30.0: 0.041, 36.0: 0.011, 45.0: 0.0034}[cn0]
    assert abs(direct_amplitude(p, None, T) - 1.0) < tol
    if cn0 == 30.0:
        assert np.mean(np.abs(p)) > 1.2  # what the old normalisation divided by


def _bds_record(signal, prn, fs, n_ms, k0_s, fd=1500.0, cn0=45.0, seed=0):
    """A BeiDou signal sampled from each sample's chip index (code Doppler included), no
    NH or bits (10 ms: the phase is what is measured), unit noise."""
    from fsrsim import codes, signals

    sg = signals.get(signal)
    c = codes.bipolar(signal, prn)
    t = np.arange(int(round(fs * n_ms * 1e-3))) / fs
    chip = np.floor((t - k0_s) * sg.chip_rate_hz * (1 + fd / sg.carrier_hz)).astype(
        np.int64) % c.size
    rng = np.random.default_rng(seed)
    a = np.sqrt(10 ** (cn0 / 10) / fs)
    return (a * c[chip] * np.exp(2j * np.pi * fd * t) + (rng.standard_normal(t.size) + 1j
            * rng.standard_normal(t.size)) / np.sqrt(2)).astype(np.complex64)


@pytest.mark.parametrize("signal, fs", [("bds-b3i", 25e6), ("bds-b1i", 5e6)])
def test_fine_code_phase_is_the_first_blocks(signal, fs):
    """B3I at 25 Msps, 1.5 kHz: the code Doppler moves the epoch 0.03 sample a block, less
    than the whole-sample roll-back of the non-coherent sum resolves, so the sum's peak is
    the blocks' mean epoch; the estimate is the first block's (which ingest starts from):
    its mean error had been -0.136 sample over 10 blocks (the middle block's); now within
    0.05, rms under 0.1 (measured -0.003, 0.052; B1I at 5 Msps +0.019, 0.054)."""
    err = []
    for j, frac in enumerate(np.linspace(0.05, 0.95, 10)):
        k = 300.0 + frac
        r = search(_bds_record(signal, 7, fs, 10, k / fs, seed=j), fs, signal, 7,
                   doppler_max_hz=2000.0, n_noncoh=10)
        err.append(r.code_phase_fine_samples - k)
    assert abs(np.mean(err)) < 0.05 and np.sqrt(np.mean(np.square(err))) < 0.1, err


def test_fine_code_phase_stays_in_its_documented_range():
    """B3I at 25 Msps with chip 0 at -0.45 sample (just before the code epoch's sample):
    the fine code phase had come out 24999.551 of 25000 samples (right modulo the period,
    outside its documented [-1/2, n_per - 1/2)), and `fsr ingest` then started tracking a
    code period late. Now -0.45 to within 0.05 sample (review, session 17)."""
    from fsrsim import codes, synth
    from fsrsim.acquisition import search
    from fsrsim.signals import get

    s, fs, fd, eps, nb = get("bds-b3i"), 25e6, 1500.0, -0.45, 10
    n = int(round(fs * s.code_period_s))
    q = fs / s.chip_rate_hz
    rate = s.chip_rate_hz * (1 + fd / s.carrier_hz)
    m = np.arange(nb)
    b = np.zeros((nb, 16))
    b[:, 0] = -eps / q + rate * (n / fs) * m
    b[:, 1] = rate
    b[:, 2] = (0.3 + fd * (n / fs) * m) % 1
    b[:, 3] = fd
    b[:, 5] = 1
    b[:, 8], b[:, 9] = b[:, 0], rate
    b[:, 12:] = b[:, [0, 1, 2, 3]]
    x = synth.synthesize(codes.bipolar("bds-b3i", 30).astype(float), fs, n, b, cn0_dbhz=55.0,
                         seed=3)
    r = search(x, fs, "bds-b3i", 30, doppler_max_hz=10e3, n_noncoh=nb)
    assert r.detected
    assert -0.5 <= r.code_phase_fine_samples < n - 0.5
    assert r.code_phase_fine_samples == pytest.approx(eps, abs=0.05)
