"""Scenario files: every bad input named precisely; derived keys do what they say."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline import config as C

from conftest import SCENARIOS

BASE = (SCENARIOS / "paper_table3.toml").read_text()


def test_bundled_scenarios_load():
    for f in SCENARIOS.glob("*.toml"):
        sc = C.load(f)
        assert sc.tx_pos_m.shape[1] == 3 and sc.rx_pos_m.shape[1] == 3


def test_table3_interpretation(table3):
    """Table 3 as documented in the file: 7000 m up, 350 m/s and 50 m/s^2 along the
    receivers' line, in the plane of the satellites (paper section 4)."""
    from fsrsim.estimators import plane_basis

    sc = table3
    o, ex, ey = (x[0] for x in plane_basis(sc.rx_pos_m[None], sc.tx_pos_m[None]))
    p, v, a = map(np.array, (sc.target_pos_m, sc.target_vel_mps, sc.target_acc_mps2))
    assert p[2] == pytest.approx(7000.0, abs=1e-9)
    assert np.linalg.norm(v) == pytest.approx(350.0, rel=1e-12)
    assert np.linalg.norm(a) == pytest.approx(50.0, rel=1e-12)
    n = np.cross(ex, ey)
    assert abs((p - o) @ n) < 1e-9 and abs(v @ n) < 1e-9 and abs(a @ n) < 1e-9
    assert np.allclose(v / 350.0, ex, atol=1e-12)


@pytest.mark.parametrize("edit, words", [
    (("duration_s = 10.0", "duration_s = -1.0"), ["[scenario]", "duration_s", "positive",
                                                   "-1.0"]),
    (("duration_s = 10.0", "duration_s = nan"), ["duration_s", "finite", "nan"]),
    (("duration_s = 10.0", "duration_s = inf"), ["duration_s", "finite"]),
    (("duration_s = 10.0", 'duration_s = "ten"'), ["duration_s", "expected a number",
                                                    "string 'ten'"]),
    (("receiver_pos_m = 5.0", "receiver_pos_m = -5.0"), ["[errors]", "receiver_pos_m",
                                                         ">= 0", "-5.0"]),
    (("seed = 1", "seed = 1\ncolour = 3"), ["[scenario]", "unknown key 'colour'"]),
    (('[estimate]\nmethod = "paper"', '[estimate]\nmethod = "magic"'),
     ["[estimate]", "method", "one of", "'magic'"]),
    (("pos_m = [0.0, 0.0, 0.0]", "pos_m = [0.0, 0.0]"), ["[receiver 0]", "pos_m",
                                                         "array of 3", "array of 2"]),
    (("length_m = 40.0", "length_m = 0.0"), ["[target.part 0]", "length_m", "positive"]),
    (('id = "R2"', 'id = "R1"'), ["[[receiver]]", "unique", "R1"]),
    (("[scenario]", "[scenario"), ["malformed TOML"]),
    (("[errors]", "[erors]"), ["unknown table [erors]"]),
])
def test_bad_scenarios_are_named(edit, words):
    text = BASE.replace(*edit, 1)
    assert text != BASE
    with pytest.raises(C.ConfigError) as exc:
        C.loads(text, "s.toml")
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))


def test_receiver_on_satellite():
    text = BASE.replace("pos_m = [800.0, 800.0, -10.0]", "pos_m = [100e3, 200e3, 20200e3]")
    with pytest.raises(C.ConfigError, match="on top of transmitter 'T1'"):
        C.loads(text)


def test_overrides_and_derived_keys(table3):
    sc = C.loads(BASE, overrides=[("errors.crossing_time_s", "1e-3"),
                                  ("receiver.1.pos_m", "[1.0, 2.0, 3.0]"),
                                  ("geometry.rx_spacing_m", "1000.0"),
                                  ("target.speed_mps", "500"),
                                  ("target.acceleration_mps2", "10"),
                                  ("target.height_m", "3000")])
    assert sc.errors["crossing_time_s"] == 1e-3
    d = np.linalg.norm(np.diff(sc.rx_pos_m, axis=0), axis=1)
    assert d.mean() == pytest.approx(1000.0)
    assert np.linalg.norm(sc.target_vel_mps) == pytest.approx(500.0)
    assert np.linalg.norm(sc.target_acc_mps2) == pytest.approx(10.0)
    assert sc.target_pos_m[2] == pytest.approx(3000.0)
    # the height moves the target inside the baselines' plane (Table 3 stays coplanar)
    from fsrsim.estimators import plane_basis

    sc2 = C.loads(BASE, overrides=[("target.height_m", "2000")])
    o, ex, ey = (x[0] for x in plane_basis(sc2.rx_pos_m[None], sc2.tx_pos_m[None]))
    assert abs((np.array(sc2.target_pos_m) - o) @ np.cross(ex, ey)) < 1e-9
    sc3 = C.loads(BASE, overrides=[("geometry.tx_spacing_m", "500e3")])
    assert np.linalg.norm(sc3.tx_pos_m[1] - sc3.tx_pos_m[0]) == pytest.approx(500e3)
    with pytest.raises(C.ConfigError, match="errors.receiver_pos_m|receiver_pos_m"):
        C.loads(BASE, overrides=[("errors.receiver_pos_m", "-1")])
    with pytest.raises(C.ConfigError, match="unknown table 'nope'"):
        C.loads(BASE, overrides=[("nope.x", "1")])
    with pytest.raises(C.ConfigError, match="no element"):
        C.loads(BASE, overrides=[("receiver.7.pos_m", "[0, 0, 0]")])


toml_values = st.one_of(st.integers(-10, 10), st.floats(allow_nan=True, allow_infinity=True),
                        st.text(max_size=5), st.booleans(),
                        st.lists(st.floats(-1e3, 1e3), max_size=4))


@settings(max_examples=150, deadline=None)
@given(table=st.sampled_from(["scenario", "errors", "target", "signal", "estimate"]),
       key=st.sampled_from(["duration_s", "seed", "name", "crossing_time_s", "pos_m",
                            "vel_mps", "cn0_dbhz", "method", "bogus"]),
       value=toml_values)
def test_parser_never_crashes(table, key, value):
    """Any value of any type under any key gives a Scenario or a ConfigError, nothing else."""
    import tomllib

    raw = tomllib.loads(BASE)
    raw.setdefault(table, {})[key] = value
    try:
        sc = C.from_dict(raw, "h.toml")
    except C.ConfigError as exc:
        assert "h.toml" in str(exc)
        return
    assert math.isfinite(sc.duration_s) and sc.duration_s > 0


def test_geodetic_stations_to_enu():
    """Receivers by latitude, longitude and height, a satellite by ECEF: converted to the
    local ENU frame (pymap3d) about the first receiver. Independent truths: 1000 m of
    meridional arc north (radius of curvature M = a(1-e^2)/(1-e^2 sin^2)^1.5) at height h is
    (M + h) sin(dphi) North and sinks (M + h)(1 - cos dphi) below the tangent plane; the
    satellite's ENU is the textbook rotation of its ECEF offset from the origin."""
    import numpy as np

    a, e2 = 6378137.0, 6.69437999014e-3
    lat0, lon0, h0 = 30.5, 114.3, 20.0
    phi = np.radians(lat0)
    M = a * (1 - e2) / (1 - e2 * np.sin(phi) ** 2) ** 1.5
    N = a / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    dlat = np.degrees(1000.0 / M)
    lam = np.radians(lon0)
    o = np.array([(N + h0) * np.cos(phi) * np.cos(lam), (N + h0) * np.cos(phi) * np.sin(lam),
                  (N * (1 - e2) + h0) * np.sin(phi)])
    Rm = np.array([[-np.sin(lam), np.cos(lam), 0],
                   [-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)],
                   [np.cos(phi) * np.cos(lam), np.cos(phi) * np.sin(lam), np.sin(phi)]])
    enu_sat = np.array([3e6, -4e6, 2.0e7])
    ecef_sat = o + Rm.T @ enu_sat
    assert "pos_m = [100e3, 200e3, 20200e3]" in BASE
    text = BASE.replace("pos_m = [100e3, 200e3, 20200e3]",
                        f"ecef_m = [{float(ecef_sat[0])!r}, {float(ecef_sat[1])!r}, {float(ecef_sat[2])!r}]").replace('''[[receiver]]
id = "R1"
pos_m = [0.0, 0.0, 0.0]''', f'''[[receiver]]
id = "R1"
lla = [{lat0}, {lon0}, {h0}]''').replace('''[[receiver]]
id = "R2"
pos_m = [400.0, 400.0, 10.0]''', f'''[[receiver]]
id = "R2"
lla = [{float(lat0 + dlat)!r}, {lon0}, {h0}]''')
    sc = C.loads(text, "geo.toml")
    np.testing.assert_allclose(sc.rx_pos_m[0], 0.0, atol=1e-6)
    dphi = 1000.0 / M  # on the meridian at height h0 the radius is M + h0
    np.testing.assert_allclose(sc.rx_pos_m[1], [0.0, (M + h0) * np.sin(dphi),
                                                -(M + h0) * (1 - np.cos(dphi))], atol=2e-3)
    # (2 mm: M itself changes along the arc, by 1e-6 relative, which the truth ignores)
    np.testing.assert_allclose(sc.tx_pos_m[0], enu_sat, atol=1e-3)
    with pytest.raises(C.ConfigError, match="exactly one of 'pos_m'"):
        C.loads(text.replace('lla = [30.5', 'pos_m = [0.0, 0, 0]\nlla = [30.5'), "g.toml")
    with pytest.raises(C.ConfigError, match="needs the ENU origin"):
        C.loads(text.replace(f'lla = [{lat0}, {lon0}, {h0}]', 'pos_m = [0.0, 0.0, 0.0]')
                .replace(f'lla = [{float(lat0 + dlat)!r}, {lon0}, {h0}]', 'pos_m = [1.0, 0, 0]'),
                "g.toml")


def test_sweep_values_keep_integers():
    """--sweep values written as integers stay integers, so an integer key (scenario.seed)
    can be swept (it was refused: every value was a float); a float key takes them too."""
    import tomllib

    from pipeline.config import load, parse_sweep
    from pipeline.montecarlo import sweep_scenarios

    assert parse_sweep("scenario.seed=1, 2") == ("scenario.seed", [1, 2])
    key, vals = parse_sweep("errors.receiver_pos_m=0,2.5")
    assert vals == [0, 2.5] and isinstance(vals[0], int)
    base = load(SCENARIOS / "paper_table3.toml")
    raw = tomllib.loads(base.text)
    _, scs = sweep_scenarios(base, raw, ("scenario.seed", [3, 4]))
    assert [s.seed for s in scs] == [3, 4]
    _, scs = sweep_scenarios(base, raw, ("errors.receiver_pos_m", [0, 2.5]))
    assert [s.errors["receiver_pos_m"] for s in scs] == [0.0, 2.5]


def test_override_errors_name_the_override_and_planform_replaces_parts():
    """A mistake in --set is the override's, not the file's: the message says so (it had
    named only the file), and an unknown key's hint lists the derived keys of its table;
    --set target.planform replaces a file's [[target.part]] tables (it was refused: there
    was no way to switch from the command line)."""
    from pipeline.config import ConfigError, load, loads

    src = SCENARIOS / "paper_table3.toml"
    with pytest.raises(ConfigError, match=r"from --set target\.speed: .* itself is valid") as e:
        load(src, [("target.speed", "300")])
    assert "target.speed_mps" in str(e.value)
    bad = src.read_text().replace("crossing_time_s = 300e-6", "crossing_time_s = -1.0")
    with pytest.raises(ConfigError) as e:  # the file's own fault, whatever the override
        loads(bad, "bad.toml", [("scenario.seed", "3")])
    assert "crossing_time_s" in str(e.value) and "itself is valid" not in str(e.value)
    sc = load(src, [("target.planform", '"a320"')])
    assert sc.parts == () and sc.target_planform == "a320"
    assert load(src).parts  # (the file itself: its plate)


def test_a_bad_sweep_key_is_named_as_the_sweeps():
    """An unknown key given to --sweep is named as --sweep's (it had said "from --set"),
    and a bad --set beside a good sweep is still named as --set's."""
    import dataclasses
    import tomllib

    from pipeline.config import ConfigError, load
    from pipeline.montecarlo import sweep_scenarios

    src = SCENARIOS / "paper_table3.toml"
    base = load(src)
    raw = tomllib.loads(base.text)
    with pytest.raises(ConfigError, match=r"unknown key 'bogus'.*from --sweep errors\.bogus: "
                       r"the scenario without it is valid"):
        sweep_scenarios(base, raw, ("errors.bogus", [1.0, 2.0]))
    # an unknown table too (it had said only "override 'nope.key': unknown table 'nope'")
    with pytest.raises(ConfigError, match=r"unknown table 'nope' \(from --sweep nope\.key\)"):
        sweep_scenarios(base, raw, ("nope.key", [1.0, 2.0]))
    with pytest.raises(ConfigError, match=r"from --set target\.speed: .* itself is valid"):
        sweep_scenarios(dataclasses.replace(base, overrides=(("target.speed", "300"),)),
                        raw, ("errors.crossing_time_s", [1e-4, 2e-4]))


def test_an_element_of_a_vector_names_the_vector():
    """--set transmitter.0.pos_m.0=5 had suggested the meaningless key 'transmitter.0.0';
    the message now says the vector is set whole (an array of tables still asks for an
    element)."""
    from pipeline.config import ConfigError, load

    src = SCENARIOS / "paper_table3.toml"
    with pytest.raises(ConfigError, match=r"'transmitter\.0\.pos_m' is a vector; set it "
                                          r"whole, e\.g\. transmitter\.0\.pos_m=\[x, y, z\]"):
        load(src, [("transmitter.0.pos_m.0", "5")])
    with pytest.raises(ConfigError, match=r"name an element, e\.g\. 'transmitter\.0\.pos_m'"):
        load(src, [("transmitter.pos_m", "5")])


def test_sweep_value_twice_and_a_string_in_a_vector_are_named():
    """--sweep with a value twice is refused (a point run twice is a typo, as on boundmap's
    axes), and a vector holding a string shows its elements ("array of 3" alone had hidden
    the string)."""
    from pipeline.config import ConfigError, parse_sweep

    assert parse_sweep("errors.crossing_time_s=1e-4,2e-4")[1] == [1e-4, 2e-4]
    with pytest.raises(ConfigError, match="given twice"):
        parse_sweep("errors.crossing_time_s=1e-4,0.0001")
    with pytest.raises(ConfigError, match=r"found array of 3 \['a', 2, 3\]"):
        C.load(SCENARIOS / "paper_run.toml", [("target.pos_m", '["a", 2, 3]')])


@pytest.mark.parametrize("key, value, words", [
    ("target.pos_m", "[-1e300, 0, 7000]", ["[target] key 'pos_m'", "beyond 1e+12"]),
    ("target.acc_mps2", "[1e154, 0, 0]", ["acc_mps2", "beyond 1e+12"]),
    ("target.vel_mps", "[3e8, 0, 0]", ["vel_mps", "speed 3e+08", "at most 20000"]),
    ("target.acc_mps2", "[2000, 0, 0]", ["acc_mps2", "acceleration 2000"]),
    ("errors.crossing_time_s", "1e9", ["crossing_time_s", "at most 1e+06 s"]),
    ("transmitter.0.pos_m", "[0, 0, 1e300]", ["[transmitter 0] key 'pos_m'", "beyond"]),
    ("scenario.name", '"a\\u0000b"', ["key 'name'", "control characters"]),
    ("geometry.tx_spacing_m", "1e300", ["tx_spacing_m", "beyond"]),
    ("target.speed_mps", "1e11", ["target.speed_mps", "at most 20000"]),
    ("target.acceleration_mps2", "5000", ["target.acceleration_mps2", "at most 1000"]),
])
def test_values_no_scenario_holds_are_refused_naming_the_key(key, value, words):
    """A review fuzzing --set (session 17): each of these had passed the scenario's checks
    and failed later with exit 1 and nothing named (a non-finite spline, an overflow to int,
    "the window holds fewer than 2 samples", an SVD that did not converge, an HDF5 string
    with a NUL), or run on with overflow warnings. Each is now a ConfigError naming the key."""
    with pytest.raises(C.ConfigError) as exc:
        C.loads(BASE, "s.toml", overrides=[(key, value)])
    for w in words:
        assert w in str(exc.value), (w, str(exc.value))
