"""The ``fsr`` command line.

Exit codes: 0 ok, 1 failure, 2 bad input or geometry (or an output that exists without
--overwrite), 3 a file of the wrong schema or version.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

from fsrsim.estimators import METHODS, MODELS, GeometryError
from fsrsim.scene import SceneError

from . import config as cfgmod
from . import h5io

log = logging.getLogger("fsr")


def _path(text: str) -> Path:
    """A path argument; an empty one (an unset shell variable, say) is refused (exit 2)
    rather than read as the current folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    return Path(text)


def _scenario(args):
    """The scenario with --set overrides, and its raw (override-free) table for sweeps."""
    ov = [cfgmod.parse_assignment(s) for s in (args.set or [])]
    sc = cfgmod.load(args.scenario, ov)
    return sc, tomllib.loads(sc.text)


def _seeded_scenario(args):
    """The scenario with --set overrides and --seed (when given) as its root seed."""
    import dataclasses

    _check_seed(args)
    sc, _ = _scenario(args)
    return sc if args.seed is None else dataclasses.replace(sc, seed=args.seed)


def _check_seed(args):
    """--seed, when given, is a root seed >= 0 (exit 2 otherwise)."""
    if getattr(args, "seed", None) is not None and args.seed < 0:
        raise cfgmod.ConfigError(f"--seed: expected a value >= 0, found {args.seed}")


def _p_fa_argument(p, when="", default=1e-3):
    """The detector's --p-fa (checked by `_check_p_fa`); when: the option's condition, as
    "--level signal", named in its help; default None: given or not (1e-3 where used)."""
    p.add_argument("--p-fa", type=float, default=default,
                   help="detector false-alarm probability per channel, in (0, 0.5] "
                   + (f"({when}; " if when else "(") + "default 1e-3)")


def _swap_iq_argument(p):
    p.add_argument("--swap-iq", action="store_true",
                   help="read each sample as Q + jI: a spectrally inverted recording (a front "
                   "end with a high-side mixer or its I and Q swapped), whose satellites "
                   "acquire at the mirrored Doppler and never lock")


def _exact_stations_argument(p, what="the output"):
    p.add_argument("--exact-stations", action="store_true",
                   help=f"the stations' true positions with zero sigmas in {what} (default: "
                   "as measured, the [errors] receiver_pos_m and transmitter_pos_m drawn "
                   "about them and stated)")


def _workers_argument(p):
    p.add_argument("--workers", type=int, default=0,
                   help="processes over the pairs for the detection (default 0: one per "
                   "core; the detections are the same for any number)")


def _check_workers(workers):
    """--workers >= 0 (0: all cores), exit 2 otherwise."""
    if workers < 0:
        raise cfgmod.ConfigError(f"--workers: expected 0 (all cores) or more, found "
                                 f"{workers}")


def _check_trials_workers(trials, workers):
    """--trials >= 1 and --workers >= 0 (0: all cores), exit 2 otherwise."""
    if trials < 1:
        raise cfgmod.ConfigError(f"--trials: expected a positive number, found {trials}")
    _check_workers(workers)


class _StdoutClosed(Exception):
    """stdout was closed by its reader while the result was printed (`| head`)."""


def _emit(args, obj, human):
    _print(h5io.json_text(obj) if args.json else human)


def _fmt(v, w=9):
    return f"{v:{w}.3g}" if v is not None else f"{'-':>{w}}"


# ------------------------------------------------------------------------ montecarlo


def cmd_montecarlo(args):
    from . import montecarlo as mcstage
    from . import plots

    _check_seed(args)
    sc, raw = _scenario(args)
    fig = args.figure or args.output.with_suffix(".png")
    _check_outputs(args, [args.output, fig], [args.scenario])
    plots.check_figure_path(fig)
    if args.checkpoint is not None:
        ck = args.checkpoint.resolve()
        for p in (args.output, fig, args.scenario):
            if ck == Path(p).resolve():
                # (the chunks' folder at the output's name: all the trials run, then exit 2
                # "exists", or the figure's move failed, exit 1, the output left without it)
                raise cfgmod.ConfigError(f"--checkpoint {args.checkpoint}: the same path as "
                                         f"{p}; choose another folder")
        for p in (args.output, fig):
            if ck in Path(p).resolve().parents:
                raise cfgmod.ConfigError(f"--checkpoint {args.checkpoint}: the output {p} is "
                                         "inside it (the folder is emptied at the end)")
    if args.level == "signal":
        args.p_fa = 1e-3 if args.p_fa is None else args.p_fa
        _check_p_fa(args.p_fa)
        prior = _check_prior(args)
    else:
        given = [o for o, v in (("--max-accel", args.max_accel is not None),
                                ("--min-speed", args.min_speed is not None),
                                ("--p-fa", args.p_fa is not None),
                                ("--constant-speed", args.constant_speed)) if v]
        if given:
            raise cfgmod.ConfigError(f"{' / '.join(given)}: the detector's options, for "
                                     "--level signal only (the crossing level runs no "
                                     "detector)")
    trials = sc.montecarlo["trials"] if args.trials is None else args.trials
    _check_trials_workers(trials, args.workers)
    seed = sc.seed if args.seed is None else args.seed
    sweep = cfgmod.parse_sweep(args.sweep) if args.sweep else None
    if args.seed is not None and sweep is not None and sweep[0] == mcstage.SEED_KEY:
        raise cfgmod.ConfigError(f"--seed and --sweep {mcstage.SEED_KEY}: both set the root "
                                 "seed; give one")
    if sweep is not None:
        # validate every point's scenario before any work
        mcstage.sweep_scenarios(sc, raw, sweep)
    if args.level != "signal":  # (the signal level detects: its pd says it)
        for w in _unseen_warnings(sc):
            print(f"fsr montecarlo: {w}", file=sys.stderr)
    backend = "dask" if args.scheduler else args.backend
    runner = mcstage.run_signal if args.level == "signal" else mcstage.run
    kw = dict(p_fa=args.p_fa, constant_speed=args.constant_speed, **prior) \
        if args.level == "signal" else {}
    out = runner(sc, raw, trials, seed, sweep, args.method, args.model, args.workers,
                 progress=not args.quiet, backend=backend, scheduler=args.scheduler,
                 checkpoint=args.checkpoint, **kw)
    title = f"{sc.name}: " + (f"sweep of {sweep[0]}" if sweep else "one scenario")
    # the figure is drawn first and named with the HDF5: neither is left without the other
    with plots.staged_figure(plots.sweep_figure if sweep else plots.point_figure, out, fig,
                             title):
        mcstage.write(args.output, out, sc, args.overwrite, store_trials=not args.no_trials)
    if "checkpoint" in out:
        out["checkpoint"].remove()  # the output is whole: the chunks are no longer needed
    s = out["summary"]
    s["output"] = str(args.output)
    s["figure"] = str(fig)
    _emit(args, s, _mc_table(s))
    return 0


def _check_outputs(args, paths, inputs=()):
    """Refuse existing outputs without --overwrite, an output named twice, and an output
    that is one of the inputs (exit 2): checked before any work, so nothing is touched."""
    import os

    res = [Path(p).resolve() for p in paths]
    if len(set(res)) != len(res):
        raise cfgmod.ConfigError(f"outputs {', '.join(map(str, paths))}: the same file twice")
    for q in inputs:  # (a missing input had raised FileNotFoundError here, exit 1, when
        h5io.check_input_file(q)  # the output existed: the --overwrite rerun)
    for p in paths:
        p = Path(p)
        # (and the names the outputs are written to before their rename: an input called
        # sim.h5.partial had been truncated and renamed to sim.h5, exit 0)
        for t in (p, p.with_name(p.name + ".partial"),
                  p.with_name(p.stem + ".partial" + p.suffix)):
            for q in inputs:
                if t.exists() and os.path.samefile(t, q):
                    raise cfgmod.ConfigError(
                        f"{p}: " + ("is the input file" if t == p else
                                    f"would be written through {t.name}, the input file")
                        + "; choose another output")
        if Path(p).exists() and not args.overwrite:
            raise h5io.OutputExists(f"{p}: exists; refusing to overwrite it without "
                                    "--overwrite")


def _mc_table(s):
    lines = [f"Monte Carlo: {s['trials']} trials, seed {s['seed']}, model {s['model']}"
             + (f", sweep {s['sweep']}" if s["sweep"] else "")]
    lines.append(f"{'value':>10} {'method':>8} {'x0':>9} {'y0':>9} {'z0':>9} {'|v|':>9} "
                 f"{'|a|':>9} {'eff z0':>7}   RMSE (m, m/s, m/s^2)")
    crlb = s["crlb"]
    for i, p0 in enumerate(s["points"]):
        for m, pts in s["methods"].items():
            p = pts[i]
            vn, an = (None if any(x is None for x in v)  # (unsolved: "-", not 0)
                      else float(np.sqrt(np.sum(np.square(v))))
                      for v in (p["rmse_vel_mps"], p["rmse_acc_mps2"]))
            eff = p["efficiency"][2]
            lines.append(f"{_fmt(p['value'], 10)} {m:>8} {_fmt(p['rmse_pos_m'][0])} "
                         f"{_fmt(p['rmse_pos_m'][1])} {_fmt(p['rmse_pos_m'][2])} {_fmt(vn)} "
                         f"{_fmt(an)} {_fmt(eff, 7)}")
        for c in ("plane", "3d"):
            b = crlb[c][i]
            if b["std_pos_m"][0] is not None:
                lines.append(f"{'':>10} {'CRLB ' + c:>8} {_fmt(b['std_pos_m'][0])} "
                             f"{_fmt(b['std_pos_m'][1])} {_fmt(b['std_pos_m'][2])}")
    if s.get("level") == "signal":
        for i, p0 in enumerate(s["points"]):
            solved = ", ".join(f"{m} {pts[i]['success_fraction']:.2f}"
                               for m, pts in s["methods"].items())
            lines.append(f"{_fmt(p0['value'], 10)} solved: {solved}")
        for d in s["detection"]:
            lines.append(f"{_fmt(d['value'], 10)} detector: " + "; ".join(
                f"{q['tx']}-{q['rx']} pd {q['pd']:.2f}" + (
                    f" bias {q['bias_s'] * 1e3:.3g} ms rmse {q['rmse_s'] * 1e3:.3g} ms "
                    f"(sigma {_sigma_ms(q)})" if q["rmse_s"] is not None
                    else "") for q in d["pairs"]))
    for m, why in s["refused"].items():
        lines.append(f"not applicable: {m}: {why}")
    for note in s.get("notes", []):
        lines.append(f"note: {note}")
    lines.append(f"written: {s['output']}, {s['figure']}")
    return "\n".join(lines)


# ------------------------------------------------------------------- crossings / estimate


def _plane_warnings(sc, method=None, tr=None):
    """A line when the scenario's target is off the plane of the baselines it crosses by
    more than 1 m, or enough to move a crossing by 1 us (`montecarlo.off_plane`): the plane's
    methods (paper, wls, gls, mlplane) assume it is in the plane, and their estimates carry
    that model error unnoticed (an edited height: 17.5 m off, 75 of its sigmas wrong with
    exit 0). None for a 3-D method. tr: the scenario's truth, if already computed."""
    from fsrsim import montecarlo as mc
    from fsrsim.estimators import DIM

    from .montecarlo import off_plane

    if method is not None and DIM.get(method) != 2:
        return []
    tr = mc.truth(sc.network(), sc.target(), sc.duration_s) if tr is None else tr
    if not np.any(np.isfinite(tr.crossing_time_s)):
        return []
    off = off_plane(sc, tr.crossing_time_s, tol_m=1.0)
    if off is None:
        return []
    moved = (f"its crossings {off[1] * 1e3:.3g} ms from those of its projection"
             if math.isfinite(off[1]) else
             "its projection on that plane misses some of those baselines")
    return [f"warning: the target is {off[0]:.3g} m off the plane of the baselines it "
            f"crosses ({moved}): the plane's methods"
            f"{'' if method is None else ' (' + method + ')'} assume it is in the plane; "
            "use ml3d / line3d, or put the target in the plane (with stations in one plane, "
            "--set target.height_m=H: docs/scenarios.md)"]


UNSEEN_FRESNEL_RADII = 10.0  # a miss this many Fresnel radii sqrt(lambda d) beside a
# baseline: no forward-scatter signature to time (pd about 0.1 already at 1.2 radii on
# paper_run, docs/pipeline.md "boundmap")


def _unseen_warnings(sc):
    """A line when the crossing level counts pairs that the target crosses outside the
    scene's forward-scatter region or misses by more than UNSEEN_FRESNEL_RADII Fresnel radii:
    their times are taken as measured with [errors] crossing_time_s, where no detector
    would see them (a review's network: 6 of 12 pairs 1.5 km beside their baselines, 36
    radii, and a bound 1000 x too good)."""
    from fsrsim import scene as scenemod

    scene = sc.scene()
    cr = scenemod.crossings(scene, 0.0, sc.duration_s)
    # (closest_time_s: every geometric crossing in the record, the crossing level's)
    geo = np.isfinite(cr.closest_time_s)
    if not np.any(geo):
        return []
    radius = np.sqrt(scene.wavelength_m * cr.fresnel_distance_m)
    with np.errstate(invalid="ignore"):
        far = geo & ~(np.isfinite(cr.crossing_time_s)
                      & (cr.miss_distance_m <= UNSEEN_FRESNEL_RADII * radius))
    if not np.any(far):
        return []
    names = [f"{sc.tx_id[n]}-{sc.rx_id[k]}" for n, k in zip(*np.nonzero(far))]
    with np.errstate(invalid="ignore"):
        miss = np.nanmax(np.where(far, cr.miss_distance_m, np.nan))
    return [f"warning: {len(names)} of {int(geo.sum())} crossed pairs ({', '.join(names)}) "
            f"are crossed outside the forward-scatter region or more than "
            f"{UNSEEN_FRESNEL_RADII:g} Fresnel radii beside the baseline (misses up to "
            f"{miss:.3g} m): the crossing level takes their times as measured with [errors] "
            "crossing_time_s, where a detector would not see them; `fsr boundmap "
            "--time-sigma signal` gives each pair's detection probability"]


def cmd_crossings(args):
    """Detections from the geometry (true crossing times), optionally perturbed."""
    from fsrsim import montecarlo as mc

    _check_seed(args)
    sc, _ = _scenario(args)
    _check_outputs(args, [args.output], [args.scenario])
    net, tgt, err = sc.network(), sc.target(), sc.error_model()
    tr = mc.truth(net, tgt, sc.duration_s)
    # (the scenario's own estimator: none for a 3-D one, whose model does not assume the
    # plane; a review had been warned of the plane with ml3d configured)
    for w in _plane_warnings(sc, sc.estimate["method"], tr) + _unseen_warnings(sc):
        print(f"fsr crossings: {w}", file=sys.stderr)
    seed = sc.seed if args.seed is None else args.seed
    n_tx, n_rx = tr.crossing_time_s.shape
    if args.perturb:
        cr = mc.perturbed(net, tr, err, *mc.draws(seed, 0, 1, n_tx, n_rx))
        t, txp, rxp = cr.time_s[0], cr.tx_pos_m[0], cr.rx_pos_m[0]
    else:
        t, txp, rxp = tr.crossing_time_s, sc.tx_pos_m, sc.rx_pos_m
    det = np.isfinite(t)
    d = dict(tx_id=sc.tx_id, rx_id=sc.rx_id, tx_pos_m=txp, tx_vel_mps=sc.tx_vel_mps,
             rx_pos_m=rxp, rx_pos_sigma_m=np.full(n_rx, err.receiver_pos_m),
             tx_pos_sigma_m=np.full(n_tx, err.transmitter_pos_m), crossing_time_s=t,
             crossing_time_sigma_s=np.where(det, err.crossing_time_s, np.nan), detected=det)
    truth = dict(crossing_time_s=tr.crossing_time_s, target_pos_m=tgt.pos_m,
                 target_vel_mps=tgt.vel_mps, target_acc_mps2=tgt.acc_mps2,
                 tx_pos_m=sc.tx_pos_m, rx_pos_m=sc.rx_pos_m)
    h5io.write_detections(args.output, d, sc, args.overwrite, stage="crossings",
                          method="geometry" + ("+gaussian" if args.perturb else ""),
                          truth=truth, seed=seed)
    obj = dict(output=str(args.output), channels=int(n_tx * n_rx),
               crossings=[dict(tx=sc.tx_id[n], rx=sc.rx_id[k],
                               time_s=None if not det[n, k] else float(t[n, k]),
                               sigma_s=float(np.broadcast_to(err.crossing_time_s, t.shape)
                                             [n, k]) if det[n, k] else None,
                               detected=bool(det[n, k]))
                          for n in range(n_tx) for k in range(n_rx)])
    _emit(args, obj, "\n".join([f"{c['tx']}-{c['rx']}: " + (f"{c['time_s']:.9f} s" if
                               c["detected"] else "no crossing") for c in obj["crossings"]]
                               + [f"written: {args.output}"]))
    return 0


def cmd_estimate(args):
    from . import estimate as eststage

    _check_outputs(args, [args.output], [args.detections])
    _check_alpha(args.alpha)
    d = h5io.read_detections(args.detections)
    est = eststage.from_detections(d, args.method, args.model, args.alpha)
    s = eststage.summary(d, est)
    h5io.write_estimate(args.output, d, est, s, args.overwrite, parent_path=args.detections)
    if s["left_out"]:
        print(f"warning: {', '.join(s['left_out'])}: detected without a 1-sigma (the fit "
              "failed): left out of the estimate", file=sys.stderr)
    for w in eststage.fit_warnings(s):
        print(f"warning: {w}", file=sys.stderr)
    s["output"] = str(args.output)
    human = [f"method {s['method']} (model {s['model']}), t_ref = {s['t_ref_s']:.6f} s",
             "pos_m   " + " ".join(f"{x:12.3f}" for x in s["pos_m"]) + "   1-sigma "
             + " ".join(f"{x:.3g}" for x in s["std_pos_m"]),
             "vel_mps " + " ".join(f"{x:12.3f}" for x in s["vel_mps"]),
             "acc_mps2" + " ".join(f"{x:12.3f}" for x in s["acc_mps2"])]
    if "error_pos_m" in s:
        human.append("error_pos_m " + " ".join(f"{x:.3g}" for x in s["error_pos_m"]))
    human.append(f"written: {args.output}")
    _emit(args, s, "\n".join(human))
    return 0


# ------------------------------------------------------------------------- paper figures


def cmd_paper(args):
    from . import paper

    _check_seed(args)
    _check_trials_workers(args.trials, args.workers)
    sc, raw = _scenario(args)
    res = paper.reproduce(sc, raw, args.out, args.trials, sc.seed if args.seed is None
                          else args.seed, args.workers, args.overwrite, not args.quiet,
                          only=args.only)
    _emit(args, res, paper.markdown_table(res))
    return 0


# ------------------------------------------------------------------------------ acquire


def cmd_acquire(args):
    from fsrsim.acquisition import acquire

    from .recordings import read

    sig = _check_rx_args(args)
    if args.max_periods < 1:
        raise cfgmod.ConfigError(f"--max-periods: expected 1 or more, found {args.max_periods}")
    if not 0 < args.p_fa < 1:
        raise cfgmod.ConfigError(f"--p-fa: expected a probability between 0 and 1, found "
                                 f"{args.p_fa}")
    prns = _prn_list(args.prn, sig)
    n_per = int(round(args.sample_rate_hz * sig.code_period_s))
    x = read(args.file, args.format, max_samples=n_per * args.max_periods, swap_iq=args.swap_iq)
    if x.size < n_per:
        raise cfgmod.ConfigError(f"{args.file}: {x.size} samples, less than one code period "
                                 f"({n_per} samples at {args.sample_rate_hz:g} Hz)")
    from .recordings import sample_warnings

    for w in sample_warnings(x, args.format, str(args.file)):
        print(f"fsr acquire: warning: {w}", file=sys.stderr)
    found, res = acquire(x, args.sample_rate_hz, sig.name, prns,
                         doppler_max_hz=args.doppler_max_hz, p_fa=args.p_fa)
    step = 0.5 / sig.code_period_s  # (`search`'s default: half a bin of 1 ms; 500 Hz for C/A)
    if not found:  # (as ingest says it)
        print(f"fsr acquire: warning: no satellite above the acquisition threshold in "
              f"{args.file}; if the recording has signal, check --format ({args.format}), "
              f"--sample-rate-hz ({args.sample_rate_hz:g}) and --signal ({sig.name})",
              file=sys.stderr)
    obj = dict(satellites=[dict(prn=r.prn, doppler_hz=r.doppler_hz,
                                code_phase_samples=r.code_phase_samples,
                                code_phase_fine_samples=round(r.code_phase_fine_samples, 3),
                                metric=r.metric)
                           for r in found],
               threshold=res[0].threshold, p_fa=args.p_fa, searched=[r.prn for r in res],
               doppler_step_hz=step)
    human = [f"{sig.name}: {len(found)} of {len(res)} PRNs above the threshold "
             f"{res[0].threshold:.2f} (false-alarm probability {args.p_fa:g} per PRN; "
             f"Doppler grid {step:g} Hz, so a Doppler within {step / 2:g} Hz; code phase: "
             "the sample at which the code period starts)"]
    human += [f"  PRN {r.prn:2d}  Doppler {r.doppler_hz:9.1f} Hz  code phase "
              f"{r.code_phase_samples:7d} ({r.code_phase_fine_samples:9.2f})  metric "
              f"{r.metric:8.1f}" for r in found]
    _emit(args, obj, "\n".join(human))
    return 0


def _check_rx_args(args):
    """The --signal, a finite sample rate above its chip rate, a finite Doppler span of
    0 .. 100 kHz; returns the signal."""
    from fsrsim import signals

    try:
        sig = signals.get(args.signal)
    except ValueError as exc:
        raise cfgmod.ConfigError(f"--signal: {exc}") from None
    if not (math.isfinite(args.sample_rate_hz) and args.sample_rate_hz > sig.chip_rate_hz):
        raise cfgmod.ConfigError(f"--sample-rate-hz {args.sample_rate_hz:g} is not a finite "
                                 f"rate above the {sig.name} chip rate {sig.chip_rate_hz:g} Hz")
    if not (math.isfinite(args.doppler_max_hz) and 0 <= args.doppler_max_hz <= 1e5):
        raise cfgmod.ConfigError(f"--doppler-max-hz: expected 0 to 100000 Hz, found "
                                 f"{args.doppler_max_hz:g}")
    return sig


def _prn_list(text, sig):
    """--prn's comma-separated PRNs, checked against the signal's (None: all of them)."""
    if not text:
        return None
    try:
        prns = [int(p) for p in text.split(",")]
    except ValueError:
        raise cfgmod.ConfigError(f"--prn: expected PRN numbers separated by commas, found "
                                 f"{text!r}") from None
    bad = [p for p in prns if p not in sig.prns]
    if bad:
        raise cfgmod.ConfigError(f"--prn: {sig.name} has no PRN {bad[0]} (PRNs "
                                 f"{sig.prns[0]}-{sig.prns[-1]})")
    dup = sorted({p for p in prns if prns.count(p) > 1})
    if dup:  # (acquire had searched PRN 19 twice and kept a side peak as a second one)
        raise cfgmod.ConfigError(f"--prn: PRN {', '.join(map(str, dup))} named more than "
                                 "once")
    return prns


def cmd_ingest(args):
    from . import ingest

    _check_outputs(args, [args.output],
                   list(args.files) + ([args.stations] if args.stations else []))
    sig = _check_rx_args(args)
    prns = _prn_list(args.prn, sig)
    if not (math.isfinite(args.carrier_smoothing_s) and args.carrier_smoothing_s >= 0):
        raise cfgmod.ConfigError(f"--carrier-smoothing-s: expected a finite value >= 0, found "
                                 f"{args.carrier_smoothing_s}")
    periods = (ingest.ACQUISITION_PERIODS if args.acquisition_periods is None
               else args.acquisition_periods)
    if periods < 1:
        raise cfgmod.ConfigError(f"--acquisition-periods: expected a whole number >= 1, found "
                                 f"{periods}")
    c = ingest.ingest(args.files, args.signal, args.sample_rate_hz, args.format, args.stations,
                      args.doppler_max_hz, carrier_smoothing_s=args.carrier_smoothing_s,
                      prns=prns, swap_iq=args.swap_iq, acquisition_periods=periods)
    ingest.write(args.output, c, args.overwrite)
    for w in c.get("warnings", []):
        print(f"fsr ingest: warning: {w}", file=sys.stderr)
    n = int(np.sum(c["valid"]))
    if not c["tx_id"] and not c.get("warnings"):
        print(f"fsr ingest: warning: no satellite above the acquisition threshold in "
              f"{', '.join(map(str, args.files))}; if the recording has signal, check "
              f"--format ({args.format}) and --sample-rate-hz ({args.sample_rate_hz:g})",
              file=sys.stderr)
    _emit(args, dict(output=str(args.output), channels=n, satellites=list(c["tx_id"])),
          f"{n} channels ({', '.join(c['tx_id'])}) over {len(c['rx_id'])} receivers, "
          f"{c['t_s'].size} intervals: written {args.output}")
    return 0


# ------------------------------------------------------------------- simulate / plot


def cmd_simulate(args):
    from . import simulate as simstage

    sc = _seeded_scenario(args)
    _check_outputs(args, [args.output], [args.scenario])
    c, truth = simstage.run(sc, args.fidelity, args.truth_field, progress=not args.quiet,
                            exact_stations=args.exact_stations)
    simstage.write(args.output, sc, c, truth, args.overwrite)
    n = len(sc.tx_id) * len(sc.rx_id)
    crossed = int(np.sum(np.isfinite(truth["crossing_time_s"])))
    _emit(args, dict(output=str(args.output), channels=n, crossed=crossed,
                     fidelity=c["fidelity"], intervals=int(c["t_s"].size)),
          f"{n} channels ({crossed} crossed), {c['t_s'].size} intervals of "
          f"{c['t_int_s'] * 1e3:g} ms, {c['fidelity']} fidelity: written {args.output}")
    return 0


def cmd_record(args):
    from . import record

    sc = _seeded_scenario(args)
    r = record.run(sc, args.out, args.format, args.overwrite, progress=not args.quiet,
                   exact_stations=args.exact_stations)
    _emit(args, r, f"{len(r['files'])} recordings of {r['samples']} {r['format']} samples at "
          f"{r['sample_rate_hz'] / 1e6:g} Msps ({r['signal']}): written {r['output']}/ with "
          "stations.toml and truth.json")
    return 0


def _pair_index(c, spec):
    """'TX,RX' (ids) -> (n, k); None -> the first crossed pair, else (0, 0)."""
    if spec is None:
        tc = (c.get("truth") or {}).get("crossing_time_s")
        if tc is not None and np.any(np.isfinite(tc)):
            n, k = np.argwhere(np.isfinite(tc))[0]
            return int(n), int(k)
        return 0, 0
    return cfgmod.parse_pair(spec, c["tx_id"], c["rx_id"])


def cmd_plot(args):
    from . import plots

    if not (np.isfinite(args.window_s) and args.window_s >= 0):  # (whatever the kind:
        raise cfgmod.ConfigError(f"--window-s: expected a value >= 0, found "  # -1 had
                                 f"{args.window_s}")  # passed with --kind tfmap)
    path = h5io.check_input_file(args.file)
    _check_outputs(args, [args.output], [path])
    plots.check_figure_path(args.output)
    c = h5io.read_correlations(path)
    if args.kind == "tfmap":
        from . import detect as detstage

        n, k = _pair_index(c, args.pair)
        sub = dict(c, prompt=c["prompt"][n:n + 1, k:k + 1], valid=np.ones((1, 1), bool),
                   bit_period_s=None if c.get("bit_period_s") is None
                   else c["bit_period_s"][n:n + 1], tx_id=(c["tx_id"][n],),
                   rx_id=(c["rx_id"][k],))
        _, res = detstage.detect_all(sub, args.p_fa, keep_maps=True)
        plots.save_atomic(plots.tfmap_figure, (c, n, k, res[0, 0]), args.output, "")
        _emit(args, dict(output=str(args.output), kind=args.kind),
              f"detection map of {c['tx_id'][n]}-{c['rx_id'][k]}: written {args.output}")
        return 0
    if args.kind == "geometry":
        if args.pair is not None:  # (it had been ignored without a word)
            raise cfgmod.ConfigError("--pair: the geometry figure draws every pair; give "
                                     "--pair with --kind signature or tfmap")
        plots.save_atomic(plots.geometry_figure, c, args.output, "")
        what = "scene geometry"
    else:
        n, k = _pair_index(c, args.pair)
        plots.save_atomic(plots.signature_figure, (c, n, k, None, args.window_s),
                          args.output, "")
        what = f"signature of {c['tx_id'][n]}-{c['rx_id'][k]}"
    _emit(args, dict(output=str(args.output), kind=args.kind), f"{what}: written {args.output}")
    return 0


# ------------------------------------------------------------- detect / run / replay


def _check_p_fa(p_fa):
    if not (0.0 < p_fa <= 0.5):
        raise cfgmod.ConfigError(f"--p-fa: expected a probability in (0, 0.5], found {p_fa}")


def _check_prior(args):
    """--max-accel and --min-speed: the stated prior on the target (`detect.prior_kw`)."""
    from fsrsim.detection import SPEED_RANGE_MPS

    a, v = args.max_accel, args.min_speed
    if a is not None and not (math.isfinite(a) and a >= 0.0):
        raise cfgmod.ConfigError(f"--max-accel: expected an acceleration >= 0 m/s^2, found "
                                 f"{a}")
    if v is not None and not (math.isfinite(v) and 0.0 < v < SPEED_RANGE_MPS[1]):
        raise cfgmod.ConfigError(f"--min-speed: expected a speed above 0 and below the "
                                 f"detector's upper end of {SPEED_RANGE_MPS[1]:g} m/s, found "
                                 f"{v}")
    if args.constant_speed and a is not None:
        raise cfgmod.ConfigError("--max-accel: the constant-speed model (--constant-speed) "
                                 "fits no acceleration to limit")
    return dict(max_accel_mps2=a, min_speed_mps=v)


def _prior_limit(prior):
    """The stated prior's |acc / v| limit (1/s; None without --max-accel)."""
    from fsrsim.detection import SPEED_RANGE_MPS, accel_over_v_limit

    from .detect import prior_kw

    if prior["max_accel_mps2"] is None:
        return None
    kw = prior_kw(**prior)
    return accel_over_v_limit(kw["max_accel_mps2"], kw.get("speed_range_mps", SPEED_RANGE_MPS))


def _prior_text(prior):
    """The stated prior in words ("" when none)."""
    parts = []
    if prior["max_accel_mps2"] is not None:
        parts.append(f"|acc| <= {prior['max_accel_mps2']:g} m/s^2, fitted as |acc / v| <= "
                     f"{_prior_limit(prior):.3g} /s")
        if prior["min_speed_mps"] is None:
            parts.append("from the default lower speed of 30 m/s (--min-speed not given)")
    if prior["min_speed_mps"] is not None:
        parts.append(f"speed >= {prior['min_speed_mps']:g} m/s")
    return ", ".join(parts)


def _prior_arguments(p):
    p.add_argument("--max-accel", type=float, default=None, metavar="M_S2",
                   help="stated limit on the target's along-track acceleration (m/s^2): the "
                   "fit keeps |acc / v| <= M_S2 / min speed (default: no limit)")
    p.add_argument("--min-speed", type=float, default=None, metavar="M_S",
                   help="stated lower limit on the target's speed (m/s; default 30): the "
                   "chirp-rate search's lower end, and the speed of --max-accel's limit")


def cmd_detect(args):
    from fsrsim.detection import AMBIGUITY_THRESHOLD

    from . import detect as detstage

    _check_p_fa(args.p_fa)
    _check_workers(args.workers)
    prior = _check_prior(args)
    _check_outputs(args, [args.output], [args.correlations])
    c = h5io.read_correlations(args.correlations)
    if args.maps:
        detstage.check_map_names(c)
    amp = True if args.amplitude_only else None
    det, res = detstage.detect_all(c, args.p_fa, amp, keep_maps=args.maps,
                                   progress=not args.quiet, constant_speed=args.constant_speed,
                                   workers=args.workers, **prior)
    detstage.write(args.output, c, det, res, args.p_fa, args.overwrite, keep_maps=args.maps,
                   constant_speed=args.constant_speed, **prior)
    obj = detstage.summary(c, det)
    obj["output"] = str(args.output)
    obj.update(prior, accel_over_v_limit_per_s=_prior_limit(prior))
    for w in detstage.warnings_of(c, det):  # (stderr: the JSON stays on stdout)
        print(f"fsr detect: {w}", file=sys.stderr)
    human = [f"stated prior {_prior_text(prior)}"] if _prior_text(prior) else []
    def num(x, fmt):
        return "n/a" if x is None else format(x, fmt)
    for r in obj["crossings"]:
        if r["detected"] and r["time_s"] is None:
            human.append(f"{r['tx']}-{r['rx']}: detected, but its fit failed: no time")
        elif r["detected"]:
            human.append(f"{r['tx']}-{r['rx']}: {r['time_s']:.6f} s +- "
                         + ("n/a (its fit failed: no sigma, left out of an estimate)"
                            if r["sigma_s"] is None else f"{r['sigma_s'] * 1e3:.3g} ms")
                         + f", {num(r['chirp_rate_hzps'], '.3g')} Hz/s, SNR "
                         f"{num(r['snr_db'], '.1f')} dB"
                         + (f", ambiguity {r['ambiguity_index']:.2f} (above "
                            f"{AMBIGUITY_THRESHOLD}: the likelihood's threshold region, "
                            f"side minima weigh {r['side_minima_weight'] or 0.0:.2f} in the "
                            "sigma)"
                            if (r["ambiguity_index"] or 0.0) > AMBIGUITY_THRESHOLD else "")
                         + (", on the acceleration limit (the stated one, or the "
                            "detector's box; its time biased unless the target accelerates "
                            "at it)" if r["accel_at_limit"] else "")
                         + (f"  (true {r['true_time_s']:.6f})" if r.get("true_time_s")
                            is not None else ""))
        else:
            human.append(f"{r['tx']}-{r['rx']}: not detected")
    human.append(f"written: {args.output}")
    _emit(args, obj, "\n".join(human))
    return 0


def _check_alpha(alpha):
    """--alpha (or [estimate] alpha), the model test's false-alarm level, in (0, 1)."""
    if not 0 < alpha < 1:
        raise cfgmod.ConfigError(f"--alpha: expected a probability between 0 and 1, found "
                                 f"{alpha}")
    return alpha


def _chain_common(args, folder, corr, with_corr, prior):
    from . import chain, plots
    from . import detect as detstage
    from . import estimate as eststage

    method = args.method
    model = args.model
    c, d, det, s, why = chain.detect_and_estimate(corr, folder, method, model, args.alpha,
                                                  args.p_fa, args.overwrite,
                                                  progress=not args.quiet,
                                                  constant_speed=args.constant_speed,
                                                  final_folder=args.out,
                                                  workers=args.workers, **prior)
    obj = chain.summary(c, d, det, s, why)
    for w in detstage.warnings_of(c, det) + (eststage.fit_warnings(s) if s else []):
        print(f"fsr {args.command}: {w}", file=sys.stderr)
    chain.write_summary(folder, obj)
    plots.save_atomic(plots.report_figure, (c, d, obj), Path(folder) / "report.png", "")
    obj["folder"] = str(args.out)
    est = obj["estimate"]
    human = [f"{sum(r['detected'] for r in obj['detect']['crossings'])} of "
             f"{len(obj['detect']['crossings'])} crossings detected"]
    if est is None:
        human.append(f"no estimate: {why}")
    else:
        human.append(f"{est['method']}: pos_m " + " ".join(f"{x:.1f}" for x in est["pos_m"])
                     + " +- " + " ".join(f"{x:.3g}" for x in est["std_pos_m"]))
        if "error_pos_m" in obj:
            human.append("error_pos_m " + " ".join(f"{x:.3g}" for x in obj["error_pos_m"]))
    human.append(f"written: {args.out}/ (" + ", ".join(
        p.name for p in chain.outputs(folder, with_corr) if p.exists()) + ")")
    # printed once the folder is in place (a closed pipe, `| head`, had thrown the
    # finished folder away from inside the staging block)
    return (0 if est is not None else 2), obj, "\n".join(human)


def cmd_run(args):
    from . import chain
    from . import simulate as simstage

    sc = _seeded_scenario(args)
    _check_p_fa(args.p_fa)
    _check_workers(args.workers)
    prior = _check_prior(args)
    chain.check_outputs(args.out, args.overwrite, inputs=[args.scenario])
    args.method = args.method or sc.estimate["method"]
    args.model = args.model or sc.estimate["model"]
    args.alpha = _check_alpha(sc.estimate["alpha"] if args.alpha is None else args.alpha)
    for w in _plane_warnings(sc, args.method):
        print(f"fsr run: {w}", file=sys.stderr)
    with chain.staging(args.out, with_correlations=True) as stage:
        c, truth = simstage.run(sc, args.fidelity, truth_field=False, progress=not args.quiet,
                                exact_stations=args.exact_stations)
        corr = stage / "correlations.h5"
        simstage.write(corr, sc, c, truth, True)
        rc, obj, human = _chain_common(args, stage, corr, True, prior)
    _emit(args, obj, human)
    return rc


def cmd_replay(args):
    from . import chain

    h5io.check_input_file(args.correlations)
    chain.check_outputs(args.out, args.overwrite, with_correlations=False,
                        inputs=[args.correlations])
    if Path(args.correlations).resolve().parent == Path(args.out).resolve() and \
            Path(args.correlations).name in ("detections.h5", "estimate.h5"):
        raise cfgmod.ConfigError(f"{args.correlations}: is one of the outputs")
    _check_p_fa(args.p_fa)
    _check_workers(args.workers)
    prior = _check_prior(args)
    args.method = args.method or "paper"
    args.model = args.model or "ca"
    args.alpha = _check_alpha(0.01 if args.alpha is None else args.alpha)
    with chain.staging(args.out, with_correlations=False, source=args.correlations,
                       overwrite=args.overwrite) as stage:
        rc, obj, human = _chain_common(args, stage, args.correlations, False, prior)
    _emit(args, obj, human)
    return rc


def _sigma_ms(q):
    """The mean reported sigma (ms) of a detection summary, with the detections that came
    without one counted."""
    m = "n/a" if q.get("mean_sigma_s") is None else f"{q['mean_sigma_s'] * 1e3:.3g}"
    k = q.get("sigma_missing", 0)
    return m + (f"; {k} without" if k else "")


def cmd_crlb(args):
    from . import crlb as crlbstage
    from . import plots

    sc = _seeded_scenario(args)
    _check_p_fa(args.p_fa)
    prior = _check_prior(args)
    if args.trials < 0:
        raise cfgmod.ConfigError(f"--trials: expected 0 (the bound and the predicted pd "
                                 f"alone) or more, found {args.trials}")
    try:
        cn0 = [float(x) for x in args.cn0.split(",") if x.strip()]
    except ValueError:
        raise cfgmod.ConfigError(f"--cn0: expected numbers separated by commas, found "
                                 f"{args.cn0!r}") from None
    lo, hi = cfgmod.CN0_RANGE_DBHZ
    if not cn0 or not all(np.isfinite(x) and lo <= x <= hi for x in cn0):
        raise cfgmod.ConfigError(f"--cn0: expected values from {lo:g} to {hi:g} dB-Hz, found "
                                 f"{args.cn0!r}")
    fig = args.figure or args.output.with_suffix(".png")
    _check_outputs(args, [args.output, fig], [args.scenario])
    plots.check_figure_path(fig)
    out = crlbstage.run(sc, cn0, args.trials, sc.seed, args.pair, args.p_fa,
                        args.amplitude_only, progress=not args.quiet,
                        constant_speed=args.constant_speed, **prior)
    with plots.staged_figure(crlbstage.figure, out, fig, ""):
        crlbstage.write(args.output, sc, out, args.overwrite)
    obj = {k: v for k, v in out.items() if k not in ("errors_s", "sigmas_s")}
    obj.update(output=str(args.output), figure=str(fig))
    human = [f"{obj['pair']['tx']}-{obj['pair']['rx']}: window {obj['window_s'][0]:.3f}-"
             f"{obj['window_s'][1]:.3f} s, {args.trials} trials a point"
             + (f", stated prior {_prior_text(prior)}" if _prior_text(prior) else ""),
             f"{'C/N0':>6} {'CRLB ms':>9} {'RMSE ms':>9} {'bias ms':>9} {'pd':>5} "
             f"{'pd pred':>7} {'RMSE/CRLB':>9}"]
    for p in obj["points"]:
        r, b, c = p["rmse_s"], p["bias_s"], p["crlb_s"]
        rs = "-" if r is None else f"{r * 1e3:.4f}"
        bs = "-" if b is None else f"{b * 1e3:.4f}"
        ratio = "-" if r is None else f"{r / c:.2f}"
        miss = p.get("sigma_missing", 0)
        pd = "-" if p["pd"] is None else f"{p['pd']:5.2f}"
        human.append(f"{p['cn0_dbhz']:6.1f} {c * 1e3:9.4f} {rs:>9} {bs:>9} {pd:>5} "
                     f"{p['pd_predicted']:7.2f} {ratio:>9}"
                     + (f"  ({miss} detected without a sigma)" if miss else ""))
    human.append(f"written: {args.output}, {fig}")
    _emit(args, obj, "\n".join(human))
    return 0


def cmd_boundmap(args):
    from . import boundmap
    from . import plots

    sc, _ = _scenario(args)
    _check_p_fa(args.p_fa)
    across = boundmap.parse_axis(args.across_m, "--across-m")
    up = boundmap.parse_axis(args.up_m, "--up-m")
    fig = args.figure or args.output.with_suffix(".png")
    _check_outputs(args, [args.output, fig], [args.scenario])
    plots.check_figure_path(fig)
    out = boundmap.run(sc, across, up, args.time_sigma, args.model or sc.estimate["model"],
                       progress=not args.quiet, p_fa=args.p_fa,
                       min_pd=args.min_pd)
    with plots.staged_figure(boundmap.figure, out, fig, ""):
        boundmap.write(args.output, sc, out, args.overwrite)
    obj = dict(out["summary"], output=str(args.output), figure=str(fig))
    human = [f"motion bound over {up.size} x {across.size} offsets of the trajectory "
             f"(crossing-time sigma: {args.time_sigma}, model {obj['model']}); "
             + (f"{obj['pairs_used']} of {obj['pairs_crossed']} crossed pairs detected with "
                f"pd >= {obj['min_pd']:g} and used" if obj["min_pd"] > 0 else
                f"every one of the {obj['pairs_crossed']} crossed pairs used")]
    for c in ("plane", "3d"):
        h = obj[f"{c}_horizontal_pos_std_m"]
        human.append(f"  {c:>5}: horizontal position sigma " + (
            f"best {h['best']:.3g} m, median {h['median']:.3g} m over the {h['bounded']} "
            "bounded offsets" if h["bounded"] else "not bounded anywhere")
            + (f" ({obj['not_bounded'][c]})" if c in obj["not_bounded"] else ""))
    human.append(f"written: {args.output}, {fig}")
    _emit(args, obj, "\n".join(human))
    return 0


# --------------------------------------------------------------------- config / inspect


def _print(text):
    """stdout, with a reader that closed it (`| head`) reported as `_StdoutClosed`."""
    try:
        print(text)
        sys.stdout.flush()
    except BrokenPipeError:
        raise _StdoutClosed() from None


def cmd_config(args):
    if args.keys:  # (--json: the keys as data; it had printed the text table)
        if args.set:  # (ignored before, without a word)
            raise cfgmod.ConfigError("--keys lists every key; it takes no --set (give a "
                                     "SCENARIO without --keys to see it resolved)")
        _emit(args, cfgmod.keys_table(), cfgmod.describe_keys())
        return 0
    if args.scenario is None:
        raise cfgmod.ConfigError("config: give a SCENARIO or --keys")
    sc, _ = _scenario(args)
    _print(sc.resolved_json())
    return 0


def cmd_inspect(args):
    import h5py

    path = h5io.check_input_file(args.file)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise h5io.SchemaError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        schema = h5io.attr_text(f, "schema", path)
        if schema not in h5io.SCHEMAS:
            raise h5io.SchemaError(f"{path}: schema {schema!r} is not one of ours "
                                   f"({', '.join(h5io.SCHEMAS)})")
    # validate through the reader of that schema where there is one
    readers = {"fsrsim/detections": h5io.read_detections, "fsrsim/estimate": h5io.read_estimate,
               "fsrsim/correlations": h5io.read_correlations}
    if schema in readers:
        readers[schema](path)
    else:
        h5io.open_checked(path, schema).close()
    rows = []
    with h5py.File(path, "r") as f:
        attrs = {k: str(h5io.text(v)) for k, v in f.attrs.items()}

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                rows.append(dict(path=name, shape=list(obj.shape), dtype=str(obj.dtype),
                                 units=str(obj.attrs.get("units", "")),
                                 description=str(obj.attrs.get("description", ""))))

        f.visititems(visit)
    obj = dict(file=str(path), valid=True, attrs=attrs, datasets=rows)
    human = [f"{path}: {attrs.get('schema')} {attrs.get('schema_version')} (valid)"]
    human += [f"  {k} = {v}" for k, v in attrs.items()]
    human += [f"  /{r['path']:<44} {str(tuple(r['shape'])):<16} {r['dtype']:<8} "
              f"[{r['units']}] {r['description']}" for r in rows]
    _emit(args, obj, "\n".join(human))
    return 0


# ------------------------------------------------------------------------------ parser


def build_parser():
    from .recordings import FORMATS

    p = argparse.ArgumentParser(prog="fsr", description="GNSS forward-scatter radar: "
                                "simulate crossings and estimate a target's motion")
    p.add_argument("-v", "--verbose", action="store_true", help="tracebacks on failure")
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp, scenario=True):
        if scenario:
            sp.add_argument("scenario", type=_path, help="scenario TOML file")
            sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                            help="override a scenario key (dotted, TOML value); repeatable")
            sp.add_argument("--seed", type=int, default=None, help="root seed (default: "
                            "the scenario's [scenario] seed)")
        sp.add_argument("--json", action="store_true", help="print one JSON object")
        sp.add_argument("--overwrite", action="store_true", help="replace existing outputs")

    m = sub.add_parser("montecarlo", help="Monte Carlo of the estimators (crossing-time level)")
    common(m)
    m.add_argument("--trials", type=int, default=None, help="trials per point (default: "
                   "[montecarlo] trials)")
    m.add_argument("--sweep", metavar="KEY=V1,V2,...", help="sweep a scenario or derived key")
    m.add_argument("--method", default="all", help="estimator(s), comma-separated, or 'all' "
                   f"(those that can solve the geometry): {', '.join(METHODS)}")
    m.add_argument("--model", choices=MODELS, default=None, help="motion model (default: "
                   "[estimate] model)")
    m.add_argument("--workers", type=int, default=0, help="processes (default: all cores)")
    m.add_argument("--level", choices=("crossing", "signal"), default="crossing",
                   help="crossing: Gaussian crossing-time errors from [errors]; signal: every "
                   "trial simulates (correlator fidelity), detects and estimates")
    _p_fa_argument(m, "--level signal", default=None)
    m.add_argument("--constant-speed", action="store_true", help="(--level signal) the "
                   "constant-speed detector")
    _prior_arguments(m)
    m.add_argument("--backend", choices=("processes", "dask"), default="processes",
                   help="where the chunks run: a local process pool, or Dask distributed "
                   "(a local cluster of --workers processes unless --scheduler is given)")
    m.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. "
                   "tcp://host:8786 (implies --backend dask)")
    m.add_argument("--checkpoint", type=_path, metavar="DIR", help="keep completed chunks "
                   "here; rerunning the same command resumes from them (removed once the "
                   "output is written)")
    m.add_argument("-o", "--output", type=_path, required=True, help="montecarlo.h5")
    m.add_argument("--figure", type=_path, help="PNG (default: the output with .png)")
    m.add_argument("--no-trials", action="store_true", help="store summaries only")
    m.add_argument("--quiet", action="store_true", help="no progress bar")
    m.set_defaults(func=cmd_montecarlo)

    c = sub.add_parser("crossings", help="detections file from the geometry (true crossing "
                       "times, optionally perturbed by [errors])")
    common(c)
    c.add_argument("--perturb", action="store_true", help="add the [errors] of the scenario")
    c.add_argument("-o", "--output", type=_path, required=True, help="detections.h5")
    c.set_defaults(func=cmd_crossings)

    e = sub.add_parser("estimate", help="estimate the motion from a detections file")
    e.add_argument("detections", type=_path)
    common(e, scenario=False)
    e.add_argument("--method", choices=list(METHODS), default="paper",
                   help="estimator (default paper)")
    e.add_argument("--model", choices=MODELS, default="ca")
    e.add_argument("--alpha", type=float, default=0.01,
                   help="false-alarm level of the model-selection test (--model auto)")
    e.add_argument("-o", "--output", type=_path, required=True, help="estimate.h5")
    e.set_defaults(func=cmd_estimate)

    f = sub.add_parser("paper-figures", help="the eight sweeps of the paper's section 4")
    common(f)
    f.add_argument("--trials", type=int, default=2000, help="trials per point (default 2000)")
    f.add_argument("--workers", type=int, default=0)
    f.add_argument("--out", type=_path, required=True, help="output folder")
    f.add_argument("--only", help="comma-separated sweep names (default: all eight)")
    f.add_argument("--quiet", action="store_true")
    f.set_defaults(func=cmd_paper)

    a = sub.add_parser("acquire", help="acquire the satellites of a raw IF recording")
    a.add_argument("file", type=_path)
    a.add_argument("--signal", required=True, help="gps-l1ca, bds-b1i or bds-b3i")
    a.add_argument("--sample-rate-hz", type=float, required=True)
    a.add_argument("--format", default="gr_complex",
                   help="gr_complex, int16 or int8 (default gr_complex)")
    a.add_argument("--prn", help="comma-separated PRNs (default: all)")
    a.add_argument("--doppler-max-hz", type=float, default=10e3)
    a.add_argument("--p-fa", type=float, default=1e-3,
                   help="false-alarm probability of one PRN's whole search grid "
                   "(default 1e-3)")
    a.add_argument("--max-periods", type=int, default=10,
                   help="code periods read (non-coherent sum of 1 ms blocks)")
    _swap_iq_argument(a)
    a.add_argument("--json", action="store_true")
    a.set_defaults(func=cmd_acquire)

    n = sub.add_parser("ingest", help="recordings (one per receiver) to a correlations file")
    n.add_argument("files", type=_path, nargs="+")
    n.add_argument("--signal", required=True)
    n.add_argument("--sample-rate-hz", type=float, required=True)
    n.add_argument("--format", default="gr_complex",
                   help="gr_complex, int16 or int8 (default gr_complex)")
    n.add_argument("--stations", type=_path, required=True, help="stations TOML")
    n.add_argument("--doppler-max-hz", type=float, default=10e3)
    n.add_argument("--prn", default=None, help="comma-separated PRNs to search (default: "
                   "all of the signal's); naming only the recording's satellites, e.g. "
                   "19,20, makes the acquisition much faster")
    n.add_argument("--carrier-smoothing-s", type=float, default=2.0, help="prompts against "
                   "the PLL's carrier phase smoothed over this window (s), so that the PLL's "
                   "following of the signature's phase is undone; 0: the PLL's own prompts")
    n.add_argument("--acquisition-periods", type=int, default=None, help="code periods of "
                   "each recording's start searched (non-coherently) for its satellites "
                   "(default 10: GPS C/A from about 38 dB-Hz; 100 from about 32)")
    _swap_iq_argument(n)
    n.add_argument("-o", "--output", type=_path, required=True, help="correlations.h5")
    n.add_argument("--json", action="store_true")
    n.add_argument("--overwrite", action="store_true")
    n.set_defaults(func=cmd_ingest)

    s = sub.add_parser("simulate", help="scenario to a correlations file (every pair's "
                       "correlator outputs with the target's shadow)")
    common(s)
    s.add_argument("--fidelity", choices=("correlator", "sample"), default=None,
                   help="default: [signal] fidelity")
    s.add_argument("--truth-field", action="store_true",
                   help="also store the shadow field S of every pair in /truth/field")
    _exact_stations_argument(s)
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("-o", "--output", type=_path, required=True, help="correlations.h5")
    s.set_defaults(func=cmd_simulate)

    rc = sub.add_parser("record", help="scenario to the raw IF recordings of its receivers "
                        "(for fsr ingest)")
    common(rc)
    rc.add_argument("--out", type=_path, required=True, help="folder: RX.dat per receiver, "
                    "stations.toml, truth.json")
    rc.add_argument("--format", choices=tuple(FORMATS), default="int16",
                    help="sample format (default int16)")
    _exact_stations_argument(rc, "stations.toml (no pos_sigma_m)")
    rc.add_argument("--quiet", action="store_true", help="no progress bar")
    rc.set_defaults(func=cmd_record)

    pl = sub.add_parser("plot", help="PNG of a correlations file: a pair's signature, or the "
                        "scene geometry")
    pl.add_argument("file", type=_path, help="correlations.h5")
    pl.add_argument("--kind", choices=("signature", "geometry", "tfmap"), default="signature",
                    help="a pair's signature, the scene, or a pair's detection map with the "
                    "ridge and the detected and true crossings")
    _p_fa_argument(pl, "tfmap")
    pl.add_argument("--pair", metavar="TX,RX", help="the pair (ids; default: the first "
                    "crossed one)")
    pl.add_argument("--window-s", type=float, default=2.0, help="half-width of the time "
                    "axis around the true crossing (0: the whole record)")
    pl.add_argument("-o", "--output", type=_path, required=True, help="PNG")
    pl.add_argument("--json", action="store_true")
    pl.add_argument("--overwrite", action="store_true")
    pl.set_defaults(func=cmd_plot)

    dt = sub.add_parser("detect", help="crossing times from a correlations file (TF ridge "
                        "and Fresnel-signature fit)")
    dt.add_argument("correlations", type=_path)
    _p_fa_argument(dt)
    dt.add_argument("--amplitude-only", action="store_true", help="use |prompt| only")
    dt.add_argument("--constant-speed", action="store_true",
                    help="fit the constant-speed signature (default: the along-track "
                    "acceleration is fitted too)")
    _prior_arguments(dt)
    _workers_argument(dt)
    dt.add_argument("--maps", action="store_true", help="store the time-frequency maps")
    dt.add_argument("--quiet", action="store_true")
    dt.add_argument("-o", "--output", type=_path, required=True, help="detections.h5")
    dt.add_argument("--json", action="store_true")
    dt.add_argument("--overwrite", action="store_true")
    dt.set_defaults(func=cmd_detect)

    for name in ("run", "replay"):
        r = sub.add_parser(name, help="simulate, detect and estimate into a folder" if name ==
                           "run" else "detect and estimate a stored correlations file")
        if name == "run":
            common(r)
            r.add_argument("--fidelity", choices=("correlator", "sample"), default=None)
            _exact_stations_argument(r)
        else:
            r.add_argument("correlations", type=_path)
            r.add_argument("--json", action="store_true")
            r.add_argument("--overwrite", action="store_true")
        r.add_argument("--method", choices=list(METHODS), default=None,
                       help="estimator (default: the scenario's [estimate] method; replay: "
                       "paper)")
        r.add_argument("--model", choices=MODELS, default=None)
        r.add_argument("--alpha", type=float, default=None,
                       help="false-alarm level of the model-selection test (--model auto; "
                       "default: the scenario's [estimate] alpha; replay: 0.01)")
        _p_fa_argument(r)
        r.add_argument("--constant-speed", action="store_true",
                       help="fit the constant-speed signature (default: the along-track "
                       "acceleration is fitted too)")
        _prior_arguments(r)
        _workers_argument(r)
        r.add_argument("--quiet", action="store_true")
        r.add_argument("--out", type=_path, required=True, help="output folder")
        r.set_defaults(func=cmd_run if name == "run" else cmd_replay)

    cb = sub.add_parser("crlb", help="the detector against the crossing-time Cramer-Rao "
                        "bound, Monte Carlo over C/N0")
    common(cb)
    cb.add_argument("--cn0", required=True, help="C/N0 values (dB-Hz), comma-separated")
    cb.add_argument("--trials", type=int, default=200, help="trials per C/N0 (default 200; "
                    "0: the bound and the predicted detection probability alone)")
    cb.add_argument("--pair", metavar="TX,RX", help="the pair (default: the first crossed)")
    _p_fa_argument(cb)
    cb.add_argument("--amplitude-only", action="store_true")
    cb.add_argument("--constant-speed", action="store_true", help="the constant-speed "
                    "detector, against the bound with the speed's change known (zero)")
    _prior_arguments(cb)
    cb.add_argument("--quiet", action="store_true")
    cb.add_argument("-o", "--output", type=_path, required=True, help="crlb.h5")
    cb.add_argument("--figure", type=_path, help="PNG (default: the output with .png)")
    cb.set_defaults(func=cmd_crlb)

    bm = sub.add_parser("boundmap", help="the motion's Cramer-Rao bound over where the "
                        "target passes (the trajectory moved across its track and up)")
    common(bm)
    bm.add_argument("--across-m", default="0", help="horizontal offsets to the left of the "
                    "track: START:STOP:COUNT or V1,V2,... (m; default 0)")
    bm.add_argument("--up-m", default="0", help="vertical offsets: START:STOP:COUNT or "
                    "V1,V2,... (m; default 0)")
    bm.add_argument("--time-sigma", choices=("scenario", "signal"), default="scenario",
                    help="crossing-time sigma: the scenario's [errors] crossing_time_s, or "
                    "each pair's signal-level bound (planform, C/N0, miss distance)")
    bm.add_argument("--model", choices=MODELS, default=None, help="motion model (default: "
                    "[estimate] model)")
    bm.add_argument("--min-pd", type=float, default=None, help="count only the crossed "
                    "pairs that the detector's test detects with at least this probability "
                    "(from the noiseless signal at each pair's C/N0; default 0.9 with "
                    "--time-sigma signal, 0 with scenario: every crossed pair, as the "
                    "paper's model)")
    _p_fa_argument(bm)
    bm.add_argument("--quiet", action="store_true")
    bm.add_argument("-o", "--output", type=_path, required=True, help="boundmap.h5")
    bm.add_argument("--figure", type=_path, help="PNG (default: the output with .png)")
    bm.set_defaults(func=cmd_boundmap)

    g = sub.add_parser("config", help="print the resolved scenario, or every key")
    g.add_argument("scenario", type=_path, nargs="?")
    g.add_argument("--set", action="append", metavar="KEY=VALUE")
    g.add_argument("--keys", action="store_true", help="list every key with units and doc")
    g.add_argument("--json", action="store_true", help="(the resolved scenario is JSON)")
    g.set_defaults(func=cmd_config)

    i = sub.add_parser("inspect", help="print and validate one of our HDF5 files")
    i.add_argument("file", type=_path)
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_inspect)
    return p


class Terminated(KeyboardInterrupt):
    """SIGTERM (`kill`, `timeout`), raised where the command is, so that it ends as an
    interrupt does: staging folders and .partial files removed, process pools stopped."""


def _on_sigterm(signum, frame):
    raise Terminated()


_AS_COMMAND = [False]  # main() called as the command (argv from sys.argv), not by a caller


def main(argv=None):
    _AS_COMMAND[0] = argv is None
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    import signal
    import threading

    old = None
    if threading.current_thread() is threading.main_thread():
        old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _run(args)
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _run(args):
    try:
        return args.func(args)
    except (cfgmod.ConfigError, GeometryError, h5io.InputError, h5io.OutputExists,
            SceneError) as exc:
        print(f"fsr {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except h5io.SchemaError as exc:
        print(f"fsr {args.command}: error: {exc}", file=sys.stderr)
        return 3
    except UnicodeDecodeError as exc:
        # an id, an attribute or a stored text of an input file in bytes that are not
        # UTF-8 (it had been exit 1, "failed"); the files we write hold UTF-8 only
        print(f"fsr {args.command}: error: an input file holds text that is not UTF-8 "
              f"({exc}); docs/FORMAT.md: strings are UTF-8", file=sys.stderr)
        return 3
    except _StdoutClosed:
        # stdout closed by its reader (`| head`) as the result was printed: the command's
        # files are complete (every stage writes before it prints); end quietly, as Unix
        # tools do. Only the result's print is caught: a broken pipe anywhere else is a
        # failure, exit 1. When stdout is the process's own, it is pointed at /dev/null,
        # so that the interpreter's final flush does not fail again
        import os

        if _AS_COMMAND[0] and sys.stdout is sys.__stdout__:
            try:
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            except (OSError, ValueError):
                pass
        return 0
    except KeyboardInterrupt as exc:
        print(f"fsr {args.command}: "
              f"{'terminated' if isinstance(exc, Terminated) else 'interrupted'}",
              file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - the last line of defence
        if args.verbose:
            raise
        print(f"fsr {args.command}: failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
