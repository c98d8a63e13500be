"""The fsr command line end to end: outputs, JSON, exit codes, files never damaged."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from pipeline import cli
from pipeline import montecarlo as mcstage

from conftest import SCENARIOS

T3 = str(SCENARIOS / "paper_table3.toml")


def run(capsys, *argv):
    rc = cli.main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return rc, out, err


def test_crossings_then_estimate(tmp_path, capsys):
    det = tmp_path / "det.h5"
    rc, out, _ = run(capsys, "crossings", T3, "-o", det, "--json")
    assert rc == 0 and json.loads(out)["channels"] == 6
    est = tmp_path / "est.h5"
    rc, out, _ = run(capsys, "estimate", det, "-o", est, "--json", "--method", "paper")
    s = json.loads(out)
    assert rc == 0 and s["method"] == "paper"
    assert np.linalg.norm(s["error_pos_m"]) < 1e-3  # noiseless crossings
    assert set(s) >= {"method", "t_ref_s", "pos_m", "vel_mps", "acc_mps2", "cov"}
    rc, out, _ = run(capsys, "inspect", est, "--json")
    assert rc == 0 and json.loads(out)["attrs"]["schema"] == "fsrsim/estimate"
    with h5py.File(est) as f:
        assert f["estimate/theta"].attrs["units"] == "see param_units"
        assert "provenance/parents/crossings/provenance/config_toml" in f  # its stage


def test_perturbed_estimate_within_its_uncertainty(tmp_path, capsys):
    det = tmp_path / "det.h5"
    run(capsys, "crossings", T3, "-o", det, "--perturb", "--seed", "3")
    rc, out, _ = run(capsys, "estimate", det, "-o", tmp_path / "e.h5", "--json",
                     "--method", "mlplane")
    s = json.loads(out)
    z = np.array(s["error_pos_m"]) / np.array(s["std_pos_m"])
    assert rc == 0 and np.all(np.abs(z) < 4.5)


def test_estimate_refuses_missing_crossings(tmp_path, capsys):
    det = tmp_path / "det.h5"
    run(capsys, "crossings", T3, "-o", det)
    with h5py.File(det, "r+") as f:
        d = f["detections/detected"][()]
        d[1, 2] = False
        f["detections/detected"][...] = d
    rc, _, err = run(capsys, "estimate", det, "-o", tmp_path / "e.h5")
    assert rc == 2 and "T2-R3" in err and "fewer crossings than unknowns" in err
    assert not (tmp_path / "e.h5").exists()


def test_estimate_leaves_out_a_detection_without_a_sigma(tmp_path, capsys):
    """A detected pair with a time but a NaN sigma (a failed fit, as `fsr detect` writes
    it) is read, left out of the estimate and named (it had been refused as a whole file,
    and `fsr detect` had failed printing it); an infinite sigma is still refused. 3t3r has
    9 pairs for the 6 unknowns, so 8 are enough."""
    det = tmp_path / "det.h5"
    run(capsys, "crossings", SCENARIOS / "paper_3t3r.toml", "-o", det)
    with h5py.File(det, "r+") as f:
        s = f["detections/crossing_time_sigma_s"][()]
        s[1, 2] = np.nan
        f["detections/crossing_time_sigma_s"][...] = s
    rc, out, err = run(capsys, "estimate", det, "-o", tmp_path / "e.h5", "--json")
    o = json.loads(out)
    assert rc == 0 and o["left_out"] == ["T2-R3"] and "T2-R3" not in o["used"]
    assert len(o["used"]) == 8 and "T2-R3" in err and "left out" in err
    assert np.linalg.norm(o["error_pos_m"]) < 1e-3  # (noiseless crossings)
    with h5py.File(det, "r+") as f:
        s[1, 2] = np.inf
        f["detections/crossing_time_sigma_s"][...] = s
    rc, _, err = run(capsys, "estimate", det, "-o", tmp_path / "e2.h5")
    assert rc == 2 and "T2-R3" in err and "infinite" in err


def test_bad_files_exit_3(tmp_path, capsys):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all")
    rc, _, err = run(capsys, "estimate", junk, "-o", tmp_path / "e.h5")
    assert rc == 3 and "junk.h5" in err
    det = tmp_path / "det.h5"
    run(capsys, "crossings", T3, "-o", det)
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(det.read_bytes()[:2000])
    rc, _, err = run(capsys, "estimate", trunc, "-o", tmp_path / "e.h5")
    assert rc == 3 and "trunc.h5" in err
    with h5py.File(det, "r+") as f:
        f.attrs["schema_version"] = "2.0"
    rc, _, err = run(capsys, "estimate", det, "-o", tmp_path / "e.h5")
    assert rc == 3 and "2.0" in err and "1.0" in err
    with h5py.File(det, "r+") as f:
        f.attrs["schema"] = "fsrsim/estimate"
        f.attrs["schema_version"] = "1.0"
    rc, _, err = run(capsys, "estimate", det, "-o", tmp_path / "e.h5")
    assert rc == 3 and "fsrsim/detections" in err and "fsrsim/estimate" in err
    assert not list(tmp_path.glob("*.partial")) and not (tmp_path / "e.h5").exists()


def test_outputs_never_overwritten_or_partial(tmp_path, capsys):
    out = tmp_path / "mc.h5"
    out.write_bytes(b"precious")
    rc, _, err = run(capsys, "montecarlo", T3, "--trials", "10", "-o", out, "--quiet")
    assert rc == 2 and "--overwrite" in err and out.read_bytes() == b"precious"
    bad = tmp_path / "bad.toml"
    bad.write_text(Path(T3).read_text().replace("receiver_pos_m = 5.0", "receiver_pos_m = -5.0"))
    out2 = tmp_path / "mc2.h5"
    rc, _, err = run(capsys, "montecarlo", bad, "--trials", "10", "-o", out2)
    assert rc == 2 and "receiver_pos_m" in err and not out2.exists()
    rc, _, err = run(capsys, "montecarlo", T3, "--trials", "10", "-o", out2,
                     "--sweep", "errors.crossing_time_s=1e-4,-1e-4")
    assert rc == 2 and "crossing_time_s" in err and not out2.exists()
    assert not list(tmp_path.glob("*.partial"))


def test_unsolvable_geometry_exit_2(tmp_path, capsys):
    text = Path(T3).read_text()
    cut = text.index('[[transmitter]]\nid = "T2"')
    one_tx = text[:cut] + text[text.index("[[receiver]]", cut):]
    for k in (4, 5, 6):  # one transmitter, six receivers: enough crossings, rank 5
        one_tx = one_tx.replace("[target]", f'[[receiver]]\nid = "R{k}"\n'
                                f"pos_m = [{400.0 * (k - 1)}, {400.0 * (k - 1)}, 0.0]\n\n"
                                "[target]", 1)
    f = tmp_path / "one.toml"
    f.write_text(one_tx)
    rc, _, err = run(capsys, "montecarlo", f, "--trials", "10", "-o", tmp_path / "m.h5",
                     "--method", "paper")
    assert rc == 2 and "one transmitter" in err


def test_montecarlo_json_and_file(tmp_path, capsys):
    out = tmp_path / "mc.h5"
    rc, txt, _ = run(capsys, "montecarlo", T3, "--trials", "300", "--seed", "5", "-o", out,
                     "--sweep", "errors.crossing_time_s=1e-4,1e-3", "--json", "--quiet")
    s = json.loads(txt)
    assert rc == 0 and s["trials"] == 300 and len(s["points"]) == 2
    assert set(s["points"][0]) >= {"value", "rmse_pos_m", "rmse_vel_mps", "rmse_acc_mps2"}
    assert (tmp_path / "mc.png").stat().st_size > 10000
    with h5py.File(out) as f:
        assert f.attrs["schema"] == "fsrsim/montecarlo"
        assert f["methods/paper/theta"].shape == (2, 300, 9)
        assert f["provenance"].attrs["seed_root"] == "5"
        assert "config_toml" in f["provenance"]


@pytest.mark.parametrize("opt", [["--p-fa", "7"], ["--p-fa", "0.01"], ["--constant-speed"],
                                 ["--max-accel", "3"]])
def test_crossing_level_montecarlo_refuses_the_detectors_options(tmp_path, capsys, opt):
    """The crossing level runs no detector: its options are refused, naming them (--p-fa
    and --constant-speed had been accepted and ignored, --p-fa 7 too)."""
    out = tmp_path / "mc.h5"
    rc, _, err = run(capsys, "montecarlo", T3, "--trials", "10", "-o", out, "--quiet", *opt)
    assert rc == 2 and opt[0] in err and "--level signal only" in err, err
    assert not out.exists()


@pytest.mark.parametrize("cmd", [["detect", "{d}", "-o", "{d}/x.h5"],
                                 ["estimate", "{d}", "-o", "{d}/x.h5"],
                                 ["replay", "{d}", "--out", "{d}/r"], ["inspect", "{d}"]])
def test_a_folder_given_as_the_input_file(tmp_path, capsys, cmd):
    """The same exit (2) and message for every command (detect and estimate said exit 3,
    'not a readable HDF5 file'; replay 'no such file')."""
    rc, _, err = run(capsys, *[c.format(d=tmp_path) for c in cmd])
    assert rc == 2 and "is a folder, not a file" in err, err
    assert list(tmp_path.iterdir()) == []


def test_same_seed_any_workers(tmp_path):
    """Chunks are keyed by index: one process and two processes give identical trials."""
    from pipeline.config import load
    import tomllib

    sc = load(T3, [("montecarlo.chunk_trials", "64")])
    raw = tomllib.loads(sc.text)
    old = mcstage.SERIAL_BELOW_TRIALS
    try:
        mcstage.SERIAL_BELOW_TRIALS = 0
        a = mcstage.run(sc, raw, 200, 9, None, "paper,gls", "ca", workers=1, progress=False)
        b = mcstage.run(sc, raw, 200, 9, None, "paper,gls", "ca", workers=2, progress=False)
    finally:
        mcstage.SERIAL_BELOW_TRIALS = old
    for m in ("paper", "gls"):
        np.testing.assert_array_equal(a["methods"][m]["theta"], b["methods"][m]["theta"])
    c = mcstage.run(sc, raw, 200, 10, None, "paper", "ca", workers=1, progress=False)
    assert not np.array_equal(a["methods"]["paper"]["theta"], c["methods"]["paper"]["theta"])


def test_format_md_example_writer_replays(tmp_path, capsys, monkeypatch):
    """docs/FORMAT.md's minimal writer produces a file that fsr estimate accepts."""
    import re

    from conftest import ROOT

    text = (ROOT / "docs" / "FORMAT.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "FORMAT.md", "exec"), {})
    rc, out, err = run(capsys, "estimate", tmp_path / "mydet.h5", "-o", tmp_path / "est.h5",
                       "--method", "gls", "--json")
    assert rc == 0, err
    s = json.loads(out)
    assert abs(s["pos_m"][2] - 7000) < 2000  # a target near the paper's 7 km


def test_more_bad_inputs_exit_2(tmp_path, capsys):
    """Found in review: each a clear message and exit 2, nothing written or damaged."""
    det = tmp_path / "det.h5"
    run(capsys, "crossings", T3, "-o", det)
    before = det.read_bytes()
    rc, _, err = run(capsys, "estimate", det, "-o", det, "--overwrite")
    assert rc == 2 and "input file" in err and det.read_bytes() == before
    cases = [
        (["montecarlo", T3, "--trials", "0", "-o", tmp_path / "a.h5"], "--trials"),
        (["montecarlo", T3, "--trials", "-5", "-o", tmp_path / "a.h5"], "--trials"),
        (["montecarlo", T3, "--trials", "5", "--workers", "-1", "-o", tmp_path / "a.h5"],
         "--workers"),
        (["montecarlo", T3, "--trials", "5", "--method", ",", "-o", tmp_path / "a.h5"],
         "no estimator"),
        (["montecarlo", T3, "--trials", "5", "--set", "scenario.name.x=1", "-o",
          tmp_path / "a.h5"], "not a table"),
        (["montecarlo", T3, "--trials", "5", "--set", "transmitter.-1.pos_m=[0,0,0]", "-o",
          tmp_path / "a.h5"], "no element"),
        (["montecarlo", T3, "--trials", "5", "-o", tmp_path / "a.png"], "same file twice"),
        (["inspect", tmp_path], "not a file"),
        (["estimate", det, "-o", "/proc/fsrsim_no/e.h5"], "cannot write"),
    ]
    for argv, words in cases:
        rc, _, err = run(capsys, *argv)
        assert rc == 2 and words in err, (argv, rc, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["det.h5"]
    (tmp_path / "b.png").write_bytes(b"keep")
    rc, _, err = run(capsys, "montecarlo", T3, "--trials", "5", "-o", tmp_path / "b.h5")
    assert rc == 2 and "b.png" in err and (tmp_path / "b.png").read_bytes() == b"keep"


def test_third_party_detections_without_provenance(tmp_path, capsys):
    det = tmp_path / "det.h5"
    run(capsys, "crossings", T3, "-o", det)
    with h5py.File(det, "r+") as f:
        del f["provenance"]
    rc, out, err = run(capsys, "estimate", det, "-o", tmp_path / "e.h5", "--json")
    assert rc == 0, err


def test_correlations_reader_validates(tmp_path, capsys):
    """A correlations file written by hand in plain h5py: read back, and its faults named."""
    from pipeline import h5io

    path = tmp_path / "corr.h5"

    def make(t, prompt):
        with h5py.File(path, "w") as f:
            f.attrs.update(schema="fsrsim/correlations", schema_version="1.0")
            g = f.create_group("geometry")
            for name, data, units in (("tx_id", np.array(["G01"], dtype=h5py.string_dtype()),
                                       "1"),
                                      ("rx_id", np.array(["R1"], dtype=h5py.string_dtype()),
                                       "1"),
                                      ("tx_pos_m", np.zeros((1, 3)) + 2e7, "m"),
                                      ("rx_pos_m", np.zeros((1, 3)), "m")):
                g.create_dataset(name, data=data).attrs["units"] = units
            c = f.create_group("correlations")
            c.create_dataset("t_s", data=t).attrs["units"] = "s"
            c.create_dataset("prompt", data=prompt)

    t = np.arange(100) * 1e-3
    make(t, np.ones((1, 1, 100), np.complex64))
    assert h5io.read_correlations(path)["prompt"].shape == (1, 1, 100)
    assert cli.main(["inspect", str(path)]) == 0
    t2 = t.copy()
    t2[50] += 3e-4
    make(t2, np.ones((1, 1, 100), np.complex64))
    with pytest.raises(h5io.InputError, match="uniform"):
        h5io.read_correlations(path)
    bad = np.ones((1, 1, 100), np.complex64)
    bad[0, 0, 3] = np.nan
    make(t, bad)
    with pytest.raises(h5io.InputError, match="NaN"):
        h5io.read_correlations(path)
    make(t, np.ones((1, 1, 99), np.complex64))
    with pytest.raises(h5io.SchemaError, match="shape"):
        h5io.read_correlations(path)


def test_mean_sigma_text_counts_the_detections_without_one():
    # the Monte Carlo tables' sigma column: the mean over the detections that have a sigma,
    # "n/a" when none has, and the count of those without
    _sigma_ms = cli._sigma_ms
    assert _sigma_ms(dict(mean_sigma_s=1.234e-3, sigma_missing=0)) == "1.23"
    assert _sigma_ms(dict(mean_sigma_s=1.234e-3, sigma_missing=2)) == "1.23; 2 without"
    assert _sigma_ms(dict(mean_sigma_s=None, sigma_missing=3)) == "n/a; 3 without"
    assert _sigma_ms(dict(mean_sigma_s=2e-3)) == "2"  # a summary written before the count


def test_missing_input_with_an_existing_output_exits_2(tmp_path, capsys):
    """A missing input named, exit 2, when the output already exists (the usual
    --overwrite rerun): it had raised FileNotFoundError in the outputs' check, exit 1."""
    out = tmp_path / "o.h5"
    out.write_bytes(b"keep")
    st = tmp_path / "st.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n')
    for argv in (["detect", str(tmp_path / "none.h5"), "-o", str(out), "--overwrite"],
                 ["estimate", str(tmp_path / "none.h5"), "-o", str(out), "--overwrite"],
                 ["ingest", str(tmp_path / "none.dat"), "--signal", "gps-l1ca",
                  "--sample-rate-hz", "4e6", "--stations", str(st), "-o", str(out),
                  "--overwrite"]):
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "none." in err and "no such file" in err, err
        assert out.read_bytes() == b"keep"


def test_closed_stdout_ends_quietly():
    """`fsr config --keys | head -1`: the reader gone before the command prints, it ends
    quietly with 0 (it had said "failed: BrokenPipeError", exit 1)."""
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "config", "--keys"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=dict(os.environ, PYTHONPATH=root))
    p.stdout.close()  # before the interpreter has even imported the package
    with p.stderr:
        err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 0 and "BrokenPipe" not in err, err


def test_broken_pipe_elsewhere_is_a_failure(monkeypatch, capsys):
    """Only the result's print into a closed stdout ends quietly: a broken pipe raised
    inside the work (a worker's or a socket's) is a failure, exit 1, named (the first
    handler had caught every BrokenPipeError: exit 0, silent, no output file)."""
    def broken(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(cli, "cmd_config", broken)
    monkeypatch.setattr(cli, "build_parser", _parser_with(cli.build_parser, broken))
    assert cli.main(["config", "--keys"]) == 1
    assert "BrokenPipeError" in capsys.readouterr().err


def _parser_with(build, fn):
    def parser():
        p = build()
        for a in p._subparsers._group_actions:
            a.choices["config"].set_defaults(func=fn)
        return p
    return parser


def test_detect_reports_a_detection_whose_fit_left_no_sigma(tmp_path, capsys, monkeypatch):
    """`fsr detect` prints, writes and summarises a detection with a time but no sigma
    (a failed fit) instead of failing on it (it had exited 1, "unsupported operand type"),
    and `fsr estimate` then leaves that pair out by name."""
    import math

    from fsrsim import detection

    corr = tmp_path / "corr.h5"
    assert cli.main(["simulate", str(SCENARIOS / "paper_3t3r.toml"), "-o", str(corr),
                     "--quiet"]) == 0
    real = detection.detect
    calls = []

    def fit_fails_once(*a, **kw):
        d = real(*a, **kw)
        if not calls and d.detected:
            d.sigma_s = math.nan
            d.sigma_fisher_s = math.nan
            d.snr_db = math.nan
        calls.append(1)
        return d
    monkeypatch.setattr(detection, "detect", fit_fails_once)
    capsys.readouterr()
    det = tmp_path / "det.h5"
    rc, out, _ = run(capsys, "detect", corr, "-o", det, "--workers", "1")
    assert rc == 0 and "no sigma" in out and det.exists()
    monkeypatch.setattr(detection, "detect", real)
    # (6 of the 9 pairs detected in this record, one of them now left out: the
    # constant-velocity model's 4 unknowns)
    rc, out, err = run(capsys, "estimate", det, "-o", tmp_path / "e.h5", "--json",
                       "--model", "cv")
    assert rc == 0 and len(json.loads(out)["left_out"]) == 1 and "left out" in err, err


def test_estimate_warns_when_its_chi_square_is_improbable(tmp_path, capsys):
    """One crossing 50 sigma off (an outlier): the fit's chi-square is improbable under its
    model (p < 1e-3), the summary says so (chi2_p_value) and stderr warns that the stated
    covariance understates the error; the noiseless file gives no warning."""
    det = tmp_path / "det.h5"
    run(capsys, "crossings", SCENARIOS / "paper_3t3r.toml", "-o", det)
    rc, out, err = run(capsys, "estimate", det, "-o", tmp_path / "e0.h5", "--json",
                       "--method", "gls")
    assert rc == 0 and json.loads(out)["chi2_p_value"] > 1e-3 and "chi-square" not in err
    with h5py.File(det, "r+") as f:
        t = f["detections/crossing_time_s"][()]
        t[1, 1] += 50 * f["detections/crossing_time_sigma_s"][1, 1]
        f["detections/crossing_time_s"][...] = t
    rc, out, err = run(capsys, "estimate", det, "-o", tmp_path / "e1.h5", "--json",
                       "--method", "gls")
    s = json.loads(out)
    assert rc == 0 and s["chi2_p_value"] < 1e-3 and "understates the error" in err


def test_config_keys_as_json(capsys):
    """`fsr config --keys --json` had printed the text table; it prints the keys as data:
    every table of the scenario file, each key with its units, default and doc."""
    rc, out, _ = run(capsys, "config", "--keys", "--json")
    assert rc == 0
    d = json.loads(out)
    names = {k["name"] for k in d["errors"]}
    assert {"crossing_time_s", "receiver_pos_m", "transmitter_pos_m"} <= names
    ct = next(k for k in d["errors"] if k["name"] == "crossing_time_s")
    assert ct["units"] == "s" and ct["default"] == 0.0 and not ct["required"]
    assert any(k["name"] == "geometry.tx_spacing_m" for k in d["derived"])
