"""`fsr simulate` and `fsr plot` end to end (issue 4): the file, its truth, the JSON, and
bad input refused with exit 2 and nothing written."""

import json

import h5py
import numpy as np

from pipeline import cli, h5io

from conftest import SCENARIOS

T3 = SCENARIOS / "paper_table3.toml"


def run(capsys, *argv):
    rc = cli.main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return rc, out, err


def test_simulate_paper_scenario_both_fidelities(tmp_path, capsys):
    c = tmp_path / "c.h5"
    rc, out, err = run(capsys, "simulate", T3, "-o", c, "--json", "--truth-field", "--quiet",
                       "--set", "scenario.duration_s=4.0")
    assert rc == 0, err
    s = json.loads(out)
    assert s == dict(output=str(c), channels=6, crossed=6, fidelity="correlator",
                     intervals=4000)
    d = h5io.read_correlations(c)
    assert d["prompt"].shape == (2, 3, 4000) and d["prompt"].dtype == np.complex64
    assert d["attrs"]["signal"] == "bds-b3i" and d["attrs"]["t_int_s"] == 1e-3
    # the truth's crossings are the geometry's (issue 2's crossing times)
    rc, out, _ = run(capsys, "crossings", T3, "-o", tmp_path / "det.h5", "--json")
    det = h5io.read_detections(tmp_path / "det.h5")
    np.testing.assert_allclose(d["truth"]["crossing_time_s"], det["crossing_time_s"],
                               atol=1e-9)
    # the prompt is bits x (1 + S) + noise: the truth field explains it to the noise level
    bits = np.repeat(d["truth"]["data_bits"].astype(float), 20, axis=1)[:, :4000]
    resid = d["prompt"] * bits[:, None, :] - (1 + d["truth"]["field"])
    var = np.mean(np.abs(resid) ** 2, axis=2)
    assert np.all(np.abs(var * 10 ** 4.5 * 1e-3 - 1) < 4 * np.sqrt(1 / 4000))
    with h5py.File(c) as f:
        assert "provenance/config_toml" in f and f["correlations/prompt"].attrs["units"] == "1"
        assert f.attrs["schema"] == "fsrsim/correlations"
    cs = tmp_path / "s.h5"
    rc, out, err = run(capsys, "simulate", T3, "-o", cs, "--json", "--quiet", "--fidelity",
                       "sample", "--set", "scenario.duration_s=0.5", "--set",
                       "signal.sample_rate_hz=20.46e6")
    assert rc == 0, err
    d = h5io.read_correlations(cs)
    assert d["early"].shape == (2, 3, 500) and d["attrs"]["fidelity"] == "sample"
    # early at half a chip of a sampled B3I code at 2 samples per chip: 0.5 in the mean
    assert abs(np.mean(np.abs(d["early"])) - 0.5) < 0.02
    for kind in ("signature", "geometry"):
        png = tmp_path / f"{kind}.png"
        rc, out, err = run(capsys, "plot", c, "--kind", kind, "-o", png, "--json")
        assert rc == 0, err
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rc, _, err = run(capsys, "plot", c, "--pair", "T9,R1", "-o", tmp_path / "x.png")
    assert rc == 2 and "no such pair" in err and not (tmp_path / "x.png").exists()


def test_target_far_from_every_baseline_is_no_crossing(tmp_path, capsys):
    c = tmp_path / "c.h5"
    rc, out, err = run(capsys, "simulate", T3, "-o", c, "--json", "--quiet", "--set",
                       "scenario.duration_s=2.0", "--set", "target.pos_m=[-50e3, 30e3, 7000]")
    assert rc == 0, err
    assert json.loads(out)["crossed"] == 0
    d = h5io.read_correlations(c)
    assert np.all(np.isnan(d["truth"]["crossing_time_s"]))


def test_bad_scene_inputs_exit_2_nothing_written(tmp_path, capsys):
    out = tmp_path / "c.h5"
    cases = [
        (["--set", "receiver.0.pos_m=[100e3, 200e3, 20200e3]"], "on top of"),
        (["--set", "target.part.0.length_m=0.0"], "positive"),
        (["--set", "scenario.duration_s=-1.0"], "positive"),
        (["--set", "target.part.0.vertices_m=[[0,0],[10,0],[2,2],[0,10]]", "--set",
          "target.part.0.length_m=1.0"], "either"),
        (["--set", "signal.t_int_s=3e-3"], "data bit"),
        (["--set", "signal.t_int_s=1.5e-3"], "whole number of code periods"),
        (["--fidelity", "sample", "--set", "signal.sample_rate_hz=4e6"], "below the chip rate"),
        (["--set", "signal.sample_rate_hz=1e12"], "above 1e+09"),
        (["--set", "signal.sample_rate_hz=1.5"], "at least one sample per 1 ms code period"),
        (["--set", "scenario.origin_lla=[100.0, 0.0, 0.0]"], "key 'origin_lla': latitude 100.0"),
        (["--set", "target.vel_mps=[0.0, 0.0, 0.0]"], "velocity is zero"),
        (["--set", "transmitter.0.prn=99"], "PRN"),
        (["--set", "transmitter.0.vel_mps=[3e8, 0.0, 0.0]"], "faster than any satellite"),
        (["--set", "target.planform=\"a330\""], "a330"),  # (a320: replaces the parts, session 15)
        (["--seed", "-3"], "--seed"),
        (["--set", "signal.cn0_dbhz=4000.0"], "dB-Hz"),
        (["--set", "transmitter.0.cn0_dbhz=-80.0"], "dB-Hz"),
        (["--set", "target.vel_mps=[1.0, 0.0, 0.0]", "--set",
          "target.acc_mps2=[-2.0, 0.0, 0.0]"], "passes through zero at t = 0.5 s"),
    ]
    for extra, words in cases:
        rc, _, err = run(capsys, "simulate", T3, "-o", out, "--quiet", *extra)
        assert rc == 2 and words in err, (extra, rc, err)
    assert list(tmp_path.iterdir()) == []
    bad = tmp_path / "bad.toml"
    bad.write_text(T3.read_text().replace("length_m = 40.0\nwidth_m = 5.0",
                                          "vertices_m = [[0, 0], [10, 0], [2, 2], [0, 10]]"))
    rc, _, err = run(capsys, "simulate", bad, "-o", out, "--quiet")
    assert rc == 2 and "not convex" in err and not out.exists()
    out.write_bytes(b"keep")
    rc, _, err = run(capsys, "simulate", T3, "-o", out, "--quiet")
    assert rc == 2 and "exists" in err and out.read_bytes() == b"keep"


def test_named_planform_and_polygon_parts(tmp_path, capsys):
    """No [[target.part]]: the named planform (A320-like default); a polygon part works."""
    text = T3.read_text()
    base = text[: text.index("[[target.part]]")]
    a = tmp_path / "a.toml"
    a.write_text(base)
    p = tmp_path / "p.toml"
    # the 40 x 5 m plate as two triangles (clockwise, shifted by offset_m), an independent
    # cut of the scenario's rectangle
    p.write_text(base + "[[target.part]]\nvertices_m = [[-23, -2.5], [17, 2.5], [17, -2.5]]\n"
                 "offset_m = [3.0, 0.0]\n[[target.part]]\nvertices_m = [[-20, -2.5], "
                 "[-20, 2.5], [20, 2.5]]\n")
    outs = []
    for sc in (a, p, T3):
        o = tmp_path / (sc.stem + ".h5")
        rc, _, err = run(capsys, "simulate", sc, "-o", o, "--quiet", "--truth-field", "--set",
                         "scenario.duration_s=3.5")
        assert rc == 0, err
        outs.append(h5io.read_correlations(o)["truth"])
    assert outs[0]["planform_signs"].size == 3  # fuselage, wing, minus their overlap
    # the polygon part is the same 40 x 5 plate as the scenario's rectangle
    np.testing.assert_allclose(outs[1]["field"], outs[2]["field"], atol=1e-6)


def test_stations_as_measured(tmp_path, capsys):
    """[errors] receiver_pos_m and transmitter_pos_m: the signal is the true stations', the
    file's /geometry holds them as measured (each coordinate the true one plus its sigma
    times a standard normal of the documented stream: SeedSequence(seed, spawn_key=(0x57A,
    0)), receivers then transmitters) with the sigmas stated, /truth the true ones; the
    detections file carries both on. --exact-stations: the true positions, zero sigmas, the
    same prompts to the bit. (Before, /geometry held the true positions with no sigma, so
    fsr run estimated with exact stations whatever [errors] said.)"""
    from pipeline.config import load

    sc = load(T3)  # [errors] receiver_pos_m = 5, transmitter_pos_m = 1000; seed 7
    assert (sc.error_model().receiver_pos_m, sc.error_model().transmitter_pos_m) == (5.0, 1e3)
    args = ("--quiet", "--set", "scenario.duration_s=2.0")
    rc, _, err = run(capsys, "simulate", T3, "-o", tmp_path / "m.h5", *args)
    assert rc == 0, err
    rc, _, err = run(capsys, "simulate", T3, "-o", tmp_path / "x.h5", "--exact-stations", *args)
    assert rc == 0, err
    m, x = h5io.read_correlations(tmp_path / "m.h5"), h5io.read_correlations(tmp_path / "x.h5")
    rng = np.random.default_rng(np.random.SeedSequence(sc.seed, spawn_key=(0x57A, 0)))
    z_rx, z_tx = rng.standard_normal((3, 3)), rng.standard_normal((2, 3))
    np.testing.assert_allclose(m["rx_pos_m"], np.array(sc.rx_pos_m) + 5.0 * z_rx, rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(m["tx_pos_m"], np.array(sc.tx_pos_m) + 1e3 * z_tx, rtol=0,
                               atol=1e-6)
    assert np.all(np.abs(m["rx_pos_m"] - sc.rx_pos_m) > 0)
    np.testing.assert_array_equal(m["truth"]["rx_pos_m"], sc.rx_pos_m)
    np.testing.assert_array_equal(m["truth"]["tx_pos_m"], sc.tx_pos_m)
    np.testing.assert_array_equal(m["rx_pos_sigma_m"], [5.0] * 3)
    np.testing.assert_array_equal(m["tx_pos_sigma_m"], [1e3] * 2)
    np.testing.assert_array_equal(x["rx_pos_m"], sc.rx_pos_m)
    np.testing.assert_array_equal(x["tx_pos_m"], sc.tx_pos_m)
    assert not np.any(x["rx_pos_sigma_m"]) and not np.any(x["tx_pos_sigma_m"])
    np.testing.assert_array_equal(m["prompt"], x["prompt"])
    np.testing.assert_array_equal(m["truth"]["crossing_time_s"], x["truth"]["crossing_time_s"])
    # zero sigmas (the default [errors]): the positions exactly the scenario's
    rc, _, err = run(capsys, "simulate", T3, "-o", tmp_path / "z.h5", *args, "--set",
                     "errors.receiver_pos_m=0", "--set", "errors.transmitter_pos_m=0")
    z = h5io.read_correlations(tmp_path / "z.h5")
    np.testing.assert_array_equal(z["rx_pos_m"], sc.rx_pos_m)
    np.testing.assert_array_equal(z["tx_pos_m"], sc.tx_pos_m)
    # fsr detect carries the measured stations, their sigmas and the true ones on
    rc, _, err = run(capsys, "detect", tmp_path / "m.h5", "-o", tmp_path / "d.h5", "--quiet")
    assert rc == 0, err
    d = h5io.read_detections(tmp_path / "d.h5")
    np.testing.assert_array_equal(d["rx_pos_m"], m["rx_pos_m"])
    np.testing.assert_array_equal(d["rx_pos_sigma_m"], [5.0] * 3)
    np.testing.assert_array_equal(d["tx_pos_sigma_m"], [1e3] * 2)
    np.testing.assert_array_equal(d["truth"]["rx_pos_m"], sc.rx_pos_m)
    np.testing.assert_array_equal(d["truth"]["tx_pos_m"], sc.tx_pos_m)


def test_correlations_station_sigmas_checked(tmp_path, capsys):
    """A correlations file's optional /geometry station sigmas: a negative or NaN one is
    refused naming the dataset (exit 2), one of the wrong shape too (exit 3), before any
    output; a /truth station array of the wrong shape likewise (exit 3)."""
    c = tmp_path / "c.h5"
    rc, _, err = run(capsys, "simulate", T3, "-o", c, "--quiet", "--set",
                     "scenario.duration_s=1.0")
    assert rc == 0, err
    for path, value, code, words in (
            ("geometry/rx_pos_sigma_m", [5.0, -1.0, 5.0], 2, "rx_pos_sigma_m is -1.0"),
            ("geometry/tx_pos_sigma_m", [np.nan, 1.0], 2, "tx_pos_sigma_m is nan"),
            ("geometry/rx_pos_sigma_m", [5.0, 5.0], 3, "rx_pos_sigma_m has shape (2,)"),
            ("truth/rx_pos_m", np.zeros((2, 3)), 3, "truth/rx_pos_m has shape (2, 3)")):
        bad = tmp_path / "bad.h5"
        bad.write_bytes(c.read_bytes())
        with h5py.File(bad, "a") as f:
            del f[path]
            f.create_dataset(path, data=np.asarray(value, float)).attrs["units"] = "m"
        out = tmp_path / "d.h5"
        rc, _, err = run(capsys, "detect", bad, "-o", out, "--quiet")
        assert rc == code and words in err and not out.exists(), (path, err)


def test_transmit_period_signs_are_the_satellites_whoever_asks():
    """fsr record's bits and NH chips (`transmit_period_signs`) are the satellite's: the
    same sign for the same code period whichever range of periods a receiver asks for
    (each asks from its own delay; a stream drawn from the smallest bit asked for gave two
    receivers whose delays straddle a bit edge different bits on 60 of 199 periods, a
    review found); the NH20 chip is period mod 20, the bit edges on multiples of 20."""
    from fsrsim import signals, simulate
    from pipeline.config import load

    sc = load(SCENARIOS / "paper_run.toml")  # (B3I, MEO satellites: NH20, 20 ms bits)
    spec = sc.sim_spec("sample")
    a = simulate.transmit_period_signs(spec, sc.tx_id[0], 0, np.arange(-79, 120))
    b = simulate.transmit_period_signs(spec, sc.tx_id[0], 0, np.arange(-81, 118))
    np.testing.assert_array_equal(a[:-2], b[2:])
    nh = 1.0 - 2.0 * np.asarray(signals.NH20, float)
    j = np.arange(-79, 120)
    bits = a * nh[np.mod(j, 20)]
    for k in np.unique(np.floor_divide(j, 20)):  # one bit over each 20 periods
        assert np.unique(bits[np.floor_divide(j, 20) == k]).size == 1
