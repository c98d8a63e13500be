"""Issues 5 and 6 end to end: fsr detect, fsr run, fsr replay, fsr crlb and the
signal-level Monte Carlo, on small scenarios (JSON, files, exit codes, identities)."""

import json
import math

import h5py
import numpy as np
import pytest

from pipeline import cli, h5io

from conftest import SCENARIOS

BENCH = SCENARIOS / "detector_zenith.toml"
T3 = SCENARIOS / "paper_table3.toml"


def run(capsys, *argv):
    rc = cli.main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def a320_t3(tmp_path_factory):
    """The paper's network with the A320-like planform, no acceleration (a detector fitted
    for constant speed), the crossings inside the record, 50 dB-Hz: every crossing
    detected."""
    text = T3.read_text()
    text = text[: text.index("[[target.part]]")]
    p = tmp_path_factory.mktemp("sc") / "t3_a320.toml"
    # 3 s earlier along the track: the crossings fall 3.4 to 6.1 s into the 10 s record
    p.write_text(text.replace("acc_mps2 = [35.355118040804555, 35.35511804080455, "
                              "-0.176795479446817]", "acc_mps2 = [0.0, 0.0, 0.0]")
                 .replace("pos_m = [-70.53436751953727, -35.88393490360636, 7000.0]",
                          "pos_m = [-812.9918463764329, -778.3414137605018, 7003.712705068383]")
                 .replace("cn0_dbhz = 45.0", "cn0_dbhz = 50.0"))
    return p


def test_detect_json_and_file(tmp_path, capsys):
    c = tmp_path / "c.h5"
    assert run(capsys, "simulate", BENCH, "-o", c, "--quiet")[0] == 0
    d = tmp_path / "d.h5"
    rc, out, err = run(capsys, "detect", c, "-o", d, "--json", "--quiet", "--maps")
    assert rc == 0, err
    s = json.loads(out)
    (r,) = s["crossings"]
    assert set(r) >= {"tx", "rx", "time_s", "sigma_s", "chirp_rate_hzps", "snr_db",
                      "detected"}
    assert r["detected"] and abs(r["time_s"] - 5.0) < 5 * r["sigma_s"]
    # the chirp rate v^2 / (lambda d) of the bench: 200^2 / (0.1903 x 6998) = 30.0 Hz/s
    assert r["chirp_rate_hzps"] == pytest.approx(30.04, rel=0.1)
    det = h5io.read_detections(d)
    assert det["detected"][0, 0] and det["truth"] is not None
    with h5py.File(d) as f:
        assert "maps/T1-R1/power" in f and "provenance/parents/simulate" in f
        assert f["detections/p_value"][0, 0] < 1e-3
        # the local sigma x the Doppler span over the +-2 s fit window, as the JSON says
        assert f["detections/ambiguity_index"][0, 0] == pytest.approx(
            r["sigma_fisher_s"] * r["chirp_rate_hzps"] * 4.0, rel=1e-3)
        # the reported sigma takes in the side minima: at least the local one
        assert r["sigma_s"] >= r["sigma_fisher_s"] > 0
        assert f["detections/crossing_time_sigma_fisher_s"][0, 0] == pytest.approx(
            r["sigma_fisher_s"])
        assert f["detections/side_minima_weight"][0, 0] == pytest.approx(
            r["side_minima_weight"])
        assert r["ambiguity_index"] == pytest.approx(f["detections/ambiguity_index"][0, 0])
    png = tmp_path / "tf.png"
    rc, _, err = run(capsys, "plot", c, "--kind", "tfmap", "-o", png)
    assert rc == 0 and png.read_bytes()[:4] == b"\x89PNG", err


def _record_detect_calls(monkeypatch):
    """Wrap fsrsim.detection.detect to record the keywords each call gets (in-process)."""
    from fsrsim import detection

    calls = []
    real = detection.detect

    def spy(*a, **kw):
        calls.append(kw)
        return real(*a, **kw)
    monkeypatch.setattr(detection, "detect", spy)
    return calls


def test_the_files_record_the_acceleration_box_in_force():
    """`accel_box_per_s` (provenance of detections, crlb and signal-level Monte Carlo files):
    the detector's own 0.2 / s without a stated acceleration; NaN under a stated one (which
    governs) and at constant speed (no acceleration fitted)."""
    from pipeline.detect import prior_attrs

    assert prior_attrs()["accel_box_per_s"] == 0.2
    assert prior_attrs(min_speed_mps=150.0)["accel_box_per_s"] == 0.2
    assert np.isnan(prior_attrs(3.0)["accel_box_per_s"])
    assert np.isnan(prior_attrs(constant_speed=True)["accel_box_per_s"])


def test_detect_with_a_stated_prior(tmp_path, capsys, monkeypatch):
    """--max-accel / --min-speed reach the detector of fsr detect, crlb, replay and run, and
    their files; bad values exit 2 naming the option, before anything is written."""
    c = tmp_path / "c.h5"
    assert run(capsys, "simulate", BENCH, "-o", c, "--quiet")[0] == 0
    calls = _record_detect_calls(monkeypatch)
    prior = ["--max-accel", "3", "--min-speed", "150"]

    def reached(n_min=1):
        ok = (len(calls) >= n_min and all(k.get("max_accel_mps2") == 3.0
                                          and k.get("speed_range_mps") == (150.0, 350.0)
                                          for k in calls))
        calls.clear()
        return ok

    d = tmp_path / "d.h5"
    # the bench's target: 200 m/s level flight, inside an airliner's limit of 3 m/s^2
    rc, out, err = run(capsys, "detect", c, "-o", d, "--json", "--quiet", "--workers", "1",
                       *prior)
    assert rc == 0, err
    assert reached()
    s = json.loads(out)
    (r,) = s["crossings"]
    assert r["detected"] and abs(r["time_s"] - 5.0) < 5 * r["sigma_s"]
    assert r["accel_at_limit"] is False
    assert s["max_accel_mps2"] == 3.0 and s["accel_over_v_limit_per_s"] == pytest.approx(0.02)
    with h5py.File(d) as f:
        assert f["provenance"].attrs["max_accel_mps2"] == 3.0
        assert f["provenance"].attrs["min_speed_mps"] == 150.0
        # (the stated limit governs: the detector's own box is not applied, NaN)
        assert np.isnan(f["provenance"].attrs["accel_box_per_s"])
        assert not f["detections/accel_at_limit"][0, 0]
    # a limit of 0 holds the fit at constant speed: on the limit, and said so
    rc, out, err = run(capsys, "detect", c, "-o", tmp_path / "d2.h5", "--json", "--quiet",
                       "--max-accel", "0")
    assert rc == 0, err
    assert json.loads(out)["crossings"][0]["accel_at_limit"] is True
    calls.clear()
    rc, _, err = run(capsys, "detect", c, "-o", tmp_path / "d0.h5", "--quiet", "--workers", "1")
    assert rc == 0 and calls and all("max_accel_mps2" not in k for k in calls)
    with h5py.File(tmp_path / "d0.h5") as f:
        assert np.isnan(f["provenance"].attrs["max_accel_mps2"])
        assert f["provenance"].attrs["accel_box_per_s"] == 0.2  # (the detector's own box)
    calls.clear()
    o = tmp_path / "crlb.h5"
    rc, out, err = run(capsys, "crlb", BENCH, "--cn0", "50", "--trials", "2", "-o", o,
                       "--json", "--quiet", *prior)
    assert rc == 0, err
    assert reached(2)
    s = json.loads(out)
    assert s["max_accel_mps2"] == 3.0 and s["min_speed_mps"] == 150.0
    assert s["points"][0]["pd"] == 1.0
    with h5py.File(o) as f:
        assert f["provenance"].attrs["max_accel_mps2"] == 3.0
    # fsr replay and fsr run (the bench's one crossing is too few to estimate from: exit 2,
    # the detections written)
    for cmd in (["replay", c], ["run", BENCH]):
        out_dir = tmp_path / cmd[0]
        rc, out, err = run(capsys, *cmd, "--out", out_dir, "--quiet", "--workers", "1",
                           *prior)
        assert rc == 2 and "fewer crossings than unknowns" in out + err, (cmd, out, err)
        assert reached(), cmd
        with h5py.File(out_dir / "detections.h5") as f:
            assert f["provenance"].attrs["max_accel_mps2"] == 3.0
    for bad, words in ((["--max-accel", "-1"], "--max-accel"),
                       (["--max-accel", "nan"], "--max-accel"),
                       (["--min-speed", "0"], "--min-speed"),
                       (["--min-speed", "400"], "--min-speed"),
                       (["--max-accel", "3", "--constant-speed"], "--constant-speed")):
        o = tmp_path / "bad.h5"
        rc, _, err = run(capsys, "detect", c, "-o", o, "--quiet", *bad)
        assert rc == 2 and words in err and not o.exists(), (bad, err)
        rc, _, err = run(capsys, "crlb", BENCH, "--cn0", "50", "--trials", "1", "-o", o,
                         "--quiet", *bad)
        assert rc == 2 and words in err and not o.exists(), (bad, err)
        for cmd in (["replay", c], ["run", BENCH]):
            rc, _, err = run(capsys, *cmd, "--out", tmp_path / "bad", "--quiet", *bad)
            assert rc == 2 and words in err and not (tmp_path / "bad").exists(), (bad, err)
    assert not calls  # bad input: the detector never ran


def test_no_signature_is_not_detected(tmp_path, capsys):
    """A target far from the baseline: a channel of noise, "not detected", exit 0."""
    c = tmp_path / "c.h5"
    run(capsys, "simulate", BENCH, "-o", c, "--quiet", "--set",
        "target.pos_m=[-1000.0, 20e3, 7000.0]")
    rc, out, err = run(capsys, "detect", c, "-o", tmp_path / "d.h5", "--json", "--quiet")
    assert rc == 0, err
    assert json.loads(out)["crossings"][0]["detected"] is False


def test_run_and_replay_identical(tmp_path, capsys, a320_t3):
    """fsr run on the paper's network: the estimate within its reported uncertainty of the
    truth (Mahalanobis distance of the position error); replaying the run's correlations
    file gives the identical estimate, with the detection on any number of processes."""
    out = tmp_path / "run"
    rc, o, err = run(capsys, "run", a320_t3, "--out", out, "--json", "--quiet", "--method",
                     "gls", "--workers", "2")
    assert rc == 0, err
    s = json.loads(o)
    assert set(s) >= {"estimate", "truth", "error_pos_m"}
    assert s["estimate"]["method"] == "gls"
    assert all(r["detected"] for r in s["detect"]["crossings"])
    # gls reports the position at the first crossing, on that baseline and in the plane:
    # its position covariance has rank 1, and the distance is a chi with 1 degree of
    # freedom (p = 0.999: 3.29); the error's part outside that range is rounding
    assert s["error_mahalanobis_dof"] == 1
    assert s["error_mahalanobis_pos"] < 3.29
    assert s["error_outside_cov_m"] < 1e-6
    for name in ("correlations.h5", "detections.h5", "estimate.h5", "summary.json",
                 "report.png"):
        assert (out / name).exists()
    assert (out / "report.png").read_bytes()[:4] == b"\x89PNG"
    # the provenance names each parent where it lives, not the staging folder it was in
    with h5py.File(out / "estimate.h5") as f:
        assert f["provenance/parents/detect"].attrs["path"] == str(out / "detections.h5")
    with h5py.File(out / "detections.h5") as f:
        assert f["provenance/parents/simulate"].attrs["path"] == str(out / "correlations.h5")
    # the run detected its six pairs on a pool of two processes, the replay in this one:
    # the same detections to the last bit, the same estimate
    rp = tmp_path / "replay"
    rc, o2, err = run(capsys, "replay", out / "correlations.h5", "--out", rp, "--json",
                      "--quiet", "--method", "gls", "--workers", "1")
    assert rc == 0, err
    s2 = json.loads(o2)
    assert s2["estimate"]["pos_m"] == s["estimate"]["pos_m"]
    assert s2["estimate"]["cov"] == s["estimate"]["cov"]
    with h5py.File(out / "detections.h5") as f, h5py.File(rp / "detections.h5") as g:
        assert set(f["detections"]) == set(g["detections"]) and len(f["detections"]) >= 12
        for name in f["detections"]:
            np.testing.assert_array_equal(f["detections"][name][()],
                                          g["detections"][name][()])
    rc, _, err = run(capsys, "replay", out / "correlations.h5", "--out", tmp_path / "bad",
                     "--quiet", "--workers", "-1")
    assert rc == 2 and "--workers" in err and not (tmp_path / "bad").exists()
    # the folder is refused whole without --overwrite
    rc, _, err = run(capsys, "run", a320_t3, "--out", out, "--quiet")
    assert rc == 2 and "exists" in err


def test_replay_third_party_file_without_truth(tmp_path, capsys, a320_t3):
    """A correlations file with only the required datasets (docs/FORMAT.md) replays."""
    out = tmp_path / "run"
    run(capsys, "run", a320_t3, "--out", out, "--quiet")
    src = h5io.read_correlations(out / "correlations.h5")
    p = tmp_path / "theirs.h5"
    with h5py.File(p, "w") as f:
        f.attrs.update(schema="fsrsim/correlations", schema_version="1.0")
        g = f.create_group("geometry")
        for name, data, u in (("tx_id", np.array(src["tx_id"], dtype=h5py.string_dtype()), "1"),
                              ("rx_id", np.array(src["rx_id"], dtype=h5py.string_dtype()), "1"),
                              ("tx_pos_m", src["tx_pos_m"], "m"),
                              ("rx_pos_m", src["rx_pos_m"], "m")):
            g.create_dataset(name, data=data).attrs["units"] = u
        c = f.create_group("correlations")
        c.attrs.update(t_int_s=1e-3, wavelength_m=0.2363)
        c.create_dataset("t_s", data=src["t_s"]).attrs["units"] = "s"
        c.create_dataset("prompt", data=src["prompt"])
    rc, o, err = run(capsys, "replay", p, "--out", tmp_path / "r", "--json", "--quiet")
    assert rc == 0, err
    s = json.loads(o)
    assert "truth" not in s and s["estimate"]["method"] == "paper"
    # without the signal attribute the code taper is not modelled: warned of (the times
    # moved by up to half a sigma without a word); with it, the package's own detections
    # to the bit
    assert "names no signal" in err and "code taper" in err
    own = h5io.read_detections(out / "detections.h5")
    with h5py.File(p, "a") as f:
        f["correlations"].attrs["signal"] = "bds-b3i"
    rc, o, err = run(capsys, "replay", p, "--out", tmp_path / "r2", "--json", "--quiet")
    assert rc == 0 and "code taper" not in err, err
    np.testing.assert_array_equal(h5io.read_detections(tmp_path / "r2" / "detections.h5")
                                  ["crossing_time_s"], own["crossing_time_s"])


def test_crlb_command(tmp_path, capsys):
    o = tmp_path / "crlb.h5"
    rc, out, err = run(capsys, "crlb", BENCH, "--cn0", "50", "--trials", "6", "-o", o,
                       "--json", "--quiet")
    assert rc == 0, err
    s = json.loads(out)
    (p,) = s["points"]
    assert set(p) >= {"cn0_dbhz", "crlb_s", "rmse_s", "bias_s", "pd", "sigma_missing"}
    # the bound scales as 10^(-C/N0 / 20); PHYSICS.md section 2.2 gives 0.354 ms for the
    # A320-like planform at 10 km and 45 dB-Hz over +-3 s (t0 alone); here 7 km, 50 dB-Hz,
    # +-2 s with the direct-path nuisance: the same order
    assert 0.05e-3 < p["crlb_s"] < 0.5e-3
    assert p["pd"] == 1.0
    with h5py.File(o) as f:
        assert f.attrs["schema"] == "fsrsim/crlb" and f["crlb/error_s"].shape == (1, 6)
        e50 = f["crlb/error_s"][0]
        s50 = f["crlb/sigma_s"][0]
        # the mean sigma is over the detected trials that have one, the others counted
        has = np.isfinite(e50) & np.isfinite(s50)
        assert f["crlb/sigma_missing"][0] == int(np.sum(np.isfinite(e50))) - int(has.sum())
        np.testing.assert_allclose(f["crlb/mean_sigma_s"][0], s50[has].mean(), rtol=1e-12)
    assert (tmp_path / "crlb.png").exists()
    # a point's trials are keyed by its C/N0, not by its place in --cn0
    o2 = tmp_path / "crlb2.h5"
    rc, _, err = run(capsys, "crlb", BENCH, "--cn0", "45,50", "--trials", "6", "-o", o2,
                     "--quiet")
    assert rc == 0, err
    with h5py.File(o2) as f:
        np.testing.assert_array_equal(f["crlb/error_s"][1], e50)
    # --trials 0: the bound and the predicted pd alone, the same bound as with trials
    o3 = tmp_path / "crlb3.h5"
    rc, out, err = run(capsys, "crlb", BENCH, "--cn0", "45,50", "--trials", "0", "-o", o3,
                       "--quiet", "--json")
    s0 = json.loads(out)
    assert rc == 0 and [q["pd"] for q in s0["points"]] == [None, None], err
    assert s0["points"][1]["crlb_s"] == pytest.approx(p["crlb_s"], rel=1e-12)
    assert s0["points"][1]["pd_predicted"] == pytest.approx(p["pd_predicted"], rel=1e-12)
    with h5py.File(o3) as f:
        assert f["crlb/error_s"].shape == (2, 0) and np.all(np.isnan(f["crlb/pd"][()]))
    for bad, words in ((["--cn0", "x"], "--cn0"), (["--cn0", "500"], "--cn0"),
                       (["--cn0", "40", "--trials", "-1"], "--trials"),
                       (["--cn0", "40", "--pair", "T9,R1"], "--pair")):
        rc, _, err = run(capsys, "crlb", BENCH, *bad, "-o", tmp_path / "x.h5", "--quiet")
        assert rc == 2 and words in err, (bad, err)


def test_signal_level_montecarlo_same_for_any_workers(tmp_path, capsys, a320_t3):
    """The same trials for 1 or 2 workers and for any chunk size (each trial is keyed by its
    index in the run; keyed by (chunk, index in chunk) before, trials 2 and 3 changed with
    the chunk size)."""
    args = ["montecarlo", a320_t3, "--level", "signal", "--trials", "4", "--method", "gls",
            "--quiet", "--json"]
    rc, o1, err = run(capsys, *args, "--set", "montecarlo.signal_chunk_trials=2",
                      "--workers", "1", "-o", tmp_path / "a.h5")
    assert rc == 0, err
    rc, o2, err = run(capsys, *args, "--set", "montecarlo.signal_chunk_trials=2",
                      "--workers", "2", "-o", tmp_path / "b.h5")
    assert rc == 0, err
    rc, o3, err = run(capsys, *args, "--set", "montecarlo.signal_chunk_trials=4",
                      "--workers", "1", "-o", tmp_path / "c.h5")
    assert rc == 0, err
    with h5py.File(tmp_path / "a.h5") as fa:
        for other in ("b.h5", "c.h5"):
            with h5py.File(tmp_path / other) as fb:
                np.testing.assert_array_equal(fa["methods/gls/theta"][()],
                                              fb["methods/gls/theta"][()])
                np.testing.assert_array_equal(fa["signal/detected_time_s"][()],
                                              fb["signal/detected_time_s"][()])
        assert fa["signal/pd"][()].min() == 1.0
        det_t = fa["signal/detected_time_s"][()]
        det_s = fa["signal/detected_sigma_s"][()]
        has = np.isfinite(det_t) & np.isfinite(det_s)
        np.testing.assert_array_equal(fa["signal/sigma_missing"][()],
                                      np.sum(np.isfinite(det_t), 1) - np.sum(has, 1))
        # the mean sigma over the detections that have one (not a sum over all of them)
        with np.errstate(invalid="ignore"):
            want = np.sum(np.where(has, det_s, 0.0), 1) / np.sum(has, 1)
        np.testing.assert_allclose(fa["signal/mean_sigma_s"][()], want, rtol=1e-12)
        # the provenance names the level's chunks and streams (it said the crossing level's)
        assert fa["provenance"].attrs["chunk_trials"] == 2
        assert "trial_seed" in fa["provenance"].attrs["rng"]
    s = json.loads(o1)
    assert s["level"] == "signal" and s["methods"]["gls"][0]["success_fraction"] == 1.0
    assert all("sigma_missing" in q for d in s["detection"] for q in d["pairs"])


def test_signal_level_montecarlo_with_a_stated_prior(tmp_path, capsys, a320_t3,
                                                     monkeypatch):
    """--max-accel / --min-speed reach the signal level's detector (one worker: in-process)
    and its /signal attributes; the crossing level, which runs no detector, refuses them
    (exit 2, no output)."""
    calls = _record_detect_calls(monkeypatch)
    o = tmp_path / "p.h5"
    rc, out, err = run(capsys, "montecarlo", a320_t3, "--level", "signal", "--trials", "2",
                       "--method", "gls", "--quiet", "--json", "--workers", "1",
                       "--max-accel", "3", "--min-speed", "150", "-o", o)
    assert rc == 0, err
    assert len(calls) == 2 * 6 and all(k.get("max_accel_mps2") == 3.0 and
                                       k.get("speed_range_mps") == (150.0, 350.0)
                                       for k in calls)
    with h5py.File(o) as f:
        assert f["signal"].attrs["max_accel_mps2"] == 3.0
        assert f["signal"].attrs["min_speed_mps"] == 150.0
        assert f["signal/pd"][()].min() == 1.0  # level flight: inside the prior
    o2 = tmp_path / "q.h5"
    rc, _, err = run(capsys, "montecarlo", a320_t3, "--trials", "2", "--quiet",
                     "--max-accel", "3", "-o", o2)
    assert rc == 2 and "--level signal" in err and not o2.exists(), err


def test_format_md_correlations_writer_replays(tmp_path, capsys, monkeypatch):
    """docs/FORMAT.md's minimal correlations writer gives a file that fsr replay reads:
    every pair noise only, so nothing is detected, and the estimate is refused (exit 2)."""
    import re

    from conftest import ROOT

    text = (ROOT / "docs" / "FORMAT.md").read_text()
    code = [c for c in re.findall(r"```python\n(.*?)```", text, re.S) if "theirs.h5" in c][0]
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "FORMAT.md", "exec"), {})
    assert cli.main(["inspect", str(tmp_path / "theirs.h5")]) == 0
    capsys.readouterr()
    rc, out, err = run(capsys, "replay", tmp_path / "theirs.h5", "--out", tmp_path / "r",
                       "--json", "--quiet")
    s = json.loads(out)
    assert rc == 2 and s["estimate"] is None and "crossings" in s["estimate_refused"]
    assert [r["detected"] for r in s["detect"]["crossings"]] == [False, False]
    assert (tmp_path / "r" / "detections.h5").exists() and (tmp_path / "r" / "report.png").exists()


def test_detect_bad_files(tmp_path, capsys):
    """fsr detect: a newer major version exits 3 naming both versions; NaN samples, a
    non-uniform time axis and one written in ms exit 2 with the path named; nothing is
    written."""
    c = tmp_path / "c.h5"
    run(capsys, "simulate", BENCH, "-o", c, "--quiet", "--set", "scenario.duration_s=2.0")
    out = tmp_path / "d.h5"
    for edit, code, words in (("version", 3, ["2.0", "1.0"]), ("nan", 2, ["NaN"]),
                              ("time", 2, ["uniform"]),
                              # times written in ms under units "s" (a review): the window
                              # error alone had not said why
                              ("ms", 2, ["fewer than 8 samples", "spaced 1 s, 1000 x",
                                         "times in ms rather than s?"])):
        p = tmp_path / f"{edit}.h5"
        p.write_bytes(c.read_bytes())
        with h5py.File(p, "r+") as f:
            if edit == "version":
                f.attrs["schema_version"] = "2.0"
            elif edit == "nan":
                d = f["correlations/prompt"][()]
                d[0, 0, 100] = np.nan
                f["correlations/prompt"][...] = d
            elif edit == "ms":
                f["correlations/t_s"][...] = f["correlations/t_s"][()] * 1e3
            else:
                d = f["correlations/t_s"][()]
                d[500] += 4e-4
                f["correlations/t_s"][...] = d
        rc, _, err = run(capsys, "detect", p, "-o", out, "--quiet")
        assert rc == code and str(p) in err and all(w in err for w in words), (edit, err)
        assert not out.exists()


def test_detect_bad_pair_named_on_any_number_of_workers(tmp_path, capsys, monkeypatch,
                                                        a320_t3):
    """The detector refusing one pair of six (a ValueError: here a stand-in that refuses a
    marked prompt, inherited by the pool's forked processes): exit 2 naming that pair, in
    this process and on a pool of two, and nothing written."""
    from fsrsim import detection

    c = tmp_path / "c.h5"
    assert run(capsys, "simulate", a320_t3, "-o", c, "--quiet",
               "--set", "scenario.duration_s=2.0")[0] == 0
    with h5py.File(c, "r+") as f:
        d = f["correlations/prompt"][()]
        assert d.shape[:2] == (2, 3)
        d[0, 2, 100] = 1234.5  # the mark
        f["correlations/prompt"][...] = d
        names = [f"{a}-{b}" for a in f["geometry/tx_id"].asstr()[()]
                 for b in f["geometry/rx_id"].asstr()[()]]
    real = detection.detect

    def refusing(t, y, *a, **kw):
        if y[100] == 1234.5:
            raise ValueError("a refused prompt")
        return real(t, y, *a, **kw)
    monkeypatch.setattr(detection, "detect", refusing)
    out = tmp_path / "d.h5"
    for w in ("1", "2"):
        rc, _, err = run(capsys, "detect", c, "-o", out, "--quiet", "--workers", w)
        assert rc == 2 and f"pair {names[2]}: a refused prompt" in err, (w, err)
        assert not out.exists()


def test_run_folder_is_replaced_whole_or_not_at_all(tmp_path, capsys, monkeypatch, a320_t3):
    """Found in review: a bad --p-fa is refused before any work; a run whose estimate is now
    refused removes the previous run's estimate.h5; a run failing half-way leaves the
    folder exactly as it was (the stages write into a staging folder of their own)."""
    out = tmp_path / "run"
    rc, _, err = run(capsys, "run", a320_t3, "--out", out, "--p-fa", "2", "--quiet")
    assert rc == 2 and "--p-fa" in err and not out.exists()
    keep = tmp_path / "run.partial"  # someone else's folder of that name is not touched
    keep.mkdir()
    (keep / "precious.txt").write_text("mine")
    assert run(capsys, "run", a320_t3, "--out", out, "--quiet")[0] == 0
    assert (keep / "precious.txt").read_text() == "mine"
    keep.joinpath("precious.txt").unlink()
    keep.rmdir()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    from pipeline import detect as detstage

    def boom(*a, **k):
        raise RuntimeError("killed")

    monkeypatch.setattr(detstage, "detect_all", boom)
    rc, _, err = run(capsys, "run", a320_t3, "--out", out, "--quiet", "--overwrite")
    assert rc == 1
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not [p for p in tmp_path.iterdir() if ".partial" in p.name]  # staging removed
    monkeypatch.undo()
    rc, o, _ = run(capsys, "run", BENCH, "--out", out, "--quiet", "--overwrite", "--json")
    assert rc == 2 and json.loads(o)["estimate"] is None  # one baseline: refused
    assert not (out / "estimate.h5").exists() and (out / "detections.h5").exists()


def test_replay_with_unknown_satellite_positions(tmp_path, capsys, a320_t3):
    """A recording's correlations file without ephemeris (NaN transmitter positions, as
    docs/FORMAT.md allows): detected, then the estimate refused with the reason (exit 2),
    the folder complete."""
    out = tmp_path / "run"
    run(capsys, "run", a320_t3, "--out", out, "--quiet")
    p = tmp_path / "nan.h5"
    p.write_bytes((out / "correlations.h5").read_bytes())
    with h5py.File(p, "r+") as f:
        f["geometry/tx_pos_m"][0] = np.nan
    rc, o, err = run(capsys, "replay", p, "--out", tmp_path / "r", "--json", "--quiet")
    s = json.loads(o)
    assert rc == 2 and "unknown" in s["estimate_refused"] and "T1" in s["estimate_refused"]
    for name in ("detections.h5", "summary.json", "report.png"):
        assert (tmp_path / "r" / name).exists()


def test_crlb_is_not_made_of_the_code_phase_staircase(tmp_path, capsys):
    """The bound's model shifts the signature in time but keeps the direct path's code
    phases: the sampled code's correlation R is a staircase in the code phase, and shifting
    it too added its steps to the derivative (GPS on the paper's line, where the code phase
    drifts: 0.033 ms instead of 0.27). The bound must then hardly depend on the sample rate
    (R changes by under 1 % of S here) and lie near the constant-speed-fit scale of the
    detector's own sigma (0.28 ms on this pair)."""
    paper = SCENARIOS / "paper_run.toml"
    b = []
    for fs in ("4.092e6", "8.184e6"):
        rc, out, err = run(capsys, "crlb", paper, "--set", 'signal.name="gps-l1ca"', "--set",
                           f"signal.sample_rate_hz={fs}", "--cn0", "45", "--trials", "1",
                           "--pair", "T1,R1", "-o", tmp_path / f"c{fs}.h5", "--json",
                           "--quiet")
        assert rc == 0, err
        b.append(json.loads(out)["points"][0]["crlb_s"])
    assert b[1] == pytest.approx(b[0], rel=0.1)
    assert 0.2e-3 < b[0] < 0.4e-3


def test_signal_level_with_nothing_solved_says_so(tmp_path, capsys):
    """paper_table3.toml's 40 x 5 m plate at 0.41 s into the record: too few crossings are
    detected for any estimate. The run succeeds (the detector's statistics are its result)
    and the summary's notes say that the method solved no trial."""
    rc, o, err = run(capsys, "montecarlo", T3, "--level", "signal", "--trials", "2",
                     "--method", "paper", "--quiet", "--json", "-o", tmp_path / "m.h5")
    assert rc == 0, err
    s = json.loads(o)
    assert s["methods"]["paper"][0]["success_fraction"] == 0.0
    assert any("paper solved no trial" in n for n in s["notes"])


def test_estimate_where_no_used_pair_was_truly_crossed(tmp_path, capsys, a320_t3):
    """Detections whose truth has no crossing on the pairs used (false alarms, or a truth
    without crossings): the estimate is written with the truth but no error against it
    (it was a KeyError, exit 1, and `fsr run` kept nothing)."""
    out = tmp_path / "run"
    assert run(capsys, "run", a320_t3, "--out", out, "--quiet")[0] == 0
    p = tmp_path / "det.h5"
    p.write_bytes((out / "detections.h5").read_bytes())
    with h5py.File(p, "r+") as f:
        f["truth/crossing_time_s"][...] = np.nan
    rc, o, err = run(capsys, "estimate", p, "-o", tmp_path / "est.h5", "--json")
    assert rc == 0, err
    s = json.loads(o)
    assert "error_pos_m" not in s and "truth" not in s
    with h5py.File(tmp_path / "est.h5") as f:
        assert "truth" in f and "error" not in f["truth"] and "theta_at_t_ref" not in f["truth"]


def test_run_takes_the_scenarios_alpha(tmp_path, capsys, monkeypatch, a320_t3):
    """fsr run passes [estimate] alpha (or --alpha) to the model test; replay 0.01 or
    --alpha (it had passed 0.01 whatever the scenario said)."""
    from pipeline import chain

    seen = []
    real = chain.detect_and_estimate

    def spy(corr, folder, method, model, alpha, *a, **k):
        seen.append(alpha)
        return real(corr, folder, method, model, alpha, *a, **k)

    monkeypatch.setattr(chain, "detect_and_estimate", spy)
    out = tmp_path / "run"
    assert run(capsys, "run", a320_t3, "--out", out, "--quiet", "--set",
               "estimate.alpha=0.2", "--model", "auto")[0] == 0
    assert run(capsys, "replay", out / "correlations.h5", "--out", tmp_path / "r1",
               "--quiet")[0] == 0
    assert run(capsys, "replay", out / "correlations.h5", "--out", tmp_path / "r2",
               "--quiet", "--alpha", "0.3")[0] == 0
    rc, _, err = run(capsys, "replay", out / "correlations.h5", "--out", tmp_path / "r3",
                     "--quiet", "--alpha", "1.5")
    assert seen == [0.2, 0.01, 0.3] and rc == 2 and "--alpha" in err


@pytest.mark.parametrize("suffix, magic", [(".pdf", b"%PDF"), (".svg", b"<?xml"),
                                           (".png", b"\x89PNG")])
def test_figures_in_the_format_of_their_suffix(tmp_path, capsys, suffix, magic):
    """fsr plot and fsr crlb --figure write the format the name says (they wrote PNG
    bytes under any name)."""
    c = tmp_path / "c.h5"
    assert run(capsys, "simulate", BENCH, "-o", c, "--quiet", "--set",
               "scenario.duration_s=2.0")[0] == 0
    for kind in ("signature", "geometry"):
        fig = tmp_path / f"{kind}{suffix}"
        assert run(capsys, "plot", c, "--kind", kind, "-o", fig)[0] == 0
        assert fig.read_bytes()[:len(magic)] == magic, kind


def test_crlb_below_zero_db_hz(tmp_path, capsys):
    """A C/N0 the command accepts below 0 dB-Hz runs (its trials keyed in a branch of their
    own; a negative spawn key had failed with exit 1): nothing detected there, and 45 dB-Hz
    in the same call draws the trials it draws alone."""
    rc, out, err = run(capsys, "crlb", BENCH, "--cn0=-1,45", "--trials", "2", "-o",
                       tmp_path / "c.h5", "--json", "--quiet")
    assert rc == 0, err
    pts = json.loads(out)["points"]
    assert pts[0]["cn0_dbhz"] == -1.0 and pts[0]["pd"] == 0.0
    rc, out2, err = run(capsys, "crlb", BENCH, "--cn0", "45", "--trials", "2", "-o",
                        tmp_path / "d.h5", "--json", "--quiet")
    assert rc == 0, err
    assert json.loads(out2)["points"][0]["rmse_s"] == pts[1]["rmse_s"]


def test_detect_warns_of_a_drifting_direct_phase(tmp_path, capsys):
    """fsr detect names the pairs whose direct path's phase turns by more than 1 rad over
    the record (a residual Doppler of 0.2 Hz here: 0.2 x 2 pi x 1.5 s between the first and
    the last of its 7 windows' centres), on stderr, and the
    JSON gives every pair's span; without the drift, no warning."""
    c = tmp_path / "c.h5"
    assert run(capsys, "simulate", BENCH, "-o", c, "--quiet", "--set",
               "scenario.duration_s=2.0")[0] == 0
    rc, out, err = run(capsys, "detect", c, "-o", tmp_path / "d0.h5", "--json", "--quiet")
    assert rc == 0 and "phase drifts" not in err
    assert all(r["direct_phase_span_rad"] < 0.5 for r in json.loads(out)["crossings"])
    p = tmp_path / "drift.h5"
    p.write_bytes(c.read_bytes())
    with h5py.File(p, "r+") as f:
        t = f["correlations/t_s"][()]
        f["correlations/prompt"][...] = f["correlations/prompt"][()] * np.exp(
            2j * np.pi * 0.2 * t)
    rc, out, err = run(capsys, "detect", p, "-o", tmp_path / "d1.h5", "--json", "--quiet")
    assert rc == 0 and "the direct path's phase drifts by" in err, err
    rows = json.loads(out)["crossings"]
    assert all(r["direct_phase_span_rad"] > 1.0 for r in rows)
    assert err.count("warning:") == len(rows)


def test_run_estimates_with_the_stations_as_measured(tmp_path, capsys, a320_t3):
    """fsr run with the scenario's [errors] station sigmas (5 m receivers, 1000 m
    satellites): the estimate is made from the stations as measured and states their
    sigmas, so its reported position and velocity 1-sigma is the crossing-level bound's
    with those station errors and the detector's time sigmas (`motion_crlb` at the truth,
    the plane's constraint: an independent computation) within 5 %, and above the one of
    --exact-stations (whose own matches the bound without station errors); the error is
    within the covariance (chi-square, p = 0.999, on its rank). Before, fsr run estimated
    with exact stations whatever [errors] said."""
    from fsrsim.crlb import motion_crlb

    std = {}
    for name, extra in (("measured", ()), ("exact", ("--exact-stations",))):
        out = tmp_path / name
        rc, o, err = run(capsys, "run", a320_t3, "--out", out, "--json", "--quiet",
                         "--workers", "1", "--set", "errors.receiver_pos_m=5", "--set",
                         "errors.transmitter_pos_m=1000", *extra)
        assert rc == 0, err
        s = json.loads(o)
        d = h5io.read_detections(out / "detections.h5")
        tr = d["truth"]
        assert np.all(d["detected"])
        r = motion_crlb(tr["tx_pos_m"], d["tx_vel_mps"], tr["rx_pos_m"], tr["target_pos_m"],
                        tr["target_vel_mps"], tr["target_acc_mps2"], 0.0,
                        tr["crossing_time_s"], d["crossing_time_sigma_s"],
                        d["rx_pos_sigma_m"], d["tx_pos_sigma_m"], model="ca",
                        constraint="plane")
        std[name] = np.sqrt(np.diag(np.array(s["estimate"]["cov"])))[:6]
        ok = r["std"][:6] > 1e-6 * np.max(r["std"][:6])  # (exact: the reference axis is 0)
        np.testing.assert_allclose(std[name][ok], r["std"][:6][ok], rtol=0.05)
        dof = s["error_mahalanobis_dof"]
        assert s["error_mahalanobis_pos"] ** 2 < {1: 10.83, 2: 13.82, 3: 16.27}[dof]
        if name == "measured":
            assert dof == 3
            assert np.all(d["rx_pos_sigma_m"] == 5.0) and np.all(d["tx_pos_sigma_m"] == 1e3)
            assert np.all(np.abs(d["rx_pos_m"] - tr["rx_pos_m"]) > 0)
        else:
            np.testing.assert_array_equal(d["rx_pos_m"], tr["rx_pos_m"])
    assert np.all(std["measured"][:2] > 2 * std["exact"][:2])


def test_detect_times_each_pair_on_its_own_axis(tmp_path, capsys, a320_t3):
    """/correlations/t_pair_s (fsr ingest: each channel's intervals from its satellite's
    code epochs): a pair whose centres lie 0.4 ms after /correlations/t_s is detected 0.4 ms
    later, to rounding, and the other pairs are unchanged; a pair axis that is not uniform
    or has NaN in a valid pair is refused (exit 2) naming the pair, nothing written."""
    rc, _, err = run(capsys, "run", a320_t3, "--out", tmp_path / "r", "--quiet", "--workers",
                     "1")
    assert rc == 0, err
    src = tmp_path / "r" / "correlations.h5"
    base = h5io.read_detections(tmp_path / "r" / "detections.h5")
    c = h5io.read_correlations(src)
    tp = np.broadcast_to(c["t_s"], c["prompt"].shape).copy()
    tp[1, 2] += 0.4e-3
    # pair T1-R2: centres 3 us off a line at the record's ends (a long record's range
    # curvature): passes, and its crossing is read off its own centres (it had been refused
    # beyond 1 us: 2.5 minutes of a GPS orbit)
    bow = 3e-6 * ((c["t_s"] - 5.0) / 5.0) ** 2
    tp[0, 1] += bow
    p = tmp_path / "shifted.h5"
    p.write_bytes(src.read_bytes())
    with h5py.File(p, "a") as f:
        f["correlations"].create_dataset("t_pair_s", data=tp).attrs["units"] = "s"
    rc, _, err = run(capsys, "detect", p, "-o", tmp_path / "d.h5", "--quiet", "--workers", "1")
    assert rc == 0, err
    d = h5io.read_detections(tmp_path / "d.h5")
    shift = d["crossing_time_s"] - base["crossing_time_s"]
    assert shift[1, 2] == pytest.approx(0.4e-3, abs=1e-9)
    # (T1-R2: the bow at its crossing, the line's part of it within the fit's rounding)
    want = np.interp(base["crossing_time_s"][0, 1], c["t_s"], bow)
    assert shift[0, 1] == pytest.approx(want, abs=2e-8), (shift[0, 1], want)
    shift[1, 2] = shift[0, 1] = 0.0
    np.testing.assert_allclose(shift, 0.0, atol=1e-12)
    for edit, words in ((lambda a: a.__setitem__((0, 0, 5), np.nan), "NaN or infinite"),
                        (lambda a: a.__setitem__((0, 0, slice(5000, None)),
                                                 a[0, 0, 5000:] + 1e-3), "not a uniform")):
        bad = tp.copy()
        edit(bad)
        with h5py.File(p, "a") as f:
            f["correlations/t_pair_s"][...] = bad
        out = tmp_path / "bad.h5"
        rc, _, err = run(capsys, "detect", p, "-o", out, "--quiet")
        assert rc == 2 and words in err and "T1-R1" in err and not out.exists(), err


def test_replay_over_a_run_folder_and_a_closed_pipe(tmp_path, capsys, monkeypatch, a320_t3):
    """fsr replay X --out DIR --overwrite into a fsr run folder removes the run's
    correlations.h5 (it had stayed beside detections of X), but not when it is X itself;
    and a closed pipe when the JSON is printed (`| head`) no longer throws the finished
    folder away: the output is printed after the folder is in place."""
    out = tmp_path / "run"
    rc, _, err = run(capsys, "run", a320_t3, "--out", out, "--quiet")
    assert rc == 0, err
    other = tmp_path / "other.h5"
    other.write_bytes((out / "correlations.h5").read_bytes())
    rc, _, err = run(capsys, "replay", out / "correlations.h5", "--out", out, "--quiet",
                     "--overwrite")
    assert rc == 0 and (out / "correlations.h5").exists(), err  # (its own source: kept)
    rc, _, err = run(capsys, "replay", other, "--out", out, "--quiet", "--overwrite")
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["detections.h5", "estimate.h5",
                                                    "report.png", "summary.json"]
    # without --overwrite, a correlations.h5 in the folder is not the replay's to remove
    # (it was removed, a review found: data loss)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "correlations.h5").write_bytes(other.read_bytes())
    rc, _, err = run(capsys, "replay", other, "--out", mine, "--quiet")
    assert rc == 0 and (mine / "correlations.h5").read_bytes() == other.read_bytes(), err

    import builtins

    def closed(*a, **kw):  # stdout's reader gone; stderr still there
        if kw.get("file") is not None:
            return builtins.print(*a, **kw)
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cli, "print", closed, raising=False)
    rp = tmp_path / "piped"
    rc, _, err = run(capsys, "replay", other, "--out", rp, "--quiet", "--json")
    assert rc == 0 and err == ""  # (quietly, as Unix tools end on a closed pipe)
    assert sorted(p.name for p in rp.iterdir()) == ["detections.h5", "estimate.h5",
                                                   "report.png", "summary.json"]


def test_files_a_review_found_mishandled(tmp_path, capsys):
    """A correlations file with no transmitters (ingest acquired none): detect and replay
    exit 2 "nothing to detect" (replay had crashed, exit 1); a bit period shorter than an
    interval is refused (exit 2), one of 1e6 s is one bit (it had hung); a detections file
    whose /truth has only crossing_time_s estimates, without an error (it was refused, exit
    3, though each /truth dataset is optional)."""
    src = tmp_path / "c.h5"
    rc, _, err = run(capsys, "simulate", T3, "-o", src, "--quiet", "--set",
                     "scenario.duration_s=2.0")
    assert rc == 0, err
    c = h5io.read_correlations(src)
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as f:
        f.attrs.update(schema="fsrsim/correlations", schema_version="1.0")
        g = f.create_group("geometry")
        g.create_dataset("tx_id", data=np.array([], dtype=h5py.string_dtype()))
        g.create_dataset("rx_id", data=np.array(["R1"], dtype=h5py.string_dtype()))
        g.create_dataset("tx_pos_m", data=np.zeros((0, 3))).attrs["units"] = "m"
        g.create_dataset("rx_pos_m", data=np.zeros((1, 3))).attrs["units"] = "m"
        cg = f.create_group("correlations")
        cg.create_dataset("t_s", data=c["t_s"]).attrs["units"] = "s"
        cg.create_dataset("prompt", data=np.zeros((0, 1, c["t_s"].size), np.complex64))
    for cmd in (("detect", empty, "-o", tmp_path / "d0.h5"),
                ("replay", empty, "--out", tmp_path / "r0")):
        rc, _, err = run(capsys, *cmd, "--quiet")
        assert rc == 2 and "no transmitters" in err and not cmd[-1].exists(), err
    for bp, rc_want in ((1e-4, 2), (1e6, 0)):
        p = tmp_path / f"bp{bp:g}.h5"
        p.write_bytes(src.read_bytes())
        with h5py.File(p, "a") as f:
            f["correlations/bit_period_s"][...] = bp
        rc, _, err = run(capsys, "detect", p, "-o", tmp_path / f"d{bp:g}.h5", "--quiet")
        assert rc == rc_want, err
        if rc_want:
            assert "shorter than an interval" in err
        else:  # (no bits wiped: right for a pilot, and said; 20 for 0.02 went through
            # silently, a target 8300 km up)
            assert "longer than any GNSS data bit" in err and "not 20" in err, err
    rc, _, err = run(capsys, "detect", src, "-o", tmp_path / "d_ok.h5", "--quiet")
    assert rc == 0 and "bit_period_s" not in err, err
    rc, _, err = run(capsys, "crossings", T3, "-o", tmp_path / "x.h5")
    assert rc == 0, err
    with h5py.File(tmp_path / "x.h5", "a") as f:
        for k in ("target_pos_m", "target_vel_mps", "target_acc_mps2", "tx_pos_m", "rx_pos_m"):
            del f["truth"][k]
    rc, o, err = run(capsys, "estimate", tmp_path / "x.h5", "-o", tmp_path / "e.h5", "--json")
    assert rc == 0, err
    assert "error_pos_m" not in json.loads(o)


def test_flags_ids_and_units_checked(tmp_path, capsys):
    """A detections file's `detected` and a correlations file's `valid` must be booleans (or
    0 / 1 integers): a float NaN or a 2 had been taken as true; ids must be unique in a
    detections file too, non-empty, and hold no '/' (it nested /maps groups) or ','
    (--pair could not name them); a prompt with units other than '1' is refused; a
    scenario's id with '/' too. Exit 3 (schema) or 2 (content), nothing written."""
    src = tmp_path / "c.h5"
    rc, _, err = run(capsys, "simulate", T3, "-o", src, "--quiet", "--set",
                     "scenario.duration_s=1.0")
    assert rc == 0, err
    rc, _, err = run(capsys, "crossings", T3, "-o", tmp_path / "x.h5")
    assert rc == 0, err

    def edited(base, fn):
        p = tmp_path / f"e{len(list(tmp_path.iterdir()))}.h5"
        p.write_bytes(base.read_bytes())
        with h5py.File(p, "a") as f:
            fn(f)
        return p

    def replace(name, data):
        def fn(f):
            attrs = dict(f[name].attrs)
            del f[name]
            f[name] = data
            f[name].attrs.update(attrs)
        return fn

    n = len(h5io.read_detections(tmp_path / "x.h5")["tx_id"])
    cases = [
        ("estimate", tmp_path / "x.h5", replace("detections/detected", np.full((n, 3), 2.0)),
         3, "expected booleans"),
        ("estimate", tmp_path / "x.h5", replace("detections/detected", np.full((n, 3), 2)),
         3, "other than 0 and 1"),
        ("estimate", tmp_path / "x.h5",
         replace("geometry/rx_id", np.array(["R1", "R1", "R3"], dtype=h5py.string_dtype())),
         2, "names R1 more than once"),
        ("detect", src, replace("geometry/rx_id",
                                np.array(["R1", "a/b", "R3"], dtype=h5py.string_dtype())),
         2, "'a/b'"),
        ("detect", src, replace("correlations/valid", np.full((2, 3), np.nan)), 3,
         "expected booleans"),
        ("detect", src, lambda f: f["correlations/prompt"].attrs.__setitem__("units", "V"), 3,
         "units 'V'")]
    for cmd, base, fn, code, words in cases:
        p = edited(base, fn)
        out = tmp_path / "out.h5"
        rc, _, err = run(capsys, cmd, p, "-o", out)
        assert rc == code and words in err and not out.exists(), (words, err)
    sc = tmp_path / "s.toml"
    sc.write_text(T3.read_text().replace('id = "R2"', 'id = "R/2"'))
    rc, _, err = run(capsys, "simulate", sc, "-o", tmp_path / "s.h5", "--quiet")
    assert rc == 2 and "'R/2'" in err, err


def test_signal_level_without_detections_reports_no_bound(tmp_path, capsys):
    """At 30 dB-Hz the paper's scenario detects nothing: no trial solved, and no bound (a
    never-detected pair had been counted as a 1 s measurement: a z0 "bound" of 76 km at
    34 dB-Hz), with notes saying so."""
    rc, out, err = run(capsys, "montecarlo", SCENARIOS / "paper_run.toml", "--level", "signal",
                       "--trials", "2", "--method", "paper", "--workers", "1", "--quiet",
                       "--json", "--set", "signal.cn0_dbhz=25", "-o", tmp_path / "m.h5")
    assert rc == 0, err
    s = json.loads(out)
    assert all(p["pd"] == 0.0 for p in s["detection"][0]["pairs"])
    assert s["crlb"]["plane"][0]["std_pos_m"] == [None, None, None]
    assert any("no pair was ever detected" in n for n in s["notes"])
    # at 38 dB-Hz some pairs are detected in some trials: said to make the bound optimistic
    rc, out, err = run(capsys, "montecarlo", SCENARIOS / "paper_run.toml", "--level", "signal",
                       "--trials", "4", "--method", "paper", "--workers", "1", "--quiet",
                       "--json", "--set", "signal.cn0_dbhz=38", "-o", tmp_path / "m38.h5")
    assert rc == 0, err
    s = json.loads(out)
    pd = [p["pd"] for p in s["detection"][0]["pairs"]]
    assert any(0 < x < 0.9 for x in pd), pd
    assert any("so it is optimistic there" in n for n in s["notes"]), s["notes"]


def test_signal_level_keeps_a_detection_whose_fit_failed(tmp_path, monkeypatch, a320_t3):
    """A detection whose fit failed (the matched filter's time, sigma NaN) is a detection:
    it counts in pd and in sigma_missing (it had been dropped as a miss: pd 0,
    sigma_missing always 0); the estimators leave it out, as `fsr estimate` does."""
    import dataclasses
    import tomllib

    from fsrsim import detection
    from pipeline import montecarlo as mcstage
    from pipeline.config import load

    real = detection.detect
    calls = []

    def failing(t, y, *a, **kw):
        d = real(t, y, *a, **kw)
        calls.append(1)
        if len(calls) % 6 == 1:  # the first pair of every trial
            d = dataclasses.replace(d, sigma_s=float("nan"))
        return d

    monkeypatch.setattr(detection, "detect", failing)
    sc = load(a320_t3)
    out = mcstage.run_signal(sc, tomllib.loads(sc.text), 2, 1, None, "gls", None, workers=1,
                             progress=False)
    sig = out["signal"]
    assert sig["pd"][0, 0, 0] == 1.0 and sig["sigma_missing"][0, 0, 0] == 2
    assert np.all(sig["sigma_missing"][0].ravel()[1:] == 0)


def test_target_off_the_baselines_plane_is_warned(tmp_path, capsys):
    """The paper's target edited by hand 20 m to the side (its pos_m, not target.height_m):
    it is
    then off the plane of the baselines, which the plane's methods assume, and `fsr
    crossings` and `fsr run` say so (a new user's edit had given an estimate 75 of its
    sigmas off, silently); moved in the plane (target.height_m), or with a 3-D method,
    no warning."""
    from pipeline import cli as climod
    from pipeline.config import load

    scen = SCENARIOS / "paper_run.toml"
    up = ["--set", "target.pos_m=[-827.1339819, -764.1992782, 7003.712705068383]"]
    rc, _, err = run(capsys, "crossings", scen, *up, "-o", tmp_path / "a.h5")
    assert rc == 0 and "off the plane of the baselines" in err, err
    rc, _, err = run(capsys, "crossings", scen, "--set", "target.height_m=7100", "-o",
                     tmp_path / "b.h5")
    assert rc == 0 and "off the plane" not in err, err
    sc = load(scen, [("target.pos_m", up[1].split("=", 1)[1])])
    assert climod._plane_warnings(sc, "gls") and not climod._plane_warnings(sc, "ml3d")
    assert not climod._plane_warnings(load(scen), "gls")
    # fsr crossings with a 3-D method as the scenario's estimator: no warning (it had
    # warned whatever the scenario's method, a review found)
    rc, _, err = run(capsys, "crossings", scen, *up, "--set", "estimate.method=ml3d", "-o",
                     tmp_path / "c.h5")
    assert rc == 0 and "off the plane" not in err, err


def test_plane_warning_for_a_projection_that_loses_a_crossing(monkeypatch):
    """Where the target's projection on the plane misses a baseline (`off_plane`'s time
    change inf), the warning says so instead of "crossings inf ms from those of its
    projection" (a review)."""
    from pipeline import cli as climod
    from pipeline import montecarlo as mcstage
    from pipeline.config import load

    monkeypatch.setattr(mcstage, "off_plane", lambda sc, used, tol_m=None: (12.5, math.inf))
    (w,) = climod._plane_warnings(load(SCENARIOS / "paper_run.toml"), "gls")
    assert "12.5 m off the plane" in w and "misses some of those baselines" in w
    assert "inf" not in w


def test_wavelength_defaults_to_the_named_signals(tmp_path, capsys):
    """A correlations file that names its signal (B3I) but has no wavelength_m attribute is
    detected at B3I's wavelength, 0.236 m (it had been taken at GPS L1's 0.190 m; the
    wavelength sets the chirp-rate search's range, so the paper's crossings, well inside
    either range, come out the same: asserted too)."""
    from pipeline import detect as detstage
    src = tmp_path / "c.h5"
    rc, _, err = run(capsys, "simulate", SCENARIOS / "paper_run.toml", "-o", src, "--quiet")
    assert rc == 0, err
    bare = tmp_path / "bare.h5"
    bare.write_bytes(src.read_bytes())
    with h5py.File(bare, "a") as f:
        assert f["correlations"].attrs["signal"] == "bds-b3i"
        del f["correlations"].attrs["wavelength_m"]
    assert detstage.wavelength_of(h5io.read_correlations(bare)) == pytest.approx(
        0.2363, abs=1e-4)
    assert detstage.wavelength_of(h5io.read_correlations(src)) == pytest.approx(0.2363,
                                                                                 abs=1e-4)
    outs = []
    for p in (src, bare):
        rc, o, err = run(capsys, "detect", p, "-o", tmp_path / f"d_{p.stem}.h5", "--json",
                         "--quiet", "--workers", "1")
        assert rc == 0, err
        outs.append([(r["time_s"], r["chirp_rate_hzps"]) for r in json.loads(o)["crossings"]])
    assert outs[0] == outs[1]


def test_pairs_no_detector_would_see_are_warned(tmp_path, capsys):
    """The crossing level times every geometric crossing with [errors] crossing_time_s. A
    track 2 km beside the paper's baselines (about 50 Fresnel radii) is warned of by `fsr
    crossings` and `fsr montecarlo`, naming the pairs (a review's network had 6 of 12 pairs
    1.5 km beside their baselines, silently, and a bound 1000 x better than its detector
    could give); the paper's own track is not."""
    scen = SCENARIOS / "paper_run.toml"
    beside = ["--set", "target.pos_m=[-2227.2, 635.8, 7003.712705068383]"]  # (2 km across)
    rc, _, err = run(capsys, "crossings", scen, *beside, "-o", tmp_path / "a.h5")
    assert rc == 0 and "6 of 6 crossed pairs (T1-R1, T1-R2" in err, err
    assert "Fresnel radii" in err and "fsr boundmap --time-sigma signal" in err
    rc, _, err = run(capsys, "montecarlo", scen, *beside, "--trials", "20", "--method",
                     "mlplane", "-o", tmp_path / "m.h5", "--quiet")
    assert rc == 0 and "fsr montecarlo: warning: 6 of 6 crossed pairs" in err, err
    rc, _, err = run(capsys, "crossings", scen, "-o", tmp_path / "b.h5")
    assert rc == 0 and "Fresnel radii" not in err, err
