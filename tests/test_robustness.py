"""Issue 6, robustness: the HDF5 readers with random, truncated and edited inputs (each a
SchemaError or InputError, never another exception; the CLI's exit 3 or 2), and a stage
killed mid-write leaves no file at its final name."""

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from pipeline import cli, h5io

from conftest import ROOT, SCENARIOS

T3 = SCENARIOS / "paper_table3.toml"


@pytest.fixture(scope="module")
def corr_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("rob") / "corr.h5"
    assert cli.main(["simulate", str(T3), "-o", str(p), "--quiet", "--set",
                     "scenario.duration_s=0.5"]) == 0
    return p


@pytest.fixture(scope="module")
def det_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("rob") / "det.h5"
    assert cli.main(["crossings", str(T3), "-o", str(p)]) == 0
    return p


READERS = {"corr": h5io.read_correlations, "det": h5io.read_detections}


@settings(max_examples=40, deadline=None)
@given(which=st.sampled_from(["corr", "det"]), frac=st.floats(0.0, 0.999))
def test_truncated_files_are_schema_errors(which, frac, corr_file, det_file, tmp_path_factory):
    src = corr_file if which == "corr" else det_file
    data = src.read_bytes()
    p = tmp_path_factory.mktemp("trunc") / "t.h5"
    p.write_bytes(data[: int(len(data) * frac)])
    with pytest.raises((h5io.SchemaError, h5io.InputError)) as e:
        READERS[which](p)
    assert str(p) in str(e.value)


@settings(max_examples=40, deadline=None)
@given(which=st.sampled_from(["corr", "det"]), blob=st.binary(min_size=0, max_size=4096))
def test_random_bytes_are_schema_errors(which, blob, tmp_path_factory):
    p = tmp_path_factory.mktemp("rand") / "r.h5"
    p.write_bytes(blob)
    with pytest.raises((h5io.SchemaError, h5io.InputError)):
        READERS[which](p)


EDITS = [
    ("delete", "correlations/t_s"), ("delete", "geometry/rx_pos_m"),
    ("delete", "correlations/prompt"), ("units", "correlations/t_s"),
    ("units", "geometry/tx_pos_m"), ("reshape", "correlations/prompt"),
    ("reshape", "geometry/rx_pos_m"), ("nan", "correlations/prompt"),
    ("nan", "geometry/rx_pos_m"), ("jitter", "correlations/t_s"),
    ("attr", "schema"), ("attr", "schema_version"),
]


@pytest.mark.parametrize("edit,path", EDITS)
def test_edited_correlations_named(edit, path, corr_file, tmp_path, capsys):
    """Every edit is refused with the file and the path (or the attribute) named; the CLI
    gives exit 3 for schema faults and 2 for unusable content."""
    p = tmp_path / "e.h5"
    p.write_bytes(corr_file.read_bytes())
    with h5py.File(p, "r+") as f:
        if edit == "delete":
            del f[path]
        elif edit == "units":
            f[path].attrs["units"] = "furlong"
        elif edit == "reshape":
            d = f[path][()]
            del f[path]
            f[path] = d.reshape(-1)[: d.size // 2]
        elif edit == "nan":
            d = f[path][()]
            d.flat[d.size // 2] = np.nan
            f[path][...] = d
        elif edit == "jitter":
            d = f[path][()]
            d[d.size // 2] += 0.3 * (d[1] - d[0])
            f[path][...] = d
        elif path == "schema":
            f.attrs["schema"] = "someone/else"
        else:
            f.attrs["schema_version"] = "2.0"
    with pytest.raises((h5io.SchemaError, h5io.InputError)) as e:
        h5io.read_correlations(p)
    msg = str(e.value)
    assert str(p) in msg
    if edit == "attr" and path == "schema_version":
        assert "2.0" in msg and h5io.SCHEMAS["fsrsim/correlations"] in msg
    rc = cli.main(["inspect", str(p)])
    capsys.readouterr()
    assert rc == (3 if isinstance(e.value, h5io.SchemaError) else 2)


def test_killed_mid_write_leaves_no_file(tmp_path):
    """SIGKILL of `fsr simulate` (sample fidelity, a long span) while it runs: nothing at the
    final name; a file already there is untouched."""
    out = tmp_path / "c.h5"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "pipeline.cli", "simulate", str(T3), "-o", str(out),
           "--quiet", "--fidelity", "sample", "--set", "signal.sample_rate_hz=20.46e6"]
    for existing in (False, True):
        if existing:
            out.write_bytes(b"keep")
            cmd = cmd + ["--overwrite"]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(2.5)
        assert proc.poll() is None, "finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        if existing:
            assert out.read_bytes() == b"keep"
        else:
            assert not out.exists()


@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/task/{os.getpid()}/children"),
                    reason="needs Linux's /proc children lists")
def test_sigterm_stops_the_pool_and_leaves_no_output(tmp_path):
    """SIGTERM (`kill`, `timeout`) of `fsr montecarlo --workers 2` while its pool runs: the
    command ends (exit 1, "terminated"), its worker processes end with it, and nothing is
    written at the output's name. Before, the workers ran on for good (10 minutes seen),
    holding the caller's pipes."""
    out = tmp_path / "mc.h5"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "pipeline.cli", "montecarlo", str(T3), "--level", "signal",
           "--trials", "64", "--workers", "2", "-o", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def children():
        try:
            with open(f"/proc/{proc.pid}/task/{proc.pid}/children") as f:
                return [int(x) for x in f.read().split()]
        except OSError:
            return []

    t0 = time.time()
    while len(children()) < 2 and time.time() - t0 < 120 and proc.poll() is None:
        time.sleep(0.1)
    kids = children()
    assert len(kids) >= 2, "the pool did not start"
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and b"terminated" in err, err

    def running(pid):
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] != "Z"
        except OSError:
            return False

    t0 = time.time()
    while any(running(k) for k in kids) and time.time() - t0 < 10:
        time.sleep(0.1)
    assert not any(running(k) for k in kids)
    assert not out.exists()


# ---------------------------------------------------------------- session 6 review's cases


def _edit_copy(src, dst, fn):
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        fn(f)
    return dst


def _group_prompt(f):
    d = f["correlations/prompt"][()]
    del f["correlations/prompt"]
    f.create_group("correlations/prompt").create_dataset("x", data=d)


def _string_prompt(f):
    shape = f["correlations/prompt"].shape
    units = f["correlations/prompt"].attrs.get("units")
    del f["correlations/prompt"]
    f["correlations/prompt"] = np.full(shape, b"abc")
    if units is not None:
        f["correlations/prompt"].attrs["units"] = units


@pytest.mark.parametrize("edit, rc, words", [
    (_group_prompt, 3, "is a group"),
    (_string_prompt, 3, "expected numbers"),
    (lambda f: f["correlations"].attrs.__setitem__("t_int_s", "abc"), 2, "t_int_s"),
    (lambda f: f["correlations"].attrs.__setitem__("wavelength_m", -0.19), 2, "wavelength_m"),
])
def test_odd_correlations_content_named(edit, rc, words, corr_file, tmp_path, capsys):
    """A group where a dataset belongs, a string-typed prompt, an attribute that is not a
    positive number: exit 3 (schema) or 2 (content) naming it, not a TypeError (exit 1);
    no output."""
    p = _edit_copy(corr_file, tmp_path / "e.h5", edit)
    out = tmp_path / "d.h5"
    assert cli.main(["detect", str(p), "-o", str(out)]) == rc
    assert words in capsys.readouterr().err
    assert not out.exists()


def _set(path, value):
    def edit(f):
        f[path][...] = value
    return edit


def _dup_tx_id(f):
    a = dict(f["geometry/tx_id"].attrs)
    n = f["geometry/tx_id"].shape[0]
    del f["geometry/tx_id"]
    f.create_dataset("geometry/tx_id", data=np.array(["T1"] * n, dtype=h5py.string_dtype()))
    f["geometry/tx_id"].attrs.update(a)


def _tx_id_2d(f):
    a = dict(f["geometry/tx_id"].attrs)
    ids = f["geometry/tx_id"].asstr()[()]
    del f["geometry/tx_id"]
    f.create_dataset("geometry/tx_id", data=np.array([ids], dtype=h5py.string_dtype()))
    f["geometry/tx_id"].attrs.update(a)


@pytest.mark.parametrize("edit, words", [
    (_set("correlations/bit_period_s", 0.0), "/correlations/bit_period_s is 0.0"),
    (_tx_id_2d, "geometry/tx_id has shape (1, "),
    (_set("correlations/bit_period_s", -0.02), "/correlations/bit_period_s is -0.02"),
    (_set("geometry/tx_vel_mps", np.nan), "/geometry/tx_vel_mps has NaN"),
    (_dup_tx_id, "/geometry/tx_id names T1 more than once"),
])
def test_bad_correlations_values_named(edit, words, corr_file, tmp_path, capsys):
    """Values a detection would go wrong on without a word (a bit period of zero or less:
    no bits wiped, every crossing seconds off at exit 0; a NaN satellite velocity: refused
    only by the estimate, after the detections were written; one id twice: maps written
    over each other; ids of shape 1 x n: named through the prompt's shape): exit 2 (exit 3
    for a schema fault: the ids' shape) naming the file and the path, nothing written."""
    p = _edit_copy(corr_file, tmp_path / "e.h5", edit)
    out = tmp_path / "d.h5"
    assert cli.main(["detect", str(p), "-o", str(out), "--quiet"]) == (
        3 if edit is _tx_id_2d else 2)
    err = capsys.readouterr().err
    assert str(p) in err and words in err, err
    assert not out.exists()


def _truth_crossings_only(f):
    for k in list(f["truth"]):
        if k != "crossing_time_s":
            del f["truth"][k]


@pytest.fixture(scope="module")
def corr_file_2s(tmp_path_factory):
    p = tmp_path_factory.mktemp("rob") / "corr2.h5"
    assert cli.main(["simulate", str(T3), "-o", str(p), "--quiet", "--set",
                     "scenario.duration_s=2.0"]) == 0
    return p


def _truth_position_only(f):
    del f["truth/target_vel_mps"], f["truth/target_acc_mps2"]


@pytest.mark.parametrize("edit", [_truth_crossings_only, _truth_position_only,
                                  lambda f: f["truth"].create_group("sub")])
def test_partial_truth_is_read(edit, corr_file_2s, tmp_path, capsys):
    """A /truth of crossing times alone (all the detector's JSON needs), with a part of the
    target's state (left out: each /truth dataset is optional), or with a subgroup in it:
    detected, the true times in the JSON (it was a KeyError or a TypeError, exit 1)."""
    import json

    p = _edit_copy(corr_file_2s, tmp_path / "e.h5", edit)
    rc = cli.main(["detect", str(p), "-o", str(tmp_path / "d.h5"), "--quiet", "--json",
                   "--workers", "1"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    rows = json.loads(out.out)["crossings"]
    assert any(r.get("true_time_s") is not None for r in rows)
    assert cli.main(["inspect", str(p)]) == 0


def test_negative_detected_time_refused(det_file, tmp_path, capsys):
    """FORMAT.md: a detected pair with a negative time is refused (exit 2)."""
    def neg(f):
        t = f["detections/crossing_time_s"][()]
        t[0, 0] = -1.0
        f["detections/crossing_time_s"][...] = t
    p = _edit_copy(det_file, tmp_path / "e.h5", neg)
    assert cli.main(["estimate", str(p), "-o", str(tmp_path / "x.h5")]) == 2
    assert "negative" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize("argv", [
    ["montecarlo", "{sc}", "--trials", "4", "-o", "{sc}", "--overwrite", "--quiet"],
    ["crossings", "{sc}", "-o", "{sc}", "--overwrite"],
])
def test_output_that_is_the_scenario_is_refused(argv, tmp_path, capsys):
    """An output named as the input scenario is refused before any work (exit 2), even with
    --overwrite, and the scenario is left as it was."""
    sc = tmp_path / "s.toml"
    sc.write_bytes(T3.read_bytes())
    assert cli.main([a.format(sc=sc) for a in argv]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert sc.read_bytes() == T3.read_bytes()


def test_figure_that_cannot_be_written_leaves_no_output(tmp_path, capsys):
    """A figure with an unknown format or in a folder that cannot be written is refused
    before any work (exit 2); a figure in a folder not there yet is made, as the HDF5's is,
    and the two outputs appear together."""
    out = tmp_path / "m.h5"
    base = ["montecarlo", str(T3), "--trials", "4", "-o", str(out), "--quiet"]
    assert cli.main(base + ["--figure", str(tmp_path / "m.toml")]) == 2
    assert "suffixes" in capsys.readouterr().err
    assert not out.exists()
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if not os.access(ro, os.W_OK):  # (root writes anywhere: nothing to test then)
            assert cli.main(base + ["--figure", str(ro / "m.png")]) == 2
            assert "cannot write" in capsys.readouterr().err
            assert not out.exists()
    finally:
        ro.chmod(0o700)
    fig = tmp_path / "new" / "m.png"
    assert cli.main(base + ["--figure", str(fig)]) == 0
    assert out.exists() and fig.exists()
    assert not list(tmp_path.rglob("*.partial*"))


@pytest.mark.parametrize("argv, words", [
    (["montecarlo", str(T3), "--trials", "4", "--seed", "-1", "-o", "{o}"], "--seed"),
    (["crossings", str(T3), "--perturb", "--seed", "-1", "-o", "{o}"], "--seed"),
    (["paper-figures", str(T3), "--trials", "0", "--out", "{o}"], "--trials"),
    (["paper-figures", str(T3), "--workers", "-1", "--out", "{o}"], "--workers"),
    (["simulate", str(T3), "--set", "scenario.duration_s=1e308", "-o", "{o}"],
     "duration"),
])
def test_bad_options_exit_2_naming_them(argv, words, tmp_path, capsys):
    o = tmp_path / "out"
    assert cli.main([a.format(o=o) for a in argv]) == 2
    assert words in capsys.readouterr().err
    assert not o.exists()


def test_estimate_alpha_and_a_binary_scenario(det_file, corr_file, tmp_path, capsys):
    assert cli.main(["estimate", str(det_file), "-o", str(tmp_path / "x.h5"), "--model",
                     "auto", "--alpha", "7"]) == 2
    assert "--alpha" in capsys.readouterr().err
    assert cli.main(["simulate", str(corr_file), "-o", str(tmp_path / "s.h5")]) == 2
    assert "not a text" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_paper_figures_failing_mid_way_leaves_the_folder_as_it_was(tmp_path, capsys,
                                                                   monkeypatch):
    """The sweeps are staged: a failure in the second leaves nothing of the first."""
    from pipeline import montecarlo as mcstage

    real_run = mcstage.run
    calls = []

    def failing(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise h5io.InputError("injected failure")
        return real_run(*a, **k)

    monkeypatch.setattr(mcstage, "run", failing)
    out = tmp_path / "pf"
    rc = cli.main(["paper-figures", str(T3), "--trials", "4", "--out", str(out), "--quiet",
                   "--only", "fig3_crossing_time,fig4_height"])
    assert rc == 2 and "injected" in capsys.readouterr().err
    assert not out.exists() or not list(out.iterdir())
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


def test_failed_replay_leaves_no_parent_folders(det_file, tmp_path, capsys):
    """A replay that fails (here: a detections file where correlations belong, exit 3)
    leaves neither its output folder nor the parent folders it had to make."""
    out = tmp_path / "x" / "y" / "R"
    assert cli.main(["replay", str(det_file), "--out", str(out)]) == 3
    capsys.readouterr()
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("command, name, extra", [
    ("record", "stations.toml", ["--set", "scenario.duration_s=0.05", "--format", "int8"]),
    ("run", "summary.json", ["--workers", "1"]),
    ("paper-figures", "summary.json", ["--trials", "5", "--only", "fig3_crossing_time"]),
    ("replay", "detections.h5", []),
])
def test_folder_output_never_replaces_its_input(command, name, extra, tmp_path, capsys):
    """A folder command whose input lies in its output folder under one of the names it
    writes refuses before any work, with --overwrite too (exit 2, naming both), and the
    input is untouched: `fsr record DIR/stations.toml --out DIR --overwrite` and the like
    had replaced their own scenario and exited 0."""
    d = tmp_path / "out"
    d.mkdir()
    src = (T3 if command != "replay" else None)
    inp = d / name
    if src is not None:
        inp.write_bytes(src.read_bytes())
    else:  # a correlations file named as one of the replay's outputs
        assert cli.main(["simulate", str(T3), "-o", str(inp), "--quiet", "--set",
                         "scenario.duration_s=0.5"]) == 0
    before = inp.read_bytes()
    capsys.readouterr()
    rc = cli.main([command, str(inp), "--out", str(d), "--overwrite", "--quiet", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and name in err and ("input" in err or "outputs" in err), err
    assert inp.read_bytes() == before and sorted(p.name for p in d.iterdir()) == [name]


def _edited(corr_file, tmp_path, edit):
    p = tmp_path / "e.h5"
    p.write_bytes(corr_file.read_bytes())
    with h5py.File(p, "r+") as f:
        edit(f)
    return p


def _retyped(f, name, data):
    attrs = dict(f[name].attrs)
    del f[name]
    f[name] = data
    f[name].attrs.update(attrs)


@pytest.mark.parametrize("edit, check", [
    # units left out (FORMAT.md: accepted where absent)
    (lambda f: [f[k].attrs.pop("units") for k in ("correlations/t_s", "geometry/tx_pos_m",
                                                  "geometry/rx_pos_m")],
     lambda d: d["t_s"].size > 0),
    # scalar attributes as one-element arrays (MATLAB), a string as bytes
    (lambda f: f["correlations"].attrs.update(signal=np.array(["bds-b3i"], dtype=h5py.
                                                             string_dtype()),
                                             t_int_s=np.array([1e-3])),
     lambda d: d["attrs"]["signal"] == "bds-b3i" and d["attrs"]["t_int_s"] == 1e-3),
    (lambda f: f.attrs.update(schema_version=np.array(["1.0"], dtype=h5py.string_dtype())),
     lambda d: True),
    # no secondary code on GPS L1 C/A: "not wiped" is no fault there
    (lambda f: f["correlations"].attrs.update(secondary_code_wiped=False, signal="gps-l1ca",
                                             wavelength_m=0.1903),
     lambda d: d["attrs"]["signal"] == "gps-l1ca"),
])
def test_third_party_correlations_accepted(edit, check, corr_file, tmp_path):
    """What FORMAT.md accepts of someone else's file is read: units left out, scalar
    attributes as one-element arrays, secondary_code_wiped false where the signal has no
    secondary code (each had been refused, or had failed with a TypeError)."""
    assert check(h5io.read_correlations(_edited(corr_file, tmp_path, edit)))


@pytest.mark.parametrize("edit, words", [
    (lambda f: f["correlations"].attrs.update(secondary_code_wiped=False),
     "secondary_code_wiped"),
    (lambda f: f["correlations"].attrs.update(wavelength_m=23.63), "wavelength_m is 23.63"),
    # (GPS L1's wavelength on a file naming B1I: 0.9 % apart)
    (lambda f: f["correlations"].attrs.update(wavelength_m=0.19029, signal="bds-b1i"),
     "bds-b1i, has 0.192"),
    (lambda f: f["correlations/t_s"].__setitem__(..., 1.0), "not strictly increasing"),
    (lambda f: _retyped(f, "correlations/t_s", f["correlations/t_s"][()].astype(np.float32)
                        + np.float32(300.0)), "float32"),
    (lambda f: _retyped(f, "correlations/t_s", f["correlations/t_s"][()] + 1.4e9),
     "absolute GPS seconds"),
    (lambda f: f["correlations/bit_period_s"].attrs.update(units="ms"),
     "bit_period_s has units 'ms'"),
])
def test_third_party_correlations_refused_with_the_fault_named(edit, words, corr_file,
                                                               tmp_path, capsys):
    """Faults of someone else's file that had gone through (NH20 left in: times 0.55 to
    3.9 s off, exit 0; B3I's wavelength in cm: up to 340 ms off), failed (a zero step:
    ZeroDivisionError) or were refused without the reason (float32 or GPS-second times,
    "not a uniform time axis") are refused naming what is wrong, and fsr detect writes
    nothing."""
    p = _edited(corr_file, tmp_path, edit)
    with pytest.raises((h5io.SchemaError, h5io.InputError), match=words):
        h5io.read_correlations(p)
    out = tmp_path / "d.h5"
    assert cli.main(["detect", str(p), "-o", str(out)]) in (2, 3)
    assert words in capsys.readouterr().err and not out.exists()


def test_real_prompt_and_odd_wavelength_are_warned(corr_file, tmp_path, capsys):
    """A real prompt is read as |y| (amplitude-only), and a wavelength outside the GNSS
    bands without a signal of ours goes through: both said on stderr."""
    from pipeline import detect as detstage

    def edit(f):
        _retyped(f, "correlations/prompt", np.abs(f["correlations/prompt"][()])
                 .astype(np.float32))
        del f["correlations"].attrs["signal"]
        f["correlations"].attrs["wavelength_m"] = 23.63
    c = h5io.read_correlations(_edited(corr_file, tmp_path, edit))
    w = detstage.prompt_warnings(c) + detstage.wavelength_warnings(c)
    assert len(w) == 2 and "read as the amplitude" in w[0] and "23.63 m" in w[1]
    assert detstage.prompt_warnings(h5io.read_correlations(corr_file)) == []
    assert detstage.wavelength_warnings(h5io.read_correlations(corr_file)) == []


def test_all_pairs_invalid_is_warned(corr_file, tmp_path, capsys):
    """A file whose /correlations/valid is false for every pair had given `fsr detect`
    exit 0 and no word; now a warning naming it (still exit 0: every pair written as not
    detected), and none when one pair is valid."""
    def edit(f):
        f["correlations/valid"][...] = False
    p = _edited(corr_file, tmp_path, edit)
    out = tmp_path / "d.h5"
    capsys.readouterr()
    assert cli.main(["detect", str(p), "-o", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "/correlations/valid is false for all" in err, err
    assert not h5io.read_detections(out)["detected"].any()
    from pipeline import detect as detstage
    assert detstage.valid_warnings(h5io.read_correlations(corr_file)) == []


def _dangling_soft(f):
    del f["correlations/prompt"]
    f["correlations/prompt"] = h5py.SoftLink("/nowhere")


def _external_missing(f):
    del f["correlations/prompt"]
    f["correlations/prompt"] = h5py.ExternalLink("no_such_file.h5", "/x")


def _schema_two(f):
    f.attrs["schema"] = np.array(["fsrsim/correlations", "x"], dtype=h5py.string_dtype())


def _units_two(f):
    f["correlations/t_s"].attrs["units"] = np.array(["s", "s"], dtype=h5py.string_dtype())


@pytest.mark.parametrize("edit, words", [
    (_dangling_soft, ["missing dataset correlations/prompt", "link to nothing"]),
    (_external_missing, ["missing dataset correlations/prompt", "link to nothing"]),
    (_schema_two, ["attribute 'schema' holds 2 values"]),
    (_units_two, ["correlations/t_s", "attribute 'units' holds 2 values"]),
])
def test_links_to_nothing_and_array_attributes_are_schema_errors(edit, words, corr_file,
                                                                 tmp_path, capsys):
    """Found by a review fuzzing the command line (session 17): a required dataset that is a
    soft or external link to nothing, and a schema or units attribute holding two strings,
    had failed with exit 1 (KeyError; "the truth value of an array is ambiguous"). Now exit
    3 naming the dataset or the attribute, from `fsr detect` and `fsr inspect` alike."""
    p = _edited(corr_file, tmp_path, edit)
    for argv in (["detect", str(p), "-o", str(tmp_path / "d.h5")], ["inspect", str(p)]):
        capsys.readouterr()
        rc = cli.main(argv)
        err = capsys.readouterr().err
        assert rc == 3 and all(w in err for w in words), err
    assert not (tmp_path / "d.h5").exists()


def test_a_corrupt_compressed_chunk_is_a_schema_error(tmp_path, capsys):
    """64 bytes zeroed inside a compressed chunk of the prompt: h5py's "filter returned
    failure during read" (an OSError) had been exit 1, nothing named; now exit 3 naming the
    file and the dataset."""
    src = tmp_path / "c.h5"
    assert cli.main(["simulate", str(T3), "-o", str(src), "--quiet", "--set",
                     "scenario.duration_s=2.0"]) == 0
    with h5py.File(src, "r") as f:
        ds = f["correlations/prompt"]
        assert ds.compression is not None
        off = ds.id.get_offset() if ds.chunks is None else \
            ds.id.get_chunk_info(ds.id.get_num_chunks() // 2).byte_offset
    raw = bytearray(src.read_bytes())
    raw[off + 100:off + 164] = bytes(64)
    bad = tmp_path / "bad.h5"
    bad.write_bytes(bytes(raw))
    capsys.readouterr()
    rc = cli.main(["detect", str(bad), "-o", str(tmp_path / "d.h5")])
    err = capsys.readouterr().err
    assert rc == 3 and "correlations/prompt cannot be read" in err, err


def test_an_input_named_as_an_outputs_temporary_file_is_refused(tmp_path, capsys):
    """`fsr simulate sim.h5.partial -o sim.h5` had truncated its own scenario (the file it
    writes before the rename), written HDF5 into it and renamed it, exit 0; so had
    `fsr montecarlo mc.partial.png -o mc.h5` through the figure's temporary name. Now exit
    2 before any work, the input untouched."""
    for scen, argv in (("sim.h5.partial", ["simulate", "{s}", "-o", "{d}/sim.h5", "--quiet"]),
                       ("mc.partial.png", ["montecarlo", "{s}", "--trials", "5", "-o",
                                           "{d}/mc.h5", "--quiet"])):
        s = tmp_path / scen
        s.write_bytes(T3.read_bytes())
        capsys.readouterr()
        rc = cli.main([a.format(s=s, d=tmp_path) for a in argv])
        err = capsys.readouterr().err
        assert rc == 2 and "the input file" in err, err
        assert s.read_bytes() == T3.read_bytes()


def test_a_folder_in_an_outputs_place_refuses_the_run_before_any_work(tmp_path, capsys):
    """A folder where `fsr run` writes report.png had failed the staged move half-way (exit
    1, IsADirectoryError), correlations.h5 to summary.json already replaced by the new run.
    Now exit 2 naming it, before any work, the old run's files as they were."""
    out = tmp_path / "run"
    scen = SCENARIOS / "paper_run.toml"
    assert cli.main(["run", str(scen), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    (out / "report.png").unlink()
    (out / "report.png").mkdir()
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    capsys.readouterr()
    rc = cli.main(["run", str(scen), "--out", str(out), "--overwrite", "--seed", "2",
                   "--quiet", "--workers", "1"])
    err = capsys.readouterr().err
    assert rc == 2 and "report.png" in err and "is a folder" in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before


def test_json_is_strict_with_non_finite_numbers(det_file, tmp_path, capsys):
    """A truth whose target position is NaN (optional, read as given) had been printed by
    `--json` as NaN, which is not JSON (the same in the file's summary_json), and a stated
    crossing-time sigma of 1e300 s had given Infinity in the covariance: the first is now
    null, and the output parses with a strict parser; the second is refused (exit 2),
    as sigmas above MAX_TIME_SIGMA_S are."""
    import json

    def strict(x):
        raise ValueError(f"non-JSON constant {x}")

    p = tmp_path / "d.h5"
    p.write_bytes(det_file.read_bytes())
    with h5py.File(p, "r+") as f:
        f["truth/target_pos_m"][...] = np.nan
    capsys.readouterr()
    rc = cli.main(["estimate", str(p), "-o", str(tmp_path / "e.h5"), "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    s = json.loads(out, parse_constant=strict)
    assert s["truth"]["pos_m"] == [None, None, None]
    with h5py.File(tmp_path / "e.h5") as f:
        json.loads(h5io.text(f["summary_json"][()]), parse_constant=strict)
    with h5py.File(p, "r+") as f:
        name = "detections/crossing_time_sigma_s"
        f[name][...] = np.where(np.isfinite(f[name][()]), 1e300, f[name][()])
    capsys.readouterr()
    rc = cli.main(["estimate", str(p), "-o", str(tmp_path / "e2.h5")])
    err = capsys.readouterr().err
    assert rc == 2 and "above 1e+06 s" in err, err


def test_plot_refuses_a_meaningless_window_whatever_the_kind(corr_file, tmp_path, capsys):
    """--window-s -1 and nan had passed with --kind tfmap (exit 0, a figure written)."""
    for w in ("-1", "nan"):
        capsys.readouterr()
        rc = cli.main(["plot", str(corr_file), "--kind", "tfmap", "--window-s", w, "-o",
                       str(tmp_path / "w.png")])
        err = capsys.readouterr().err
        assert rc == 2 and "--window-s" in err, err
        assert not (tmp_path / "w.png").exists()


def test_a_file_another_process_writes_is_said_to_be_in_use(corr_file, tmp_path):
    """An intact correlations file held open for writing by another process had been
    called "truncated or not HDF5" (exit 3); HDF5's file lock is now named (exit 2)."""
    p = tmp_path / "c.h5"
    p.write_bytes(corr_file.read_bytes())
    holder = subprocess.Popen([sys.executable, "-c", "import h5py, sys, time; "
                               f"f = h5py.File({str(p)!r}, 'r+'); print('open', flush=True); "
                               "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "open"
        env = dict(os.environ, HDF5_USE_FILE_LOCKING="TRUE")
        r = subprocess.run([sys.executable, "-m", "pipeline.cli", "detect", str(p), "-o",
                            str(tmp_path / "d.h5")], capture_output=True, text=True, cwd=ROOT,
                           env=env, timeout=120)
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()
    assert r.returncode == 2 and "in use by another process" in r.stderr, r.stderr
    assert not (tmp_path / "d.h5").exists()


@pytest.mark.parametrize("argv", [
    ["run", "SCEN", "--out", ""],
    ["simulate", "SCEN", "-o", " "],
    ["detect", "", "-o", "d.h5"],
])
def test_an_empty_path_is_refused(argv, tmp_path, capsys, monkeypatch):
    """An empty path (an unset shell variable: `--out "$DIR"`) had been read as the current
    folder, and `fsr run --out ""` wrote its five files there. Now exit 2 naming the
    argument, and nothing written."""
    monkeypatch.chdir(tmp_path)
    argv = [str(SCENARIOS / "paper_run.toml") if a == "SCEN" else a for a in argv]
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and "an empty path" in err, err
    assert list(tmp_path.iterdir()) == []


def _decimated(f):
    _retyped(f, "correlations/t_s", f["correlations/t_s"][::2])
    _retyped(f, "correlations/prompt", f["correlations/prompt"][..., ::2])
    for k in ("truth/trajectory_pos_m", "truth/field"):  # (the truth at t_s, FORMAT.md)
        if k in f:
            _retyped(f, k, f[k][::2] if k.endswith("pos_m") else f[k][..., ::2])


def test_a_file_whose_t_int_differs_from_its_spacing_is_not_misread(corr_file_2s, tmp_path,
                                                                    capsys):
    """A file decimated to 2 ms whose t_int_s still said 1 ms had its bits wiped at half
    their period: every pair "detected", two that the target never crosses among them,
    times hundreds of ms off (exit 0). The samples a bit now come from the spacing: no
    pair the truth leaves uncrossed is detected."""
    p = _edit_copy(corr_file_2s, tmp_path / "dec.h5", _decimated)
    out = tmp_path / "d.h5"
    assert cli.main(["detect", str(p), "-o", str(out), "--quiet", "--workers", "1"]) == 0
    d = h5io.read_detections(out)
    truth = h5io.read_correlations(p)["truth"]["crossing_time_s"]
    assert not np.any(d["detected"] & ~np.isfinite(truth)), (d["detected"], truth)


@pytest.mark.parametrize("bp", [[0.02, np.nan], [np.nan, 0.02], [0.02, 1e6]])
def test_replay_and_plot_take_any_bit_period_detect_takes(bp, corr_file_2s, tmp_path,
                                                          capsys):
    """A NaN bit period (FORMAT.md: unknown, 20 ms) had failed replay and plot with "cannot
    convert float NaN to integer", exit 1, after the detection and the estimate; one of
    1e6 s had asked for 745 GiB. Both run now, as detect does."""
    p = _edit_copy(corr_file_2s, tmp_path / "bp.h5",
                   lambda f: _retyped(f, "correlations/bit_period_s", np.array(bp)))
    assert cli.main(["plot", str(p), "-o", str(tmp_path / "s.png")]) == 0
    rc = cli.main(["replay", str(p), "--out", str(tmp_path / "R"), "--quiet", "--workers",
                   "1"])
    assert rc in (0, 2), capsys.readouterr().err  # (2: too few crossings to estimate)
    assert "failed" not in capsys.readouterr().err


def _ids_not_utf8(f):
    a = dict(f["geometry/rx_id"].attrs)
    del f["geometry/rx_id"]
    f["geometry/rx_id"] = np.array([b"R1", b"R\xe92", b"R3"])
    f["geometry/rx_id"].attrs.update(a)


@pytest.mark.parametrize("edit, words", [
    (_ids_not_utf8, "not UTF-8"),
    (lambda f: f.attrs.__setitem__("schema", np.bytes_(b"fsrsim/detections\xff")),
     "not UTF-8"),
    (lambda f: _retyped(f, "detections/crossing_time_s",
                        f["detections/crossing_time_s"][()] + 5j), "expected real numbers"),
])
def test_undecodable_text_and_complex_times_in_a_detections_file(edit, words, det_file,
                                                                 tmp_path, capsys):
    """Bytes that are not UTF-8 in an id or an attribute had failed with a
    UnicodeDecodeError (exit 1); complex crossing times had been read with their imaginary
    part dropped (exit 0). Now exit 3, nothing written."""
    p = _edit_copy(det_file, tmp_path / "b.h5", edit)
    out = tmp_path / "e.h5"
    capsys.readouterr()
    assert cli.main(["estimate", str(p), "-o", str(out)]) == 3
    assert words in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("edit, rc", [
    (lambda f: f["correlations"].attrs.__setitem__(
        "signal", np.array(["bds-b3i", "x"], dtype=h5py.string_dtype())), 3),
    (lambda f: f["correlations"].attrs.__setitem__("secondary_code_wiped",
                                                   np.array([True, False])), 3),
    (lambda f: f.attrs.__setitem__("stage", "."), 0),
])
def test_odd_attributes_of_a_correlations_file(edit, rc, corr_file_2s, tmp_path, capsys):
    """/correlations attributes holding several values had failed with "unhashable" or
    "truth value ... ambiguous" (exit 1): now exit 3 naming them. A parent's stage of "."
    had failed the provenance group's creation after all the work (exit 1): the parent is
    now filed as "parent"."""
    p = _edit_copy(corr_file_2s, tmp_path / "a.h5", edit)
    out = tmp_path / "d.h5"
    capsys.readouterr()
    assert cli.main(["detect", str(p), "-o", str(out), "--quiet", "--workers", "1"]) == rc
    err = capsys.readouterr().err
    if rc:
        assert "holds 2 values" in err and not out.exists(), err
    else:
        with h5py.File(out) as f:
            assert "parent" in f["provenance/parents"]


def test_checkpoint_at_an_outputs_path_is_refused_before_any_work(tmp_path, capsys):
    """--checkpoint naming the output (or its figure) had run every trial, then exit 2
    "exists" with the chunks' folder left at the output's name (or exit 1 on the figure's
    move, the output written without it)."""
    for ck in ("mc.h5", "mc.png"):
        rc = cli.main(["montecarlo", str(T3), "-o", str(tmp_path / "mc.h5"), "--trials", "10",
                       "--workers", "1", "--quiet", "--checkpoint", str(tmp_path / ck)])
        assert rc == 2 and "the same path as" in capsys.readouterr().err
        assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("argv, words", [
    (["paper-figures", str(T3), "--only", "fig4_height,fig4_height", "--trials", "10"],
     "fig4_height named more than once"),
    (["montecarlo", str(T3), "--sweep", "montecarlo.trials=5,7", "--trials", "10"],
     "the Monte Carlo's own settings"),
])
def test_option_values_that_did_nothing_or_deleted_outputs(argv, words, tmp_path, capsys):
    """--only with a sweep twice had deleted that sweep's files in the staged move (exit 0);
    --sweep montecarlo.trials ran every point with [montecarlo] trials (exit 0). Both
    refused, exit 2, nothing written."""
    out = tmp_path / "o"
    argv = argv + (["--out", str(out)] if argv[0] == "paper-figures" else ["-o", str(out)])
    assert cli.main(argv + ["--quiet", "--workers", "1"]) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()


def test_a_transmitter_at_the_target_is_refused(tmp_path, capsys):
    """Receivers closer than 10 m to the target were refused, a transmitter there was
    simulated with a division's warning (exit 0)."""
    out = tmp_path / "c.h5"
    rc = cli.main(["simulate", str(T3), "--set", "scenario.duration_s=0.5", "--set",
                   "transmitter.0.pos_m=[-70.53436751953727, -35.88393490360636, 7000.0]",
                   "-o", str(out), "--quiet"])
    assert rc == 2 and "from transmitter 0" in capsys.readouterr().err
    assert not out.exists()


def _colliding_ids(f):
    for name, ids in (("geometry/tx_id", ["T-1", "T"]), ("geometry/rx_id", ["R", "1-R", "R3"])):
        _retyped(f, name, np.array(ids, dtype=h5py.string_dtype()))


def test_map_names_that_collide_are_refused_before_any_work(corr_file_2s, tmp_path, capsys):
    """Ids holding '-' ("T-1" with "R", "T" with "1-R") had both been stored as /maps/T-1-R
    with --maps: one map lost, exit 0. Refused now (exit 2), before any work; without
    --maps the same file is detected."""
    p = _edit_copy(corr_file_2s, tmp_path / "ids.h5", _colliding_ids)
    out = tmp_path / "d.h5"
    assert cli.main(["detect", str(p), "-o", str(out), "--maps", "--quiet"]) == 2
    assert "/maps/T-1-R" in capsys.readouterr().err and not out.exists()
    assert cli.main(["detect", str(p), "-o", str(out), "--quiet", "--workers", "1"]) == 0


def _truth_as_dataset(f):
    del f["truth"]
    f.create_dataset("truth", data=1.0)


@pytest.mark.parametrize("edit, words", [
    (lambda f: _retyped(f, "truth/trajectory_pos_m", np.zeros(5)), "truth/trajectory_pos_m"),
    (lambda f: _retyped(f, "truth/trajectory_pos_m", f["truth/trajectory_pos_m"][:10]),
     "truth/trajectory_pos_m"),
    (lambda f: f["truth"].create_dataset("field", data=np.zeros(3, complex)), "truth/field"),
    (lambda f: _retyped(f, "truth/data_bits", np.array(["a"] * 5, dtype=h5py.string_dtype())),
     "truth/data_bits"),
    (_truth_as_dataset, "/truth is a dataset"),
])
def test_malformed_optional_truth_of_a_correlations_file(edit, words, corr_file_2s, tmp_path,
                                                         capsys):
    """A /truth part of the wrong shape or type (a 1-D trajectory, a short one, a field of
    3 values, string data bits, /truth a dataset) had failed `fsr plot` and `fsr replay`
    with an IndexError or AttributeError (exit 1; replay after its detection and estimate):
    exit 3 naming it, on reading."""
    p = _edit_copy(corr_file_2s, tmp_path / "t.h5", edit)
    capsys.readouterr()
    for argv in (["plot", str(p), "-o", str(tmp_path / "g.png"), "--kind", "geometry"],
                 ["replay", str(p), "--out", str(tmp_path / "R"), "--quiet"]):
        assert cli.main(argv) == 3, argv
        assert words in capsys.readouterr().err
    assert not (tmp_path / "R").exists() and not (tmp_path / "g.png").exists()


def test_a_config_toml_that_is_a_group_is_named(det_file, tmp_path, capsys):
    """/provenance/config_toml as a group had failed `fsr estimate` with a TypeError."""
    def edit(f):
        del f["provenance/config_toml"]
        f["provenance"].create_group("config_toml")
    p = _edit_copy(det_file, tmp_path / "c.h5", edit)
    capsys.readouterr()
    assert cli.main(["estimate", str(p), "-o", str(tmp_path / "e.h5")]) == 3
    assert "config_toml is a group" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (["config", str(T3), "--set", "scenario.duration_s=2.0\ntarget = 5"], "on one line"),
    (["config", "--keys", "--set", "bogus.key=1"], "takes no --set"),
    (["plot", "CORR", "-o", "OUT", "--kind", "geometry", "--pair", "NO,SUCH"],
     "the geometry figure draws every pair"),
])
def test_options_that_were_silently_ignored(argv, words, corr_file, tmp_path, capsys):
    """A --set value with a newline had lost the rest of it; --set beside --keys and --pair
    beside --kind geometry had been ignored (exit 0 each). Refused, exit 2."""
    argv = [str(corr_file) if a == "CORR" else str(tmp_path / "g.png") if a == "OUT" else a
            for a in argv]
    capsys.readouterr()
    assert cli.main(argv) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "g.png").exists()
