"""`fsr record`: a scenario's IF recordings, then the receiver (`fsr ingest`: acquisition
and tracking) and the detector on them, against the scenario's truth."""

import json

import numpy as np
import pytest

from fsrsim.acquisition import search
from pipeline import cli, h5io
from pipeline.recordings import read

SCENARIO = """
[scenario]
name = "record-test"
seed = 3
duration_s = 6.0

[signal]
name = "gps-l1ca"
cn0_dbhz = 45.0
t_int_s = 1e-3
sample_rate_hz = 4.092e6

[[transmitter]]
id = "T1"
prn = 19
pos_m = [100e3, 200e3, 20200e3]

[[receiver]]
id = "R1"
pos_m = [0.0, 0.0, 0.0]

[[receiver]]
id = "R2"
pos_m = [400.0, 400.0, 10.0]

[target]
planform = "a320"
pos_m = [-812.9918463764329, -778.3414137605018, 7003.712705068383]
vel_mps = [247.4858262856319, 247.48582628563184, -1.237568356127719]
acc_mps2 = [0.0, 0.0, 0.0]
"""


def run(capsys, *argv):
    rc = cli.main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    sc = d / "scenario.toml"
    sc.write_text(SCENARIO)
    rc = cli.main(["record", str(sc), "--out", str(d / "rec"), "--format", "int8", "--json",
                   "--quiet"])
    assert rc == 0
    return d


def test_recordings_files_and_noise(recorded):
    rec = recorded / "rec"
    truth = json.loads((rec / "truth.json").read_text())
    n = int(round(6.0 * 4.092e6))
    assert truth["samples"] == n and truth["format"] == "int8"
    for f in ("R1.dat", "R2.dat"):
        assert (rec / f).stat().st_size == 2 * n  # interleaved int8 I/Q
    # the full scale: the noise's bound 1.74 plus 2.5 times the satellite's amplitude
    amp = np.sqrt(10 ** 4.5 / 4.092e6)
    assert truth["full_scale"] == pytest.approx(1.74 + 2.5 * amp, rel=1e-12)
    assert truth["clipped"] == 0
    # unit noise variance per complex sample (the satellite adds C/N0 / fs = 7.7e-3, the
    # int8 step adds 2 step^2/12 = 5e-5): 2^20 samples, 4 sigma band
    step = truth["full_scale"] / 127
    x = read(rec / "R1.dat", "int8", max_samples=1 << 20) * step
    var = np.mean(np.abs(x) ** 2)
    want = 1.0 + amp ** 2 + 2 * step ** 2 / 12
    assert abs(var - want) < 4 * want * np.sqrt(1.0 / (1 << 20))
    # the truth: T1-R1 crosses 3.42 s in (the paper_run line), T1-R2 5.04 s
    tc = {(c["tx"], c["rx"]): c["time_s"] for c in truth["crossings"]}
    assert tc[("T1", "R1")] == pytest.approx(3.425, abs=2e-3)
    assert tc[("T1", "R2")] == pytest.approx(5.040, abs=2e-3)
    # the true stations (no [errors] here: stations.toml has them too, no pos_sigma_m)
    assert truth["receivers"] == [dict(id="R1", pos_m=[0.0, 0.0, 0.0]),
                                  dict(id="R2", pos_m=[400.0, 400.0, 10.0])]
    assert truth["transmitters"][0]["pos_m"] == [100e3, 200e3, 20200e3]
    assert "pos_sigma_m" not in (rec / "stations.toml").read_text()
    # each pair's direct path at t = 0 (session 19): a fixed satellite, so Doppler 0 and
    # the code phase the range's delay modulo a code period, in samples (closed form);
    # and the acquisition of the recording finds it there (its fine code phase within
    # 0.2 sample at 45 dB-Hz over 10 periods; Doppler on its 500 Hz grid)
    d = {(p["tx"], p["rx"]): p for p in truth["direct"]}
    for rid, rx in (("R1", [0.0, 0.0, 0.0]), ("R2", [400.0, 400.0, 10.0])):
        r = float(np.linalg.norm(np.array([100e3, 200e3, 20200e3]) - rx))
        assert d[("T1", rid)]["range_m"] == pytest.approx(r, rel=1e-12)
        assert d[("T1", rid)]["doppler_hz"] == 0.0
        want = (r / 299792458.0) % 1e-3 * 4.092e6
        assert d[("T1", rid)]["code_phase_samples"] == pytest.approx(want, abs=1e-6)
    x = read(rec / "R1.dat", "int8", max_samples=10 * 4092)
    a = search(x, 4.092e6, "gps-l1ca", 19, doppler_max_hz=2000.0)
    assert a.detected and abs(a.doppler_hz - d[("T1", "R1")]["doppler_hz"]) <= 250.0
    assert abs(a.code_phase_fine_samples - d[("T1", "R1")]["code_phase_samples"]) < 0.2


def test_ingest_and_detect_recover_the_truth(recorded, capsys):
    """The receiver acquires PRN 19 in both recordings, tracks it (C/N0 within 1 dB of the
    45 dB-Hz simulated), and the detector finds both crossings within 4 of its sigmas of the
    truth: the whole receiver chain on sample-level data, the PLL included."""
    rec = recorded / "rec"
    corr = recorded / "corr.h5"
    rc, out, _ = run(capsys, "ingest", rec / "R1.dat", rec / "R2.dat", "--signal", "gps-l1ca",
                     "--sample-rate-hz", "4.092e6", "--format", "int8", "--stations",
                     rec / "stations.toml", "-o", corr, "--json")
    assert rc == 0, out
    assert json.loads(out) == dict(output=str(corr), channels=2, satellites=["G19"])
    c = h5io.read_correlations(corr)
    assert list(c["tx_id"]) == ["G19"] and list(c["rx_id"]) == ["R1", "R2"]
    np.testing.assert_allclose(c["cn0_dbhz"], 45.0, atol=1.0)
    np.testing.assert_allclose(c["tx_pos_m"][0], [100e3, 200e3, 20200e3])
    # the intervals start after the tracks settled (about 0.6 s), in seconds from sample 0
    assert 0.3 < c["t_s"][0] < 1.5
    # (the line through the epochs: its spacing is the code period to a sample over the
    # record, 1 / (fs 5 s) = 5e-8)
    np.testing.assert_allclose(np.diff(c["t_s"]), 1e-3, rtol=1 / (4.092e6 * 5.0))
    # --prn: the search restricted to the listed PRNs finds the same channel, tracked the
    # same; a PRN the signal does not have is refused (exit 2) before any work
    args = (rec / "R1.dat", rec / "R2.dat", "--signal", "gps-l1ca", "--sample-rate-hz",
            "4.092e6", "--format", "int8", "--stations", rec / "stations.toml")
    rc, out, _ = run(capsys, "ingest", *args, "--prn", "19,3", "-o", recorded / "c19.h5")
    assert rc == 0, out
    np.testing.assert_array_equal(h5io.read_correlations(recorded / "c19.h5")["prompt"],
                                  c["prompt"])
    rc, _, err = run(capsys, "ingest", *args, "--prn", "19,38", "-o", recorded / "c38.h5")
    assert rc == 2 and "no PRN 38" in err and not (recorded / "c38.h5").exists()
    # the satellites' velocities (fsr record writes them) reach the correlations file; a
    # satellite id of no such form, and a scenario's key ingest does not use, are refused
    # before any work (they had been dropped without a word: replay took the satellites
    # as fixed, and an id 'G1' for G01 left its position NaN)
    text = (rec / "stations.toml").read_text()
    assert "vel_mps = [0.0, 0.0, 0.0]" in text
    st = recorded / "st_vel.toml"
    st.write_text(text.replace("vel_mps = [0.0, 0.0, 0.0]", "vel_mps = [3000.0, -500.0, 0.0]"))
    args_v = args[:-1] + (st,)
    rc, out, _ = run(capsys, "ingest", *args_v, "--prn", "19", "-o", recorded / "cv.h5")
    assert rc == 0, out
    np.testing.assert_array_equal(h5io.read_correlations(recorded / "cv.h5")["tx_vel_mps"],
                                  [[3000.0, -500.0, 0.0]])
    # a station's pos_sigma_m reaches /geometry's sigmas (the estimate takes them in);
    # a negative one is refused naming it
    st.write_text(text.replace('id = "R2"', 'id = "R2"\npos_sigma_m = 0.5')
                  .replace('id = "G19"', 'id = "G19"\npos_sigma_m = 800.0'))
    rc, out, _ = run(capsys, "ingest", *args_v, "--prn", "19", "-o", recorded / "cs.h5")
    assert rc == 0, out
    cs = h5io.read_correlations(recorded / "cs.h5")
    np.testing.assert_array_equal(cs["rx_pos_sigma_m"], [0.0, 0.5])
    np.testing.assert_array_equal(cs["tx_pos_sigma_m"], [800.0])
    st.write_text(text.replace('id = "R2"', 'id = "R2"\npos_sigma_m = -0.5'))
    rc, _, err = run(capsys, "ingest", *args_v, "--prn", "19", "-o", recorded / "cn.h5")
    assert rc == 2 and "[receiver 1] key 'pos_sigma_m'" in err, err
    assert not (recorded / "cn.h5").exists()
    # another constellation's satellite in a shared stations file is left alone
    st.write_text(text + '\n[[transmitter]]\nid = "C30"\npos_m = [1.0, 2.0, 3.0e7]\n'
                  '\n[[transmitter]]\nid = "GAL11"\npos_m = [1.0, 2.0, 2.3e7]\n')
    rc, out, _ = run(capsys, "ingest", *args_v, "--prn", "19", "-o", recorded / "cc.h5")
    assert rc == 0, out
    assert list(h5io.read_correlations(recorded / "cc.h5")["tx_id"]) == ["G19"]
    for edit, words in (('id = "G1"', "id 'G1' names no gps-l1ca satellite"),
                        ('id = "g019"', "id 'g019' names no gps-l1ca satellite"),
                        # (a trailing space had matched nothing: G19's position NaN, exit 0)
                        ('id = "G19 "', "id 'G19 ' has leading or trailing spaces"),
                        ('id = "G19"\nprn = 19', "key 'prn': not used by ingest")):
        st.write_text(text.replace('id = "G19"', edit))
        rc, _, err = run(capsys, "ingest", *args_v, "-o", recorded / "cx.h5")
        assert rc == 2 and words in err and not (recorded / "cx.h5").exists(), err
    rc, out, _ = run(capsys, "detect", corr, "-o", recorded / "det.h5", "--json")
    assert rc == 0
    truth = {c_["rx"]: c_["time_s"] for c_ in
             json.loads((rec / "truth.json").read_text())["crossings"]}
    found = json.loads(out)["crossings"]
    assert len(found) == 2
    for d in found:
        assert d["detected"]
        assert 0 < d["sigma_s"] < 1e-3
        assert abs(d["time_s"] - truth[d["rx"]]) < 4 * d["sigma_s"], d


def test_record_refuses_bad_input_and_keeps_existing_files(recorded, capsys):
    rec = recorded / "rec"
    before = (rec / "R1.dat").stat().st_mtime_ns
    rc, _, err = run(capsys, "record", recorded / "scenario.toml", "--out", rec, "--quiet")
    assert rc == 2 and "exists" in err and "--overwrite" in err
    assert (rec / "R1.dat").stat().st_mtime_ns == before
    with pytest.raises(SystemExit) as e:
        cli.main(["record", str(recorded / "scenario.toml"), "--out", str(recorded / "x"),
                  "--format", "int4"])
    assert e.value.code == 2
    capsys.readouterr()
    rc, _, err = run(capsys, "record", recorded / "scenario.toml", "--out", recorded / "y",
                     "--set", "signal.sample_rate_hz=1e6", "--quiet")
    assert rc == 2 and "sample_rate_hz" in err and "chip rate" in err
    assert not (recorded / "y").exists() and not (recorded / "y.partial").exists()
    # too long a recording, or more than the free disk holds: refused before any work (a
    # 1e5 s one had been killed for memory after a minute, its partial file left behind)
    for kv, words in (("scenario.duration_s=1e5", "code periods"),
                      ("scenario.duration_s=5000", "GB are free")):
        extra = ["--set", "signal.sample_rate_hz=40e6"] if "5000" in kv else []
        rc, _, err = run(capsys, "record", recorded / "scenario.toml", "--out",
                         recorded / "y", "--set", kv, "--quiet", *extra)
        assert rc == 2 and words in err, err
        assert not (recorded / "y").exists()
        assert [p.name for p in recorded.iterdir() if p.name.startswith(".y.partial")] == []
    # a receiver id that is not a file name, and two transmitters on one PRN: exit 2
    text = (recorded / "scenario.toml").read_text()
    for bad, words in ((text.replace('id = "R2"', 'id = "a/b"'), "found 'a/b'"),
                       (text.replace('id = "R2"', 'id = "a b?"'), "receiver id 'a b?'"),
                       (text.replace("[target]", '[[transmitter]]\nid = "T2"\nprn = 19\n'
                                     'pos_m = [200e3, 300e3, 20200e3]\n\n[target]'),
                        "the same PRN 19")):
        sc = recorded / "bad.toml"
        sc.write_text(bad)
        rc, _, err = run(capsys, "record", sc, "--out", recorded / "z", "--quiet")
        assert rc == 2 and words in err, err
        assert not (recorded / "z").exists()
    # someone's DIR.partial is not touched; --overwrite with fewer receivers removes the
    # previous run's extra recording (stations.toml lists only the new ones)
    keep = recorded / "rec.partial"
    keep.mkdir()
    (keep / "precious.txt").write_text("mine")
    one = recorded / "one.toml"
    one.write_text(text[:text.index('[[receiver]]\nid = "R2"')] + text[text.index("[target]"):])
    rc, _, _ = run(capsys, "record", one, "--out", rec, "--overwrite", "--quiet",
                   "--set", "scenario.duration_s=0.05")
    assert rc == 0
    assert (keep / "precious.txt").read_text() == "mine"
    assert (rec / "R1.dat").exists() and not (rec / "R2.dat").exists()
    assert "R2" not in (rec / "stations.toml").read_text()
    assert [p.name for p in recorded.iterdir() if p.name.startswith(".rec.partial")] == []


def _residual_ratio(c, field, t_s_field, t0, half_s=0.1):
    """Power of (prompt - (1 + S)) within half_s of the crossing, bits and the carrier's
    constant phase removed, over the prompt's noise power 1.5 s before it."""
    ti = c["t_s"]
    i0, i1 = np.searchsorted(ti, t0 - half_s), np.searchsorted(ti, t0 + half_s)
    j0 = np.searchsorted(t_s_field, ti[i0] - 1e-6)
    model = 1 + field[j0:j0 + (i1 - i0)]
    p = c["prompt"][0, 0, i0:i1]
    z = p * np.sign(np.real(p * np.conj(model)))
    z = z * np.exp(-1j * np.angle(np.sum(z * np.conj(model))))
    a0 = np.searchsorted(ti, t0 - 1.6)
    q = c["prompt"][0, 0, a0:a0 + (i1 - i0)]
    zq = q * np.sign(np.real(q))
    return np.mean(np.abs(z - model) ** 2) / np.mean(np.abs(zq - np.mean(zq)) ** 2)


def test_smoothed_carrier_undoes_the_pll_following_the_signature(tmp_path, capsys):
    """At 55 dB-Hz the PLL (5 Hz) follows part of the signature's phase near the crossing,
    where its chirp passes through 0 Hz: the PLL's own prompts differ from 1 + S (the
    truth's field) by more than their noise there (measured 2-6x), while the prompts
    against the smoothed carrier (the default, 2 s) match 1 + S to the noise: the ratio's
    sampling sigma is 0.1 (200 prompts), so 1.3 is 3 sigma."""
    sc = tmp_path / "sc.toml"
    text = SCENARIO.replace("cn0_dbhz = 45.0", "cn0_dbhz = 55.0").replace(
        "duration_s = 6.0", "duration_s = 5.0")
    sc.write_text(text[:text.index('[[receiver]]\nid = "R2"')] + text[text.index("[target]"):])
    assert cli.main(["record", str(sc), "--out", str(tmp_path / "rec"), "--quiet"]) == 0
    assert cli.main(["simulate", str(sc), "-o", str(tmp_path / "sim.h5"), "--truth-field",
                     "--quiet"]) == 0
    sim = h5io.read_correlations(tmp_path / "sim.h5")
    t0 = json.loads((tmp_path / "rec" / "truth.json").read_text())["crossings"][0]["time_s"]
    ratio = {}
    for sm in ("0", "2"):
        out = tmp_path / f"corr_{sm}.h5"
        assert cli.main(["ingest", str(tmp_path / "rec" / "R1.dat"), "--signal", "gps-l1ca",
                         "--sample-rate-hz", "4.092e6", "--format", "int16", "--stations",
                         str(tmp_path / "rec" / "stations.toml"), "-o", str(out),
                         "--carrier-smoothing-s", sm]) == 0
        c = h5io.read_correlations(out)
        assert list(c["tx_id"]) == ["G19"]
        ratio[sm] = _residual_ratio(c, sim["truth"]["field"][0, 0], sim["t_s"], t0)
    capsys.readouterr()
    assert ratio["0"] > 1.5, ratio
    assert ratio["2"] < 1.3, ratio


@pytest.mark.slow
def test_detector_through_the_receiver_reaches_the_bound(tmp_path, capsys):
    """30 recordings (noise and bits seeds 1-30) of the A320 crossing one GPS baseline at
    7 km, 45 dB-Hz, each through `fsr record`, `fsr ingest` (acquisition, FLL/PLL/DLL
    tracking, the smoothed carrier) and `fsr detect`: RMSE within 1.5 times the crossing-
    time CRLB and bias within a third of it (plus 3 standard errors), as the detector
    on the correlator fidelity. The PLL's own prompts (no smoothing) are measured too."""
    from pipeline import config as cfgmod
    from pipeline import crlb as crlbstage

    sc_path = tmp_path / "sc.toml"
    text = SCENARIO.replace("duration_s = 6.0", "duration_s = 5.0")
    sc_path.write_text(text[:text.index('[[receiver]]\nid = "R2"')] + text[text.index("[target]"):])
    sc = cfgmod.load(sc_path)
    ref = crlbstage.run(sc, [45.0], 30, 1, pair="T1,R1", progress=False)["points"][0]
    bound = ref["crlb_s"]  # and the detector on 30 correlator-fidelity realisations
    t0 = None
    errs = {"2": [], "0": []}
    for seed in range(1, 31):
        rec = tmp_path / f"rec{seed}"
        assert cli.main(["record", str(sc_path), "--out", str(rec), "--seed", str(seed),
                         "--quiet"]) == 0
        t0 = json.loads((rec / "truth.json").read_text())["crossings"][0]["time_s"]
        for sm in errs:
            corr = tmp_path / f"c{seed}_{sm}.h5"
            assert cli.main(["ingest", str(rec / "R1.dat"), "--signal", "gps-l1ca",
                             "--sample-rate-hz", "4.092e6", "--format", "int16", "--stations",
                             str(rec / "stations.toml"), "-o", str(corr),
                             "--carrier-smoothing-s", sm]) == 0
            capsys.readouterr()
            assert cli.main(["detect", str(corr), "-o", str(tmp_path / "d.h5"), "--json",
                             "--overwrite"]) == 0
            d = json.loads(capsys.readouterr().out)["crossings"][0]
            errs[sm].append(d["time_s"] - t0 if d["detected"] else np.nan)
        (rec / "R1.dat").unlink()
    out = {}
    for sm, e in errs.items():
        e = np.array(e)
        ok = e[np.isfinite(e)]
        out[sm] = (ok.size / e.size, np.sqrt(np.mean(ok**2)) / bound, np.mean(ok) / bound)
    with capsys.disabled():
        print(f"\nthrough the receiver, GPS A320 7 km 45 dB-Hz, 30 recordings, CRLB "
              f"{bound * 1e3:.3f} ms; correlator fidelity: RMSE/CRLB "
              f"{ref['rmse_s'] / bound:.2f} bias/CRLB {ref['bias_s'] / bound:+.2f}")
        for sm, (pd, r, b) in out.items():
            print(f"  carrier smoothing {sm} s: pd {pd:.2f} RMSE/CRLB {r:.2f} bias/CRLB {b:+.2f}")
    pd, r, b = out["2"]
    assert pd >= 0.9 and r <= 1.5
    assert abs(b) <= 1 / 3 + 3 * r / np.sqrt(30)


def test_record_writes_the_stations_as_measured(tmp_path):
    """With [errors] station sigmas, stations.toml holds the stations as measured (the
    positions fsr simulate writes for the same scenario and seed) with each station's
    pos_sigma_m, which fsr ingest reads back; truth.json's are the true ones. Without
    (the recorded fixture's scenario), the true positions and no pos_sigma_m."""
    import tomllib

    from pipeline import config, ingest, record, simulate

    p = tmp_path / "s.toml"
    p.write_text(SCENARIO + "\n[errors]\nreceiver_pos_m = 2.0\ntransmitter_pos_m = 500.0\n")
    sc = config.load(p)
    spec = sc.sim_spec("sample")
    text = record.stations_toml(sc, spec)
    rx, tx, rs, ts = simulate.stations(sc)
    raw = tomllib.loads(text)
    np.testing.assert_array_equal([r["pos_m"] for r in raw["receiver"]], rx)
    np.testing.assert_array_equal([t["pos_m"] for t in raw["transmitter"]], tx)
    assert np.all(rx != np.array(sc.rx_pos_m)) and np.all(tx != np.array(sc.tx_pos_m))
    st = tmp_path / "stations.toml"
    st.write_text(text)
    got_rx, got_tx = ingest.read_stations(st, 2, "gps-l1ca")
    assert [r["pos_sigma_m"] for r in got_rx] == [2.0, 2.0]
    assert got_tx["G19"][2] == 500.0
    exact = tomllib.loads(record.stations_toml(sc, spec, exact=True))
    np.testing.assert_array_equal([r["pos_m"] for r in exact["receiver"]], sc.rx_pos_m)
    assert all("pos_sigma_m" not in r for r in exact["receiver"] + exact["transmitter"])

