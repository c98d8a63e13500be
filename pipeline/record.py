"""`fsr record`: a scenario -> the raw IF recordings its receivers would capture.

One file per receiver (``RX.dat``, a DESIGN.md section 7 sample format), with every
satellite's direct and scattered path and the receiver's noise
(``fsrsim.simulate.receiver_samples``), streamed 100 code periods at a time, so a minute at
20.46 Msps never sits in memory whole. Beside them ``stations.toml`` (the receivers in the
files' order and the satellites, under the ids ``fsr ingest`` gives them: ``G03``, ``C19``)
and ``truth.json`` (signal, sample rate, format, full scale, the satellites' PRN and C/N0,
each pair's true crossing time, and each pair's direct path at t = 0 as an acquisition
should find it: ``direct``, with ``range_m``, ``doppler_hz``, ``code_phase_samples``). Then

    fsr ingest DIR/R1.dat DIR/R2.dat ... --signal S --sample-rate-hz FS --format F \\
        --stations DIR/stations.toml -o corr.h5

runs the receiver (acquisition, tracking) on them, and ``fsr replay`` the rest of the chain.
The files are written into a staging folder of this run's own beside DIR
(``.DIR.partial-XXXX``) and moved into DIR when all are complete.

Scale: unit noise variance per complex sample, each satellite at amplitude
sqrt((C/N0) / fs). The integer formats map the full scale 1.74 + 2.5 sum(amplitudes) to
their largest value: the sum-of-uniforms noise is bounded at 1.73 per component and a
satellite's direct plus scattered path at |1 + S| <= 2.5 times its amplitude, so nothing
clips (the count of clipped components is reported); the int8 step is then 1/45 of the
noise's sigma for a few satellites at 45 dB-Hz (a negligible loss), coarser with many
strong ones.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from fsrsim import scene as scenemod, signals, simulate as simmod

from . import h5io
from . import simulate as simstage
from .executor import progress_bar
from .folders import refuse_existing, refuse_inputs, staged_folder
from .ingest import sat_id
from .recordings import FORMATS, check_format, write

NOISE_BOUND = 1.74  # the sum-of-uniforms noise's bound per component: sqrt(3)


def _toml_vec(v):
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def stations_toml(sc, spec, exact=False):
    """The stations file: positions as measured (`simulate.stations`: the [errors] station
    sigmas drawn about the true ones, and each station's ``pos_sigma_m``), or the true ones
    (exact)."""
    rx, tx, rs, ts = simstage.stations(sc, exact)
    lines = ["# written by fsr record: receivers in the order of the recordings"
             + ("" if exact else "; positions as measured (truth.json: the true ones)")]
    for rid, p, sg in zip(sc.rx_id, rx, rs):
        lines += ["", "[[receiver]]", f"id = {json.dumps(rid)}", f"pos_m = {_toml_vec(p)}"]
        if sg > 0:
            lines.append(f"pos_sigma_m = {float(sg)!r}")
    for prn, p, v, sg in zip(spec.prn, tx, sc.tx_vel_mps, ts):
        lines += ["", "[[transmitter]]", f'id = "{sat_id(spec.signal, prn)}"',
                  f"pos_m = {_toml_vec(p)}  # at t = 0", f"vel_mps = {_toml_vec(v)}"]
        if sg > 0:
            lines.append(f"pos_sigma_m = {float(sg)!r}")
    return "\n".join(lines) + "\n"


def _check(sc, spec):
    for rid in sc.rx_id:
        if not re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", rid):
            raise h5io.InputError(f"receiver id {rid!r}: fsr record names its file after it; "
                                  "use letters, digits, '_', '-' and '.' (not first)")
    seen = {}
    for tid, prn in zip(sc.tx_id, spec.prn):
        if prn in seen:
            raise h5io.InputError(f"transmitters {seen[prn]!r} and {tid!r}: the same PRN {prn} "
                                  "in one recording (give each its own [[transmitter]] prn)")
        seen[prn] = tid


MAX_BLOCKS = 10_000_000  # code periods a recording: 10 000 s (2.8 h) of 1 ms codes


def _check_size(out_dir, shown, n_per, n_blocks, n_rx, fmt):
    """Refuse (exit 2), before any work, a recording longer than MAX_BLOCKS code periods (the
    synthesis keeps per-period arrays: 1e5 s had been killed for memory after a minute) or
    larger than the free space where it is written."""
    import shutil

    if n_blocks > MAX_BLOCKS:
        raise h5io.InputError(f"scenario.duration_s: {n_blocks} code periods, more than "
                              f"fsr record's {MAX_BLOCKS} ({MAX_BLOCKS // 1000} s of 1 ms codes)")
    size = n_blocks * n_per * n_rx * FORMATS[fmt][1]
    where = Path(out_dir)
    while not where.exists():
        where = where.parent
    free = shutil.disk_usage(where).free
    if size > free:
        raise h5io.InputError(f"{shown}: the recordings need {size / 1e9:.3g} GB ({n_rx} "
                              f"receivers, {n_blocks * n_per} {fmt} samples each), and "
                              f"{free / 1e9:.3g} GB are free there")


def run(sc, out_dir, fmt="int16", overwrite=False, progress=True, exact_stations=False):
    """Write the recordings of a validated Scenario into out_dir; returns the summary.
    exact_stations: stations.toml with the true positions (default: as measured)."""
    check_format(fmt)
    shown = str(out_dir)
    out_dir = Path(out_dir).resolve()
    names = [f"{r}.dat" for r in sc.rx_id] + ["stations.toml", "truth.json"]
    refuse_existing(out_dir, names, overwrite, shown, inputs=[sc.source])
    spec = sc.sim_spec("sample")  # (checked there)
    _check(sc, spec)
    scene = sc.scene()
    n_per, n_blocks, amps = simmod.recording_layout(spec)
    _check_size(out_dir, shown, n_per, n_blocks, len(sc.rx_id), fmt)
    full_scale = NOISE_BOUND + 2.5 * sum(amps)
    # a previous recording's files this one does not replace are removed with the move
    old = _previous_files(out_dir) if overwrite else []
    refuse_inputs(out_dir, old, [sc.source])  # (the move removes them too)
    with staged_folder(out_dir, names, old, shown, "the recordings") as stage:
        counts, stats = [], {"clipped": 0}
        with progress_bar(len(sc.rx_id) * n_blocks, "record", "ms", progress) as bar:
            for k, rid in enumerate(sc.rx_id):
                def chunks(k=k):
                    for x in simmod.receiver_samples(scene, spec, sc.tx_id, sc.rx_id, k):
                        bar.update(x.size // n_per)
                        yield x
                counts.append(write(stage / f"{rid}.dat", chunks(), fmt, full_scale,
                                    stats=stats))
        (stage / "stations.toml").write_text(stations_toml(sc, spec, exact_stations))
        cr = scenemod.crossings(scene, 0.0, spec.duration_s)
        sig = signals.get(spec.signal)
        truth = dict(
            signal=spec.signal, sample_rate_hz=spec.sample_rate_hz, format=fmt,
            full_scale=full_scale, clipped=stats["clipped"], samples=counts[0],
            duration_s=counts[0] / spec.sample_rate_hz,
            files=[f"{r}.dat" for r in sc.rx_id],
            transmitters=[dict(id=t, ingest_id=sat_id(spec.signal, p), prn=int(p),
                               cn0_dbhz=float(c), amplitude=a,
                               pos_m=[float(x) for x in q])  # (true, at t = 0)
                          for t, p, c, a, q in zip(sc.tx_id, spec.prn, spec.cn0_dbhz, amps,
                                                   np.asarray(sc.tx_pos_m, float))],
            crossings=[dict(tx=sc.tx_id[n], rx=sc.rx_id[k],
                            time_s=(float(cr.crossing_time_s[n, k])
                                    if np.isfinite(cr.crossing_time_s[n, k]) else None))
                       for n in range(len(sc.tx_id)) for k in range(len(sc.rx_id))],
            # what an acquisition of each recording should find (a review had derived it
            # from the geometry by hand)
            direct=[dict(tx=sc.tx_id[n], rx=sc.rx_id[k], **simmod.direct_acquisition_truth(
                scene, sig, n, k, spec.sample_rate_hz))
                for n in range(len(sc.tx_id)) for k in range(len(sc.rx_id))],
            receivers=[dict(id=r, pos_m=[float(x) for x in p])
                       for r, p in zip(sc.rx_id, np.asarray(sc.rx_pos_m, float))],
            source=f"simulation:{sc.name}", seed=int(spec.seed))
        (stage / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
    return dict(output=shown, files=[str(Path(shown) / f"{r}.dat") for r in sc.rx_id],
                samples=counts[0], format=fmt, sample_rate_hz=spec.sample_rate_hz,
                signal=spec.signal, clipped=stats["clipped"])


def _previous_files(out_dir):
    """The recordings a previous fsr record listed in DIR/truth.json (plain names only)."""
    try:
        old = json.loads((out_dir / "truth.json").read_text()).get("files", [])
    except (OSError, ValueError, AttributeError):
        return []
    return [f for f in old if isinstance(f, str) and "/" not in f and f.endswith(".dat")]
