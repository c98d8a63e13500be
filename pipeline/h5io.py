"""HDF5 files of every stage: atomic writes, provenance, validated reads (docs/FORMAT.md).

The only module that opens HDF5. Every file has the root attributes ``schema``,
``schema_version``, ``producer``, ``created_utc``, ``stage`` and ``source``, and a
``/provenance`` group; every dataset has ``units`` and ``description`` attributes.
A file is written to ``NAME.partial`` and renamed when complete; an existing output is
refused unless ``overwrite`` is set, so a killed or failed stage never leaves a file at
the final name and never damages one already there.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import math
import os
import platform
import sys
from pathlib import Path

import h5py
import numpy as np

import fsrsim
from fsrsim import signals as signals_mod

SCHEMAS = {
    "fsrsim/detections": "1.0",
    "fsrsim/estimate": "1.0",
    "fsrsim/montecarlo": "1.0",
    "fsrsim/correlations": "1.0",
    "fsrsim/crlb": "1.1",
    "fsrsim/boundmap": "1.1",
}


def text(v):
    """An attribute's value as h5py gives it, bytes decoded (str and other values as they
    are), and a one-element array (as MATLAB and some writers store a scalar) its element."""
    if isinstance(v, np.ndarray) and v.size == 1:
        v = v.reshape(()).item()
    return v.decode() if isinstance(v, bytes) else v


class SchemaError(ValueError):
    """A file is not one of ours, or of the wrong schema or version (exit code 3)."""


def attr_text(obj, key, where):
    """Attribute key of obj as `text` gives it, refused (SchemaError, naming where and key)
    when it holds more than one value (a two-string schema had failed as "the truth value
    of an array is ambiguous", exit 1)."""
    v = text(obj.attrs.get(key))
    if isinstance(v, np.ndarray):
        raise SchemaError(f"{where}: attribute {key!r} holds {v.size} values "
                          f"({v.tolist()!r}), expected one")
    return v


class InputError(ValueError):
    """A file is ours but its content is unusable (exit code 2)."""


class OutputExists(FileExistsError):
    """The output exists and --overwrite was not given (exit code 2)."""


# --------------------------------------------------------------------------- writing


def _finite(obj):
    """obj with every float through `json_float` (NaN and infinities as None)."""
    if isinstance(obj, (float, np.floating)):
        return json_float(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def json_text(obj, **kw):
    """JSON of a summary, every NaN or infinity as null: strict JSON (json.dumps had written
    NaN and Infinity, which JSON parsers refuse, for a covariance of huge stated sigmas)."""
    return json.dumps(_finite(obj), allow_nan=False, **kw)


def json_float(x):
    """A finite number as float, NaN / inf as None (JSON null) for the summaries."""
    x = float(x)
    return x if math.isfinite(x) else None


@contextlib.contextmanager
def atomic_h5(path, overwrite=False):
    """Open ``path + '.partial'`` for writing; rename to ``path`` only on success."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExists(f"{path}: exists; refusing to overwrite it without --overwrite")
    if path.is_dir():
        raise OutputExists(f"{path}: is a directory")
    tmp = path.with_name(path.name + ".partial")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = h5py.File(tmp, "w")
    except OSError as exc:
        raise InputError(f"{path}: cannot write the output here ({exc})") from None
    try:
        with f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def put(group, name, data, units, description, dims=None, compress=False):
    """Write a dataset with its ``units`` and ``description`` (and ``dims``) attributes."""
    if isinstance(data, (list, tuple)) and data and isinstance(data[0], str):
        data = np.array(data, dtype=h5py.string_dtype())
    elif isinstance(data, str):
        data = np.array(data, dtype=h5py.string_dtype())
    kw = {}
    arr = np.asarray(data)
    if compress and arr.size > 4096:
        kw = dict(compression="gzip", compression_opts=4, shuffle=True)
    ds = group.create_dataset(name, data=data, **kw)
    ds.attrs["units"] = units
    ds.attrs["description"] = description
    if dims is not None:
        ds.attrs["dims"] = np.array(dims, dtype=h5py.string_dtype())
    return ds


def _versions():
    out = {"fsrsim_version": fsrsim.__version__, "python_version": sys.version.split()[0],
           "numpy_version": np.__version__, "h5py_version": h5py.__version__,
           "hdf5_version": h5py.version.hdf5_version, "platform": platform.platform()}
    for mod in ("scipy", "numba"):
        try:
            out[f"{mod}_version"] = __import__(mod).__version__
        except ImportError:  # pragma: no cover - numba is optional here
            out[f"{mod}_version"] = "absent"
    return out


def write_header(f, schema, stage, source="simulation", scenario=None, seed=None,
                 parent=None, extra=None):
    """Root attributes and /provenance (scenario text, resolved config, seed, versions);
    parent: (path, open h5py file, the path to record or None) of the file it was made from."""
    f.attrs["schema"] = schema
    f.attrs["schema_version"] = SCHEMAS[schema]
    f.attrs["producer"] = f"fsrsim {fsrsim.__version__}"
    f.attrs["created_utc"] = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    f.attrs["stage"] = stage
    f.attrs["source"] = source
    prov = f.create_group("provenance")
    for k, v in _versions().items():
        prov.attrs[k] = v
    prov.attrs["command"] = " ".join(sys.argv)
    if scenario is not None:
        put(prov, "config_toml", scenario.text, "1", "the scenario file verbatim")
        put(prov, "config_resolved_json", scenario.resolved_json(), "1",
            "the resolved configuration: defaults filled, overrides applied")
        put(prov, "overrides", json.dumps([list(o) for o in scenario.overrides]), "1",
            "--set / --sweep overrides as given")
    if seed is not None:
        prov.attrs["seed_root"] = str(seed)
    for k, v in (extra or {}).items():
        prov.attrs[k] = v
    if parent is not None:
        path, pf, shown = parent  # shown: the path recorded (None: path itself)
        shown = path if shown is None else shown
        stage_p = text(pf.attrs.get("stage", "parent"))
        if not (isinstance(stage_p, str) and stage_p.replace("_", "").isalnum()
                and stage_p.isascii()):
            # (a third party's stage of "." had failed the group's creation after all the
            # work, exit 1; "" or "/" had put the copy at another path)
            stage_p = "parent"
        g = prov.create_group(f"parents/{stage_p}")
        if "provenance" in pf:  # a third party's file may carry none
            pf.copy(pf["provenance"], g, name="provenance")
        g.attrs["path"] = str(shown)  # where it lives once the run is complete
        g.attrs["sha256"] = _sha256(path)
        g.attrs["schema"] = pf.attrs["schema"]
        g.attrs["schema_version"] = pf.attrs["schema_version"]


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# --------------------------------------------------------------------------- reading


def check_input_file(path):
    """Refuse (InputError, exit 2) an input path that is not an existing plain file, saying
    which: no such file, a folder, or something else."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a file")
    if not path.is_file():
        raise InputError(f"{path}: is not a file")
    return path


def open_checked(path, schema):
    """Open one of our files read-only after checking schema and major version.

    Raises SchemaError (exit 3) naming the path and both schemas/versions.
    """
    path = check_input_file(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        if "unable to lock file" in str(exc).lower():  # (an intact file another process
            raise InputError(f"{path}: in use by another process that is writing it "  # holds)
                             f"(HDF5 file locking: {exc}); try again when it is done, or "
                             "set HDF5_USE_FILE_LOCKING=FALSE") from None
        raise SchemaError(f"{path}: not a readable HDF5 file (truncated or not HDF5: "
                          f"{exc})") from None
    try:
        found = attr_text(f, "schema", path)
        ver = attr_text(f, "schema_version", path)
        if found != schema:
            raise SchemaError(f"{path}: schema {found!r}, expected {schema!r}")
        want = SCHEMAS[schema]
        try:
            major = int(str(ver).split(".")[0])
        except ValueError:
            raise SchemaError(f"{path}: schema_version {ver!r} is not MAJOR.MINOR "
                              f"(this fsrsim reads {schema} {want})") from None
        if major != int(want.split(".")[0]):
            raise SchemaError(f"{path}: {schema} version {ver}, this fsrsim reads version "
                              f"{want} (major versions differ)")
    except BaseException:
        f.close()
        raise
    return f


def need(f, name, units=None, shape=None, dtype_kind=None):
    """Read a required dataset, checking presence, units and shape (None = any)."""
    if name not in f:
        raise SchemaError(f"{f.filename}: missing dataset {name}")
    try:
        ds = f[name]
    except (KeyError, OSError) as exc:  # (a soft or external link to nothing)
        raise SchemaError(f"{f.filename}: missing dataset {name} (a link to nothing: "
                          f"{exc})") from None
    if not isinstance(ds, h5py.Dataset):
        raise SchemaError(f"{f.filename}: {name} is a group, expected a dataset")
    if units is not None:  # (absent: accepted, docs/FORMAT.md; given: it must be right)
        u = attr_text(ds, "units", f"{f.filename}:{name}")
        if u is not None and u != units:
            raise SchemaError(f"{f.filename}:{name} has units {u!r}, expected {units!r}")
    try:
        data = ds[()]
    except OSError as exc:  # (a corrupt compressed chunk: "filter returned failure")
        raise SchemaError(f"{f.filename}:{name} cannot be read (corrupt data: {exc})") from None
    if shape is not None:
        if np.ndim(data) != len(shape) or any(
                s is not None and s != d for s, d in zip(shape, np.shape(data))):
            raise SchemaError(f"{f.filename}:{name} has shape {np.shape(data)}, expected "
                              f"{tuple('any' if s is None else s for s in shape)}")
    if dtype_kind == "str":
        data = np.array([str(text(x))
                         for x in np.atleast_1d(data)])
    elif np.asarray(data).dtype.kind not in "biufc":
        raise SchemaError(f"{f.filename}:{name} has dtype {np.asarray(data).dtype}, expected "
                          "numbers")
    elif np.asarray(data).dtype.kind == "c" and units not in (None, "1"):
        # a quantity with units (times, sigmas, positions) is real: a complex one had been
        # read with its imaginary part dropped, exit 0 with numpy's ComplexWarning
        raise SchemaError(f"{f.filename}:{name} has dtype {np.asarray(data).dtype}, expected "
                          f"real numbers ({units})")
    return data


# ----------------------------------------------------------------- detections / estimate


def write_detections(path, det, scenario=None, overwrite=False, source="simulation",
                     method="geometry", truth=None, seed=None, parent_path=None, extra=None,
                     more=None, maps=None, parent_shown=None, stage="detect"):
    """det: dict with tx_id, rx_id, tx_pos_m, tx_vel_mps, rx_pos_m, rx_pos_sigma_m,
    tx_pos_sigma_m, crossing_time_s, crossing_time_sigma_s, detected; truth optional dict;
    parent_path: the correlations file detected (its provenance is copied); more: extra
    (n_tx, n_rx) arrays of the detector (p_value, statistic, threshold); maps: {pair name:
    fsrsim.detection.TFMap} stored under /maps."""
    from fsrsim.detection import AMBIGUITY_THRESHOLD

    with contextlib.ExitStack() as stack:
        pf = stack.enter_context(h5py.File(parent_path, "r")) if parent_path else None
        f = stack.enter_context(atomic_h5(path, overwrite))
        write_header(f, "fsrsim/detections", stage, source, scenario, seed,
                     parent=(parent_path, pf, parent_shown) if pf is not None else None,
                     extra=extra)
        _write_geometry(f, det)
        g = f.create_group("detections")
        g.attrs["method"] = method
        put(g, "crossing_time_s", det["crossing_time_s"], "s",
            "crossing time of each baseline, seconds from t = 0; NaN where not detected",
            ["tx", "rx"])
        put(g, "crossing_time_sigma_s", det["crossing_time_sigma_s"], "s",
            "1-sigma of the crossing time; NaN where not detected", ["tx", "rx"])
        if "crossing_time_sigma_fisher_s" in det:
            put(g, "crossing_time_sigma_fisher_s", det["crossing_time_sigma_fisher_s"], "s",
                "the local part of the 1-sigma: the fit's inverse Fisher information, without "
                "the likelihood's side minima; NaN where not detected", ["tx", "rx"])
        put(g, "detected", np.asarray(det["detected"], bool), "1",
            "a crossing was detected on this baseline", ["tx", "rx"])
        n = np.shape(det["crossing_time_s"])
        put(g, "chirp_rate_hzps", det.get("chirp_rate_hzps", np.full(n, np.nan)), "Hz/s",
            "Doppler rate of the signature at the crossing; NaN if not measured", ["tx", "rx"])
        put(g, "snr_db", det.get("snr_db", np.full(n, np.nan)), "dB",
            "signature energy over the noise, 10 log10(sum |S|^2 / sigma^2); NaN if not "
            "measured", ["tx", "rx"])
        docs = dict(p_value="P(statistic this large | noise only)",
                    statistic="max cell over mean cell of the detection map",
                    threshold="the statistic's threshold at the stated p_fa",
                    ambiguity_index="local sigma of the crossing time times the signature's "
                    f"Doppler span over the fit window; above {AMBIGUITY_THRESHOLD} the "
                    "likelihood's threshold region, where the error is 2 to 4 x the local "
                    "sigma (docs/detection.md)",
                    side_minima_weight="the likelihood's weight of its side minima along the "
                    "chirp-rate slope, other than the reported crossing's; their spread is "
                    "in crossing_time_sigma_s",
                    accel_at_limit="the fit ended on the acceleration limit (the "
                    "stated one, provenance max_accel_mps2, or else the detector's box, "
                    "accel_box_per_s): its time is biased unless the target accelerates at "
                    "the limit")
        for k, v in (more or {}).items():
            put(g, k, v, "1", docs.get(k, k), ["tx", "rx"])
        for name, m in (maps or {}).items():
            mg = f.require_group("maps").create_group(name)
            put(mg, "t_s", m.t_s, "s", "window centres", ["seg"])
            put(mg, "f_hz", m.f_hz, "Hz", "bin frequencies", ["bin"])
            put(mg, "power", m.power, "1", "cell power over the mean used cell", ["seg", "bin"],
                compress=True)
            put(mg, "used", m.used, "1", "bins in the detection statistic", ["bin"])
        if truth is not None:
            _write_truth(f, truth)


def _write_geometry(f, d):
    """/geometry of a correlations or detections dict (velocities and station sigmas where
    the dict has them)."""
    g = f.create_group("geometry")
    g.attrs["frame"] = "enu"
    put(g, "tx_id", list(d["tx_id"]), "1",
        "transmitter names (recordings: G GPS, C BeiDou, then the PRN)", ["tx"])
    put(g, "rx_id", list(d["rx_id"]), "1", "receiver names", ["rx"])
    put(g, "tx_pos_m", d["tx_pos_m"], "m",
        "transmitter positions at t = 0 (ENU); NaN where not known", ["tx", "xyz"])
    if d.get("tx_vel_mps") is not None:
        put(g, "tx_vel_mps", d["tx_vel_mps"], "m/s", "transmitter velocities (ENU)",
            ["tx", "xyz"])
    put(g, "rx_pos_m", d["rx_pos_m"], "m", "receiver positions (ENU)", ["rx", "xyz"])
    if d.get("tx_pos_sigma_m") is not None:
        put(g, "tx_pos_sigma_m", d["tx_pos_sigma_m"], "m",
            "1-sigma per axis of each transmitter position", ["tx"])
    if d.get("rx_pos_sigma_m") is not None:
        put(g, "rx_pos_sigma_m", d["rx_pos_sigma_m"], "m",
            "1-sigma per axis of each receiver position", ["rx"])


def _write_truth(f, truth):
    """/truth of a detections or estimate file: the parts the truth has (each optional)."""
    g = f.create_group("truth")
    for k, unit, desc, dims in (
            ("crossing_time_s", "s", "true crossing times (minimum of the excess path); NaN "
             "where none", ["tx", "rx"]),
            ("target_pos_m", "m", "target position at t = 0", None),
            ("target_vel_mps", "m/s", "target velocity at t = 0", None),
            ("target_acc_mps2", "m/s^2", "target acceleration", None),
            ("tx_pos_m", "m", "true transmitter positions at t = 0", None),
            ("rx_pos_m", "m", "true receiver positions", None)):
        if truth.get(k) is not None:
            put(g, k, truth[k], unit, desc, dims)


def _flags(f, name, shape):
    """A boolean dataset (bool, or integers 0 and 1): a float NaN or a 2 was taken as true."""
    a = need(f, name, None, shape)
    a_arr = np.asarray(a)
    if a_arr.dtype.kind == "b":
        return a_arr.astype(bool)
    if a_arr.dtype.kind in "iu" and np.all((a_arr == 0) | (a_arr == 1)):
        return a_arr.astype(bool)
    raise SchemaError(f"{f.filename}:{name} has dtype {a_arr.dtype}"
                      + (" with values other than 0 and 1" if a_arr.dtype.kind in "iu" else "")
                      + ", expected booleans (or integers 0 and 1)")


def id_is_bad(v):
    """A station id that is empty or holds '/' (a group separator in /maps) or ',' (--pair
    TX,RX could not name it): refused in files and scenarios alike."""
    return not v.strip() or "/" in v or "," in v


def check_ids(path, tx_id, rx_id):
    """Station ids: unique, and none `id_is_bad`."""
    for name, ids in (("tx_id", tx_id), ("rx_id", rx_id)):
        ids = list(ids)
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise InputError(f"{path}:/geometry/{name} names {', '.join(dup)} more than once")
        bad = [i for i in ids if id_is_bad(i)]
        if bad:
            raise InputError(f"{path}:/geometry/{name} has the id {bad[0]!r}: an id is not "
                             "empty and holds no '/' or ','")


DETECTIONS_TRUTH = ("crossing_time_s", "target_pos_m", "target_vel_mps", "target_acc_mps2",
                    "tx_pos_m", "rx_pos_m")


def _checked_truth(f, tr, n_tx, n_rx, n_t=None):
    """The /truth parts named in tr (each optional), read from f and checked: the crossing
    times (n_tx, n_rx), the true stations, and the target's state all three or none (a
    part of it is no state: left out); with n_t (a correlations file) also the parts the
    figures read, the trajectory (n_t, 3), the field (n_tx, n_rx, n_t) and the data bits
    (n_tx, any), numbers (each malformed one had failed `plot` or `replay` with an
    IndexError or an AttributeError, exit 1: now exit 3 naming it)."""
    if n_t is not None:
        for k, unit, shape in (("trajectory_pos_m", "m", (n_t, 3)),
                               ("field", "1", (n_tx, n_rx, n_t)),
                               ("data_bits", "1", (n_tx, None))):
            if k in tr:
                tr[k] = need(f, f"truth/{k}", unit, shape)
    for k, unit, shape in (("crossing_time_s", "s", (n_tx, n_rx)),
                           ("tx_pos_m", "m", (n_tx, 3)), ("rx_pos_m", "m", (n_rx, 3))):
        if k in tr:
            tr[k] = need(f, f"truth/{k}", unit, shape)
    state = (("target_pos_m", "m"), ("target_vel_mps", "m/s"), ("target_acc_mps2", "m/s^2"))
    if all(k in tr for k, _ in state):
        for k, unit in state:
            tr[k] = need(f, f"truth/{k}", unit, (3,))
    else:
        for k, _ in state:
            tr.pop(k, None)
    return tr


def read_detections(path):
    """Validated content of a detections file (dict of arrays; 'truth' dict or None)."""
    f = open_checked(path, "fsrsim/detections")
    with f:
        tx_id = need(f, "geometry/tx_id", shape=(None,), dtype_kind="str")
        rx_id = need(f, "geometry/rx_id", shape=(None,), dtype_kind="str")
        check_ids(path, tx_id, rx_id)
        n_tx, n_rx = tx_id.size, rx_id.size
        d = dict(
            path=str(path), tx_id=tuple(tx_id), rx_id=tuple(rx_id),
            tx_pos_m=need(f, "geometry/tx_pos_m", "m", (n_tx, 3)),
            rx_pos_m=need(f, "geometry/rx_pos_m", "m", (n_rx, 3)),
            crossing_time_s=need(f, "detections/crossing_time_s", "s", (n_tx, n_rx)),
            crossing_time_sigma_s=need(f, "detections/crossing_time_sigma_s", "s",
                                       (n_tx, n_rx)),
            detected=_flags(f, "detections/detected", (n_tx, n_rx)),
        )
        d["tx_vel_mps"] = (need(f, "geometry/tx_vel_mps", "m/s", (n_tx, 3))
                           if "geometry/tx_vel_mps" in f else np.zeros((n_tx, 3)))
        d["tx_pos_sigma_m"] = (need(f, "geometry/tx_pos_sigma_m", "m", (n_tx,))
                               if "geometry/tx_pos_sigma_m" in f else np.zeros(n_tx))
        d["rx_pos_sigma_m"] = (need(f, "geometry/rx_pos_sigma_m", "m", (n_rx,))
                               if "geometry/rx_pos_sigma_m" in f else np.zeros(n_rx))
        for k in ("tx_pos_m", "rx_pos_m", "tx_vel_mps", "tx_pos_sigma_m", "rx_pos_sigma_m"):
            if not np.all(np.isfinite(d[k])):
                raise InputError(f"{path}: geometry/{k} has NaN or infinite values")
        for k in ("tx_pos_sigma_m", "rx_pos_sigma_m"):
            if np.any(d[k] < 0):
                raise InputError(f"{path}: geometry/{k} has negative sigmas")
            if np.any(d[k] > MAX_STATION_SIGMA_M):  # (1e300 had overflowed the covariance)
                raise InputError(f"{path}: geometry/{k} has sigmas above "
                                 f"{MAX_STATION_SIGMA_M:g} m (max {np.max(d[k]):g})")
        det = d["detected"]
        t = d["crossing_time_s"]
        s = d["crossing_time_sigma_s"]
        # (NaN: a detection whose fit failed, e.g. a time without a sigma, as `fsr detect`
        # writes it: read, and left out of the estimate by name, `estimate.usable`)
        with np.errstate(invalid="ignore"):
            bad = det & (np.isinf(t) | (t < 0) | np.isinf(s) | (s < 0)
                         | (s > MAX_TIME_SIGMA_S))
        if np.any(bad):
            n, k = np.argwhere(bad)[0]
            raise InputError(f"{path}: detections of {tx_id[n]}-{rx_id[k]} is flagged detected "
                             "but its time or sigma is infinite or negative, or its sigma "
                             f"above {MAX_TIME_SIGMA_S:g} s ({s[n, k]!r})")
        d["truth"] = None
        if "truth" in f:  # each part optional (docs/FORMAT.md)
            tr = _checked_truth(f, {k: None for k in DETECTIONS_TRUTH if f"truth/{k}" in f},
                                n_tx, n_rx)
            d["truth"] = tr or None
        cfg = f.get("provenance/config_toml")
        if cfg is not None and not isinstance(cfg, h5py.Dataset):
            raise SchemaError(f"{path}: /provenance/config_toml is a group, expected the "
                              "scenario's text")
        d["config_toml"] = cfg[()].decode() if cfg is not None and isinstance(
            cfg[()], bytes) else (cfg[()] if cfg is not None else None)
    return d


PARAM_NAMES = ("pos_x_m", "pos_y_m", "pos_z_m", "vel_x_mps", "vel_y_mps", "vel_z_mps",
               "acc_x_mps2", "acc_y_mps2", "acc_z_mps2")
PARAM_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "m/s^2", "m/s^2", "m/s^2")


def write_estimate(path, det, est, summary, overwrite=False, parent_path=None,
                   parent_shown=None):
    """est: fsrsim.estimators.Estimate (B = 1); summary: the JSON dict of the command;
    parent_shown: the parent's path as recorded (its final one, when it is being staged)."""
    with contextlib.ExitStack() as stack:
        pf = stack.enter_context(h5py.File(parent_path, "r")) if parent_path else None
        with atomic_h5(path, overwrite) as f:
            write_header(f, "fsrsim/estimate", "estimate",
                         pf.attrs.get("source", "simulation") if pf else "simulation",
                         parent=(parent_path, pf, parent_shown) if pf else None)
            _write_geometry(f, det)
            g = f.create_group("estimate")
            g.attrs["method"] = est.method
            g.attrs["model"] = str(est.model[0])
            g.attrs["t_ref_s"] = float(est.t_ref_s[0])
            g.attrs["chi2"] = float(est.chi2[0])
            g.attrs["dof"] = int(est.dof)
            put(g, "param_names", list(PARAM_NAMES), "1", "names of theta's components", ["p"])
            put(g, "param_units", list(PARAM_UNITS), "1", "units of theta's components", ["p"])
            put(g, "theta", est.theta[0], "see param_units",
                "position and velocity at t_ref_s (the first crossing), acceleration", ["p"])
            put(g, "covariance", est.cov[0], "products of param_units",
                "covariance of theta from first-order error propagation", ["p", "p"])
            put(g, "pos_m", est.pos_m[0], "m", "position at t_ref_s")
            put(g, "vel_mps", est.vel_mps[0], "m/s", "velocity at t_ref_s")
            put(g, "acc_mps2", est.acc_mps2[0], "m/s^2", "acceleration")
            put(g, "used", est.used, "1", "baselines used by the estimator", ["tx", "rx"])
            if det.get("truth") is not None:
                _write_truth(f, det["truth"])
                if "truth_theta" in summary:  # not when no pair used was truly crossed
                    put(f["truth"], "theta_at_t_ref", summary["truth_theta"],
                        "see param_units",
                        "true position and velocity at the first true crossing, "
                        "acceleration", ["p"])
                    put(f["truth"], "error", summary["error_theta"], "see param_units",
                        "estimate minus truth", ["p"])
            put(f, "summary_json", json_text(summary), "1", "the command's JSON summary")


def read_estimate(path):
    f = open_checked(path, "fsrsim/estimate")
    with f:
        theta = need(f, "estimate/theta", None, (9,))
        cov = need(f, "estimate/covariance", None, (9, 9))
        attrs = f["estimate"].attrs
        for k in ("method", "t_ref_s"):
            if k not in attrs:
                raise SchemaError(f"{path}:/estimate lacks its attribute {k}")
        return dict(theta=theta, covariance=cov, method=attrs["method"],
                    t_ref_s=float(attrs["t_ref_s"]))


def write_correlations(path, c, overwrite=False, stage="simulate", scenario=None, truth=None):
    """A correlations file (docs/FORMAT.md): ``c`` holds tx_id, rx_id, tx_pos_m, rx_pos_m,
    t_s, prompt, optionally early, late, valid, cn0_dbhz, tx_vel_mps, bit_period_s, and the
    attributes t_int_s, wavelength_m, signal, source, normalization, fidelity; ``truth`` (a
    simulation's) crossing_time_s and the rest of /truth."""
    with atomic_h5(path, overwrite) as f:
        write_header(f, "fsrsim/correlations", stage, c["source"], scenario=scenario,
                     seed=None if scenario is None else scenario.seed,
                     extra=dict(fidelity=c.get("fidelity", "recording"),
                                **c.get("recording_attrs", {})))
        _write_geometry(f, c)
        cg = f.create_group("correlations")
        cg.attrs.update(t_int_s=c["t_int_s"], wavelength_m=c["wavelength_m"],
                        signal=c["signal"], normalization=c["normalization"],
                        secondary_code_wiped=True,
                        fidelity=c.get("fidelity", "recording"))
        put(cg, "t_s", c["t_s"], "s", "centre of each coherent interval, from t = 0 of the "
            "scenario (recordings: from the first sample)", ["t"])
        if c.get("t_pair_s") is not None:
            put(cg, "t_pair_s", c["t_pair_s"], "s", "each pair's own interval centres (a "
                "receiver's channel integrates from its satellite's code epochs); the "
                "detector times a pair's crossing on them", ["tx", "rx", "t"], compress=True)
        for name in ("prompt", "early", "late"):
            if c.get(name) is not None:
                put(cg, name, c[name], "1", f"{name} correlator output, direct amplitude 1, "
                    "data bits in, secondary code wiped off", ["tx", "rx", "t"], compress=True)
        n_tx, n_rx = len(c["tx_id"]), len(c["rx_id"])
        put(cg, "valid", c.get("valid", np.ones((n_tx, n_rx), bool)), "1",
            "the pair has correlator outputs (acquired and tracked)", ["tx", "rx"])
        if c.get("cn0_dbhz") is not None:
            put(cg, "cn0_dbhz", c["cn0_dbhz"], "dB-Hz",
                "C/N0 per pair (simulation: the true one; recordings: estimated)", ["tx", "rx"])
        if c.get("bit_period_s") is not None:
            put(cg, "bit_period_s", c["bit_period_s"], "s",
                "data-bit period of each transmitter (bits are in the prompt)", ["tx"])
        if truth is not None:
            tg = f.create_group("truth")
            for name, (units, desc, dims) in TRUTH_FIELDS.items():
                if truth.get(name) is not None:
                    put(tg, name, truth[name], units, desc, dims,
                        compress=name in ("field", "trajectory_pos_m"))


TRUTH_FIELDS = {
    "crossing_time_s": ("s", "crossing times (minimum of the excess path); NaN where the "
                        "target never crosses near the baseline", ["tx", "rx"]),
    "closest_time_s": ("s", "time of the excess path's minimum over the span, crossed or not "
                       "(NaN at an end of the span)", ["tx", "rx"]),
    "miss_distance_m": ("m", "distance from the baseline at the closest approach", ["tx", "rx"]),
    "fresnel_distance_m": ("m", "d = d_t d_r / (d_t + d_r) at the closest approach",
                           ["tx", "rx"]),
    "chirp_rate_hzps": ("Hz/s", "v_perp^2 / (lambda d) at the closest approach",
                        ["tx", "rx"]),
    "target_pos_m": ("m", "target position at t = 0", None),
    "target_vel_mps": ("m/s", "target velocity at t = 0", None),
    "target_acc_mps2": ("m/s^2", "target acceleration", None),
    "tx_pos_m": ("m", "true transmitter positions at t = 0 (/geometry: as measured)",
                 ["tx", "xyz"]),
    "rx_pos_m": ("m", "true receiver positions (/geometry: as measured)", ["rx", "xyz"]),
    "trajectory_pos_m": ("m", "target reference point at /correlations/t_s", ["t", "xyz"]),
    "planform_vertices_m": ("m", "planform pieces' vertices (along, across), concatenated",
                            ["vertex", "xy"]),
    "planform_starts": ("1", "first vertex of each piece, and the total", ["piece+1"]),
    "planform_signs": ("1", "+1 / -1 per piece (inclusion-exclusion of overlaps)", ["piece"]),
    "data_bits": ("1", "data bits (+-1) of each transmitter, from t = 0; 0 past a "
                  "transmitter's last bit (rows of different bit periods)", ["tx", "bit"]),
    "field": ("1", "the shadow field S, mean over each interval (--truth-field)",
              ["tx", "rx", "t"]),
}


PAIR_AXIS_TOL = 0.25  # a pair's centres within this many intervals of their line


def spacing_s(t_s):
    """The mean spacing (s) of a time axis, end to end (1 ms for fewer than 2 samples): the
    samples a data bit spans follow from it, not from the t_int_s attribute."""
    t = np.asarray(t_s, float)
    return float((t[-1] - t[0]) / (t.size - 1)) if t.size > 1 else 1e-3


def bit_period_s(c, n):
    """Transmitter n's data-bit period (s) of a correlations dict: /correlations/bit_period_s,
    20 ms where the dataset is absent or the entry NaN (docs/FORMAT.md)."""
    bp = c.get("bit_period_s")
    return 20e-3 if bp is None or not math.isfinite(float(bp[n])) else float(bp[n])


def pair_line(t_pair):
    """The least-squares line a + b m through one pair's interval centres (n_t,): the
    uniform axis the detector runs on (a channel's blocks, cut at its code epochs, lie on
    it to a sample's jitter and the range's slow curvature: 1.6 us after 3 minutes)."""
    m = np.arange(t_pair.size)
    if t_pair.size < 2:
        return np.array(t_pair, float)
    b, a = np.polyfit(m, t_pair, 1)
    return a + b * m


def pair_time_axes(path, t_pair, t, valid, tx_id, rx_id):
    """/correlations/t_pair_s checked per valid pair: finite, within PAIR_AXIS_TOL of an
    interval of their least-squares line, whose spacing is within 1e-3 of /correlations/
    t_s's (a dropped or doubled interval is refused; the code Doppler's ppm and the
    curvature of a long record pass). Returns the centres as given (the detector times a
    pair on its line, then reads the crossing's time off these: `detect.detect_all`)."""
    out = np.array(t_pair, float)
    if t.size < 2:
        return out
    dt = float(t[1] - t[0])
    for n, k in np.argwhere(valid):
        tp = out[n, k]
        name = f"{path}:/correlations/t_pair_s of pair {tx_id[n]}-{rx_id[k]}"
        if not np.all(np.isfinite(tp)):
            raise InputError(f"{name} has NaN or infinite times")
        line = pair_line(tp)
        b = (line[-1] - line[0]) / (tp.size - 1)
        if abs(b - dt) > 1e-3 * abs(dt) or np.max(np.abs(tp - line)) > PAIR_AXIS_TOL * abs(dt):
            raise InputError(f"{name} is not a uniform time axis of the intervals' spacing "
                             f"({dt!r} s)")
    return out


UNIFORM_TOL = 1e-6  # /correlations/t_s: every spacing within this share of the mean one
WAVELENGTH_RTOL = 1e-3  # a stated wavelength_m this far from its named signal's: refused
# (L1's 0.19029 m and B1I's 0.19204 m are 0.9 % apart: 1 % had let L1's pass on B1I)


def _falsy(v):
    """An attribute's false (False, 0, "false", "no"): its other values are true."""
    v = text(v)
    if isinstance(v, str):
        return v.strip().lower() in ("false", "0", "no")
    return not bool(v)


MAX_TIME_SIGMA_S = 1e6  # a crossing time's 1-sigma beyond 11 days is no measurement
MAX_STATION_SIGMA_M = 1e9  # a station position's 1-sigma beyond 1e9 m neither


def read_correlations(path):
    """Validated content of a correlations file (for replay and detection)."""
    f = open_checked(path, "fsrsim/correlations")
    with f:
        tx_id = need(f, "geometry/tx_id", shape=(None,), dtype_kind="str")
        rx_id = need(f, "geometry/rx_id", shape=(None,), dtype_kind="str")
        n_tx, n_rx = tx_id.size, rx_id.size
        t = need(f, "correlations/t_s", "s", (None,))
        P = need(f, "correlations/prompt", None, (n_tx, n_rx, t.size))
        u = attr_text(f["correlations/prompt"], "units", f"{path}:correlations/prompt")
        if u is not None and u != "1":  # (normalised to the direct amplitude: no units)
            raise SchemaError(f"{path}:correlations/prompt has units {u!r}, expected '1' "
                              "(normalised to the direct amplitude) or none")
        src = f.attrs.get("source", "correlations")
        d = dict(path=str(path), tx_id=tuple(tx_id), rx_id=tuple(rx_id), t_s=t, prompt=P,
                 source=str(text(src)),
                 tx_pos_m=need(f, "geometry/tx_pos_m", "m", (n_tx, 3)),
                 rx_pos_m=need(f, "geometry/rx_pos_m", "m", (n_rx, 3)),
                 valid=(_flags(f, "correlations/valid", (n_tx, n_rx))
                        if "correlations/valid" in f else np.ones((n_tx, n_rx), bool)),
                 attrs={k: attr_text(f["correlations"], k, f"{path}:/correlations")
                        for k in f["correlations"].attrs})
        for name, unit, shape in (("early", "1", (n_tx, n_rx, t.size)),
                                  ("late", "1", (n_tx, n_rx, t.size)),
                                  ("cn0_dbhz", "dB-Hz", (n_tx, n_rx)),
                                  ("bit_period_s", "s", (n_tx,))):
            if f"correlations/{name}" in f:
                d[name] = need(f, f"correlations/{name}", unit, shape)
        if "correlations/t_pair_s" in f:
            d["t_pair_s"] = need(f, "correlations/t_pair_s", "s", (n_tx, n_rx, t.size))
        d["tx_vel_mps"] = (need(f, "geometry/tx_vel_mps", "m/s", (n_tx, 3))
                           if "geometry/tx_vel_mps" in f else np.zeros((n_tx, 3)))
        for k, n in (("tx_pos_sigma_m", n_tx), ("rx_pos_sigma_m", n_rx)):
            d[k] = (need(f, f"geometry/{k}", "m", (n,)).astype(float)
                    if f"geometry/{k}" in f else np.zeros(n))
            if not np.all(np.isfinite(d[k]) & (d[k] >= 0)):
                raise InputError(f"{path}:/geometry/{k} is "
                                 f"{float(d[k][~(np.isfinite(d[k]) & (d[k] >= 0))][0])!r}: "
                                 "a station's 1-sigma per axis is finite and 0 or more (m)")
        d["truth"] = None
        if "truth" in f:  # optional; its datasets (a subgroup is not read)
            if not isinstance(f["truth"], h5py.Group):
                raise SchemaError(f"{path}: /truth is a dataset, expected a group")
            d["truth"] = _checked_truth(f, {k: v[()] for k, v in f["truth"].items()
                                            if isinstance(v, h5py.Dataset)}, n_tx, n_rx,
                                        t.size)
    check_ids(path, d["tx_id"], d["rx_id"])
    if "bit_period_s" in d:
        bp = np.asarray(d["bit_period_s"], float)
        try:
            t_int = float(d["attrs"].get("t_int_s", t[1] - t[0] if t.size > 1 else 0.0))
        except (TypeError, ValueError):  # (a bad t_int_s: refused by the detector, named)
            t_int = 0.0
        bad = ~np.isnan(bp) & ~(np.isfinite(bp) & (bp > 0))
        if np.any(bad):
            raise InputError(f"{path}:/correlations/bit_period_s is {float(bp[bad][0])!r} for "
                             f"{d['tx_id'][int(np.flatnonzero(bad)[0])]}: a bit period is "
                             "positive (s), or NaN where unknown")
        short = ~np.isnan(bp) & (bp < t_int * (1 - 1e-9))
        if np.any(short):  # (the prompt does not resolve the bits: nothing can wipe them)
            raise InputError(f"{path}:/correlations/bit_period_s is {float(bp[short][0])!r} s "
                             f"for {d['tx_id'][int(np.flatnonzero(short)[0])]}: shorter than "
                             f"an interval (the attribute t_int_s, {t_int!r} s; both in "
                             "seconds)")
    known = np.all(np.isfinite(d["tx_pos_m"]), axis=1)
    if not np.all(np.isfinite(d["tx_vel_mps"][known])):
        raise InputError(f"{path}:/geometry/tx_vel_mps has NaN or infinite values for a "
                         "transmitter whose position is known")
    if t.size > 1:
        tt = np.asarray(t, float)
        dt = np.diff(tt)
        if not np.all(np.isfinite(tt)):
            raise InputError(f"{path}:/correlations/t_s has NaN or infinite times")
        if np.any(dt <= 0):
            raise InputError(f"{path}:/correlations/t_s is not strictly increasing (at "
                             f"interval {int(np.flatnonzero(dt <= 0)[0])})")
        step = (tt[-1] - tt[0]) / (tt.size - 1)
        dev = float(np.max(np.abs(dt - step)))
        if dev > UNIFORM_TOL * step:
            raise InputError(
                f"{path}:/correlations/t_s is not a uniform time axis: a spacing differs from "
                f"the mean {step:.9g} s by {dev:.3g} s, beyond the tolerance of "
                f"{UNIFORM_TOL * step:.3g} s ({UNIFORM_TOL:g} of the spacing)"
                + (f" (its dtype is {np.asarray(t).dtype}: store times as float64)"
                   if np.asarray(t).dtype != np.float64 else
                   " (times of day or of the GPS week keep it; absolute GPS seconds lose "
                   "it: give t_s from the record's start)" if abs(tt[0]) > 1e8 else "")
                + "; a channel's own centres go in /correlations/t_pair_s (docs/FORMAT.md)")
    if _falsy(d["attrs"].get("secondary_code_wiped", True)):
        name = d["attrs"].get("signal")
        if name not in signals_mod.SIGNALS or signals_mod.get(name).has_secondary_code:
            raise InputError(
                f"{path}:/correlations attribute secondary_code_wiped is false: the detector "
                "needs the secondary code (BeiDou's NH20 on B1I and B3I) wiped off the prompt "
                "by the receiver, as it wipes the data bits itself; wipe it and set the "
                "attribute true" + ("" if name in signals_mod.SIGNALS else
                                   f" (signal {name!r}: not one of ours)"))
    if "t_pair_s" in d:
        d["t_pair_s"] = pair_time_axes(path, d["t_pair_s"], t, d["valid"], d["tx_id"],
                                       d["rx_id"])
    if not np.all(np.isfinite(P[d["valid"]])):
        raise InputError(f"{path}:/correlations/prompt has NaN or infinite samples in valid "
                         "pairs")
    if not np.all(np.isfinite(d["rx_pos_m"])):
        raise InputError(f"{path}:/geometry/rx_pos_m has NaN or infinite values")
    for k, unit in (("t_int_s", "s"), ("wavelength_m", "m")):
        if k in d["attrs"]:
            v = d["attrs"][k]
            try:
                v = float(text(v))
            except (TypeError, ValueError):
                v = math.nan
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{path}:/correlations attribute {k} is {d['attrs'][k]!r}, "
                                 f"expected a positive number ({unit})")
            d["attrs"][k] = v
    lam, name = d["attrs"].get("wavelength_m"), d["attrs"].get("signal")
    if lam is not None and name in signals_mod.SIGNALS:
        want = signals_mod.get(name).wavelength_m
        if abs(lam - want) > WAVELENGTH_RTOL * want:
            raise InputError(f"{path}:/correlations attribute wavelength_m is {lam!r} m, but "
                             f"the signal it names, {name}, has {want:.6f} m (metres "
                             "expected; or leave wavelength_m out: the signal's is taken)")
    return d
