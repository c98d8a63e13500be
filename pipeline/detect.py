"""`fsr detect`: a correlations file -> a detections file (DESIGN.md section 3).

Per valid (satellite, receiver) pair, ``fsrsim.detection.detect`` on the prompt: data bits
wiped from the strong direct path (bit period from ``/correlations/bit_period_s``, 20 ms if
absent; the secondary code is already wiped, docs/FORMAT.md), complex or amplitude-only
(a real-valued prompt, or ``--amplitude-only``). A pair without a significant signature is
"not detected" (NaN time), a result like any other.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fsrsim import detection, signals

from . import h5io
from .executor import progress_bar, run_tasks


def prior_kw(max_accel_mps2=None, min_speed_mps=None):
    """``detection.detect``'s keywords for a stated prior on the target: |along-track
    acceleration| <= max_accel_mps2 (m/s^2) and speed >= min_speed_mps (m/s; the
    detector's own lower end, 30 m/s, when None). The acceleration limit is one on
    |acc / v| <= max_accel_mps2 / min_speed (the blind fit measures acc / v, not acc)."""
    kw = {}
    if min_speed_mps is not None:
        kw["speed_range_mps"] = (float(min_speed_mps), detection.SPEED_RANGE_MPS[1])
    if max_accel_mps2 is not None:
        kw["max_accel_mps2"] = float(max_accel_mps2)
    return kw


def _on_centres(centres, line, time_s):
    """A time on `line` (`h5io.pair_line` of a pair's interval centres), read off the
    centres themselves (linear between them, the line's slope beyond the ends)."""
    if centres.size < 2:
        return float(time_s)
    b = (line[-1] - line[0]) / (centres.size - 1)
    u = (time_s - line[0]) / b  # (fractional interval index)
    m = np.arange(centres.size)
    if u < 0 or u > centres.size - 1:  # (outside: the nearest end's offset from the line)
        e = centres[0] - line[0] if u < 0 else centres[-1] - line[-1]
        return float(time_s + e)
    return float(np.interp(u, m, centres))


def _detect_pair(payload):
    """One pair's `detection.detect` (module level: it runs in the worker processes of
    `detect_all`); a ValueError (bad input) is returned, not raised, so that the caller can
    name the pair."""
    t, y, lam, t_int, kw = payload
    try:
        return detection.detect(t, y, lam, t_int, **kw)
    except ValueError as exc:
        return exc


def detect_all(c, p_fa=1e-3, amplitude_only=None, keep_maps=False, progress=False,
               constant_speed=False, max_accel_mps2=None, min_speed_mps=None, workers=1):
    """Detections of every pair of a correlations dict (``h5io.read_correlations``).

    constant_speed: fit the constant-speed signature (no along-track acceleration; more
    precise when the target really does not accelerate, biased when it does).
    max_accel_mps2, min_speed_mps: a stated prior on the target (`prior_kw`).
    workers: processes over the pairs (1: in this process; 0: one per core). The detector
    draws nothing at random, so the detections are the same for any number of workers.
    Returns (det dict for ``h5io.write_detections``, {(n, k): Detection})."""
    prior = prior_kw(max_accel_mps2, min_speed_mps)
    P = c["prompt"]
    n_tx, n_rx, n_t = P.shape
    if n_tx == 0 or n_rx == 0:
        what = ("no transmitters (a recording in which ingest acquired no satellite?)"
                if n_tx == 0 else "no receivers")
        raise h5io.InputError(f"{c['path']}: {what}: nothing to detect")
    t = np.asarray(c["t_s"], float)
    spacing = h5io.spacing_s(t)
    t_int = float(c["attrs"].get("t_int_s", spacing))
    real = not np.iscomplexobj(P)
    ratio = None  # the code taper of the signature's tails, for a signal we know
    name = signal_name(c)
    lam = wavelength_of(c)
    if name in signals.SIGNALS:
        ratio = signals.get(name).code_carrier_ratio
    amp = real if amplitude_only is None else bool(amplitude_only)
    shape = (n_tx, n_rx)
    out = dict(crossing_time_s=np.full(shape, np.nan), crossing_time_sigma_s=np.full(shape, np.nan),
               detected=np.zeros(shape, bool), chirp_rate_hzps=np.full(shape, np.nan),
               snr_db=np.full(shape, np.nan), p_value=np.full(shape, np.nan),
               statistic=np.full(shape, np.nan), threshold=np.full(shape, np.nan),
               ambiguity_index=np.full(shape, np.nan),
               crossing_time_sigma_fisher_s=np.full(shape, np.nan),
               side_minima_weight=np.full(shape, np.nan),
               accel_at_limit=np.zeros(shape, bool))
    phase_span = np.full(shape, np.nan)  # the direct path's phase excursion (JSON only)
    tasks = []
    lines = {}  # a pair's uniform axis, the line through its own centres (t_pair_s)
    for n in range(n_tx):
        per = None
        if not amp:
            b = h5io.bit_period_s(c, n)
            # samples a bit from the samples' spacing, not from t_int_s (a file decimated
            # to 2 ms that still said 1 ms had its bits wiped at half their period: six
            # false detections, hundreds of ms off); beyond the record: one bit
            per = detection.samples_per_bit(b, spacing)
        kw = dict(p_fa=p_fa, amplitude_only=amp, bit_period=per, return_map=keep_maps,
                  chirp_slope=not constant_speed, code_chip_ratio=ratio, **prior)
        for k in range(n_rx):
            if c["valid"][n, k]:
                y = np.abs(P[n, k]) if amp else np.asarray(P[n, k])
                if c.get("t_pair_s") is not None:
                    lines[(n, k)] = h5io.pair_line(c["t_pair_s"][n, k])
                tasks.append(((n, k), (lines.get((n, k), t), y, lam, t_int, kw)))

    def refuse(key, exc):
        n, k = key
        # (a time axis far coarser than the integration: written in ms, labelled s?)
        hint = (f"; /correlations/t_s is spaced {spacing:g} s, {spacing / t_int:.0f} x the "
                f"file's t_int_s of {t_int:g} s: times in ms rather than s?"
                if t_int > 0 and spacing >= 100 * t_int else "")
        raise h5io.InputError(f"{c['path']}: pair {c['tx_id'][n]}-{c['rx_id'][k]}: "
                              f"{exc}{hint}") from None

    if workers == 1 or len(tasks) <= 1:  # in this process: a bad pair refused at once
        found = {}
        with progress_bar(len(tasks), "detect", "pair", progress) as bar:
            for key, payload in tasks:
                found[key] = _detect_pair(payload)
                if isinstance(found[key], ValueError):
                    refuse(key, found[key])
                bar.update()
    else:
        found = run_tasks(_detect_pair, tasks, workers=workers, progress=progress,
                          desc="detect", unit="pair", parallel_kernels=False)
        for key, _ in tasks:  # the first bad pair in the pairs' order
            if isinstance(found[key], ValueError):
                refuse(key, found[key])
    results = {key: found[key] for key, _ in tasks}  # the pairs' order, not the finish's
    for (n, k), line in lines.items():  # a pair timed on its line: the time read off its
        d = results[(n, k)]  # own centres (the line leaves the range's curvature: 0.8 us at
        if d.detected and math.isfinite(d.time_s):  # 2 minutes)
            results[(n, k)] = dataclasses.replace(
                d, time_s=_on_centres(c["t_pair_s"][n, k], line, d.time_s))
    for (n, k), d in results.items():
        out["detected"][n, k] = bool(d.detected) and math.isfinite(d.time_s)
        for key, val in (("crossing_time_s", d.time_s), ("crossing_time_sigma_s", d.sigma_s),
                         ("chirp_rate_hzps", d.chirp_rate_hzps), ("snr_db", d.snr_db),
                         ("ambiguity_index", d.ambiguity_index),
                         ("crossing_time_sigma_fisher_s", d.sigma_fisher_s),
                         ("side_minima_weight", d.side_minima_weight)):
            if out["detected"][n, k]:
                out[key][n, k] = val
        out["accel_at_limit"][n, k] = bool(out["detected"][n, k] and d.accel_at_limit)
        phase_span[n, k] = d.direct_phase_span_rad
        out["p_value"][n, k] = d.p_value
        out["statistic"][n, k] = d.statistic
        out["threshold"][n, k] = d.threshold
    det = dict(tx_id=c["tx_id"], rx_id=c["rx_id"], tx_pos_m=c["tx_pos_m"],
               tx_vel_mps=c.get("tx_vel_mps", np.zeros((n_tx, 3))), rx_pos_m=c["rx_pos_m"],
               rx_pos_sigma_m=np.asarray(c.get("rx_pos_sigma_m", np.zeros(n_rx)), float),
               tx_pos_sigma_m=np.asarray(c.get("tx_pos_sigma_m", np.zeros(n_tx)), float),
               **out)
    det["direct_phase_span_rad"] = phase_span
    return det, results


def prior_attrs(max_accel_mps2=None, min_speed_mps=None, constant_speed=False):
    """The stated prior as provenance attributes (NaN: none stated), and the detector's
    hypothesis box on |acc / v| (1/s) that holds without a stated acceleration (NaN with
    one, where the stated limit governs, and at constant speed, where none is fitted)."""
    box = max_accel_mps2 is None and not constant_speed
    return dict(max_accel_mps2=math.nan if max_accel_mps2 is None else float(max_accel_mps2),
                min_speed_mps=math.nan if min_speed_mps is None else float(min_speed_mps),
                accel_box_per_s=detection.ACCEL_BOX_PER_S if box else math.nan)


def truth_of(c):
    """The detections file's /truth from a simulated correlations file (None otherwise)."""
    tr = c.get("truth")
    if not tr or "crossing_time_s" not in tr or "target_pos_m" not in tr:
        return None  # (a truth of crossing times alone: in the JSON, not in the file)
    return dict(crossing_time_s=tr["crossing_time_s"], target_pos_m=tr["target_pos_m"],
                target_vel_mps=tr["target_vel_mps"], target_acc_mps2=tr["target_acc_mps2"],
                tx_pos_m=tr.get("tx_pos_m", c["tx_pos_m"]),
                rx_pos_m=tr.get("rx_pos_m", c["rx_pos_m"]))  # (true; /geometry: measured)


def _finite(a, n, k):
    return float(a[n, k]) if a is not None and math.isfinite(a[n, k]) else None


def signal_name(c):
    """The ``signal`` attribute of a correlations dict as text (None when absent)."""
    return h5io.text(c["attrs"].get("signal"))


def wavelength_of(c):
    """The carrier's wavelength (m) of a correlations dict: its attribute wavelength_m,
    else the named signal's, else GPS L1's (a file naming B3I without wavelength_m had been
    taken at L1's 0.190 m; the wavelength sets the chirp-rate search's range from the
    speed and distance ranges, v^2 / (lambda d))."""
    name = signal_name(c)
    lam = c["attrs"].get("wavelength_m")
    if lam is not None:
        return float(lam)
    return signals.get(name).wavelength_m if name in signals.SIGNALS else 0.19029367279836487


def warnings_of(c, det):
    """Every warning line of a detection run (`valid_warnings`, `taper_warnings`,
    `wavelength_warnings`, `prompt_warnings`, `bit_warnings`, `phase_warnings`)."""
    return (valid_warnings(c) + taper_warnings(c) + wavelength_warnings(c)
            + prompt_warnings(c) + bit_warnings(c) + phase_warnings(c, det))


def valid_warnings(c):
    """A line when the file has pairs but /correlations/valid is false for every one of
    them: nothing is detected (the detections file is written, every pair not detected),
    which had passed without a word."""
    v = np.asarray(c["valid"], bool)
    if v.size == 0 or v.any():
        return []
    return [f"warning: {c['path']}: /correlations/valid is false for all {v.size} pairs: "
            "nothing to detect (every pair written as not detected)"]


def wavelength_warnings(c):
    """A line when the attribute wavelength_m, without a signal we know, lies outside the
    GNSS bands' 0.15 to 0.30 m: the chirp-rate range and the speed follow from it (23.63,
    B3I's wavelength in centimetres, had moved the crossings by up to 340 ms, exit 0)."""
    lam = c["attrs"].get("wavelength_m")
    if lam is None:
        return []
    lam = float(lam)
    if signal_name(c) in signals.SIGNALS or 0.15 <= lam <= 0.30:
        return []  # (a named signal's is checked on reading: `h5io.read_correlations`)
    return [f"warning: {c['path']}: /correlations attribute wavelength_m is {lam:g} m, but "
            "GNSS carriers are 0.15 to 0.30 m: the detector's chirp-rate range and every "
            "crossing time depend on it (metres expected)"]


def prompt_warnings(c):
    """A line when the prompt is real: it is read as the amplitude |y| (amplitude-only
    detection); an in-phase-only prompt is not an amplitude and loses crossings."""
    if np.iscomplexobj(c["prompt"]):
        return []
    return [f"warning: {c['path']}: /correlations/prompt is real ({c['prompt'].dtype}): read "
            "as the amplitude |y| (amplitude-only detection); store the complex prompt (c8) "
            "where the receiver has it (docs/FORMAT.md)"]


def taper_warnings(c):
    """A line when the correlations file names no signal we know (its ``/correlations``
    attribute ``signal``): the signature's code taper, which depends on the chip rate,
    is then not modelled, and the crossing times move by up to about half a sigma
    against the same prompts with it (a third party's file of the required datasets only:
    -205 to +275 us at sigmas of 0.4 to 0.5 ms, measured)."""
    name = signal_name(c)
    if name in signals.SIGNALS:
        return []
    what = "names no signal" if name is None else f"names the signal {name!r}, not one of ours"
    return [f"warning: {c['path']}: /correlations {what}: the signature's code taper is not "
            "modelled (crossing times off by up to about half a sigma); set the attribute "
            f"signal to one of {', '.join(signals.SIGNALS)} (docs/FORMAT.md)"]


LONG_BIT_PERIOD_S = 0.1  # GNSS data bits last 2 ms (BeiDou D2) to 20 ms (GPS C/A, D1)


def bit_warnings(c):
    """Lines naming the transmitters whose ``/correlations/bit_period_s`` is longer than
    any GNSS data bit (LONG_BIT_PERIOD_S): the detector then wipes no bits there (a pilot
    channel), and bits left in the prompt make every crossing time wrong. 20 there is
    most likely the API's bit period in intervals written where FORMAT.md asks for
    seconds (0.02): it had gone through silently (a target 8300 km up, exit 0)."""
    bp = c.get("bit_period_s")
    if bp is None:
        return []
    bp = np.asarray(bp, float)
    return [f"warning: {c['path']}: /correlations/bit_period_s is {bp[n]:g} s for "
            f"{c['tx_id'][n]}: longer than any GNSS data bit (2 to 20 ms), so no bits are "
            "wiped there (right only for a pilot signal); the dataset is in seconds (0.02 "
            "for GPS C/A, not 20)" for n in range(bp.size)
            if np.isfinite(bp[n]) and bp[n] > LONG_BIT_PERIOD_S]


def phase_warnings(c, det):
    """Lines naming the pairs whose direct path's phase drifts by more than
    `detection.DIRECT_PHASE_SPAN_RAD` over the record (the false-alarm law fails there)."""
    a = det.get("direct_phase_span_rad")
    if a is None:
        return []
    bad = [(n, k) for n, k in np.argwhere(np.isfinite(a) & (a > detection.DIRECT_PHASE_SPAN_RAD))]
    return [f"warning: {c['tx_id'][n]}-{c['rx_id'][k]}: the direct path's phase drifts by "
            f"{a[n, k]:.2f} rad over the record (above {detection.DIRECT_PHASE_SPAN_RAD:g}: the "
            "detection test's false-alarm rate no longer holds; derotate the prompt, e.g. "
            "remove a residual Doppler)" for n, k in bad]


def summary(c, det):
    """The JSON of DESIGN.md section 7: {"crossings": [...]} (plus the truth where known)."""
    tr = c.get("truth") or {}
    tc = tr.get("crossing_time_s")
    rows = []
    for n in range(len(c["tx_id"])):
        for k in range(len(c["rx_id"])):
            if not c["valid"][n, k]:
                continue
            ok = bool(det["detected"][n, k])

            def f(x):
                return float(x) if ok and math.isfinite(x) else None

            row = dict(tx=c["tx_id"][n], rx=c["rx_id"][k], time_s=f(det["crossing_time_s"][n, k]),
                       sigma_s=f(det["crossing_time_sigma_s"][n, k]),
                       chirp_rate_hzps=f(det["chirp_rate_hzps"][n, k]),
                       snr_db=f(det["snr_db"][n, k]), detected=ok,
                       ambiguity_index=f(det["ambiguity_index"][n, k]),
                       sigma_fisher_s=f(det["crossing_time_sigma_fisher_s"][n, k]),
                       side_minima_weight=f(det["side_minima_weight"][n, k]),
                       accel_at_limit=bool(det["accel_at_limit"][n, k]),
                       direct_phase_span_rad=_finite(det.get("direct_phase_span_rad"), n, k),
                       p_value=(float(det["p_value"][n, k])
                                if math.isfinite(det["p_value"][n, k]) else None))
            if tc is not None:
                row["true_time_s"] = (float(tc[n, k]) if math.isfinite(tc[n, k]) else None)
            rows.append(row)
    return dict(crossings=rows)


def map_name(tx_id, rx_id):
    """The /maps group of a pair."""
    return f"{tx_id}-{rx_id}"


def check_map_names(c):
    """Refuse (InputError, exit 2) ids whose /maps/<tx>-<rx> names collide ("T-1" with "R"
    and "T" with "1-R": one map had been lost, the other filed under both pairs, exit 0);
    checked before any work when the maps are asked for."""
    seen = {}
    for n, a in enumerate(c["tx_id"]):
        for k, b in enumerate(c["rx_id"]):
            name = map_name(a, b)
            if name in seen:
                raise h5io.InputError(
                    f"{c['path']}: pairs {seen[name]} and ({a}, {b}) would both be stored as "
                    f"/maps/{name} (ids holding '-'); rename the stations or leave out --maps")
            seen[name] = f"({a}, {b})"


def write(path, c, det, results, p_fa, overwrite=False, keep_maps=False,
          constant_speed=False, parent_shown=None, max_accel_mps2=None, min_speed_mps=None):
    h5io.write_detections(path, det, None, overwrite, source=c.get("source", "correlations"),
                          method="fsrsim.detection (TF ridge + Fresnel fit)",
                          truth=truth_of(c), parent_path=c["path"], parent_shown=parent_shown,
                          extra=dict(p_fa=p_fa, maps=keep_maps,
                                     model="constant speed" if constant_speed
                                     else "along-track acceleration fitted",
                                     **prior_attrs(max_accel_mps2, min_speed_mps,
                                                   constant_speed)),
                          more=dict(p_value=det["p_value"], statistic=det["statistic"],
                                    threshold=det["threshold"],
                                    ambiguity_index=det["ambiguity_index"],
                                    side_minima_weight=det["side_minima_weight"],
                                    accel_at_limit=det["accel_at_limit"]),
                          maps={map_name(c["tx_id"][n], c["rx_id"][k]): r.tf_map
                                for (n, k), r in results.items()
                                if keep_maps and getattr(r, "tf_map", None) is not None})
