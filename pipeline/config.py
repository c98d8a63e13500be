"""Scenario files (TOML, DESIGN.md section 7) read into typed, frozen configuration objects.

Every key is declared once below (``SPEC``) with its kind, default, units and doc; unknown
keys, wrong types, NaN or infinite numbers and out-of-range values are refused with a
``ConfigError`` that names the file, the table, the key, what was expected and what was
found (exit code 2).

Overrides (``--set KEY=VALUE``, ``--sweep KEY=V1,V2``) use dotted keys: ``errors.crossing_time_s``,
``transmitter.1.pos_m`` (0-based index into an array of tables). Values are TOML values.

Derived keys (overrides and sweeps only; not allowed in a file), applied after the file's
own keys, in the order given:

``geometry.rx_spacing_m``   scales every receiver's offset from the first receiver so that
                            the mean distance between consecutive receivers is the value.
``geometry.tx_spacing_m``   the same for the transmitters (positions at t = 0).
``target.height_m``         moves the target's t = 0 position along the y axis of the
                            baselines' plane (``fsrsim.estimators.plane_basis``; nearly Up for
                            high satellites) until its Up coordinate is the value, so a target
                            in that plane stays in it. Velocity and acceleration unchanged.
``target.speed_mps``        scales the velocity to this magnitude, direction unchanged.
``target.acceleration_mps2`` sets the acceleration's magnitude, direction unchanged (along
                            the velocity if the acceleration was zero).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REQUIRED = object()
SIGNALS = ("gps-l1ca", "bds-b1i", "bds-b3i")
FIDELITIES = ("correlator", "sample")
METHOD_NAMES = ("paper", "wls", "gls", "mlplane", "line3d", "ml3d")
MODEL_NAMES = ("ca", "cv", "auto")


class ConfigError(ValueError):
    """A scenario file or override is invalid (exit code 2)."""


@dataclass(frozen=True)
class Key:
    name: str
    kind: str  # str | int | float | vec3 | vec2
    default: object = REQUIRED
    units: str = "1"
    doc: str = ""
    check: str = ""  # positive | nonneg | prob | choice
    choices: tuple = ()


SPEC = {
    "scenario": [
        Key("name", "str", "unnamed", doc="name of the scenario"),
        Key("seed", "int", 1, doc="root seed of every random stream", check="nonneg"),
        Key("duration_s", "float", REQUIRED, "s", "simulated span, t = 0 .. duration_s",
            "positive"),
        Key("origin_lla", "vec3", None, "deg, deg, m", "geodetic origin (latitude, longitude, "
            "height above the WGS84 ellipsoid) of the local ENU frame, for stations given by "
            "'lla' or 'ecef_m' (default: the first receiver's 'lla')"),
    ],
    "signal": [
        Key("name", "str", "gps-l1ca", doc="GNSS signal", check="choice", choices=SIGNALS),
        Key("cn0_dbhz", "float", 45.0, "dB-Hz", "carrier-to-noise density of the direct signal"),
        Key("t_int_s", "float", 1e-3, "s", "coherent integration of the correlator", "positive"),
        Key("fidelity", "str", "correlator", doc="simulation fidelity", check="choice",
            choices=FIDELITIES),
        Key("sample_rate_hz", "float", None, "Hz", "sample rate (the sampled code's "
            "correlation at both fidelities; default: 4.092e6, at sample fidelity and in fsr "
            "record twice the chip rate when that is higher, 20.46e6 for bds-b3i)",
            "positive"),
    ],
    "transmitter": [
        Key("id", "str", REQUIRED, doc="name of the transmitter (satellite)"),
        Key("pos_m", "vec3", None, "m", "position at t = 0, local ENU (or give 'ecef_m')"),
        Key("vel_mps", "vec3", (0.0, 0.0, 0.0), "m/s", "straight-line velocity, ENU"),
        Key("ecef_m", "vec3", None, "m", "position at t = 0 in ECEF (WGS84), instead of pos_m"),
        Key("ecef_vel_mps", "vec3", None, "m/s", "velocity in ECEF, instead of vel_mps"),
        Key("prn", "int", 0, doc="PRN of the spreading code (sample fidelity) and of the data "
            "structure (BeiDou GEO); 0: the transmitter's position in the list, from 1",
            check="nonneg"),
        Key("cn0_dbhz", "float", None, "dB-Hz", "C/N0 of this satellite (default: "
            "[signal] cn0_dbhz)"),
    ],
    "receiver": [
        Key("id", "str", REQUIRED, doc="name of the receiver"),
        Key("pos_m", "vec3", None, "m", "position, local ENU (or give 'lla')"),
        Key("lla", "vec3", None, "deg, deg, m", "geodetic position (latitude, longitude, "
            "height above the WGS84 ellipsoid), instead of pos_m"),
    ],
    "target": [
        Key("pos_m", "vec3", REQUIRED, "m", "position at t = 0"),
        Key("vel_mps", "vec3", REQUIRED, "m/s", "velocity at t = 0"),
        Key("acc_mps2", "vec3", (0.0, 0.0, 0.0), "m/s^2", "constant acceleration"),
        Key("planform", "str", "a320", doc="named planform, used when no [[target.part]] is "
            "given", check="choice", choices=("a320", "plate-40x5")),
    ],
    "target.part": [
        Key("length_m", "float", None, "m", "rectangle length along the velocity", "positive"),
        Key("width_m", "float", None, "m", "rectangle width across it", "positive"),
        Key("offset_m", "vec2", (0.0, 0.0), "m", "along, across offset from the reference point"),
        Key("vertices_m", "vec2list", None, "m", "a convex polygon instead of a rectangle: "
            "[[along, across], ...] from the reference point (shifted by offset_m)"),
    ],
    "errors": [
        Key("crossing_time_s", "float_or_matrix", 0.0, "s", "1-sigma crossing-time error: "
            "one number, or an n_tx x n_rx array (row per transmitter) of per-crossing sigmas",
            "nonneg"),
        Key("receiver_pos_m", "float", 0.0, "m", "1-sigma receiver position error per axis",
            "nonneg"),
        Key("transmitter_pos_m", "float", 0.0, "m",
            "1-sigma transmitter position error per axis", "nonneg"),
    ],
    "estimate": [
        Key("method", "str", "paper", doc="estimator", check="choice", choices=METHOD_NAMES),
        Key("model", "str", "ca", doc="motion model", check="choice", choices=MODEL_NAMES),
        Key("alpha", "float", 0.01, doc="false-alarm level of the model-selection test",
            check="prob"),
    ],
    "montecarlo": [
        Key("trials", "int", 1000, doc="trials per sweep point", check="positive"),
        Key("chunk_trials", "int", 4096, doc="trials per random-stream chunk (results depend "
            "on it, not on the number of workers)", check="positive"),
        Key("signal_chunk_trials", "int", 8, doc="trials per chunk of the signal-level "
            "Monte Carlo (each simulates, detects and estimates)", check="positive"),
    ],
}
ARRAY_TABLES = ("transmitter", "receiver")
OPTIONAL_TABLES = ("signal", "errors", "estimate", "montecarlo")
DERIVED_KEYS = {
    "geometry.rx_spacing_m": "mean distance between consecutive receivers (m)",
    "geometry.tx_spacing_m": "mean distance between consecutive transmitters (m)",
    "target.height_m": "target Up coordinate at t = 0, moved in the baselines' plane (m)",
    "target.speed_mps": "target speed at t = 0 (m/s)",
    "target.acceleration_mps2": "magnitude of the target acceleration (m/s^2)",
}


@dataclass(frozen=True)
class Station:
    id: str
    pos_m: tuple
    vel_mps: tuple = (0.0, 0.0, 0.0)
    prn: int = 0
    cn0_dbhz: float | None = None


@dataclass(frozen=True)
class Part:
    length_m: float | None = None
    width_m: float | None = None
    offset_m: tuple = (0.0, 0.0)
    vertices_m: tuple | None = None

    def vertices(self):
        """Counter-clockwise or clockwise vertices (M, 2), (along, across), m."""
        from fsrsim.scene import rect_vertices

        if self.vertices_m is not None:
            return np.array(self.vertices_m, float) + np.array(self.offset_m, float)
        return rect_vertices(self.length_m, self.width_m, self.offset_m)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. SI units; positions local ENU (m)."""

    name: str
    seed: int
    duration_s: float
    signal: dict
    transmitters: tuple
    receivers: tuple
    target_pos_m: tuple
    target_vel_mps: tuple
    target_acc_mps2: tuple
    parts: tuple
    target_planform: str
    errors: dict
    estimate: dict
    montecarlo: dict
    source: str = "<string>"
    text: str = ""
    overrides: tuple = ()
    origin_lla: tuple | None = None

    # arrays -----------------------------------------------------------------
    @property
    def tx_pos_m(self):
        return np.array([s.pos_m for s in self.transmitters], float)

    @property
    def tx_vel_mps(self):
        return np.array([s.vel_mps for s in self.transmitters], float)

    @property
    def rx_pos_m(self):
        return np.array([s.pos_m for s in self.receivers], float)

    @property
    def tx_id(self):
        return tuple(s.id for s in self.transmitters)

    @property
    def rx_id(self):
        return tuple(s.id for s in self.receivers)

    def network(self):
        from fsrsim.montecarlo import Network

        return Network(self.tx_pos_m, self.tx_vel_mps, self.rx_pos_m, self.tx_id, self.rx_id)

    def target(self):
        from fsrsim.montecarlo import Target

        return Target(np.array(self.target_pos_m, float), np.array(self.target_vel_mps, float),
                      np.array(self.target_acc_mps2, float))

    def error_model(self):
        from fsrsim.montecarlo import Errors

        ct = np.broadcast_to(np.array(self.errors["crossing_time_s"], float),
                             (len(self.transmitters), len(self.receivers))).copy()
        return Errors(ct, self.errors["receiver_pos_m"], self.errors["transmitter_pos_m"])

    def planform(self):
        """The target's planform (``fsrsim.scene.Planform``): the parts, or the named one."""
        from fsrsim import scene

        if self.parts:
            return scene.make_planform([p.vertices() for p in self.parts])
        return scene.PLANFORMS[self.target_planform]()

    def scene(self):
        """The 3-D scene (``fsrsim.scene.Scene``) at this scenario's signal's wavelength."""
        from fsrsim import scene, signals

        try:
            return scene.Scene(self.tx_pos_m, self.tx_vel_mps, self.rx_pos_m,
                               np.array(self.target_pos_m, float),
                               np.array(self.target_vel_mps, float),
                               np.array(self.target_acc_mps2, float), self.planform(),
                               signals.get(self.signal["name"]).wavelength_m)
        except scene.SceneError as exc:
            raise ConfigError(f"{self.source}: {exc}") from None

    def sim_spec(self, fidelity=None, truth_field=False):
        """What ``fsrsim.simulate.simulate`` needs, validated (ConfigError otherwise)."""
        from fsrsim import simulate

        sg = self.signal
        fid = fidelity or sg["fidelity"]
        spec = simulate.SimSpec(
            signal=sg["name"],
            cn0_dbhz=tuple(sg["cn0_dbhz"] if s.cn0_dbhz is None else s.cn0_dbhz
                           for s in self.transmitters),
            prn=default_prns(sg["name"], [s.prn for s in self.transmitters]),
            t_int_s=sg["t_int_s"], duration_s=self.duration_s, seed=self.seed,
            fidelity=fid, sample_rate_hz=_sample_rate(sg, fid),
            truth_field=truth_field)
        try:
            simulate.check_spec(spec)
        except (ValueError, OverflowError) as exc:
            raise ConfigError(f"{self.source}: {exc}") from None
        v, a = np.array(self.target_vel_mps), np.array(self.target_acc_mps2)
        # the smallest speed over [0, duration]: |v + a t| at t* = -v.a / |a|^2, clipped
        ts = 0.0 if not a.any() else float(np.clip(-(v @ a) / (a @ a), 0.0, self.duration_s))
        vmin = float(np.linalg.norm(v + a * ts))
        if vmin < 1e-3:
            what = "is zero" if ts == 0.0 else f"passes through zero at t = {ts:.6g} s"
            raise ConfigError(f"{self.source}: [target] keys 'vel_mps', 'acc_mps2': the "
                              f"velocity {what}, so the planform has no orientation there")
        return spec

    def resolved(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("text")
        return d

    def resolved_json(self) -> str:
        return json.dumps(self.resolved(), sort_keys=True, indent=1)


# ------------------------------------------------------------------------------ parsing


def _describe(v):
    if isinstance(v, bool):
        return f"boolean {v}"
    if isinstance(v, (int, float)):
        return f"{type(v).__name__} {v!r}"
    if isinstance(v, str):
        return f"string {v!r}"
    if isinstance(v, list):  # (its elements, briefly: "array of 3" alone hid a string in it)
        inner = ", ".join(_describe(x) if isinstance(x, (list, dict)) else repr(x)
                          for x in v[:4])
        return f"array of {len(v)} [{inner}{', ...' if len(v) > 4 else ''}]"
    if isinstance(v, dict):
        return "table"
    return type(v).__name__


def _value(src, table, key: Key, v):
    where = f"{src}: [{table}] key '{key.name}'"

    def bad(expected):
        return ConfigError(f"{where}: expected {expected}, found {_describe(v)}")

    def num(x, expected):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise bad(expected)
        if not math.isfinite(x):
            raise ConfigError(f"{where}: expected a finite number, found {x!r}")
        if abs(x) > MAX_ABS_VALUE:  # (1e300 m, 1e154 m/s^2 had passed here and failed
            raise ConfigError(f"{where}: {x!r} is beyond {MAX_ABS_VALUE:g} in {key.units} "
                              "(no scenario quantity is this large)")  # later, exit 1)
        return float(x)

    if key.kind == "str":
        if not isinstance(v, str):
            raise bad("a string")
        if any(ord(ch) < 32 for ch in v):  # (a NUL had failed the HDF5 write, exit 1)
            raise ConfigError(f"{where}: expected a string without control characters, "
                              f"found {v!r}")
        if key.check == "choice" and v not in key.choices:
            raise ConfigError(f"{where}: expected one of {', '.join(key.choices)}, "
                              f"found {v!r}")
        return v
    if key.kind == "float_or_matrix" and isinstance(v, list):
        if not v or not all(isinstance(r, list) and r and len(r) == len(v[0]) for r in v):
            raise bad(f"a number or a rectangular array of arrays of numbers in {key.units}")
        rows = tuple(tuple(num(x, f"numbers in {key.units}") for x in r) for r in v)
        if key.check == "nonneg" and any(x < 0 for r in rows for x in r):
            raise ConfigError(f"{where}: expected values >= 0, found a negative one")
        return rows
    if key.kind == "float_or_matrix":
        key = dataclasses.replace(key, kind="float")
    if key.kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise bad("an integer")
        out = v
    elif key.kind == "float":
        out = num(v, f"a number in {key.units}")
    elif key.kind == "vec2list":
        want = f"an array of at least 3 [along, across] pairs in {key.units}"
        if not isinstance(v, list) or len(v) < 3 or not all(
                isinstance(p, list) and len(p) == 2 for p in v):
            raise bad(want)
        return tuple(tuple(num(x, want) for x in p) for p in v)
    else:
        n = 3 if key.kind == "vec3" else 2
        if not isinstance(v, list) or len(v) != n:
            raise bad(f"an array of {n} numbers in {key.units}")
        return tuple(num(x, f"an array of {n} numbers in {key.units}") for x in v)
    if key.check == "positive" and not out > 0:
        raise ConfigError(f"{where}: expected a positive value, found {out!r}")
    if key.check == "nonneg" and not out >= 0:
        raise ConfigError(f"{where}: expected a value >= 0, found {out!r}")
    if key.check == "prob" and not 0 < out < 1:
        raise ConfigError(f"{where}: expected a value between 0 and 1, found {out!r}")
    return out


def _table(src, name, spec, raw, allow_sub=()):
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: [{name}] expected a table, found {_describe(raw)}")
    known = {k.name for k in spec} | set(allow_sub)
    for k in raw:
        if k not in known:
            derived = sorted(d for d in DERIVED_KEYS if d.startswith(name + "."))
            raise ConfigError(f"{src}: [{name}] unknown key '{k}' (known: "
                              f"{', '.join(sorted(known))}" + (
                                  f"; derived, for --set / --sweep only: {', '.join(derived)}"
                                  if derived else "") + ")")
    out = {}
    for key in spec:
        if key.name in raw:
            out[key.name] = _value(src, name, key, raw[key.name])
        elif key.default is REQUIRED:
            raise ConfigError(f"{src}: [{name}] missing required key '{key.name}' "
                              f"({key.doc}, {key.units})")
        else:
            out[key.name] = key.default
    return out


STATION_SIGMA = Key("pos_sigma_m", "float", 0.0, "m", "1-sigma per axis of this station's "
                    "position (a stations file for fsr ingest; a scenario states [errors])",
                    "nonneg")


def pop_station_sigmas(src, raw, t):
    """The ``pos_sigma_m`` of each [[t]] table of a stations file (0 where not given),
    validated, and raw without them (for `station_tables`)."""
    arr = raw.get(t, [])
    if not isinstance(arr, list):
        return [], raw
    sig, tables = [], []
    for i, a in enumerate(arr):
        if isinstance(a, dict) and STATION_SIGMA.name in a:
            a = dict(a)
            sig.append(_value(src, f"{t} {i}", STATION_SIGMA, a.pop(STATION_SIGMA.name)))
        else:
            sig.append(0.0)
        tables.append(a)
    return sig, dict(raw, **{t: tables})


def station_tables(src, raw, t, required, origin=None,
                   origin_hint="[scenario] origin_lla, or a receiver given by 'lla'",
                   also_known=()):
    """The validated [[t]] tables ('transmitter' or 'receiver') of raw, with unique ids and
    positions in local ENU: given as ``pos_m``, or geodetic (receivers: ``lla``; satellites:
    ``ecef_m``, ``ecef_vel_mps``) converted by pymap3d about ``origin`` (lat, lon, h; default
    the first receiver's ``lla``). origin_hint: where the origin comes from, for the
    message when it is missing; also_known: keys the caller took out before (listed among
    the known ones in an unknown key's message)."""
    arr = raw.get(t, [])
    if not isinstance(arr, list) or (required and not arr):
        want = "at least one table" if required else "an array of tables"
        raise ConfigError(f"{src}: [[{t}]] expected {want}, found {_describe(arr)}")
    items = [_table(src, f"{t} {i}", SPEC[t], a, allow_sub=also_known)
             for i, a in enumerate(arr)]
    ids = [it["id"] for it in items]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ConfigError(f"{src}: [[{t}]] key 'id': expected unique ids, found "
                          f"{', '.join(dup)} more than once")
    from .h5io import id_is_bad

    for i, it in enumerate(items):  # ('/' would nest the detections file's /maps groups,
        v = it["id"]  # ',' break --pair TX,RX)
        if id_is_bad(v):
            raise ConfigError(f"{src}: [{t} {i}] key 'id': expected a name without '/' or "
                              f"',', found {v!r}")
    geo = "lla" if t == "receiver" else "ecef_m"
    if origin is None:
        rx = [a for a in raw.get("receiver", []) if isinstance(a, dict) and "lla" in a]
        if rx:
            origin = _value(src, "receiver", next(k for k in SPEC["receiver"]
                                                  if k.name == "lla"), rx[0]["lla"])
    for i, it in enumerate(items):
        where = f"{src}: [{t} {i}]"
        if (it["pos_m"] is None) == (it[geo] is None):
            raise ConfigError(f"{where}: give exactly one of 'pos_m' (local ENU) and '{geo}'")
        if it[geo] is not None:
            if origin is None:
                raise ConfigError(f"{where}: key '{geo}' needs the ENU origin: "
                                  f"{origin_hint}")
            it["pos_m"] = _to_enu(where, geo, it[geo], origin)
        it.pop(geo)
        if t == "transmitter":
            ev = it.pop("ecef_vel_mps")
            if ev is not None:
                if it["vel_mps"] != (0.0, 0.0, 0.0):
                    raise ConfigError(f"{where}: give either 'vel_mps' or 'ecef_vel_mps'")
                import pymap3d

                lat0, lon0, _ = origin if origin is not None else (None, None, None)
                if lat0 is None:
                    raise ConfigError(f"{where}: key 'ecef_vel_mps' needs the ENU origin")
                it["vel_mps"] = tuple(float(x) for x in pymap3d.ecef2enuv(*ev, lat0, lon0))
            speed = float(np.linalg.norm(it["vel_mps"]))
            if speed > MAX_TX_SPEED_MPS:
                raise ConfigError(f"{where}: speed {speed:.4g} m/s, faster than any "
                                  f"satellite (GNSS about 3.9 km/s; at most "
                                  f"{MAX_TX_SPEED_MPS:g} m/s here)")
    return items


MAX_TX_SPEED_MPS = 2e4
MAX_ABS_VALUE = 1e12  # any scenario number (m, m/s, s, ...): 40 000 x a GNSS orbit's radius
MAX_TARGET_SPEED_MPS = 2e4  # the target's speed (an aircraft's or missile's: km/s at most)
MAX_TARGET_ACC_MPS2 = 1e3  # and its acceleration (100 g)


def _check_target_motion(where, vel_mps, acc_mps2):
    """Refuse a target faster or more accelerated than any aircraft; where(key) names the
    offending key (the table's, or a derived key's: 3e8 m/s had failed fsr crlb, exit 1)."""
    for key, v, lim, what in (("vel_mps", vel_mps, MAX_TARGET_SPEED_MPS, "speed"),
                              ("acc_mps2", acc_mps2, MAX_TARGET_ACC_MPS2, "acceleration")):
        mag = float(np.linalg.norm(v))
        if mag > lim:
            raise ConfigError(f"{where(key)}: {what} {mag:.4g}, beyond any aircraft's (at "
                              f"most {lim:g} here)")


def _to_enu(where, geo, v, origin):
    import pymap3d

    lat0, lon0, h0 = origin
    if not (-90 <= lat0 <= 90):
        raise ConfigError(f"{where}: origin latitude {lat0} outside [-90, 90] degrees")
    if geo == "lla":
        lat, lon, h = v
        if not (-90 <= lat <= 90):
            raise ConfigError(f"{where}: key 'lla': latitude {lat} outside [-90, 90] degrees")
        e, n, u = pymap3d.geodetic2enu(lat, lon, h, lat0, lon0, h0)
    else:
        e, n, u = pymap3d.ecef2enu(*v, lat0, lon0, h0)
    return (float(e), float(n), float(u))


def from_dict(raw: dict, src="<string>", text="", overrides=()) -> Scenario:
    known = set(SPEC) - {"target.part"}
    for t in raw:
        if t not in known:
            raise ConfigError(f"{src}: unknown table [{t}] (known: {', '.join(sorted(known))})")
    for t in ("scenario", "target", *ARRAY_TABLES):
        if t not in raw:
            shown = f"[[{t}]]" if t in ARRAY_TABLES else f"[{t}]"
            raise ConfigError(f"{src}: missing table {shown}")
    sc = _table(src, "scenario", SPEC["scenario"], raw["scenario"])
    if sc["origin_lla"] is not None and not -90 <= sc["origin_lla"][0] <= 90:
        # (checked where a geodetic station uses it too; here whether one does or not)
        raise ConfigError(f"{src}: [scenario] key 'origin_lla': latitude "
                          f"{sc['origin_lla'][0]} outside [-90, 90] degrees")
    tabs = {t: _table(src, t, SPEC[t], raw.get(t, {})) for t in OPTIONAL_TABLES}
    stations = {t: tuple(Station(**it) for it in station_tables(
        src, raw, t, required=True, origin=sc["origin_lla"])) for t in ARRAY_TABLES}
    tg = _table(src, "target", SPEC["target"], raw["target"], allow_sub=("part",))
    parts_raw = raw["target"].get("part", [])
    if not isinstance(parts_raw, list):
        raise ConfigError(f"{src}: [[target.part]] expected an array of tables, found "
                          f"{_describe(parts_raw)}")
    parts = tuple(_part(src, i, p) for i, p in enumerate(parts_raw))
    _check_target_motion(lambda k: f"{src}: [target] key '{k}'", tg["vel_mps"],
                         tg["acc_mps2"])
    if parts and "planform" in raw["target"]:
        raise ConfigError(f"{src}: [target] key 'planform': give either a named planform or "
                          "[[target.part]] tables, not both")
    from fsrsim import signals

    sig = signals.get(tabs["signal"]["name"])
    lo, hi = CN0_RANGE_DBHZ
    for where, v in [("[signal] key 'cn0_dbhz'", tabs["signal"]["cn0_dbhz"])] + [
            (f"[transmitter {i}] key 'cn0_dbhz'", st.cn0_dbhz)
            for i, st in enumerate(stations["transmitter"]) if st.cn0_dbhz is not None]:
        if not lo <= v <= hi:
            raise ConfigError(f"{src}: {where}: expected {lo:g} to {hi:g} dB-Hz, found {v!r}")
    for i, st in enumerate(stations["transmitter"]):
        if st.prn and st.prn not in sig.prns:
            raise ConfigError(f"{src}: [transmitter {i}] key 'prn': expected a "
                              f"{sig.name} PRN ({sig.prns[0]}-{sig.prns[-1]}), found {st.prn}")
    ct = tabs["errors"]["crossing_time_s"]
    from .h5io import MAX_TIME_SIGMA_S  # (the detections reader's limit too)

    ct_max = float(np.max(np.asarray(ct, float)))
    if ct_max > MAX_TIME_SIGMA_S:  # (1e300 s: an SVD failure, exit 1)
        raise ConfigError(f"{src}: [errors] key 'crossing_time_s': expected at most "
                          f"{MAX_TIME_SIGMA_S:g} s, found {ct_max!r}")
    shape = (len(stations["transmitter"]), len(stations["receiver"]))
    if isinstance(ct, tuple) and (len(ct), len(ct[0])) != shape:
        raise ConfigError(f"{src}: [errors] key 'crossing_time_s': expected a number or an "
                          f"array of {shape[0]} rows (transmitters) of {shape[1]} values "
                          f"(receivers), found {len(ct)} rows of {len(ct[0])}")
    for r in stations["receiver"]:
        for s in stations["transmitter"]:
            if np.linalg.norm(np.subtract(r.pos_m, s.pos_m)) < 1.0:
                raise ConfigError(f"{src}: receiver '{r.id}' is on top of transmitter '{s.id}' "
                                  "(less than 1 m apart): the baseline has no length")
    return Scenario(name=sc["name"], seed=sc["seed"], duration_s=sc["duration_s"],
                    signal=tabs["signal"], transmitters=stations["transmitter"],
                    receivers=stations["receiver"], target_pos_m=tg["pos_m"],
                    target_vel_mps=tg["vel_mps"], target_acc_mps2=tg["acc_mps2"], parts=parts,
                    target_planform=tg["planform"],
                    errors=tabs["errors"], estimate=tabs["estimate"],
                    montecarlo=tabs["montecarlo"], source=str(src), text=text,
                    overrides=tuple(overrides), origin_lla=sc["origin_lla"])


def default_prns(signal, given):
    """The PRN of each transmitter: as given, else the next unused PRN of the signal in
    order (for BeiDou skipping the GEO PRNs, whose D2 data has 2 ms bits and no NH code)."""
    from fsrsim import signals

    sig = signals.get(signal)
    pool = [p for p in sig.prns if not (signal.startswith("bds-") and p in signals.BDS_GEO_PRNS)]
    pool = [p for p in pool if p not in given]
    out = []
    for p in given:
        out.append(p if p else pool.pop(0))
    return tuple(out)


CN0_RANGE_DBHZ = (-50.0, 150.0)


def _part(src, i, p):
    t = _table(src, f"target.part {i}", SPEC["target.part"], p)
    where = f"{src}: [target.part {i}]"
    if t["vertices_m"] is not None:
        if t["length_m"] is not None or t["width_m"] is not None:
            raise ConfigError(f"{where}: give either 'vertices_m' or 'length_m' and "
                              "'width_m', not both")
    else:
        for k in ("length_m", "width_m"):
            if t[k] is None:
                raise ConfigError(f"{where}: missing required key '{k}' (a rectangle needs "
                                  "a length along the velocity and a width across it; or give "
                                  "'vertices_m')")
    part = Part(**t)
    from fsrsim.scene import SceneError, make_planform

    try:
        make_planform([part.vertices()])
    except SceneError as exc:
        raise ConfigError(f"{where}: {str(exc).split(': ', 1)[1]}") from None
    return part


def parse_value(text: str, key: str):
    """A TOML value from the command line ('1e-3', '[1, 2, 3]', '"gls"')."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if text and text.replace("-", "").replace("_", "").isalnum():
            return text  # bare word: a string
        raise ConfigError(f"override '{key}': expected a TOML value, found {text!r}") from None


def _set_raw(raw: dict, key: str, value):
    parts = key.split(".")
    node = raw
    for i, p in enumerate(parts[:-1]):
        if isinstance(node, list):
            try:
                if int(p) < 0:
                    raise ValueError
                node = node[int(p)]
            except (ValueError, IndexError):
                raise ConfigError(f"override '{key}': no element {p!r} in "
                                  f"[[{'.'.join(parts[:i])}]] (0-based index)") from None
            continue
        if not isinstance(node, dict):
            raise ConfigError(f"override '{key}': '{'.'.join(parts[:i])}' is a value, not a "
                              "table")
        if p not in node:
            if p in SPEC and p not in ARRAY_TABLES:
                node[p] = {}
            else:
                raise ConfigError(f"override '{key}': unknown table '{p}'")
        node = node[p]
    if isinstance(node, list) and not all(isinstance(e, dict) for e in node):
        # (a vector value, not an array of tables: the hint had been a meaningless key)
        raise ConfigError(f"override '{key}': '{'.'.join(parts[:-1])}' is a vector; set it "
                          f"whole, e.g. {'.'.join(parts[:-1])}=[x, y, z]")
    if isinstance(node, list):
        raise ConfigError(f"override '{key}': name an element, e.g. '{parts[0]}.0.{parts[-1]}'")
    if not isinstance(node, dict):
        raise ConfigError(f"override '{key}': '{'.'.join(parts[:-1])}' is a value, not a table")
    node[parts[-1]] = value


def _sample_rate(sg, fidelity):
    """[signal] sample_rate_hz, or its default: 4.092e6; at sample fidelity (and for fsr
    record) at least twice the chip rate (B3I: 20.46e6), which synthesis needs. The
    correlator fidelity keeps 4.092e6, the rate its documented results were computed at."""
    if sg["sample_rate_hz"] is not None:
        return sg["sample_rate_hz"]
    from fsrsim import signals

    if fidelity == "sample":
        return max(4.092e6, 2 * signals.get(sg["name"]).chip_rate_hz)
    return 4.092e6


def load(path, overrides=()) -> Scenario:
    """Read a scenario file and apply overrides ((key, value) pairs, values as TOML text)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the scenario file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: is not a text (TOML) scenario file") from None
    return loads(text, str(path), overrides)


def loads(text: str, src="<string>", overrides=()) -> Scenario:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{src}: malformed TOML: {exc}") from None
    return with_overrides_raw(raw, src, text, overrides)


def with_overrides_raw(raw, src, text, overrides, last_from_sweep=False) -> Scenario:
    """The scenario of raw with overrides applied (--set's, then derived keys); an error
    that the overrides cause names them. last_from_sweep: the last override is a --sweep
    point's (the message then names --sweep when the others alone are valid)."""
    original = raw
    raw = copy.deepcopy(raw)
    derived = []
    for i, (key, value) in enumerate(overrides):
        if key in DERIVED_KEYS:
            derived.append((key, value))
        else:
            if key == "target.planform" and isinstance(raw.get("target"), dict):
                # a named planform given on the command line replaces the file's parts
                # (there was no way to switch a file of [[target.part]] tables to one)
                raw["target"].pop("part", None)
            try:
                _set_raw(raw, key, parse_value(value, key) if isinstance(value, str)
                         else value)
            except ConfigError as exc:
                if last_from_sweep and i == len(overrides) - 1:  # (an unknown table too)
                    raise ConfigError(f"{exc} (from --sweep {key})") from None
                raise
    try:
        sc = from_dict(raw, src, text, overrides)
    except ConfigError as exc:
        given = [k for k, _ in (overrides[:-1] if last_from_sweep else overrides)
                 if k not in DERIVED_KEYS]
        if last_from_sweep and overrides[-1][0] not in DERIVED_KEYS:
            try:  # the --set overrides alone valid: the sweep's key is what is wrong
                with_overrides_raw(original, src, text, overrides[:-1])
            except ConfigError:
                pass
            else:
                raise ConfigError(f"{exc} (from --sweep {overrides[-1][0]}: the scenario "
                                  "without it is valid)") from None
        if not given:
            raise
        try:  # the file itself valid: the override is what is wrong, say so
            from_dict(copy.deepcopy(original), src, text, ())
        except ConfigError:
            raise exc from None
        raise ConfigError(f"{exc} (from --set {', '.join(given)}: {src} itself is "
                          "valid)") from None
    for key, value in derived:
        v = parse_value(value, key) if isinstance(value, str) else value
        sc = apply_derived(sc, key, v)
    return sc


def apply_derived(sc: Scenario, key: str, value) -> Scenario:
    """Apply one derived key (see the module docstring)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"derived key '{key}': expected a finite number, found "
                          f"{_describe(value)}")
    value = float(value)
    if abs(value) > MAX_ABS_VALUE:  # (tx_spacing_m 1e300 had run on with overflow warnings)
        raise ConfigError(f"derived key '{key}': {value!r} is beyond {MAX_ABS_VALUE:g}")
    if key != "target.height_m" and not value > 0 and key != "target.acceleration_mps2":
        raise ConfigError(f"derived key '{key}': expected a positive value, found {value!r}")
    if key == "target.acceleration_mps2" and value < 0:
        raise ConfigError(f"derived key '{key}': expected a value >= 0, found {value!r}")
    if key in ("geometry.rx_spacing_m", "geometry.tx_spacing_m"):
        attr = "receivers" if key.startswith("geometry.rx") else "transmitters"
        st = getattr(sc, attr)
        pos = np.array([s.pos_m for s in st], float)
        if len(st) < 2:
            raise ConfigError(f"derived key '{key}': needs at least two {attr}")
        mean = np.mean(np.linalg.norm(np.diff(pos, axis=0), axis=1))
        if mean == 0:
            raise ConfigError(f"derived key '{key}': the {attr} are all at one point")
        new = pos[0] + (pos - pos[0]) * (value / mean)
        st = tuple(dataclasses.replace(s, pos_m=tuple(map(float, p))) for s, p in zip(st, new))
        return dataclasses.replace(sc, **{attr: st})
    if key == "target.height_m":
        from fsrsim.estimators import plane_basis

        _, _, ey = plane_basis(sc.rx_pos_m[None], sc.tx_pos_m[None])
        ey = ey[0]
        p = np.array(sc.target_pos_m)
        p = p + ey * (value - p[2]) / ey[2]
        return dataclasses.replace(sc, target_pos_m=tuple(map(float, p)))
    if key == "target.speed_mps":
        v = np.array(sc.target_vel_mps)
        n = np.linalg.norm(v)
        if n == 0:
            raise ConfigError(f"derived key '{key}': the target's velocity is zero, so it "
                              "has no direction to scale")
        out = dataclasses.replace(sc, target_vel_mps=tuple(map(float, v * value / n)))
        _check_target_motion(lambda k: f"derived key '{key}'", out.target_vel_mps,
                             out.target_acc_mps2)  # (the table's limits, derived keys too)
        return out
    if key == "target.acceleration_mps2":
        a = np.array(sc.target_acc_mps2)
        n = np.linalg.norm(a)
        nv = np.linalg.norm(sc.target_vel_mps)
        if n == 0 and nv == 0:
            raise ConfigError(f"derived key '{key}': the target's acceleration and velocity "
                              "are both zero, so the acceleration has no direction")
        d = a / n if n > 0 else np.array(sc.target_vel_mps) / nv
        out = dataclasses.replace(sc, target_acc_mps2=tuple(map(float, d * value)))
        _check_target_motion(lambda k: f"derived key '{key}'", out.target_vel_mps,
                             out.target_acc_mps2)
        return out
    raise ConfigError(f"unknown derived key '{key}'")


def parse_assignment(text: str):
    """'KEY=VALUE' -> (KEY, VALUE) with a clear message otherwise."""
    if "=" not in text:
        raise ConfigError(f"expected KEY=VALUE, found {text!r}")
    if any(ch in text for ch in "\n\r"):  # (the rest after a newline had been dropped)
        raise ConfigError(f"expected one KEY=VALUE on one line, found {text!r}")
    k, v = text.split("=", 1)
    return k.strip(), v.strip()


def parse_pair(spec: str, tx_ids, rx_ids):
    """'TX,RX' (ids) -> (n, k) indices, or a ConfigError naming the known ids."""
    parts = spec.split(",")
    if len(parts) != 2 or parts[0] not in tx_ids or parts[1] not in rx_ids:
        raise ConfigError(f"--pair {spec}: no such pair, expected TX,RX (transmitters: "
                          f"{', '.join(tx_ids)}; receivers: {', '.join(rx_ids)})")
    return list(tx_ids).index(parts[0]), list(rx_ids).index(parts[1])


def parse_sweep(text: str):
    """'KEY=V1,V2,...' -> (KEY, [numbers]): integers where written as integers (an integer
    key, e.g. scenario.seed, takes them; a float key takes either), floats otherwise."""
    key, vals = parse_assignment(text)
    if key.split(".")[0] == "montecarlo":
        # (the run's own settings: every point ran [montecarlo] trials whatever the values,
        # exit 0, a sweep that swept nothing)
        raise ConfigError(f"--sweep {key}: the Monte Carlo's own settings are the run's, "
                          "not a sweep's (set them with --trials or --set)")
    out = []
    for s in vals.split(","):
        s = s.strip()
        try:
            x = int(s) if re.fullmatch(r"[+-]?\d+", s) else float(s)
        except ValueError:
            raise ConfigError(f"--sweep {key}: expected numbers separated by commas, found "
                              f"{s!r}") from None
        if not math.isfinite(x):
            raise ConfigError(f"--sweep {key}: expected finite numbers, found {s!r}")
        out.append(x)
    if not out:
        raise ConfigError(f"--sweep {key}: no values")
    if len(set(out)) != len(out):  # (as boundmap's axes: a point twice is a typo)
        raise ConfigError(f"--sweep {key}: a value is given twice, in {vals!r}")
    return key, out


def keys_table() -> dict:
    """Every key as data (``fsr config --keys --json``): {table: [{name, units, default,
    required, doc}]}, and the derived keys."""
    out = {t: [dict(name=k.name, units=k.units, required=k.default is REQUIRED,
                    default=None if k.default is REQUIRED else k.default, doc=k.doc)
               for k in keys] for t, keys in SPEC.items()}
    out["derived"] = [dict(name=k, doc=d) for k, d in DERIVED_KEYS.items()]
    return out


def describe_keys() -> str:
    """Every key with its default, units and doc (``fsr config keys``)."""
    lines = []
    for t, keys in SPEC.items():
        lines.append(f"[{'[' + t + ']' if t in ARRAY_TABLES + ('target.part',) else t}]")
        for k in keys:
            d = "required" if k.default is REQUIRED else f"default {k.default!r}"
            lines.append(f"  {k.name:<18} {k.units:<6} {d:<22} {k.doc}")
    lines.append("derived keys (--set / --sweep only):")
    for k, d in DERIVED_KEYS.items():
        lines.append(f"  {k:<26} {d}")
    return "\n".join(lines)
