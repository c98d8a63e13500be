"""The forward-scatter scene (issue 4): the projected silhouette's field on every baseline,
against closed forms and independent integrations, and the two fidelities against each
other."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from fsrsim import codes, scatter, scene, signals
from fsrsim import simulate as sim

LAM = signals.get("gps-l1ca").wavelength_m
D_M = 7000.0
A320_RECTS = [(-18.8, 18.8, -2, 2, 1), (-2.5, 2.5, -17, 17, 1), (-2.5, 2.5, -2, 2, -1)]


def field_of(polys, signs, d=D_M, lam=LAM, twin=False):
    verts = np.concatenate(polys)[None]
    starts = np.cumsum([0] + [p.shape[0] for p in polys])
    f = scene.polygon_fields_numpy if twin else scene.polygon_fields
    return f(verts, np.asarray(starts), np.asarray(signs, float),
             np.array([np.pi / (lam * d)]), np.array([-1j / (lam * d)]))[0]


def rot(v, a):
    c, s = math.cos(a), math.sin(a)
    return v @ np.array([[c, s], [-s, c]])


# ----------------------------------------------------------------------- the integrator


@settings(max_examples=60, deadline=None)
@given(st.floats(-80, 60), st.floats(-80, 60), st.floats(0.5, 60), st.floats(0.5, 60),
       st.floats(0, 2 * math.pi))
def test_polygon_kernel_matches_closed_form_rectangle_any_rotation(u1, v1, L, W, ang):
    """DESIGN.md section 2: a rectangle by the closed form and by numerical integration
    agree to 1e-6 (here: the kernel's edge quadrature of the rectangle turned by any angle
    about the pierce point, against the Fresnel-integral product of the unturned one)."""
    exact = scatter.rect_field(u1, u1 + L, v1, v1 + W, LAM, D_M)
    V = rot(scene.rect_vertices(L, W, (u1 + L / 2, v1 + W / 2)), ang)
    assert abs(field_of([V], [1]) - exact) < 1e-6


@pytest.mark.skipif(not scene.HAVE_NUMBA, reason="without numba the kernel is the twin")
def test_kernel_and_numpy_twin_agree():
    """The compiled kernel (parallel over samples) against its twin: 64 samples, each with
    its own three signed polygons (one -1, an overlap's), distances and scales."""
    rng = np.random.default_rng(3)
    n_t, polys = 64, []
    for _ in range(3):
        ang = np.sort(rng.uniform(0, 2 * np.pi, (n_t, 5)), axis=1)
        polys.append(rng.uniform(-100, 100, (n_t, 1, 2)) + rng.uniform(5, 40, (n_t, 1, 1))
                     * np.stack([np.cos(ang), np.sin(ang)], -1))  # convex pentagons
    verts = np.concatenate(polys, axis=1)
    starts = np.array([0, 5, 10, 15])
    signs = np.array([1.0, 1.0, -1.0])
    d = rng.uniform(1e3, 2e4, n_t)
    args = (verts, starts, signs, np.pi / (LAM * d), -1j / (LAM * d))
    a, b = scene.polygon_fields(*args), scene.polygon_fields_numpy(*args)
    assert np.max(np.abs(a - b)) < 1e-12 * max(1.0, np.max(np.abs(a)))
    assert np.ptp(np.abs(a)) > 0.01  # (distinct samples: the kernel's parallel loop)


def test_infinite_screen_full_shadow():
    """An infinite screen gives S = -1 (a 2e5 m square: the Fresnel tails are 1e-4)."""
    S = field_of([scene.rect_vertices(2e5, 2e5, (3.0, -7.0))], [1])
    assert abs(S + 1) < 2e-4


def test_overlapping_parts_count_once():
    """Fuselage plus a full-span wing through it (overlap) = the same planform cut into
    non-overlapping pieces; a third part over both (a triple overlap) likewise."""
    pl = scene.a320_planform()
    assert pl.area_m2 == pytest.approx(37.6 * 4 + 34 * 5 - 4 * 5, rel=1e-12)
    pieces = [scene.rect_vertices(37.6, 4.0), scene.rect_vertices(5.0, 15.0, (0, 9.5)),
              scene.rect_vertices(5.0, 15.0, (0, -9.5))]
    for off in (np.array([0.0, 0.0]), np.array([30.0, -12.0])):
        a = field_of([p + off for p in pl.polygons], pl.signs)
        b = field_of([p + off for p in pieces], [1, 1, 1])
        assert abs(a - b) < 1e-9
    tri = scene.make_planform([scene.rect_vertices(37.6, 4.0), scene.rect_vertices(5.0, 34.0),
                               scene.rect_vertices(8.0, 8.0)])
    assert tri.area_m2 == pytest.approx(37.6 * 4 + 34 * 5 - 20 + 64 - 32 - 40 + 20)
    cut = [scene.rect_vertices(37.6, 4.0), scene.rect_vertices(5.0, 15.0, (0, 9.5)),
           scene.rect_vertices(5.0, 15.0, (0, -9.5))] + [
        scene.rect_vertices(1.5, 2.0, (sa * 3.25, sc * 3.0)) for sa in (-1, 1) for sc in (-1, 1)]
    cut_area = sum(scene.signed_area(p) for p in cut)
    # the union: fuselage, wing halves and the square's four corners outside both
    assert cut_area == pytest.approx(tri.area_m2, rel=1e-12)
    assert abs(field_of(tri.polygons, tri.signs) - field_of(cut, [1] * 7)) < 1e-9


def test_bad_parts_refused():
    with pytest.raises(scene.SceneError, match="zero area"):
        scene.make_planform([scene.rect_vertices(0.0, 5.0)])
    with pytest.raises(scene.SceneError, match="not convex"):
        scene.make_planform([np.array([[0, 0], [10, 0], [2, 2], [0, 10.0]])])
    ang = np.pi / 2 + 4 * np.pi / 5 * np.arange(5)  # a pentagram: every turn the same sign
    with pytest.raises(scene.SceneError, match="not convex"):
        scene.make_planform([10 * np.stack([np.cos(ang), np.sin(ang)], 1)])


# ------------------------------------------------------------------------- the scene


def zenith_scene(planform, miss_m=0.5, h=7000.0, v=200.0, t_c=5.0, lam=LAM):
    """A satellite at the zenith, a receiver below, level flight along East crossing at
    t_c with a miss across track: the silhouette is the planform itself, unprojected."""
    return scene.Scene(np.array([[0.0, 0.0, 2.02e7]]), np.zeros((1, 3)), np.zeros((1, 3)),
                       np.array([-v * t_c, miss_m, h]), np.array([v, 0.0, 0.0]),
                       np.zeros(3), planform, lam)


def oblique_scene(planform, el_deg=40.0, az=0.7, h=5000.0, v=np.array([180.0, 60.0, 5.0]),
                  t_c=5.0, miss=np.array([0.0, 8.0, 0.0]), lam=LAM):
    u = np.array([math.cos(math.radians(el_deg)) * math.cos(az),
                  math.cos(math.radians(el_deg)) * math.sin(az), math.sin(math.radians(el_deg))])
    p_c = u * h / u[2] + miss
    return scene.Scene(np.array([u * 2.02e7]), np.array([[120.0, -2500.0, 400.0]]),
                       np.zeros((1, 3)), p_c - v * t_c, v, np.array([0.2, -0.1, 0.0]),
                       planform, lam)


def test_zenith_scene_is_the_closed_form():
    """Noiseless geometry: with the baseline vertical and the flight level, S(t) is the
    closed-form rectangles at x = v (t - t_c), y = miss, d = d_t d_r / (d_t + d_r)."""
    sc = zenith_scene(scene.a320_planform())
    t = np.linspace(3.0, 7.0, 801)
    S, g = scene.shadow_field(sc, 0, 0, t, exact=True)
    tc = scene.crossings(sc, 0, 10).crossing_time_s[0, 0]
    assert tc == pytest.approx(5.0, abs=1e-9)
    d = g["d_m"]
    assert d[0] == pytest.approx(7000 * (2.02e7 - 7000) / 2.02e7, rel=1e-12)
    x = 200.0 * (t - 5.0)
    ref = sum(s * scatter.rect_field(x1 + x, x2 + x, y1 + 0.5, y2 + 0.5, LAM, d)
              for x1, x2, y1, y2, s in A320_RECTS)
    assert np.max(np.abs(S - ref)) < 1e-8


def test_projected_silhouette_area_and_far_field_peak():
    """Oblique baseline, climbing target: the silhouette's area is the planform's times
    |n . b| (n the body normal), and far from the Fresnel region (a 4 x 1 m plate) the
    peak |S| at the crossing is A_projected / (lambda d) within 1 %."""
    pl = scene.plate_planform(4.0, 1.0)
    sc = oblique_scene(pl, miss=np.zeros(3))
    cr = scene.crossings(sc, 0, 10)
    tc = cr.crossing_time_s[0, 0]
    g = scene.baseline_terms(sc, 0, 0, np.array([tc]))
    verts, _ = scene.silhouette(sc, g)
    v = g["V"][0]
    along = v / np.linalg.norm(v)
    across = np.cross([0.0, 0.0, 1.0], along)
    across /= np.linalg.norm(across)
    normal = np.cross(along, across)  # the planform's normal, by its definition
    cosb = abs(float(normal @ g["b"][0]))
    assert abs(scene.signed_area(verts[0])) == pytest.approx(4.0 * cosb, rel=1e-9)
    S, _ = scene.shadow_field(sc, 0, 0, np.array([tc]))
    assert abs(S[0]) == pytest.approx(4.0 * cosb / (LAM * g["d_m"][0]), rel=0.01)


def test_doppler_zero_at_the_excess_path_minimum_and_chirp_rate():
    """The scattered path's Doppler (exact 3-D geometry) passes zero at the crossing time
    (the minimum of the excess path), and the phase of S near the crossing chirps at
    -v_perp^2 / (lambda d) within 1 % (a 6 x 1.5 m target, the far-field regime)."""
    sc = oblique_scene(scene.plate_planform(6.0, 1.5))
    cr = scene.crossings(sc, 0, 10)
    tc = cr.crossing_time_s[0, 0]
    g = scene.baseline_terms(sc, 0, 0, np.array([tc - 1e-3, tc + 1e-3]))
    f0 = g["doppler_hz"]
    assert f0[0] > 0 > f0[1]
    t_zero = tc - 1e-3 + 2e-3 * f0[0] / (f0[0] - f0[1])
    assert t_zero == pytest.approx(tc, abs=1e-7)
    t = tc + np.linspace(-0.05, 0.05, 201)
    S, _ = scene.shadow_field(sc, 0, 0, t, exact=True)
    ph = np.unwrap(np.angle(S))
    mu = -np.polyfit(t - tc, ph, 2)[0] / np.pi  # phase = -pi mu (t - tc)^2 + ...
    assert mu == pytest.approx(cr.chirp_rate_hzps[0, 0], rel=0.01)
    dop_slope = np.polyfit(t - tc, scene.baseline_terms(sc, 0, 0, t)["doppler_hz"], 1)[0]
    assert -dop_slope == pytest.approx(cr.chirp_rate_hzps[0, 0], rel=0.01)


def test_interpolated_field_matches_exact():
    for sc in (oblique_scene(scene.a320_planform()), zenith_scene(scene.a320_planform(),
                                                                  h=2000.0)):
        t = (np.arange(6000) + 0.5) * 1e-3 + 2.0
        S, _ = scene.shadow_field(sc, 0, 0, t)
        Se, _ = scene.shadow_field(sc, 0, 0, t, exact=True)
        assert np.max(np.abs(S - Se)) < 1e-4 * np.max(np.abs(Se))


def test_no_crossing_is_a_result():
    """A target that never comes near the baseline: NaN crossing time, no error."""
    sc = zenith_scene(scene.a320_planform(), miss_m=3000.0)
    cr = scene.crossings(sc, 0, 10)
    assert np.isnan(cr.crossing_time_s[0, 0]) and not cr.crossed[0, 0]
    assert cr.miss_distance_m[0, 0] == pytest.approx(3000.0, rel=1e-6)
    sc2 = zenith_scene(scene.a320_planform(), t_c=50.0)  # crosses after the span
    assert np.isnan(scene.crossings(sc2, 0, 10).crossing_time_s[0, 0])


def test_station_on_a_satellite_refused():
    with pytest.raises(scene.SceneError, match="on top of"):
        scene.Scene(np.array([[1.0, 2.0, 3.0]]), np.zeros((1, 3)), np.array([[1.0, 2.0, 3.2]]),
                    np.zeros(3), np.array([1.0, 0, 0]), np.zeros(3), scene.a320_planform(),
                    LAM)


# ------------------------------------------------------- sampled code and the fidelities


def brute_correlation(c, N, c0, tau, D, hits=False):
    L = c.size
    x = c0 + np.arange(N) * (L + D) / N
    if hits:  # samples whose delayed chip is one further back than floor(tau) chips
        return int(np.sum(np.floor(x - tau) != np.floor(x) - np.floor(tau)))
    return np.mean(c[np.floor(x).astype(int) % L] * c[np.floor(x - tau).astype(int) % L])


@pytest.mark.parametrize("signal,fs", [("gps-l1ca", 4.092e6), ("bds-b3i", 20.46e6),
                                       ("gps-l1ca", 4.0e6), ("gps-l1ca", 5.115e6)])
def test_sampled_code_correlation_against_the_sum(signal, fs):
    """The staircase of the sampled code against the direct sum over the block's samples:
    exact without code Doppler; with a slip of D chips per block the samples one chip further
    back form a run of chips, whose products the formula replaces by the period's mean, so
    the error is that of a sum of n_hit terms of +-2 or 0: within 4 sigma = 8 sqrt(n_hit)/N."""
    sig = signals.get(signal)
    c = codes.bipolar(signal, 7).astype(float)
    rho = sim.code_autocorrelation(c)
    N = int(round(fs * sig.code_period_s))
    rng = np.random.default_rng(5)
    exact = N % sig.code_length == 0
    for _ in range(25):
        c0, tau = rng.uniform(0, sig.code_length), rng.choice([rng.uniform(0, 0.01),
                                                               rng.uniform(0, 3.0)])
        got = sim.sampled_code_correlation(rho, N, [c0], [tau])[0]
        n_hit = brute_correlation(c, N, c0, tau, 0.0, hits=True)
        tol = 1e-12 if exact else 8 * n_hit**0.5 / N
        assert abs(got - brute_correlation(c, N, c0, tau, 0.0)) < max(tol, 1e-12)
        D = rng.uniform(-0.01, 0.01)
        got = sim.sampled_code_correlation(rho, N, [c0], [tau], [D])[0]
        n_hit = brute_correlation(c, N, c0, tau, D, hits=True)
        assert abs(got - brute_correlation(c, N, c0, tau, D)) < max(tol, 8 * n_hit**0.5 / N)


def _sim(sc, fidelity, cn0, duration=3.0, signal="gps-l1ca", fs=4.092e6, seed=2, t_int=1e-3):
    spec = sim.SimSpec(signal, (cn0,), (9,), t_int, duration, seed, fidelity, fs, True)
    return sim.simulate(sc, spec, ["G09"], ["R1"])


@pytest.mark.parametrize("signal,fs", [("gps-l1ca", 4.092e6), ("bds-b3i", 20.46e6)])
def test_fidelities_agree_noiseless(signal, fs):
    """Issue 4: the noiseless signatures of the two fidelities agree (measured 0.13 % of
    the peak |S| for C/A at 4.092 Msps and 0.26 % for B3I at 20.46 Msps; held to 1 %)."""
    sc = oblique_scene(scene.a320_planform(), lam=signals.get(signal).wavelength_m, t_c=1.5)
    a = _sim(sc, "correlator", np.inf, signal=signal, fs=fs)
    b = _sim(sc, "sample", np.inf, signal=signal, fs=fs)
    bits = np.repeat(a["bits"][0].astype(float), 20)[: a["t_s"].size]
    sa = a["prompt"][0, 0] * bits - 1
    sb = b["prompt"][0, 0] * bits - 1
    assert np.max(np.abs(sa)) > 0.05
    assert np.max(np.abs(sa - sb)) < 0.01 * np.max(np.abs(sa))
    # the direct path is the replica: prompt = bit exactly where there is no shadow
    assert np.max(np.abs(np.abs(b["early"][0, 0]) - 0.5)) < 0.1  # the sampled half-chip


def test_fidelities_agree_in_mean_and_noise_variance():
    """Same scenario at 40 dB-Hz: the mean of the bit-wiped prompt around the crossing and
    the noise variance agree between the fidelities and with 1 / (C/N0 T_int), within the
    Monte Carlo band of the 3000 intervals (4 sigma)."""
    sc = oblique_scene(scene.a320_planform(), t_c=1.5)
    cn0 = 40.0
    var0 = 1.0 / (10 ** (cn0 / 10) * 1e-3)
    n = 3000
    out = {}
    for fid in ("correlator", "sample"):
        r = _sim(sc, fid, cn0)
        bits = np.repeat(r["bits"][0].astype(float), 20)[:n]
        y = r["prompt"][0, 0] * bits
        resid = y - (1 + r["field"][0, 0])
        out[fid] = y
        v = np.mean(np.abs(resid) ** 2)
        assert abs(v / var0 - 1) < 4 / math.sqrt(n), (fid, v / var0)
    m = slice(1200, 1800)  # 0.6 s around the crossing
    k = m.stop - m.start
    diff = np.mean(out["correlator"][m]) - np.mean(out["sample"][m])
    assert abs(diff) < 4 * math.sqrt(2 * var0 / k)


def test_noise_streams_keyed_by_name():
    """Adding a receiver changes no other pair's output; the same seed gives the same
    output."""
    sc1 = oblique_scene(scene.a320_planform(), t_c=1.0)
    sc2 = scene.Scene(sc1.tx_pos_m, sc1.tx_vel_mps, np.array([[0.0, 0, 0], [300.0, 0, 0]]),
                      sc1.target_pos_m, sc1.target_vel_mps, sc1.target_acc_mps2,
                      sc1.planform, sc1.wavelength_m)
    spec = sim.SimSpec("gps-l1ca", (42.0,), (3,), 1e-3, 2.0, 11)
    a = sim.simulate(sc1, spec, ["T1"], ["R1"])["prompt"]
    b = sim.simulate(sc2, spec, ["T1"], ["R0", "R1"])["prompt"]
    c = sim.simulate(sc1, spec, ["T1"], ["R1"])["prompt"]
    np.testing.assert_array_equal(a, c)
    # R1 keeps its name, its noise and bits; its position differs only in sc2's R0 slot
    sc3 = scene.Scene(sc1.tx_pos_m, sc1.tx_vel_mps, np.array([[300.0, 0, 0], [0.0, 0, 0]]),
                      sc1.target_pos_m, sc1.target_vel_mps, sc1.target_acc_mps2,
                      sc1.planform, sc1.wavelength_m)
    d = sim.simulate(sc3, spec, ["T1"], ["R0", "R1"])["prompt"]
    np.testing.assert_array_equal(d[0, 1], a[0, 0])
    assert not np.array_equal(b[0, 0], a[0, 0])


def test_bad_settings_named():
    sc = oblique_scene(scene.a320_planform())
    with pytest.raises(ValueError, match="data bit"):
        sim.simulate(sc, sim.SimSpec("gps-l1ca", (45.0,), (3,), 3e-3, 1.0, 1), ["T"], ["R"])
    with pytest.raises(ValueError, match="below the chip rate"):
        sim.check_spec(sim.SimSpec("bds-b3i", (45.0,), (30,), 1e-3, 1.0, 1, "sample", 4.092e6))
    with pytest.raises(ValueError, match="positive duration"):
        sim.check_spec(sim.SimSpec("gps-l1ca", (45.0,), (3,), 1e-3, -1.0, 1))


@pytest.mark.parametrize("u0,v0", [(500.0, 3.0), (2000.0, -10.0), (3000.0, 40.0),
                                   (-1500.0, 800.0)])
def test_far_rectangles_through_the_endpoint_expansion(u0, v0):
    """Far from the pierce point the edges' oscillation is taken by its endpoint expansion
    (eps = phi''/phi'^2 < 1e-3): still the closed form, to 1e-3 of |S| and 1e-8 absolute."""
    exact = scatter.rect_field(u0 - 20, u0 + 20, v0 - 2.5, v0 + 2.5, LAM, D_M)
    got = field_of([scene.rect_vertices(40.0, 5.0, (u0, v0))], [1])
    assert abs(got - exact) < max(1e-3 * abs(exact), 1e-8)
    assert abs(field_of([scene.rect_vertices(40.0, 5.0, (u0, v0))], [1], twin=True) - got) \
        < 1e-12


def test_chirp_rate_truth_with_a_fast_satellite():
    """A LEO-like satellite (7.5 km/s): the truth's chirp rate is v_rel^2 / (lambda d) with
    v_rel the target's velocity against the moving pierce point; checked against -dD/dt of
    the Doppler (the excess path's rate in closed form, computed here with plain norms) by
    a central difference."""
    u = np.array([0.3, 0.1, 1.0]) / np.linalg.norm([0.3, 0.1, 1.0])
    T0 = u * 5e5
    U = np.array([7500.0, 0.0, 0.0])
    for vt in (200.0, 30.0):
        v = np.array([vt, 0.0, 0.0])
        # the crossing at t = 5 s: put the target on the baseline then (7 km up)
        Tc = T0 + 5.0 * U
        p5 = Tc / Tc[2] * 7000.0
        sc = scene.Scene(np.array([T0]), np.array([U]), np.zeros((1, 3)), p5 - 5.0 * v, v,
                         np.zeros(3), scene.plate_planform(4.0, 1.0), LAM)
        cr = scene.crossings(sc, 0, 10)
        tc = cr.crossing_time_s[0, 0]

        def dop(t):
            # -d/dt of the excess path |T - P| + |P| - |T| over lambda, its derivative in
            # closed form: a finite difference of the excess itself (norms of 5e5 m, steps
            # of 1e-5 s) loses some 0.3 % of mu to rounding, which a numpy update (2.4)
            # turned into a failure
            P = sc.target_pos_m + v * t
            T = T0 + U * t
            rate = ((T - P) @ (U - v) / np.linalg.norm(T - P) + P @ v / np.linalg.norm(P)
                    - T @ U / np.linalg.norm(T))
            return -rate / LAM

        h = 1e-3
        mu = -(dop(tc + h) - dop(tc - h)) / (2 * h)
        assert cr.chirp_rate_hzps[0, 0] == pytest.approx(mu, rel=1e-6), vt  # 2e-10 measured


def test_long_intervals_fidelities_agree():
    """T_int = 20 ms (the edges turn within an interval): the correlator fidelity's mean of
    S sinc(f Tc) R over the code periods against the sample fidelity, noiseless, h = 1.5 km
    (where the silhouette's edges turn fastest): within 0.5 % of the peak."""
    sc = zenith_scene(scene.a320_planform(), h=1500.0, t_c=1.0)
    a = _sim(sc, "correlator", np.inf, duration=2.0, t_int=20e-3)
    b = _sim(sc, "sample", np.inf, duration=2.0, t_int=20e-3)
    bits = a["bits"][0].astype(float)[: a["t_s"].size]
    sa = a["prompt"][0, 0] * bits - 1
    sb = b["prompt"][0, 0] * bits - 1
    assert np.max(np.abs(sa - sb)) < 0.005 * np.max(np.abs(sa))


def test_noise_is_a_prefix_of_a_longer_run():
    sc = oblique_scene(scene.a320_planform(), t_c=0.5)
    a = _sim(sc, "correlator", 40.0, duration=1.0)["prompt"][0, 0]
    b = _sim(sc, "correlator", 40.0, duration=2.0)["prompt"][0, 0]
    # the noise is identical; the field's coarse grid spans the record, so the signal part
    # differs by its interpolation error (1e-7, against a noise sigma of 0.3)
    np.testing.assert_allclose(a, b[: a.size], rtol=0, atol=1e-6)


def test_a_scene_and_a_simulation_refuse_meaningless_inputs():
    """Found by a review calling the library (session 17): a negative wavelength had been
    taken (|S| up to 717), a NaN target gave S = 0 and NaN crossings, three C/N0s for two
    satellites gave a (3, 3) cn0_dbhz, too few ids an IndexError, and crossing_times_s
    returned all NaN (as if nothing were crossed) for a reversed window or a 2-point grid.
    Each is now refused with a message naming the argument."""
    from fsrsim.geometry import PairGeometry, crossing_times_s

    good = dict(tx_pos_m=np.array([[0.0, 0.0, 2.02e7], [1e6, 0.0, 2.0e7]]),
                tx_vel_mps=np.zeros((2, 3)), rx_pos_m=np.array([[0.0, 0, 0], [300.0, 0, 0]]),
                target_pos_m=np.array([-700.0, 10.0, 7000.0]),
                target_vel_mps=np.array([200.0, 0, 0]), target_acc_mps2=np.zeros(3),
                planform=scene.plate_planform(), wavelength_m=0.19)
    sc = scene.Scene(**good)
    for key, bad, word in (("wavelength_m", -0.19, "wavelength_m"),
                           ("wavelength_m", 0.0, "wavelength_m"),
                           ("target_pos_m", np.array([np.nan, 0, 7000.0]), "target_pos_m"),
                           ("target_vel_mps", np.zeros(2), "target_vel_mps"),
                           ("tx_vel_mps", np.zeros((1, 3)), "tx_vel_mps")):
        with pytest.raises(scene.SceneError, match=word):
            scene.Scene(**{**good, key: bad})
    spec = sim.SimSpec("gps-l1ca", (45.0, 45.0, 45.0), (1, 2, 3), 1e-3, 1.0, 1)
    with pytest.raises(ValueError, match="cn0_dbhz: 3 entries"):
        sim.simulate(sc, spec, ("T1", "T2"), ("R1", "R2"))
    spec = sim.SimSpec("gps-l1ca", (45.0, 45.0), (1, 2), 1e-3, 1.0, 1)
    with pytest.raises(ValueError, match="rx_id: 1 entries"):
        sim.simulate(sc, spec, ("T1", "T2"), ("R1",))
    geom = PairGeometry(good["tx_pos_m"], good["tx_vel_mps"], good["rx_pos_m"])
    args = (geom, good["target_pos_m"], good["target_vel_mps"], good["target_acc_mps2"], 0.0)
    assert np.all(np.isfinite(crossing_times_s(*args, 0.0, 10.0)))
    with pytest.raises(ValueError, match="window"):
        crossing_times_s(*args, 10.0, 0.0)
    with pytest.raises(ValueError, match="n_grid"):
        crossing_times_s(*args, 0.0, 10.0, n_grid=2)


def test_a_target_through_a_receiver_is_refused():
    """A target passing about 1 mm from a receiver had run `fsr simulate` for good (782 s
    under a 100 s timeout, beyond SIGTERM's reach: a review fuzzing the command line,
    session 17). Closer than MIN_CLEARANCE_M (10 m) it is now a SceneError naming the
    receiver, the distance and the time; 12 m away it is simulated."""
    sc0 = scene.Scene(np.array([[0.0, 0.0, 2.02e7]]), np.zeros((1, 3)),
                      np.array([[0.0, 0, 0], [300.0, 0, 0]]), np.array([-100.0, 0.001, 0.0]),
                      np.array([200.0, 0, 0]), np.zeros(3), scene.plate_planform(), 0.19)
    with pytest.raises(scene.SceneError, match=r"passes 0\.001 m from receiver 0 at t = 0\.5"):
        sim.check_clearance(sc0, 2.0)
    ok = scene.Scene(sc0.tx_pos_m, sc0.tx_vel_mps, sc0.rx_pos_m, np.array([-100.0, 12.0, 0.0]),
                     sc0.target_vel_mps, sc0.target_acc_mps2, sc0.planform, 0.19)
    sim.check_clearance(ok, 2.0)
