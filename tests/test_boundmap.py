"""`fsr boundmap`: the motion bound over the trajectory's offsets (pipeline/boundmap.py)."""

import json

import h5py
import numpy as np
import pytest

from pipeline import boundmap, cli, config
from pipeline import crlb as crlbstage

from conftest import SCENARIOS

RUN = SCENARIOS / "paper_run.toml"
T3 = SCENARIOS / "paper_table3.toml"


def test_scenario_sigma_at_zero_offset_is_the_monte_carlo_bound(tmp_path, capsys):
    """With the scenario's crossing-time sigma, the map at offset 0 is the bound that `fsr
    montecarlo` reports for the same scenario (Table 3: z 208 m), and with time errors
    alone the bound is linear in the sigma (a closed form of the Fisher information:
    F = H^T H / sigma^2)."""
    sc = config.load(T3)
    out = boundmap.run(sc, [0.0], [0.0], "scenario", progress=False)
    mc_out = tmp_path / "mc.h5"
    assert cli.main(["montecarlo", str(T3), "--trials", "100", "--method", "paper", "-o",
                     str(mc_out), "--json"]) == 0
    capsys.readouterr()
    with h5py.File(mc_out) as f:
        want = f["crlb/plane_std"][0]
    z = out["std"]["plane"][0, 0, 2]
    assert z == pytest.approx(208.0, abs=1.0), z
    np.testing.assert_allclose(out["std"]["plane"][0, 0], want, rtol=1e-9)
    ov = [("errors.receiver_pos_m", "0.0"), ("errors.transmitter_pos_m", "0.0")]
    a = boundmap.run(config.load(T3, ov + [("errors.crossing_time_s", "1e-4")]), [0.0],
                     [0.0], progress=False)["std"]["plane"][0, 0]
    b = boundmap.run(config.load(T3, ov + [("errors.crossing_time_s", "3e-4")]), [0.0],
                     [0.0], progress=False)["std"]["plane"][0, 0]
    np.testing.assert_allclose(b, 3 * a, rtol=1e-6)


def test_signal_sigma_is_each_pairs_crossing_time_bound():
    """With the signal-level sigma, each pair's sigma at offset 0 is the bound `fsr crlb`
    states for that pair (B3I, A320, 45 dB-Hz: 0.41 ms on the paper's scenario), and a
    trajectory passing 100 m beside the baselines, outside their Fresnel zones (about
    40 m), is timed far worse on every pair (the signature's across-track integral
    cancels); there it is off the baselines' plane, and no plane bound is given. Every
    crossed pair counts here (min_pd 0); by default (the next test) those 100 m off are
    not detected well enough to count."""
    sc = config.load(RUN)
    out = boundmap.run(sc, [-100.0, 0.0, 100.0], [0.0], "signal", progress=False,
                       min_pd=0.0)
    sig = out["sigma_s"][0]
    assert np.all(np.isfinite(sig[1])) and out["n_crossed"][0, 1] == 6
    for n in range(2):
        for k in range(3):
            r = crlbstage.run(sc, [45.0], 1, 0, pair=f"{sc.tx_id[n]},{sc.rx_id[k]}",
                              progress=False)
            assert sig[1, n, k] == pytest.approx(r["points"][0]["crlb_s"], rel=1e-9)
    assert np.all((sig[1] > 3.5e-4) & (sig[1] < 4.7e-4)), sig[1]
    assert np.all(sig[0] > 2 * sig[1]) and np.all(sig[2] > 2 * sig[1]), sig
    # beside the baselines the target is off their plane: no plane bound there (the plane's
    # methods' model does not hold; the bound had been the projected trajectory's), the
    # distance recorded
    assert np.all(np.isnan(out["std"]["plane"][0, [0, 2]]))
    assert np.all(np.isfinite(out["std"]["plane"][0, 1]))
    np.testing.assert_allclose(out["off_plane_m"][0], [100.0, 0.0, 100.0], atol=0.5)


def test_signal_map_counts_the_pairs_the_detector_detects():
    """With the signal's sigma, only the pairs the detector's test detects with pd >= 0.9
    count (`fsrsim.detection.detection_probability`, validated against the test's Monte
    Carlo in tests/test_detection.py). On the paper's scenario (B3I, A320, 45 dB-Hz) every
    pair is detected through the baselines (pd 1 within 1e-6), 1 time in 10 at 50 m beside
    them (0.09 to 0.10) and almost never 100 m beside them, where the signature's
    across-track integral cancels: there nothing is bounded, and the summary says why."""
    sc = config.load(RUN)
    out = boundmap.run(sc, [0.0, 50.0, 100.0], [0.0], "signal", progress=False)
    pd = out["pd"][0]
    np.testing.assert_allclose(pd[0], 1.0, atol=1e-6)
    assert np.all((pd[1] > 0.03) & (pd[1] < 0.3)), pd[1]
    assert np.all(pd[2] < 0.2), pd[2]
    assert out["n_crossed"][0].tolist() == [6, 6, 6]
    assert out["n_used"][0].tolist() == [6, 0, 0]
    assert np.all(np.isfinite(out["std"]["plane"][0, 0]))
    assert np.all(np.isnan(out["std"]["plane"][0, 1:]))
    s = out["summary"]
    assert s["min_pd"] == 0.9 and s["pairs_crossed"] == 18 and s["pairs_used"] == 6
    # the scenario's model counts every crossed pair, whatever its pd, unless told
    assert boundmap.run(sc, [50.0], [0.0], progress=False)["n_used"][0, 0] == 6
    assert boundmap.run(sc, [50.0], [0.0], progress=False, min_pd=0.5)["n_used"][0, 0] == 0
    with pytest.raises(config.ConfigError, match="--min-pd"):
        boundmap.run(sc, [0.0], [0.0], progress=False, min_pd=1.5)
    # the scenario's sigma, every pair counted, needs no signal: a scenario the correlator
    # cannot simulate (1.5 ms intervals of a 1 ms code) is mapped, as fsr montecarlo takes it
    odd = config.load(T3, [("signal.t_int_s", "0.0015")])
    assert np.isfinite(boundmap.run(odd, [0.0], [0.0], progress=False)["std"]["plane"][0, 0, 2])


def test_offsets_beyond_the_forward_scatter_region_cross_nothing():
    """Far beside the baselines (beyond 10 degrees from the receiver, the scene's
    forward-scatter region) nothing is crossed and nothing is bounded (NaN)."""
    sc = config.load(T3)
    out = boundmap.run(sc, [0.0, 5000.0], [0.0], progress=False)
    assert out["n_crossed"][0, 0] == 6 and out["n_crossed"][0, 1] == 0
    assert np.all(np.isnan(out["std"]["plane"][0, 1]))
    assert np.all(np.isfinite(out["std"]["plane"][0, 0]))


def test_too_few_crossings_for_the_3d_bound_is_said_so():
    """Table 3's 6 crossings for the 3-D bound's 9 unknowns (model ca): the bound is inf, and
    the summary says there are fewer crossings than unknowns (it had said "beyond 100 x the
    target's distance: unobservable in practice", a review found). With --model cv's 6
    unknowns (the same track without its acceleration) there are enough, and the note is
    the far bound's of these nearly coplanar stations. The plane bound (6 unknowns) stays
    finite."""
    sc = config.load(T3)
    out = boundmap.run(sc, [0.0], [0.0], progress=False)
    why = out["summary"]["not_bounded"]["3d"]
    assert "fewer crossings are counted (6 over the grid) than the 3-D bound's 9 unknowns" in why
    assert "beyond" not in why and np.all(np.isinf(out["std"]["3d"][0, 0]))
    assert np.all(np.isfinite(out["std"]["plane"][0, 0]))
    level = config.load(T3, [("target.acc_mps2", "[0, 0, 0]")])  # (cv needs a CV truth)
    cv = boundmap.run(level, [0.0], [0.0], model="cv", progress=False)
    # (6 crossings for 6 unknowns: enough; the 3-D bound of Table 3's nearly coplanar
    # stations is then the far one, and said so)
    assert "beyond 100 x" in cv["summary"]["not_bounded"]["3d"]
    assert "fewer crossings" not in cv["summary"]["not_bounded"]["3d"]


def test_boundmap_command(tmp_path, capsys):
    o = tmp_path / "bm.h5"
    rc = cli.main(["boundmap", str(T3), "--across-m=-50:50:3", "--up-m", "0,500", "-o",
                   str(o), "--json"])
    s = json.loads(capsys.readouterr().out)
    # (beside the track the target leaves the baselines' plane: bounded at across 0 only)
    assert rc == 0 and s["plane_horizontal_pos_std_m"]["bounded"] == 2
    assert "off the plane" in s["not_bounded"]["plane"]
    assert (tmp_path / "bm.png").is_file()
    with h5py.File(o) as f:
        assert f.attrs["schema"] == "fsrsim/boundmap"
        assert f["boundmap/std_plane"].shape == (2, 3, 9)
        assert f["boundmap/sigma_s"].shape == (2, 3, 2, 3)
        assert f["boundmap/pd"].shape == (2, 3, 2, 3)
        assert f["boundmap/n_used"].shape == (2, 3)
    assert cli.main(["inspect", str(o)]) == 0
    capsys.readouterr()
    # refused before any work: an existing output, a bad axis (exit 2, named)
    before = o.read_bytes()
    assert cli.main(["boundmap", str(T3), "-o", str(o)]) == 2
    assert "exists" in capsys.readouterr().err and o.read_bytes() == before
    for bad, words in (("--across-m=1:2", "--across-m"), ("--up-m=a,b", "--up-m"),
                       ("--up-m=0:1:2.5", "--up-m"), ("--across-m=nan", "--across-m"),
                       ("--up-m=0,5,0", "given twice"),
                       ("--across-m=0:10:1e9", "more than 100000")):
        p = tmp_path / "bad.h5"
        assert cli.main(["boundmap", str(T3), bad, "-o", str(p)]) == 2
        assert words in capsys.readouterr().err and not p.exists()
