"""Monte Carlo against the Cramer-Rao bound (band from the trial count) and the paper."""

import tomllib

import numpy as np
import pytest

from pipeline import montecarlo as mcstage
from pipeline.config import load

from conftest import SCENARIOS, mc_band

MIXED = [("errors.crossing_time_s", "[[1e-4,1e-4,1e-4],[3e-4,3e-4,3e-4],[3e-3,3e-3,3e-3]]"),
         ("errors.receiver_pos_m", "0.05"), ("errors.transmitter_pos_m", "1.0")]


def _run(name, trials, methods, overrides=(), sweep=None, seed=11):
    sc = load(SCENARIOS / f"{name}.toml", list(overrides))
    return mcstage.run(sc, tomllib.loads(sc.text), trials, seed, sweep, methods, "ca", 1,
                       progress=False)


def test_paper_estimator_is_efficient_on_table3():
    """MSE of every parameter within the chi-square band of the plane CRLB (4000 trials)."""
    n = 4000
    out = _run("paper_table3", n, "paper")
    mse = out["methods"]["paper"]["rmse"][0] ** 2
    bound = out["crlb"]["plane"][0] ** 2
    lo, hi = mc_band(n)
    ratio = mse / bound
    assert np.all((ratio > lo) & (ratio < hi)), ratio


def test_gls_reaches_the_bound_where_paper_does_not():
    """Nine crossings with unequal timing (0.1, 0.3, 3 ms): gls and mlplane at the bound in
    z0, the paper's unweighted rows far from it."""
    n = 1500
    out = _run("paper_3t3r", n, "paper,gls,mlplane", MIXED)
    bound_z = out["crlb"]["plane"][0, 2] ** 2
    lo, hi = mc_band(n)
    for m in ("gls", "mlplane"):
        r = out["methods"][m]["rmse"][0, 2] ** 2 / bound_z
        assert lo < r < hi, (m, r)
    assert out["methods"]["paper"]["rmse"][0, 2] ** 2 / bound_z > 5.0


def test_paper_statements_section4():
    """The paper's section 4 statements that our reading reproduces (2000 trials a point):
    position error below 280 m for receiver errors up to 5 m, below 100 m for satellite
    errors up to 1000 m, growing linearly with the crossing-time error; decreasing with the
    receiver spacing and flattening beyond 500 m; velocity error above 200 m/s at 1.3 ms."""
    z = [("errors.transmitter_pos_m", "0"), ("errors.crossing_time_s", "0")]
    out = _run("paper_table3", 2000, "paper", z, ("errors.receiver_pos_m", [1.0, 3.0, 5.0]))
    pos = np.sqrt(np.sum(out["methods"]["paper"]["rmse"][:, 0:3] ** 2, axis=1))
    assert np.all(pos < 280) and np.all(np.diff(pos) > 0)
    z = [("errors.receiver_pos_m", "0"), ("errors.crossing_time_s", "0")]
    out = _run("paper_table3", 2000, "paper", z, ("errors.transmitter_pos_m", [500.0, 1000.0]))
    assert np.all(np.sqrt(np.sum(out["methods"]["paper"]["rmse"][:, 0:3] ** 2, axis=1)) < 100)
    z = [("errors.receiver_pos_m", "0"), ("errors.transmitter_pos_m", "0")]
    out = _run("paper_table3", 2000, "paper", z, ("errors.crossing_time_s", [6.5e-4, 1.3e-3]))
    r = out["methods"]["paper"]["rmse"]
    np.testing.assert_allclose(r[1, 0:3] / r[0, 0:3], 2.0, rtol=0.02)  # linear
    assert np.sqrt(np.sum(r[1, 3:6] ** 2)) > 200
    out = _run("paper_table3", 2000, "paper", (),
               ("geometry.rx_spacing_m", [100.0, 300.0, 500.0, 700.0, 1000.0]))
    p = np.sqrt(np.sum(out["methods"]["paper"]["rmse"][:, 0:3] ** 2, axis=1))
    assert np.all(np.diff(p) < 0)
    assert (p[0] - p[2]) > 3 * (p[2] - p[4])  # most of the fall happens before 500 m


def test_constant_velocity_model_on_an_accelerating_truth_reports_no_bound():
    """Table 3's target accelerates at 50 m/s^2: the cv model is misspecified there, and the
    bound of fsrsim.crlb's cv model would be that of an unaccelerated trajectory. None is
    reported (no efficiency either), and the summary says why; with the acceleration set to
    zero the cv bound is there."""
    sc = load(SCENARIOS / "paper_table3.toml")
    out = mcstage.run(sc, tomllib.loads(sc.text), 50, 3, None, "paper", "cv", 1,
                      progress=False)
    assert np.all(np.isnan(out["crlb"]["plane"][0]))
    assert np.all(np.isnan(out["methods"]["paper"]["efficiency"][0]))
    assert any("model cv on a truth accelerating" in n for n in out["summary"]["notes"])
    sc0 = load(SCENARIOS / "paper_table3.toml", [("target.acceleration_mps2", "0.0")])
    out0 = mcstage.run(sc0, tomllib.loads(sc0.text), 50, 3, None, "paper", "cv", 1,
                       progress=False)
    assert np.all(np.isfinite(out0["crlb"]["plane"][0][:6])) and not out0["summary"]["notes"]


def test_detection_stats_count_the_detections_without_a_sigma():
    # closed form on hand-made trials: 5 trials, 4 detected, one of those without a sigma
    # (a failed fit). The mean sigma is over the 3 that have one (the old signal-level sum
    # treated the NaN as 0 over all 4: 0.75 x too low here) and the count is reported.
    from fsrsim.montecarlo import detection_stats
    e = np.array([[1e-3, -2e-3, np.nan, 3e-3, 0.0]])
    s = np.array([[1e-3, 2e-3, np.nan, np.nan, 3e-3]])
    st = detection_stats(e, s, axis=1)
    assert st["pd"][0] == 0.8 and st["n_detected"][0] == 4
    np.testing.assert_allclose(st["bias_s"][0], 2e-3 / 4, rtol=1e-12)
    np.testing.assert_allclose(st["rmse_s"][0], np.sqrt(14e-6 / 4), rtol=1e-12)
    np.testing.assert_allclose(st["mean_sigma_s"][0], 2e-3, rtol=1e-12)
    assert st["sigma_missing"][0] == 1
    none = detection_stats(np.full(3, np.nan), np.full(3, np.nan))
    assert none["pd"] == 0.0 and np.isnan(none["rmse_s"]) and np.isnan(none["mean_sigma_s"])
    assert none["sigma_missing"] == 0
    with pytest.raises(ValueError, match="shape"):
        detection_stats(np.zeros(3), np.zeros(4))


def test_plane_bound_refused_for_a_truth_off_the_stations_plane():
    """network_4x4's truth is 30 m off the plane of its stations: the plane bound would be
    of the projected trajectory, whose crossings are 1 ms (one sigma) from the truth's, and
    the plane methods were scored against it (mlplane z0 "efficiency" 1.05 with x, y 23 x
    the bound). Now no plane bound, no plane efficiency, a note; the 3-D bound stays, and
    Table 3's coplanar truth keeps its plane bound."""
    out = _run("network_4x4", 50, "paper,ml3d")
    assert np.all(np.isnan(out["crlb"]["plane"][0]))
    assert np.all(np.isfinite(out["crlb"]["3d"][0][:3]))
    assert np.all(np.isnan(out["methods"]["paper"]["efficiency"][0]))
    assert any("off the stations' plane" in n for n in out["summary"]["notes"])
    t3 = _run("paper_table3", 50, "paper")
    assert np.all(np.isfinite(t3["crlb"]["plane"][0]))
    assert not any("off the stations' plane" in n for n in t3["summary"]["notes"])


def test_no_efficiency_where_every_error_is_zero():
    """With every sigma zero the bound is the solver's 1 ns floor and the RMSE rounding: the
    efficiency had been stored there (5 to 1040); now NaN with a note, the other point's
    kept."""
    ov = [("errors.receiver_pos_m", "0.0"), ("errors.transmitter_pos_m", "0.0")]
    out = _run("paper_table3", 50, "paper", ov, ("errors.crossing_time_s", [0.0, 3e-4]))
    eff = out["methods"]["paper"]["efficiency"]
    assert np.all(np.isnan(eff[0])) and np.all(np.isfinite(eff[1]))
    assert any("every error sigma is 0" in n for n in out["summary"]["notes"])


def test_seed_sweep_draws_independent_replicates():
    """--sweep scenario.seed=1,2: each point draws from its own root seed (every point had
    drawn the same trials from the base seed: bit-identical points); point i equals a run
    with that seed."""
    sc = load(SCENARIOS / "paper_table3.toml")
    raw = tomllib.loads(sc.text)
    sw = mcstage.run(sc, raw, 60, 7, ("scenario.seed", [1, 2]), "paper", "ca", 1,
                     progress=False)
    th = sw["methods"]["paper"]["theta"]
    assert not np.array_equal(th[0], th[1])
    for i, s in enumerate((1, 2)):
        one = mcstage.run(sc, raw, 60, s, None, "paper", "ca", 1, progress=False)
        np.testing.assert_array_equal(th[i], one["methods"]["paper"]["theta"][0])
    assert sw["summary"]["point_seeds"] == [1, 2]


def test_ml3d_not_applicable_on_paper_3t3r():
    """docs/estimators.md's paper_3t3r case (receivers 0.05 m, satellites 1 m): its
    stations, 4 cm and 1.8 m off one plane, are coplanar within these errors, so ml3d is
    not applicable (it had run, its efficiency printed as 1.3e10 against a 3-D bound of
    5.6e8 m), and asked for by name it is refused, saying why; gls is unaffected."""
    sc = load(SCENARIOS / "paper_3t3r.toml", MIXED)
    out = mcstage.run(sc, tomllib.loads(sc.text), 40, 1, None, "all", "ca", 1,
                      progress=False)
    assert "ml3d" in out["summary"]["refused"] and "ml3d" not in out["methods"]
    assert "one plane" in out["summary"]["refused"]["ml3d"]
    assert np.all(np.isfinite(out["methods"]["gls"]["efficiency"][0]))
    with pytest.raises(Exception, match="one plane"):
        _run("paper_3t3r", 40, "ml3d", MIXED)


def test_a_chunk_refusing_its_stations_does_not_fail_the_run():
    """A chunk whose own measured stations a method refuses (a borderline network: ml3d's
    coplanarity test on that chunk's stations, though the check's draws passed) returns
    its trials unsolved (NaN) instead of raising: the whole run had failed (exit 2;
    paper_3t3r with R2 moved 25 m off its plane, 8-trial chunks, refused 112 of 200 trials
    when measured, 6 min, so the unit case here: paper_3t3r's own stations, coplanar
    within its errors, refused in every chunk)."""
    from fsrsim import montecarlo as mcmod

    sc = load(SCENARIOS / "paper_3t3r.toml")
    net, err = sc.network(), sc.error_model()
    tr = mcmod.truth(net, sc.target(), sc.duration_s)
    out = mcmod.run_chunk(net, tr, err, ["ml3d", "gls"], "ca", 1, 0, 8)
    assert np.all(np.isnan(out["ml3d"][0])) and not np.any(out["ml3d"][1])
    assert np.all(np.isfinite(out["gls"][0]))


def test_a_geometry_degenerate_in_truth_is_refused(tmp_path, capsys):
    """Two satellites at one position: the true geometry determines only 3 of the 6
    unknowns, while the stations' drawn errors (1 km on the satellites) make every
    perturbed trial solvable. The Monte Carlo had run (z RMSE 1.1e4 m, exit 0); it now
    refuses each method on the true stations and times, as fsr estimate does."""
    from pipeline import cli

    text = (SCENARIOS / "paper_table3.toml").read_text()
    bad = tmp_path / "same_sat.toml"
    bad.write_text(text.replace("pos_m = [200e3, 300e3, 20200e3]",
                                "pos_m = [100e3, 200e3, 20200e3]"))
    out = tmp_path / "mc.h5"
    rc = cli.main(["montecarlo", str(bad), "--trials", "20", "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "on the true stations" in err and "rank 3 of 6" in err
    assert not out.exists()


@pytest.mark.parametrize("k, eff_given", [(1, True), (3, False)])
def test_refused_trials_leave_the_rmse_of_the_others(monkeypatch, k, eff_given):
    """A crossing-level trial a method refuses (a chunk's borderline measured stations) is
    NaN. A few of them had left the method no RMSE, bias or efficiency at all (ml3d: 4 of
    500 refused, a review): the figures are now over the solved trials, as at the signal
    level, with the count in a note, and the efficiency only where at least 90 % solved.
    Here gls's first k trials of every chunk are refused on purpose; truth: the RMSE and
    bias recomputed from the stored estimates over the finite rows."""
    real = mcstage.mc.run_chunk

    def refuse_some(*args):
        out = real(*args)
        th, cv = out["gls"]
        th = np.array(th, float)
        th[:k] = np.nan
        out["gls"] = (th, cv)
        return out

    monkeypatch.setattr(mcstage.mc, "run_chunk", refuse_some)
    sc = load(SCENARIOS / "paper_table3.toml", [("montecarlo.chunk_trials", "16")])
    out = mcstage.run(sc, tomllib.loads(sc.text), 80, 11, None, "gls,paper", "ca", 1,
                      progress=False)
    g = out["methods"]["gls"]
    th = g["theta"][0]
    ok = np.isfinite(th[:, 0])
    n_bad = int(np.sum(~ok))
    assert n_bad == 5 * k  # (5 chunks of 16: 94 % and 81 % solved)
    err = th[ok] - out["truth_theta"][0]
    np.testing.assert_allclose(g["rmse"][0], np.sqrt(np.mean(err ** 2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(g["bias"][0], np.mean(err, axis=0), rtol=1e-12, atol=1e-12)
    assert g["success_fraction"][0] == pytest.approx(1 - n_bad / 80)
    assert np.all(np.isfinite(g["efficiency"][0])) == eff_given
    assert eff_given or np.all(np.isnan(g["efficiency"][0]))
    note = next(n for n in out["summary"]["notes"] if n.startswith("point 0: gls refused"))
    assert f"{n_bad} of 80 trials" in note and "over the others" in note
    assert ("no efficiency" in note) == (not eff_given)
    # the other method, untouched, as before: every trial solved, its efficiency given
    assert np.all(np.isfinite(out["methods"]["paper"]["rmse"][0]))
    assert out["methods"]["paper"]["success_fraction"][0] == 1.0
