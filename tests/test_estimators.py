"""Estimators: noiseless recovery, the paper's appendix A, refusals, model selection."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from fsrsim import montecarlo as mc
from fsrsim.estimators import (METHODS, GeometryError, _paper_design, _plane_setup,
                               error_mahalanobis, estimate, plane_basis, single)
from fsrsim.geometry import PairGeometry, crossing_times_s, target_state

from conftest import NOISELESS_RTOL, SCENARIOS, rel_err, rotation


def _truth_and_crossings(tx, rx, p, v, a, duration, txv=None, sig=(3e-4, 5.0, 1000.0)):
    txv = np.zeros_like(tx) if txv is None else txv
    geom = PairGeometry(tx, txv, rx)
    tc = crossing_times_s(geom, p, v, a, 0.0, 0.0, duration)
    t1 = np.nanmin(tc) if np.any(np.isfinite(tc)) else 0.0
    P, V = target_state(p, v, a, t1)
    cr = single(tx, rx, tc, sig[0], sig[1], sig[2], txv)
    return cr, (P, V, a), tc


def _check(e, truth, rtol=NOISELESS_RTOL):
    P, V, A = truth
    assert rel_err(e.pos_m[0], P) < rtol
    assert rel_err(e.vel_mps[0], V) < rtol
    assert rel_err(e.acc_mps2[0], A) < rtol


def _table3_coplanar(sc):
    """Table 3 with R2 and R3 moved (by 35 mm) into the plane of R1, T1 and T2."""
    rx = sc.rx_pos_m.copy()
    o, ex, ey = (x[0] for x in plane_basis(rx[None], sc.tx_pos_m[None]))
    return o + np.outer((rx - o) @ ex, ex) + np.outer((rx - o) @ ey, ey)


@pytest.mark.parametrize("method", ["paper", "wls", "gls", "mlplane", "line3d"])
def test_noiseless_table3(table3, method):
    """Every estimator recovers Table 3's motion to 1e-6 relative. Table 3 as printed is not
    exactly coplanar (R2 and R3 are 35 mm off the satellites' plane, so the target misses
    their baselines by 35 mm): the plane and line models carry that as model error, which is
    1e-6 in position and velocity but up to 2.4e-6 in acceleration (1.2e-4 m/s^2) for the
    paper's equations, and centimetres for line3d's 3-D lines; the exact Doppler-zero model (mlplane) has none.
    With the receivers moved into the plane every estimator is exact to 1e-6."""
    sc = table3
    p, v, a = map(np.array, (sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2))
    cr, truth, _ = _truth_and_crossings(sc.tx_pos_m, sc.rx_pos_m, p, v, a, sc.duration_s)
    e = estimate(cr, method, "ca")
    if method == "line3d":
        # 3-D lines: the 35 mm misses are fitted as out-of-plane motion (a model error far
        # below Table 3's noise: CRLB 208 m in z0, 49 m/s^2 in acceleration)
        assert np.linalg.norm(e.pos_m[0] - truth[0]) < 0.05
        assert np.linalg.norm(e.acc_mps2[0] - truth[2]) < 0.1
    else:
        tol = NOISELESS_RTOL if method == "mlplane" else 5e-6
        assert rel_err(e.pos_m[0], truth[0]) < NOISELESS_RTOL
        assert rel_err(e.vel_mps[0], truth[1]) < NOISELESS_RTOL
        assert rel_err(e.acc_mps2[0], truth[2]) < tol
    cr, truth, _ = _truth_and_crossings(sc.tx_pos_m, _table3_coplanar(sc), p, v, a,
                                        sc.duration_s)
    _check(estimate(cr, method, "ca"), truth)


def test_ml3d_refused_on_table3(table3):
    sc = table3
    cr, _, _ = _truth_and_crossings(sc.tx_pos_m, sc.rx_pos_m, *map(np.array, (
        sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2)), sc.duration_s)
    with pytest.raises(GeometryError, match="6 crossings for 9 unknowns"):
        estimate(cr, "ml3d", "ca")


def test_noiseless_network_4x4_ml3d():
    from pipeline.config import load

    sc = load(SCENARIOS / "network_4x4.toml")
    cr, truth, _ = _truth_and_crossings(sc.tx_pos_m, sc.rx_pos_m, *map(np.array, (
        sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2)), sc.duration_s)
    _check(estimate(cr, "ml3d", "ca"), truth)
    # the plane methods carry the model error of a non-coplanar network (metres, not mm)
    assert np.linalg.norm(estimate(cr, "paper", "ca").pos_m[0] - truth[0]) > 1.0


coplanar = dict(
    n_tx=st.integers(2, 4), n_rx=st.integers(2, 4), h=st.floats(1000, 10000),
    speed=st.floats(150, 600), acc=st.floats(-20, 60), vy=st.floats(-15, 15),
    ay=st.floats(-3, 3), sat_sep=st.floats(2e5, 3e6), rx_sep=st.floats(200, 1200),
    ang=st.tuples(*(st.floats(0, 6.28),) * 3), seed=st.integers(0, 2**31))


def _coplanar_case(n_tx, n_rx, h, speed, acc, vy, ay, sat_sep, rx_sep, ang, seed):
    rng = np.random.default_rng(seed)
    M = rotation(*ang)[:, :2]
    rx2 = np.stack([np.arange(n_rx) * rx_sep + rng.uniform(-50, 50, n_rx),
                    rng.uniform(-15, 15, n_rx)], axis=1)
    rx2[0] = 0.0
    tx2 = np.stack([rng.uniform(-1, 1, n_tx) * sat_sep, np.full(n_tx, 2.02e7)], axis=1)
    tx2[1] = tx2[0] + sat_sep  # at least two distinct directions
    # the target starts before every pierce point at height h
    pierce = rx2[:, None, 0] + (tx2[None, :, 0] - rx2[:, None, 0]) * h / 2.02e7
    x0 = pierce.min() - 50.0 - speed * 0.2
    p2, v2, a2 = np.array([x0, h]), np.array([speed, vy]), np.array([acc, ay])
    off = rng.uniform(-1e3, 1e3, 3)
    to3 = lambda x: x @ M.T  # noqa: E731
    return (to3(tx2) + off, to3(rx2) + off, to3(p2) + off, to3(v2), to3(a2))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(**coplanar)
def test_noiseless_random_coplanar(**kw):
    """Random solvable coplanar networks (2-4 x 2-4, at least 6 crossings): every estimator
    that applies recovers the motion to 1e-6 relative."""
    assume(kw["n_tx"] * kw["n_rx"] >= 6)
    tx, rx, p, v, a = _coplanar_case(**kw)
    cr, truth, tc = _truth_and_crossings(tx, rx, p, v, a, 30.0)
    assume(np.all(np.isfinite(tc)))
    # genuine crossings: the target meets every baseline (a decelerating target may stop
    # short of one, and the minimum of its excess path is then not a crossing)
    from fsrsim.geometry import excess_path_m

    assume(np.all(excess_path_m(PairGeometry(tx, np.zeros_like(tx), rx), p, v, a, 0.0, tc)
                  < 1e-6))
    for m in METHODS:
        try:
            e = estimate(cr, m, "ca")
        except GeometryError as exc:
            # coplanar stations: the 3-D closest-approach model cannot see out-of-plane motion
            assert m == "ml3d" and any(w in str(exc) for w in ("unknowns", "rank", "one plane"))
            continue
        _check(e, truth)


def _random_3d_case(rng):
    """One random non-coplanar network and trajectory (None unless well posed)."""
    n_tx, n_rx = int(rng.integers(3, 5)), int(rng.integers(4, 6))
    h, speed, acc = rng.uniform(2000, 9000), rng.uniform(150, 400), rng.uniform(-5, 5)
    spread = rng.uniform(0.03, 0.15)
    az = np.radians(45) + rng.uniform(-spread, spread, n_tx)
    el = rng.uniform(np.radians(50), np.radians(85), n_tx)
    tx = 2.02e7 * np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], 1)
    d = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    rx = np.outer(np.arange(n_rx) * 400.0, d) + rng.uniform(-20, 20, (n_rx, 3)) * [1, 1, 0.2]
    p = np.array([0, 0, h]) - d * (h / np.tan(np.radians(50)) + 500)
    v = d * speed + np.array([0, 0, rng.uniform(-5, 5)])
    a = d * acc
    cr, truth, tc = _truth_and_crossings(tx, rx, p, v, a, 120.0, sig=(1e-3, 0.1, 2.0))
    if not np.all(np.isfinite(tc)):
        return None
    # crossings a forward-scatter receiver sees: misses within the Fresnel region (excess
    # path below 0.3 m, misses up to about 50 m). Farther "closest approaches" can leave
    # line3d's start (and its +-30 m side starts) outside the basin of the exact model: a
    # known limit of ml3d, see docs/estimators.md.
    from fsrsim.geometry import excess_path_m

    if not np.all(excess_path_m(PairGeometry(tx, np.zeros_like(tx), rx), p, v, a, 0.0, tc)
                  < 0.3):
        return None
    # and well posed: the 3-D bound of the position under 1 ms timing noise below 100 m
    from fsrsim.crlb import motion_crlb

    bound = motion_crlb(tx, np.zeros_like(tx), rx, p, v, a, 0.0, tc, 1e-3, 0.0, 0.0)
    if not np.all(bound["std"][:3] < 100.0):
        return None
    return cr, truth


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_noiseless_random_3d(seed):
    """Random non-coplanar networks with at least 12 crossings: ml3d recovers the motion to
    1e-6 relative (the trajectory misses the baselines: closest approach, not intersection).
    With exactly 9 crossings for 9 unknowns the closest-approach equations can have several
    exact solutions, so 12 is the smallest network this asserts on. The seed drives a search
    for a well-posed case (hypothesis draws only the seed: its examples do not then depend on
    the constants it mines from whichever modules are loaded)."""
    rng = np.random.default_rng(seed)
    for _ in range(400):
        case = _random_3d_case(rng)
        if case is not None:
            break
    assert case is not None, "no well-posed network in 400 draws"
    cr, truth = case
    _check(estimate(cr, "ml3d", "ca"), truth)


def test_appendix_a_rank_five():
    """Paper appendix A: one transmitter and six receivers gives a rank-5 C whatever the
    receivers' placement; the null vector is the trajectory scaled about the transmitter."""
    # receivers anywhere in the vertical plane through the satellite (off the x axis too)
    tx = np.array([[150e3, 150e3, 20200e3]])
    rx = np.array([[0, 0, 0], [300, 300, 2], [650, 650, -3], [900, 900, 1], [1300, 1300, 0],
                   [1600, 1600, 4.0]])
    d = (rx[-1] - rx[0]) / np.linalg.norm(rx[-1] - rx[0])
    p = np.array([0, 0, 7000.0]) - 100 * d
    geom = PairGeometry(tx, np.zeros((1, 3)), rx)
    tc = crossing_times_s(geom, p, 350 * d, 50 * d, 0.0, 0.0, 10.0)
    cr = single(tx, rx, tc)
    used = cr.used
    n_idx, k_idx = np.nonzero(used)
    s = _plane_setup(cr, n_idx, k_idx)
    C, F = _paper_design(s, 6)
    Cs = C[0] / np.linalg.norm(C[0], axis=0)
    sv = np.linalg.svd(Cs, compute_uv=False)
    assert sv[-1] / sv[0] < 1e-9 and sv[-2] / sv[0] > 1e-9  # rank exactly 5
    with pytest.raises(GeometryError, match="one transmitter"):
        estimate(cr, "paper")
    # and the reverse: six transmitters, one receiver
    tx6 = np.array([[x, 200e3 + x, 20200e3] for x in np.linspace(-3e6, 3e6, 6)])
    geom = PairGeometry(tx6, np.zeros((6, 3)), rx[:1])
    tc6 = crossing_times_s(geom, np.array([-3000.0, -3000, 7000]), 350 * d, 0 * d, 0.0, 0, 60)
    with pytest.raises(GeometryError, match="one receiver"):
        estimate(single(tx6, rx[:1], tc6), "gls")


def test_refusals_parallel_and_missing():
    tx = np.array([[0, 0, 2.0e7], [0, 0, 2.1e7]])
    rx = np.array([[0, 0, 0], [0, 0, 10.0], [0, 0, 20.0]])
    t = np.arange(6.0).reshape(2, 3)
    with pytest.raises(GeometryError, match="parallel"):
        estimate(single(tx, rx, t), "paper")
    from pipeline.config import load

    sc = load(SCENARIOS / "paper_table3.toml")
    cr, _, tc = _truth_and_crossings(sc.tx_pos_m, sc.rx_pos_m, *map(np.array, (
        sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2)), sc.duration_s)
    tc[1, 2] = np.nan
    with pytest.raises(GeometryError, match=r"5 crossings for 6 unknowns.*T2-R3"):
        estimate(single(sc.tx_pos_m, sc.rx_pos_m, tc, tx_id=sc.tx_id, rx_id=sc.rx_id), "paper")
    # a constant-velocity model needs only 4: it runs
    e = estimate(single(sc.tx_pos_m, sc.rx_pos_m, tc), "paper", "cv")
    assert np.all(e.acc_mps2 == 0)


def test_model_selection_false_alarm_and_power():
    """On a constant-velocity truth the likelihood-ratio rule keeps 'cv' in 1 - alpha of the
    trials (binomial band, 4 sigma); with the 50 m/s^2 of Table 3 it picks 'ca' every time
    (receiver errors 0.05 m, satellite errors 1 m, satellites 3000 km apart: with Table 3's
    errors, or its 141 km spacing, the vertical acceleration's own bound is 50-300 m/s^2 and
    the along-track 50 m/s^2 hides in the poorly seen height)."""
    from pipeline.config import load

    small = [("errors.receiver_pos_m", "0.05"), ("errors.transmitter_pos_m", "1.0"),
             ("geometry.tx_spacing_m", "3000e3")]
    sc = load(SCENARIOS / "paper_3t2r.toml", [("target.acceleration_mps2", "0.0")] + small)
    net, tgt, err = sc.network(), sc.target(), sc.error_model()
    tr = mc.truth(net, tgt, sc.duration_s)
    n = 2000
    cr = mc.perturbed(net, tr, err, *mc.draws(7, 0, n, 3, 2))
    alpha = 0.05
    e = estimate(cr, "mlplane", "auto", alpha=alpha)
    frac_cv = np.mean(e.model == "cv")
    band = 4 * np.sqrt(alpha * (1 - alpha) / n)
    assert abs(frac_cv - (1 - alpha)) < band, (frac_cv, band)
    sc2 = load(SCENARIOS / "paper_3t2r.toml", small)
    tr2 = mc.truth(sc2.network(), sc2.target(), sc2.duration_s)
    cr2 = mc.perturbed(sc2.network(), tr2, sc2.error_model(), *mc.draws(7, 0, 500, 3, 2))
    assert np.all(estimate(cr2, "mlplane", "auto", alpha=alpha).model == "ca")


@pytest.mark.parametrize("method", ["paper", "gls", "mlplane", "line3d"])
def test_station_without_crossings_does_not_bend_the_plane(table3, method):
    """A third satellite none of whose crossings was detected takes no part in the plane
    (the paper builds it from the crossed baselines); the estimate is the one without it."""
    sc = table3
    p, v, a = map(np.array, (sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2))
    tx = np.vstack([sc.tx_pos_m, [[-3e6, 2e6, 2.0e7]]])
    geom = PairGeometry(tx, np.zeros_like(tx), sc.rx_pos_m)
    tc = crossing_times_s(geom, p, v, a, 0.0, 0.0, sc.duration_s)
    tc[2] = np.nan
    base = estimate(single(sc.tx_pos_m, sc.rx_pos_m, tc[:2], 3e-4, 5.0, 1000.0), method)
    e = estimate(single(tx, sc.rx_pos_m, tc, 3e-4, 5.0, 1000.0), method)
    np.testing.assert_allclose(e.theta, base.theta, rtol=0, atol=1e-6)
    # and the Monte Carlo kernel agrees
    from fsrsim import montecarlo as mcm

    if method == "paper":
        cr = single(tx, sc.rx_pos_m, tc, 3e-4, 5.0, 1000.0)
        np.testing.assert_allclose(mcm._paper_fast(cr, "ca"), base.theta, rtol=0, atol=1e-6)


def test_auto_reports_the_chosen_models_reference_and_dof():
    from pipeline.config import load

    sc = load(SCENARIOS / "paper_table3.toml", [("target.acceleration_mps2", "0.0")])
    tr = mc.truth(sc.network(), sc.target(), sc.duration_s)
    cr = mc.perturbed(sc.network(), tr, sc.error_model(), *mc.draws(2, 0, 50, 2, 3))
    e = estimate(cr, "mlplane", "auto")
    cv = estimate(cr, "mlplane", "cv")
    keep = e.model == "cv"
    assert keep.mean() > 0.9
    np.testing.assert_array_equal(e.t_ref_s[keep], cv.t_ref_s[keep])
    # line3d's chi-square is in its own metric, so ca and cv are nested: LRT statistic >= 0
    e3 = estimate(cr, "line3d", "auto")
    assert np.all(e3.extra["lrt_statistic"] > -1e-6)


def _batch(tx, rx, tc, sig_t, sig_rx, sig_tx, n, seed):
    """n trials of tc, tx and rx with independent Gaussian errors (stated as drawn)."""
    from fsrsim.estimators import Crossings

    rng = np.random.default_rng(seed)
    n_tx, n_rx = tc.shape
    st_ = np.full((n_tx, n_rx), float(sig_t))
    return Crossings(tx[None] + sig_tx * rng.standard_normal((n, n_tx, 3)), np.zeros_like(tx),
                     rx[None] + sig_rx * rng.standard_normal((n, n_rx, 3)),
                     tc[None] + st_ * rng.standard_normal((n, n_tx, n_rx)), st_,
                     np.full(n_rx, float(sig_rx)), np.full(n_tx, float(sig_tx)))


@pytest.mark.parametrize("method", ["paper", "wls", "gls", "mlplane"])
@pytest.mark.parametrize("errors", [(0.0, 5.0, 0.0), (0.0, 0.0, 1000.0)],
                         ids=["receivers", "transmitters"])
def test_reported_covariance_follows_the_moving_frame(table3, method, errors):
    """The paper's frame (origin R1, x along the receivers, y towards the transmitters) is
    built from the measured stations, so a station error moves the frame and the solution
    with it (R1 normal to the plane moves the position 1:1). The reported standard
    deviations equal the Monte Carlo spread of 2000 trials within 8 % for all nine
    components (the sample standard deviation's relative standard error is 1.6 %: 5 of
    them). Before the frame was taken in: position x, y 0.63 to 0.66 of the spread
    (receivers), mlplane 0.2 to 0.4, and its velocity 10 to 14 x the spread (transmitters)."""
    sc = table3
    tx, rx = sc.tx_pos_m.copy(), _table3_coplanar(sc)
    p, v, a = (np.array(x) for x in (sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2))
    geom = PairGeometry(tx, np.zeros_like(tx), rx)
    tc = crossing_times_s(geom, p, v, a, 0.0, 0.0, sc.duration_s)
    t1 = np.nanmin(tc)
    P, V = target_state(p, v, a, t1)
    truth = np.concatenate([P, V, a])
    cr = _batch(tx, rx, tc, *errors, 2000, 7)
    e = estimate(cr, method, "ca")
    err = np.concatenate([e.pos_m, e.vel_mps, e.acc_mps2], axis=1) - truth
    reported = np.sqrt(np.median(np.diagonal(e.cov, axis1=1, axis2=2), axis=0))
    np.testing.assert_allclose(reported / err.std(axis=0), 1.0, atol=0.08)


@pytest.mark.parametrize("method", ["paper", "wls"])
def test_unweighted_fit_chi_square_is_a_chi_square(method):
    """The paper's fit is unweighted, so r^T Sigma^-1 r of its residuals is not a
    chi-square (with exact stations the reference row has no variance: it was 1e10 x its
    degrees of freedom, and 'auto' chose 'ca' in 2 of 3 constant-velocity trials). On a
    constant-velocity truth with time errors alone the chi-square per degree of freedom
    averages 1 within 0.1 (its standard error with 2000 trials is 0.02) and 'auto' keeps
    'cv' in 1 - alpha of the trials (binomial band, 4 sigma)."""
    from pipeline.config import load

    sc = load(SCENARIOS / "paper_3t3r.toml")
    tx = sc.tx_pos_m.copy()
    o, ex, ey = (x[0] for x in plane_basis(sc.rx_pos_m[None], tx[None]))
    rx = o + np.outer((sc.rx_pos_m - o) @ ex, ex) + np.outer((sc.rx_pos_m - o) @ ey, ey)
    p, v = np.array(sc.target_pos_m), np.array(sc.target_vel_mps)
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), p, v, np.zeros(3), 0.0,
                          0.0, 10.0)
    n, alpha = 2000, 0.05
    cr = _batch(tx, rx, tc, 3e-4, 0.0, 0.0, n, 21)
    for model in ("ca", "cv"):
        e = estimate(cr, method, model)
        assert np.mean(e.chi2) / e.dof == pytest.approx(1.0, abs=0.1), model
    frac_cv = np.mean(estimate(cr, method, "auto", alpha=alpha).model == "cv")
    assert abs(frac_cv - (1 - alpha)) < 4 * np.sqrt(alpha * (1 - alpha) / n), frac_cv


@pytest.mark.parametrize("method", ["paper", "wls", "gls", "mlplane", "line3d"])
def test_noiseless_recovery_with_moving_satellites(method):
    """Satellites moving at 3 km/s within the network's plane (so that the target meets
    every baseline at every time): each crossing's satellite where it was then (PHYSICS.md
    6). Truth: the simulated trajectory, to 1e-9 m (the plane's methods took every
    satellite at the mean crossing time: 3.2 m, 0.49 m/s and 0.033 m/s^2 off with no
    noise; the Monte Carlo's compiled path, which takes each satellite at one position, now
    runs for static satellites only)."""
    from fsrsim.estimators import single

    el = np.radians([60.0, 75.0, 95.0])
    tx = 2.02e7 * np.stack([np.cos(el), np.zeros(3), np.sin(el)], 1)
    txv = 3000.0 * np.stack([np.sin(el), np.zeros(3), -np.cos(el)], 1)
    rx = np.array([[0.0, 0.0, 0.0], [600.0, 0.0, 0.0], [1500.0, 0.0, 0.0]])
    p, v = np.array([-3000.0, 0.0, 3000.0]), np.array([220.0, 0.0, 3.0])
    a = np.array([2.0, 0.0, -0.5])
    tc = crossing_times_s(PairGeometry(tx, txv, rx), p, v, a, 0.0, 0.0, 60.0)
    P, V = target_state(p, v, a, np.nanmin(tc))
    e = estimate(single(tx, rx, tc, 1e-3, 0.1, 10.0, txv), method, "ca")
    np.testing.assert_allclose(e.pos_m[0], P, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.vel_mps[0], V, rtol=0, atol=1e-9)
    np.testing.assert_allclose(e.acc_mps2[0], a, rtol=0, atol=1e-9)


def _exact_residual_chi2(r, C, w, Sigma):
    """r^T pinv(S_r) r in rational arithmetic on the same float inputs: S_r = (I - H) Sigma
    (I - H)^T, H = C (C^T W C)^-1 C^T W, r projected exactly by I - H; for r in the range of
    S_r, r^T x is the same for every solution x of S_r x = r."""
    from fractions import Fraction as Fr

    P, n = C.shape
    Cf = [[Fr(float(v)) for v in row] for row in C]
    wf = [Fr(float(v)) for v in w]
    Sf = [[Fr(float(v)) for v in row] for row in Sigma]

    def solve(A, b):  # Gauss-Jordan on a consistent system, free unknowns 0
        m = [row[:] + [bb] for row, bb in zip(A, b)]
        rows, cols = len(m), len(A[0])
        piv, i = [], 0
        for j in range(cols):
            k = next((k for k in range(i, rows) if m[k][j] != 0), None)
            if k is None:
                continue
            m[i], m[k] = m[k], m[i]
            for k in range(rows):
                if k != i and m[k][j] != 0:
                    f = m[k][j] / m[i][j]
                    m[k] = [a - f * c for a, c in zip(m[k], m[i])]
            piv.append(j)
            i += 1
        x = [Fr(0)] * cols
        for i, j in enumerate(piv):
            x[j] = m[i][-1] / m[i][j]
        return x

    G = [[sum(Cf[p][a] * wf[p] * Cf[p][b] for p in range(P)) for b in range(n)]
         for a in range(n)]
    Ginv_cols = [solve(G, [Fr(int(a == b)) for a in range(n)]) for b in range(n)]
    IH = [[Fr(int(p == q)) - sum(Cf[p][a] * Ginv_cols[b][a] * Cf[q][b] * wf[q]
                                 for a in range(n) for b in range(n))
           for q in range(P)] for p in range(P)]
    re = [sum(IH[p][q] * Fr(float(r[q])) for q in range(P)) for p in range(P)]
    T = [[sum(IH[p][k] * Sf[k][q] for k in range(P)) for q in range(P)] for p in range(P)]
    S = [[sum(T[p][k] * IH[q][k] for k in range(P)) for q in range(P)] for p in range(P)]
    x = solve(S, re)
    return float(sum(a * b for a, b in zip(re, x)))


def test_residual_chi2_trial_by_trial_against_exact_rationals(monkeypatch):
    """wls with exact stations (the reference row's weight 1e12 x the others): each trial's
    chi-square against the same form in exact rational arithmetic, to 1e-6 relative (the
    P x P form scaled by its own diagonal was 10 % off per trial, median, and 18 x at
    worst over 1000 trials, though its mean was right)."""
    import fsrsim.estimators as E

    el = np.radians([60.0, 75.0, 95.0])
    tx = 2.02e7 * np.stack([np.cos(el), np.zeros(3), np.sin(el)], 1)
    rx = np.array([[0.0, 0.0, 0.0], [600.0, 0.0, 0.0], [1500.0, 0.0, 0.0]])
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), np.array([-3000.0, 0, 3000]),
                          np.array([220.0, 0, 3.0]), np.zeros(3), 0.0, 0.0, 60.0)
    cr = _batch(tx, rx, tc, 1e-3, 0.0, 0.0, 4, 5)
    seen = []
    real = E._residual_chi2

    def spy(r, C, w, Sigma):
        out = real(r, C, w, Sigma)
        seen.append((r, C, w, Sigma, out))
        return out

    monkeypatch.setattr(E, "_residual_chi2", spy)
    for model in ("ca", "cv"):
        estimate(cr, "wls", model, covariance=False)
    # the last iteration's call of each model (cv, and ca before it: GLS_ITER calls each)
    for r, C, w, Sigma, got in (seen[-1], seen[len(seen) // 2 - 1]):
        assert np.ptp(np.log10(w), axis=-1).min() > 10  # the weights span 1e10 and more
        for b in range(r.shape[0]):
            want = _exact_residual_chi2(r[b], C[b], w[b], Sigma[b])
            assert got[b] == pytest.approx(want, rel=1e-6), (b, got[b], want)


@pytest.mark.parametrize("method", ["wls", "gls"])
def test_weighted_fit_chi_square_on_another_coplanar_network(method):
    """The same on a coplanar 3 x 3 network with exact stations where the reference row's
    near-zero variance (weighted 1e12 x the others) left two rounding eigenvalues of the
    residuals' covariance above pinv's cut-off: wls's chi-square per degree of freedom was
    9.7e4 (ca) and 5.1e6 (cv), and 'auto' kept 'cv' in 8 % of the trials. Truth: chi2 of
    dof degrees of freedom, mean 1 within 0.1 (4 standard errors of 1000 trials for dof 3);
    'cv' kept in 1 - alpha within 4 binomial sigmas."""
    el = np.radians([60.0, 75.0, 95.0])
    tx = 2.02e7 * np.stack([np.cos(el), np.zeros(3), np.sin(el)], 1)
    rx = np.array([[0.0, 0.0, 0.0], [600.0, 0.0, 0.0], [1500.0, 0.0, 0.0]])
    p, v = np.array([-3000.0, 0.0, 3000.0]), np.array([220.0, 0.0, 3.0])
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), p, v, np.zeros(3), 0.0,
                          0.0, 60.0)
    n, alpha = 1000, 0.05
    cr = _batch(tx, rx, tc, 1e-3, 0.0, 0.0, n, 1)
    for model in ("ca", "cv"):
        e = estimate(cr, method, model, covariance=False)
        assert np.mean(e.chi2) / e.dof == pytest.approx(1.0, abs=0.1), model
    frac_cv = np.mean(estimate(cr, method, "auto", alpha=alpha, covariance=False).model
                      == "cv")
    assert abs(frac_cv - (1 - alpha)) < 4 * np.sqrt(alpha * (1 - alpha) / n), frac_cv


@pytest.mark.parametrize("edit, words", [
    (lambda cr: replace(cr, sigma_s=np.where(np.eye(3) > 0, np.nan, cr.sigma_s)),
     "Crossings.sigma_s: a stated sigma is nan"),
    (lambda cr: replace(cr, sigma_s=-cr.sigma_s), "Crossings.sigma_s: a stated sigma is -"),
    (lambda cr: replace(cr, rx_sigma_m=np.full(3, -5.0)), "Crossings.rx_sigma_m"),
    (lambda cr: replace(cr, time_s=np.swapaxes(cr.time_s, 1, 2)[:, :2]),
     "Crossings.time_s: shape"),
    (lambda cr: replace(cr, rx_pos_m=cr.rx_pos_m[..., :2]), "Crossings.rx_pos_m: shape"),
])
@pytest.mark.parametrize("method", ["wls", "gls", "mlplane"])
def test_bad_crossings_are_named(edit, words, method):
    """A NaN or negative stated sigma where a crossing uses it, and arrays of the wrong
    shape, are a ValueError naming the field (they were a LinAlgError, a silent NaN estimate,
    scipy's bounds error, or accepted); a NaN sigma on a pair without a crossing is not."""
    el = np.radians([60.0, 75.0, 95.0])
    tx = 2.02e7 * np.stack([np.cos(el), np.zeros(3), np.sin(el)], 1)
    rx = np.array([[0.0, 0.0, 0.0], [600.0, 0.0, 0.0], [1500.0, 0.0, 0.0]])
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), np.array([-3000.0, 0, 3000]),
                          np.array([220.0, 0, 3.0]), np.zeros(3), 0.0, 0.0, 60.0)
    cr = _batch(tx, rx, tc, 1e-3, 0.0, 0.0, 2, 1)
    with pytest.raises(ValueError, match=words.replace("(", r"\(")):
        estimate(edit(cr), method, "ca", covariance=False)
    t = cr.time_s.copy()
    t[:, 0, 0] = np.nan  # T1-R1 not crossed: its sigma is not used
    sig = cr.sigma_s.copy()
    sig[0, 0] = np.nan
    assert np.all(np.isfinite(estimate(replace(cr, time_s=t, sigma_s=sig), method, "ca",
                                       covariance=False).pos_m))


def test_auto_refuses_alpha_outside_the_unit_interval():
    cr = _batch(np.eye(3) * 2e7, np.zeros((3, 3)), np.ones((3, 3)), 1e-3, 0.0, 0.0, 1, 1)
    for alpha in (0.0, 1.0, 2.0, np.nan):
        with pytest.raises(ValueError, match="alpha"):
            estimate(cr, "wls", "auto", alpha=alpha)


@pytest.mark.parametrize("method", ["paper", "mlplane", "line3d"])
def test_non_finite_station_is_named(table3, method):
    """A NaN station coordinate is a GeometryError naming the station, not a LinAlgError."""
    sc = table3
    rx = _table3_coplanar(sc)
    tc = crossing_times_s(PairGeometry(sc.tx_pos_m, np.zeros_like(sc.tx_pos_m), rx),
                          np.array(sc.target_pos_m), np.array(sc.target_vel_mps),
                          np.array(sc.target_acc_mps2), 0.0, 0.0, sc.duration_s)
    rx[1, 2] = np.nan
    with pytest.raises(GeometryError, match="receiver position not finite.*R2"):
        estimate(single(sc.tx_pos_m, rx, tc), method, "ca")


@pytest.mark.parametrize("method", ["paper", "wls"])
def test_exactly_determined_fit_has_no_chi_square(table3, method):
    """Six crossings for six unknowns: an exact solve, chi-square 0 with 0 degrees of
    freedom (the residuals' covariance is nil; its pseudo-inverse gave 1e5)."""
    cr, _, _ = _truth_and_crossings(table3.tx_pos_m, _table3_coplanar(table3),
                                    np.array(table3.target_pos_m),
                                    np.array(table3.target_vel_mps),
                                    np.array(table3.target_acc_mps2), table3.duration_s)
    e = estimate(cr, method, "ca")
    assert e.dof == 0 and e.chi2[0] == 0.0


def test_error_mahalanobis_in_the_covariance_range():
    # a full-rank covariance: the closed form e^T C^-1 e, three degrees of freedom
    rng = np.random.default_rng(7)
    L = rng.normal(size=(3, 3))
    C = L @ L.T + 0.1 * np.eye(3)
    e = rng.normal(size=3)
    d, rank, outside = error_mahalanobis(e, C)
    assert d == pytest.approx(np.sqrt(e @ np.linalg.solve(C, e)), rel=1e-12)
    assert (rank, outside) == (3, 0.0)
    # rank 1, sigma^2 v v^T (the plane's methods at the reference crossing, built as
    # M C M^T in floating point): e = a v + b w, w orthogonal to v -> d = |a| / sigma,
    # one degree of freedom, |b| outside
    v = np.array([0.005, 0.01, 1.0])
    v /= np.linalg.norm(v)
    w = np.cross(v, [1.0, 0.0, 0.0])
    w /= np.linalg.norm(w)
    M = np.column_stack([v, w])
    C1 = M @ np.diag([17.2 ** 2, 0.0]) @ M.T
    d, rank, outside = error_mahalanobis(1.19 * v + 0.3 * w, C1)
    assert d == pytest.approx(1.19 / 17.2, rel=1e-9)
    assert rank == 1
    assert outside == pytest.approx(0.3, rel=1e-9)
    # rank 2 (in-plane, station errors): a genuinely small eigenvalue (1e-7 of the largest)
    # is kept
    u = np.cross(v, w)
    C2 = C1 + 1e-7 * 17.2 ** 2 * np.outer(u, u)
    d, rank, _ = error_mahalanobis(1e-3 * u, C2)
    assert rank == 2 and d == pytest.approx(1e-3 / (17.2 * np.sqrt(1e-7)), rel=1e-6)
    # and one 1.3e-10 of the largest (mlplane, moving transmitters) too: rank 2
    d, rank, _ = error_mahalanobis(1e-3 * u, C1 + 1.3e-10 * 17.2 ** 2 * np.outer(u, u))
    assert rank == 2 and d == pytest.approx(1e-3 / (17.2 * np.sqrt(1.3e-10)), rel=1e-4)
    # nothing to measure against (zero, not finite, not a covariance): NaN, no degrees of
    # freedom; a wrong shape is refused; a (1, 3) error is the (3,) one
    for bad in (np.zeros((3, 3)), np.full((3, 3), np.nan), np.diag([1.0, 1.0, -1e-3])):
        d, rank, outside = error_mahalanobis(e, bad)
        assert np.isnan(d) and rank == 0 and np.isnan(outside)
    with pytest.raises(ValueError, match=r"cov \(3, 3\)"):
        error_mahalanobis(e, np.eye(2))
    assert error_mahalanobis(e[None, :], C) == error_mahalanobis(e, C)


def test_ml3d_refused_on_stations_coplanar_within_their_errors():
    """Exactly coplanar stations measured with their errors (receivers 5 m, satellites
    1000 m per axis) are no longer exactly coplanar, and ml3d had run on them: a position
    kilometres off with a confident sigma. The distances from the plane in units of the
    sigmas are then a chi-square the test does not reject: refused, saying so, in every
    one of 50 draws (the chi-square's 1e-3 tail: about 0.05 refusals expected to fail);
    network_4x4, whose stations are tens of metres and kilometres off any plane, is
    solved; the same coplanar stations stated exact are refused as before."""
    from fsrsim.estimators import Crossings
    from pipeline.config import load

    sc = load(SCENARIOS / "paper_3t3r.toml")
    tx, rx = np.array(sc.tx_pos_m), np.array(sc.rx_pos_m)
    o, ex, ey = (x[0] for x in plane_basis(rx[None], tx[None]))
    nrm = np.cross(ex, ey)
    rx = rx - np.outer((rx - o) @ nrm, nrm)  # exactly in the plane
    tx = tx - np.outer((tx - o) @ nrm, nrm)
    p, v = np.array(sc.target_pos_m), np.array(sc.target_vel_mps)
    p = p - ((p - o) @ nrm) * nrm
    v = v - (v @ nrm) * nrm
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), p, v, np.zeros(3), 0.0,
                          0.0, 60.0)
    cr = _batch(tx, rx, tc, 3e-4, 5.0, 1000.0, 50, 3)
    for b in range(50):
        one = Crossings(cr.tx_pos_m[b:b + 1], cr.tx_vel_mps, cr.rx_pos_m[b:b + 1],
                        cr.time_s[b:b + 1], cr.sigma_s, cr.rx_sigma_m, cr.tx_sigma_m)
        with pytest.raises(GeometryError, match="within the stations' stated errors"):
            estimate(one, "ml3d", "ca")
    exact = Crossings(tx[None], np.zeros_like(tx), rx[None], tc[None], cr.sigma_s,
                      np.zeros(rx.shape[0]), np.zeros(tx.shape[0]))
    with pytest.raises(GeometryError, match="one plane"):
        estimate(exact, "ml3d", "ca")
    s4 = load(SCENARIOS / "network_4x4.toml")
    tx4, rx4 = np.array(s4.tx_pos_m), np.array(s4.rx_pos_m)
    tc4 = crossing_times_s(PairGeometry(tx4, np.zeros_like(tx4), rx4),
                           np.array(s4.target_pos_m), np.array(s4.target_vel_mps),
                           np.array(s4.target_acc_mps2), 0.0, 0.0, s4.duration_s)
    e = estimate(_batch(tx4, rx4, tc4, 1e-3, 0.1, 2.0, 5, 4), "ml3d", "ca")
    assert np.all(np.isfinite(e.pos_m))


def test_ml3d_solution_that_crosses_no_baseline_is_refused():
    """A 4 x 4 network the target misses by 0.05 to 5.7 km (noiseless times of its
    closest approaches): no trajectory of the model crosses the baselines there, and ml3d
    had returned one 6.6 km off, converged, whose fitted "crossings" were the ends of the
    Newton bracket (every residual exactly 5000 ms). Now the solution is NaN with the pairs
    it does not cross counted, and `fsr estimate`'s stage refuses it with the reason."""
    from pipeline import estimate as eststage

    el = np.deg2rad([40, 55, 70, 35])
    az = np.deg2rad([20, 110, 200, 300])
    tx = 2.2e7 * np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], -1)
    rx = np.array([[0, 0, 0], [1500, 300, 5], [400, 1800, -8], [2000, 2000, 12.0]])
    p, v, a = np.array([-3000.0, -2500, 6000]), np.array([250.0, 220, 0]), np.array([1.0, -2,
                                                                                        0.5])
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), p, v, a, 0.0, 0.0, 60.0)
    assert np.all(np.isfinite(tc))
    cr = single(tx, rx, tc, 1e-3, 0.0, 0.0)
    e = estimate(cr, "ml3d", "ca")
    assert np.all(np.isnan(e.pos_m)) and e.extra["pairs_not_crossed"][0] > 0
    assert not e.extra["converged"][0]
    d = dict(tx_pos_m=tx, rx_pos_m=rx, crossing_time_s=tc, crossing_time_sigma_s=np.full(
        tc.shape, 1e-3), detected=np.ones(tc.shape, bool), rx_pos_sigma_m=np.zeros(4),
        tx_pos_sigma_m=np.zeros(4), tx_vel_mps=np.zeros_like(tx),
        tx_id=[f"T{i}" for i in range(4)], rx_id=[f"R{i}" for i in range(4)])
    with pytest.raises(GeometryError, match="does not cross"):
        eststage.from_detections(d, "ml3d", "ca")
    # where the target does cross them (the same network, its track through a receiver's
    # baselines), the check passes the noiseless solution
    e2 = estimate(single(tx, rx, tc, 1e-3, 0.0, 0.0), "gls", "ca")
    assert e2.extra.get("pairs_not_crossed") is None


def test_a_polished_trial_of_a_batch_is_its_own_estimate():
    """Batched ml3d on network_4x4 (5 trials): every trial's estimate equals the estimate of
    that trial alone, to 1e-6 m. Trial 1 needs the final polish; the polish evaluated one
    row of the batch's arrays, i.e. trial 0's stations and times, so trial 1 came out as a
    near copy of trial 0 (chi-square 5.59 for both), its crossing times 1.3 ms off its own."""
    from fsrsim.estimators import Crossings
    from pipeline.config import load

    s4 = load(SCENARIOS / "network_4x4.toml")
    tx4, rx4 = np.array(s4.tx_pos_m), np.array(s4.rx_pos_m)
    tc4 = crossing_times_s(PairGeometry(tx4, np.zeros_like(tx4), rx4),
                           np.array(s4.target_pos_m), np.array(s4.target_vel_mps),
                           np.array(s4.target_acc_mps2), 0.0, 0.0, s4.duration_s)
    cr = _batch(tx4, rx4, tc4, 1e-3, 0.1, 2.0, 5, 4)
    for method in ("ml3d", "mlplane"):
        try:
            e = estimate(cr, method, "ca")
        except GeometryError:
            continue  # (mlplane: the network is not in one plane)
        for b in range(5):
            one = Crossings(cr.tx_pos_m[b:b + 1], cr.tx_vel_mps, cr.rx_pos_m[b:b + 1],
                            cr.time_s[b:b + 1], cr.sigma_s, cr.rx_sigma_m, cr.tx_sigma_m)
            e1 = estimate(one, method, "ca")
            np.testing.assert_allclose(e.pos_m[b], e1.pos_m[0], rtol=0, atol=1e-6)
            assert e.chi2[b] == pytest.approx(e1.chi2[0], rel=1e-9)


def test_an_ml3d_estimate_does_not_depend_on_its_batch_size():
    """A network whose baselines the target misses by 2 to 2.8 km (four satellites spread in
    azimuth, four receivers on a diagonal, the track across it at 7 km): line3d's start is
    8 to 10 km off and the batched Levenberg-Marquardt needs up to 1000 iterations, so most
    trials end its 60 unconverged and are polished. The polish had run only for batches of
    up to 48 rows (16 trials x 3 starts): in a batch of 17 trial 0 came out 160 m off and
    unconverged (chi-square 1368 on 7 degrees of freedom) against 3.2 m alone. Now a trial
    of a batch of 17 equals that trial alone to 1e-6 m, every trial converges, and the
    errors are those of the bound (10 m rms across track at 100 us: each within 6 x 10 m)."""
    from fsrsim.estimators import Crossings

    net, tr = _far_miss_network()
    cr = mc.perturbed(net, tr, mc.Errors(1e-4, 0.0, 0.0), *mc.draws(11, 0, 17, 4, 4))
    e = estimate(cr, "ml3d", "ca", covariance=False)
    assert np.all(e.extra["converged"])
    for b in (0, 16):
        one = Crossings(cr.tx_pos_m[b:b + 1], cr.tx_vel_mps, cr.rx_pos_m[b:b + 1],
                        cr.time_s[b:b + 1], cr.sigma_s, cr.rx_sigma_m, cr.tx_sigma_m)
        e1 = estimate(one, "ml3d", "ca", covariance=False)
        np.testing.assert_allclose(e.theta[b], e1.theta[0], rtol=0, atol=1e-6)
    err = e.theta[:, :3] - tr.theta[None, :3]
    assert np.all(np.abs(err) < 60.0), np.abs(err).max(axis=0)


def _far_miss_network():
    """Four satellites spread in azimuth, four receivers on a diagonal, a track across it
    at 7 km that misses the baselines by 2 to 2.8 km (line3d's start 8 to 10 km off)."""
    tx = np.array([[6.7e6, 6.6e6, 17.8e6], [-6.0e6, 5.0e6, 18.0e6], [2.0e6, -6.0e6, 19.0e6],
                   [-4.0e6, -3.9e6, 19.4e6]])
    rx = np.array([[0.0, 0, 0], [400, 400, 5.0], [820, 780, -5.0], [1200, 1200, 0.0]])
    net = mc.Network(tx, np.zeros_like(tx), rx)
    return net, mc.truth(net, mc.Target(np.array([-2121.32, -2121.32, 7000.0]),
                                        np.array([176.777, 176.777, 0.0]),
                                        np.array([1.414, 1.414, 0.0])), 40.0)


def test_ml3d_with_stated_station_errors_far_from_its_start():
    """The weights' stations part depends on the trajectory; far from the solution it had
    steered the fit: exact times with a stated 2 m on the satellites (whose part of the
    crossing-time error is at most 3 us against 100 us) ended 4.1 km off with chi-square
    3e9, and with 2 cm stated on the receivers too 13 of 20 noisy trials were refused as
    "coplanar" (a network the coplanarity test had accepted). Now the fit runs first with
    the times' weights alone (and line3d's start without the stations' weights), then with
    the stations': the exact times are solved to 1e-6 m, and 10 noisy trials to the errors
    of the bound (horizontal rms 15 m; each within 60 m, 4 sigma; the 13 of 20 refused
    before would be about 6 of these 10)."""
    net, tr = _far_miss_network()
    z = mc.draws(11, 0, 1, 4, 4)
    exact = mc.perturbed(net, tr, mc.Errors(1e-4, 0.0, 2.0), *(np.zeros_like(x) for x in z))
    e = estimate(exact, "ml3d", "ca", covariance=False)
    np.testing.assert_allclose(e.theta[0], tr.theta, rtol=0, atol=1e-6)
    errs = []
    for b in range(10):
        cr = mc.perturbed(net, tr, mc.Errors(1e-4, 0.02, 2.0), *mc.draws(11, b, 1, 4, 4))
        errs.append(estimate(cr, "ml3d", "ca", covariance=False).theta[0, :3] - tr.theta[:3])
    assert np.all(np.abs(np.array(errs)) < 60.0), np.abs(np.array(errs)).max(axis=0)


def test_motion_crlb_refuses_what_it_cannot_bound():
    """A review (session 17) called `motion_crlb` as a library: an unknown model ('CA',
    'auto') had given the constant-velocity bound and an unknown constraint ('Plane') the
    3-D one, silently; a negative sigma had counted as exact and a NaN one raised a
    LinAlgError; a (4,) sigma_s on a 4 x 4 network had broadcast along the receivers; and
    on coplanar stations the 3-D bound raised "SVD did not converge" where it is inf. Each
    is now a ValueError naming the argument, and the coplanar bound is inf."""
    from fsrsim.crlb import motion_crlb

    tx = np.array([[-100e3, 0.0, 20000e3], [200e3, 0.0, 20000e3], [50e3, 0, 20100e3]])
    rx = np.array([[0.0, 0, 0], [500.0, 0, 0], [1200.0, 0, 0]])
    p, v, a = np.array([-300.0, 0, 7000]), np.array([300.0, 0, 2.0]), np.array([10.0, 0, -0.5])
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), p, v, a, 0.0, 0.0, 10.0)
    args = (tx, np.zeros_like(tx), rx, p, v, a, 0.0, tc)
    ok = motion_crlb(*args, 1e-3, 0.1, 2.0, model="ca", constraint="plane")
    assert np.all(np.isfinite(ok["std"][[0, 2]]))
    # the stations and the track in the plane y = 0: nothing bounds motion out of it in 3-D
    assert np.all(np.isinf(motion_crlb(*args, 1e-3, 0.1, 2.0)["std"]))
    for kw, word in ((dict(model="CA"), "model"), (dict(model="auto"), "model"),
                     (dict(constraint="Plane"), "constraint"),
                     (dict(model="cv"), "a_mps2")):
        with pytest.raises(ValueError, match=word):
            motion_crlb(*args, 1e-3, 0.1, 2.0, **kw)
    for sig, word in (((-1e-3, 0.1, 2.0), "sigma_s"), ((1e-3, -0.1, 2.0), "rx_sigma_m"),
                      ((1e-3, 0.1, np.nan), "tx_sigma_m"), ((np.full(3, 1e-3), 0.1, 2.0),
                                                             "sigma_s")):
        with pytest.raises(ValueError, match=word):
            motion_crlb(*args, *sig)


def test_crossings_of_int_arrays_and_lists_are_the_float_ones():
    """Surveyed stations in whole metres (int64 arrays) had failed in the covariance with a
    ufunc casting error, and lists with a TypeError; `Crossings` now holds float arrays
    whatever it is given: the estimate equals the float one exactly."""
    from fsrsim.estimators import Crossings

    tx = np.array([[-100e3, 0.0, 20000e3], [200e3, 0.0, 20000e3], [50e3, 0, 20100e3]])
    rx = np.array([[0.0, 0, 0], [500.0, 0, 0], [1200.0, 0, 0]])
    p, v, a = np.array([-300.0, 0, 7000]), np.array([300.0, 0, 2.0]), np.array([10.0, 0, -0.5])
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), p, v, a, 0.0, 0.0, 10.0)
    ref = estimate(single(tx, rx, tc, 1e-4, 0.05, 1.0), "gls", "ca")
    as_int = Crossings(tx.astype(np.int64)[None], np.zeros((3, 3), int),
                       rx.astype(np.int64)[None], tc[None], np.full((3, 3), 1e-4),
                       np.full(3, 0.05), np.full(3, 1.0))
    as_list = Crossings(tx[None].tolist(), np.zeros((3, 3)).tolist(), rx[None].tolist(),
                        tc[None].tolist(), np.full((3, 3), 1e-4).tolist(), [0.05] * 3, [1.0] * 3)
    for cr in (as_int, as_list):
        e = estimate(cr, "gls", "ca")
        np.testing.assert_array_equal(e.theta, ref.theta)
        np.testing.assert_array_equal(e.cov, ref.cov)
    with pytest.raises(ValueError, match="Crossings.time_s"):
        Crossings(tx[None], np.zeros((3, 3)), rx[None], "soon", np.full((3, 3), 1e-4),
                  np.full(3, 0.05), np.full(3, 1.0))


def test_auto_reports_each_trials_degrees_of_freedom():
    """`Estimate.dof` is one int; under model 'auto' a batch mixes 'cv' and 'ca' trials,
    whose chi-squares have different degrees of freedom (a review: p-values from
    (chi2, dof) averaged 0.305 where those with each trial's own were 0.527).
    extra["dof_per_trial"] holds them: ca's + the acceleration's 2 (the plane) where cv was
    kept, and the mean chi-square of the cv trials of a cv truth is that dof within its
    Monte Carlo band."""
    tx = np.array([[-100e3, 0.0, 20000e3], [200e3, 0.0, 20000e3], [50e3, 0, 20100e3],
                   [20e3, 5e3, 20050e3]])
    rx = np.array([[0.0, 0, 0], [500.0, 0, 0], [1200.0, 0, 0]])
    p, v = np.array([-300.0, 0, 7000]), np.array([300.0, 0, 2.0])
    tc = crossing_times_s(PairGeometry(tx, np.zeros_like(tx), rx), p, v, np.zeros(3), 0.0,
                          0.0, 10.0)
    cr = _batch(tx, rx, tc, 1e-4, 0.0, 0.0, 400, 5)
    e = estimate(cr, "gls", "auto", alpha=0.05)
    d = e.extra["dof_per_trial"]
    cv = e.model == "cv"
    assert 0 < np.sum(~cv) < np.sum(cv)
    assert np.all(d[cv] == e.extra["dof_cv"]) and np.all(d[~cv] == e.extra["dof_ca"])
    k = e.extra["dof_cv"]
    assert e.extra["dof_cv"] == e.extra["dof_ca"] + 2
    # (the kept cv trials are those with a small LRT statistic: a slightly low mean)
    assert np.mean(e.chi2[cv]) == pytest.approx(k, abs=4 * np.sqrt(2 * k / cv.sum()) + 0.3)


def test_auto_keeps_the_ml_methods_per_trial_flags():
    """Under model 'auto' the ML methods' `converged` and `pairs_not_crossed` had been left
    in extra['ca'] and extra['cv'] only, so the Monte Carlo scored unconverged fits and
    `fsr estimate` neither warned nor refused (a review of session 17). They are now the
    kept model's, per trial."""
    net, tr = _far_miss_network()
    cr = mc.perturbed(net, tr, mc.Errors(1e-4, 0.0, 0.0), *mc.draws(11, 0, 2, 4, 4))
    e = estimate(cr, "ml3d", "auto", covariance=False)
    for key in ("converged", "pairs_not_crossed"):
        kept = np.where(e.model == "cv", e.extra["cv"][key], e.extra["ca"][key])
        np.testing.assert_array_equal(e.extra[key], kept)
