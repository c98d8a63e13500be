"""`fsr montecarlo`: crossing-time-level Monte Carlo sweeps of the estimators.

Trials run in chunks of ``[montecarlo] chunk_trials``; chunk c of every sweep point draws
from the stream keyed (seed, c) (``fsrsim.montecarlo.draws``), so the result is the same
for any number of workers. Chunks are spread over ``--workers`` processes.
"""

from __future__ import annotations

import numpy as np

from fsrsim import montecarlo as mc
from fsrsim.crlb import motion_crlb
from fsrsim.estimators import DIM, METHODS, GeometryError

from . import h5io
from .detect import prior_attrs, prior_kw
from .config import ConfigError, Scenario, with_overrides_raw

SERIAL_BELOW_TRIALS = 20000  # total trials under which a process pool costs more than it saves


def _worker(task):
    net, tr, err, methods, model, seed, chunk, n, alpha = task
    return mc.run_chunk(net, tr, err, methods, model, seed, chunk, n, alpha)


def resolve_methods(spec: str):
    if spec == "all":
        return list(METHODS), False
    names = [s.strip() for s in spec.split(",") if s.strip()]
    for m in names:
        if m not in METHODS:
            raise ConfigError(f"--method: unknown estimator {m!r}; known: {', '.join(METHODS)}"
                              " or 'all'")
    return names, True


def sweep_points(base: Scenario, raw: dict, sweep, methods, model):
    """The sweep's points, each validated: its scenario, network, target, errors, truth and
    the estimators that can solve it (the rest refused with why). Returns (names, model,
    values, points)."""
    names, explicit = resolve_methods(methods)
    if not names:
        raise ConfigError("--method: no estimator named")
    model = model or base.estimate["model"]
    values, scs = sweep_scenarios(base, raw, sweep)
    points = []
    for sc in scs:
        net, tgt, err = sc.network(), sc.target(), sc.error_model()
        tr = mc.truth(net, tgt, sc.duration_s)
        if not np.any(np.isfinite(tr.crossing_time_s)):
            raise GeometryError("the target crosses no baseline within the scenario's "
                                f"duration (0 .. {sc.duration_s} s)")
        ok, refused = mc.check_methods(net, tr, err, names, model)
        if explicit and refused:
            raise GeometryError(refused[next(iter(refused))])
        if not ok:
            raise GeometryError("no estimator can solve this geometry: "
                                + "; ".join(refused.values()))
        points.append(dict(sc=sc, net=net, tgt=tgt, err=err, tr=tr, ok=ok, refused=refused))
    return names, model, values, points


SEED_KEY = "scenario.seed"


def _sweeps_seed(sweep):
    return sweep is not None and sweep[0] == SEED_KEY


def point_seeds(points, seed, sweep):
    """The root seed of each point: its own scenario's under ``--sweep scenario.seed=...``
    (independent replicates; every point had drawn the same trials), else `seed`."""
    if _sweeps_seed(sweep):
        return [int(p["sc"].seed) for p in points]
    return [seed] * len(points)


def sweep_scenarios(base: Scenario, raw: dict, sweep):
    """The scenario of each sweep point (the base alone when there is no sweep)."""
    if sweep is None:
        return [None], [base]
    key, values = sweep
    out = []
    for v in values:
        out.append(with_overrides_raw(raw, base.source, base.text,
                                      list(base.overrides) + [(key, repr(v if isinstance(
                                          v, int) else float(v)))],
                                      last_from_sweep=True))
    return values, out


def _encode(r):
    out = {}
    for m, (theta, cv) in r.items():
        out[f"{m}.theta"] = theta
        out[f"{m}.cv"] = cv
    return out


def _decode(z):
    ms = sorted({k.rsplit(".", 1)[0] for k in z})
    return {m: (z[f"{m}.theta"], z[f"{m}.cv"]) for m in ms}


def run(base: Scenario, raw: dict, trials: int, seed: int, sweep=None, methods="all",
        model=None, workers=0, progress=True, backend="processes", scheduler=None,
        checkpoint=None):
    """Run the sweep; returns a dict of arrays and the JSON summary.

    backend, scheduler: see ``pipeline.executor.run_tasks``; checkpoint: a folder from which
    an interrupted run resumes (kept until the caller removes it)."""
    from . import executor
    names, model, values, points = sweep_points(base, raw, sweep, methods, model)
    sizes = mc.chunk_sizes(trials, base.montecarlo["chunk_trials"])
    alpha = base.estimate["alpha"]
    seeds = point_seeds(points, seed, sweep)
    tasks = [((pi, ci), (pt["net"], pt["tr"], pt["err"], pt["ok"], model, seeds[pi], ci, n,
                         alpha))
             for pi, pt in enumerate(points) for ci, n in enumerate(sizes)]
    ck = None
    if checkpoint is not None:
        key = executor.run_key(dict(level="crossing", points=[executor.scenario_key(p["sc"])
                                                               for p in points],
                                    trials=trials, seed=seed, sizes=sizes, model=model,
                                    methods=[sorted(p["ok"]) for p in points], alpha=alpha,
                                    sweep=None if sweep is None else sweep[0]))
        ck = executor.Checkpoint(checkpoint, key, _encode, _decode)
    results = executor.run_tasks(_worker, tasks, backend, workers, scheduler, ck, progress,
                                 "monte carlo chunks",
                                 serial=trials * len(points) < SERIAL_BELOW_TRIALS,
                                 parallel_kernels=False)
    out = _assemble(points, values, sizes, results, names, model, trials, seed, sweep, base)
    if ck is not None:
        out["checkpoint"] = ck
    return out


def _signal_worker(payload):
    return mc.signal_chunk(payload)


def _sig_encode(r):
    out = _encode({m: v for m, v in r.items() if m != "detections"})
    out["detections.time"], out["detections.sigma"] = r["detections"]
    return out


def _sig_decode(z):
    det = (z.pop("detections.time"), z.pop("detections.sigma"))
    out = _decode(z)
    out["detections"] = det
    return out


def run_signal(base: Scenario, raw: dict, trials: int, seed: int, sweep=None, methods="all",
               model=None, workers=0, progress=True, backend="processes", scheduler=None,
               checkpoint=None, p_fa=1e-3, constant_speed=False, max_accel_mps2=None,
               min_speed_mps=None):
    """Signal-level Monte Carlo: every trial simulates the correlator outputs (correlator
    fidelity: the noiseless signal computed once per point, a new noise and bit realisation
    per trial), detects every pair and estimates (``fsrsim.montecarlo.signal_chunk``).
    Chunks of ``[montecarlo] signal_chunk_trials`` trials, each trial keyed (seed, its index
    in the run): the result does not depend on the chunk size or the workers.
    max_accel_mps2, min_speed_mps: the detector's stated prior (`detect.prior_kw`)."""
    from fsrsim import detection, signals
    from fsrsim import scene as scenemod
    from fsrsim import simulate as simmod

    from . import executor

    names, model, values, points = sweep_points(base, raw, sweep, methods, model)
    sizes = mc.chunk_sizes(trials, base.montecarlo["signal_chunk_trials"])
    seeds = point_seeds(points, seed, sweep)
    for pi, pt in enumerate(points):
        sc, err, tr, ok = pt["sc"], pt["err"], pt["tr"], pt["ok"]
        spec = sc.sim_spec("correlator")
        scene = sc.scene()
        scene_crossings = scenemod.crossings(scene, 0.0, sc.duration_s)
        if not np.any(np.isfinite(scene_crossings.crossing_time_s)):
            raise GeometryError("the target comes near no baseline within the scenario's "
                                f"duration (0 .. {sc.duration_s} s)")
        cs = simmod.correlator_signal(scene, spec)
        sig = signals.get(spec.signal)
        payload = dict(Sm=cs["Sm"], spec=spec, tx_id=sc.tx_id, rx_id=sc.rx_id, t_s=cs["t_s"],
                       wavelength_m=scene.wavelength_m, p_fa=p_fa,
                       chirp_slope=not constant_speed,
                       prior=prior_kw(max_accel_mps2, min_speed_mps),
                       code_chip_ratio=sig.code_carrier_ratio,
                       bit_period=[detection.samples_per_bit(sig.bit_period_s(p),
                                                             spec.t_int_s) for p in spec.prn],
                       rx_pos_m=sc.rx_pos_m, tx_pos_m=sc.tx_pos_m, tx_vel_mps=sc.tx_vel_mps,
                       rx_sigma_m=float(err.receiver_pos_m),
                       tx_sigma_m=float(err.transmitter_pos_m), methods=sorted(ok),
                       model=model, alpha=base.estimate["alpha"], seed=seeds[pi],
                       t_first_s=tr.t_first_s,
                       first_pair=tuple(int(i) for i in np.unravel_index(
                           np.nanargmin(np.where(np.isfinite(tr.crossing_time_s),
                                                 tr.crossing_time_s, np.inf)),
                           tr.crossing_time_s.shape)))
        pt.update(payload=payload, crossings=scene_crossings)
    tasks = []
    for pi, pt in enumerate(points):
        for ci, n in enumerate(sizes):
            tasks.append(((pi, ci), dict(pt["payload"], chunk=ci, n=n, i0=sum(sizes[:ci]))))
    ck = None
    if checkpoint is not None:
        key = executor.run_key(dict(level="signal", points=[executor.scenario_key(p["sc"])
                                                             for p in points],
                                    trials=trials, seed=seed, sizes=sizes, model=model,
                                    methods=[sorted(p["ok"]) for p in points], p_fa=p_fa,
                                    constant_speed=constant_speed, seeding="trial",
                                    **({} if max_accel_mps2 is None and min_speed_mps is None
                                       else dict(max_accel_mps2=max_accel_mps2,
                                                 min_speed_mps=min_speed_mps)),
                                    scoring="first-baseline crossing",
                                    sweep=None if sweep is None else sweep[0]))
        ck = executor.Checkpoint(checkpoint, key, _sig_encode, _sig_decode)
    results = executor.run_tasks(_signal_worker, tasks, backend, workers, scheduler, ck,
                                 progress, "signal-level chunks", parallel_kernels=False)
    # the detector's crossing times against the truth, per point and pair
    n_pt = len(points)
    n_tx, n_rx = points[0]["tr"].crossing_time_s.shape
    det_t = np.stack([np.concatenate([results[pi, c]["detections"][0]
                                      for c in range(len(sizes))]) for pi in range(n_pt)])
    det_s = np.stack([np.concatenate([results[pi, c]["detections"][1]
                                      for c in range(len(sizes))]) for pi in range(n_pt)])
    tc = np.stack([p["crossings"].crossing_time_s for p in points])
    e = det_t - tc[:, None]
    # the mean sigma over the detections that have one (a failed fit's NaN sigma was once
    # summed as 0 over all detections: biased low), with the count of those without
    st = mc.detection_stats(e, det_s, axis=1)
    bias, rmse, msig, nmiss = st["bias_s"], st["rmse_s"], st["mean_sigma_s"], st["sigma_missing"]
    pd = np.mean(np.isfinite(det_t), axis=1)  # a pair that is not crossed: its false alarms
    # the motion bound with the detector's own timing errors (RMS against the truth); a pair
    # never detected is not a measurement (NaN: left out of the bound; it had been counted
    # as a 1 s one, which kept a bound of 76 km where nothing was detected)
    low_pd = []
    for pi, p in enumerate(points):
        p["err"] = mc.Errors(rmse[pi], p["err"].receiver_pos_m, p["err"].transmitter_pos_m)
        lo = np.isfinite(p["crossings"].crossing_time_s) & (pd[pi] > 0) & (pd[pi] < 0.9)
        if np.any(lo):
            low_pd.append(f"point {pi}: {int(np.sum(lo))} pair(s) detected in only "
                          f"{100 * float(np.min(pd[pi][lo])):.0f} to "
                          f"{100 * float(np.max(pd[pi][lo])):.0f} % of the trials; the bound "
                          "counts them as measured in every trial, so it is optimistic there")
    out = _assemble(points, values, sizes, results, names, model, trials, seed, sweep, base,
                    nan_ok=True)
    out["summary"]["notes"].extend(low_pd)
    out["signal"] = dict(detected_time_s=det_t, detected_sigma_s=det_s, true_time_s=tc,
                         pd=pd, bias_s=bias, rmse_s=rmse, mean_sigma_s=msig,
                         sigma_missing=nmiss, p_fa=p_fa, max_accel_mps2=max_accel_mps2,
                         min_speed_mps=min_speed_mps, constant_speed=bool(constant_speed))
    out["summary"]["level"] = "signal"
    out["summary"]["detection"] = [
        dict(value=_v(out, i), pairs=[dict(tx=base.tx_id[a], rx=base.rx_id[b],
                                            pd=float(pd[i, a, b]),
                                            bias_s=_l([bias[i, a, b]])[0],
                                            rmse_s=_l([rmse[i, a, b]])[0],
                                            mean_sigma_s=_l([msig[i, a, b]])[0],
                                            sigma_missing=int(nmiss[i, a, b]))
                                       for a in range(n_tx) for b in range(n_rx)])
        for i in range(n_pt)]
    if ck is not None:
        out["checkpoint"] = ck
    return out


def _assemble(points, values, sizes, results, names, model, trials, seed, sweep, base,
              nan_ok=False):
    n_pt = len(points)
    out = dict(values=np.array([np.nan if v is None else v for v in values], float),
               truth_theta=np.stack([p["tr"].theta for p in points]),
               crossing_time_s=np.stack([p["tr"].crossing_time_s for p in points]),
               t_first_s=np.array([p["tr"].t_first_s for p in points]),
               chunk=np.concatenate([np.full(n, c) for c, n in enumerate(sizes)]),
               methods={}, crlb={})
    crlb_model = "cv" if model == "cv" else "ca"
    notes = []
    for constraint in ("plane", "3d"):
        std = np.full((n_pt, 9), np.nan)
        for pi, p in enumerate(points):
            sc, tr = p["sc"], p["tr"]
            if crlb_model == "cv" and np.any(np.asarray(sc.target_acc_mps2, float) != 0):
                # the constant-velocity model is misspecified for this truth: its bound
                # would be that of another (unaccelerated) trajectory; none is reported
                if constraint == "plane":
                    notes.append(f"point {pi}: model cv on a truth accelerating at "
                                 f"{np.linalg.norm(sc.target_acc_mps2):g} m/s^2; no bound "
                                 "(the estimates are biased)")
                continue
            ct = np.broadcast_to(np.asarray(p["err"].crossing_time_s, float),
                                 tr.crossing_time_s.shape)
            used = np.where(np.isfinite(ct), tr.crossing_time_s, np.nan)
            if not np.any(np.isfinite(used)):
                if constraint == "plane":
                    notes.append(f"point {pi}: no pair was ever detected; no bound")
                continue
            if constraint == "plane":
                off = off_plane(sc, used)
                if off is not None:
                    notes.append(f"point {pi}: the true trajectory is {off[0]:.3g} m off the "
                                 f"stations' plane (its crossing times {off[1] * 1e3:.3g} ms "
                                 "from those of its projection): no plane bound, and no "
                                 "efficiency for the plane's methods (their model does not "
                                 "hold)")
                    continue
            try:
                r = motion_crlb(sc.tx_pos_m, sc.tx_vel_mps, sc.rx_pos_m, sc.target_pos_m,
                                sc.target_vel_mps, sc.target_acc_mps2, 0.0, used,
                                ct, p["err"].receiver_pos_m,
                                p["err"].transmitter_pos_m, model=crlb_model,
                                constraint=constraint)
                std[pi] = r["std"]
            except GeometryError:
                pass
        if constraint == "3d":
            for pi, p in enumerate(points):
                # a 3-D bound far beyond the geometry: the out-of-plane motion is
                # unobservable in practice (nearly coplanar stations); an estimator that
                # "beats" it is biased towards the plane (paper_3t3r: 5.6e8 m, and ml3d's
                # efficiency printed as 1.3e10)
                if unobservable_3d(std[pi], p["sc"].rx_pos_m, p["sc"].target_pos_m) and any(
                        DIM[m] == 3 for m in p["ok"]):
                    notes.append(f"point {pi}: the 3-D bound of the position is "
                                 f"{np.max(std[pi, :3]):.3g} m, beyond "
                                 f"{UNOBSERVABLE_FACTOR:g} x the target's distance to the "
                                 "receivers: motion out of the stations' plane is not "
                                 "observable in practice; no efficiency for the 3-D methods")
                    std[pi] = np.inf
        out["crlb"][constraint] = std
    for m in names:
        if not any(m in p["ok"] for p in points):
            continue
        th = np.full((n_pt, trials, 9), np.nan)
        cv = np.zeros((n_pt, trials), bool)
        for pi, p in enumerate(points):
            if m not in p["ok"]:
                continue
            th[pi] = np.concatenate([results[pi, c][m][0] for c in range(len(sizes))])
            cv[pi] = np.concatenate([results[pi, c][m][1] for c in range(len(sizes))])
        err = th - out["truth_theta"][:, None, :]
        if nan_ok or not np.all(np.isfinite(err[..., 0])):
            # trials the estimator refused are NaN (signal level: too few detections;
            # crossing level: a chunk's borderline measured stations): the figures are over
            # the solved trials, with their fraction (the crossing level had given no RMSE
            # at all for 4 refused of 500)
            with np.errstate(invalid="ignore"):
                fin = np.isfinite(err[..., 0])
                nfin = np.maximum(np.sum(fin, axis=1), 1)[:, None]
                mse = np.where(np.any(fin, axis=1)[:, None],
                               np.nansum(err**2, axis=1) / nfin, np.nan)
                bias_m = np.where(np.any(fin, axis=1)[:, None], np.nansum(err, axis=1) / nfin,
                                  np.nan)
        else:
            mse = np.mean(err**2, axis=1)
            bias_m = np.mean(err, axis=1)
        bound = out["crlb"]["plane" if DIM[m] == 2 else "3d"]
        with np.errstate(divide="ignore", invalid="ignore"):
            eff = np.where(np.isfinite(bound), bound**2 / mse, np.nan)  # (inf: unobservable)
        if m == "line3d":
            # its model (the target meets every baseline: 2 equations a crossing) holds more
            # than the exact one the 3-D bound is of, so it can "beat" it by any factor
            # (network_4x4: 3000 x); no efficiency
            eff = np.full_like(eff, np.nan)
            notes.append("line3d: no efficiency (it assumes the target meets every "
                         "baseline, which the 3-D bound does not)")
        solved = np.isfinite(th[..., 0])
        frac = np.mean(solved, axis=1)
        for pi, p in enumerate(points):
            zero = _all_errors_zero(p["err"])
            if zero or (0 < frac[pi] < MIN_SOLVED_FOR_EFFICIENCY):
                eff[pi] = np.nan
                if zero and m == names[0]:
                    notes.append(f"point {pi}: every error sigma is 0, so the bound is the "
                                 "solver's floor and the RMSE rounding: no efficiency")
                elif not zero and nan_ok:
                    notes.append(f"point {pi}: {m} solved {frac[pi]:.0%} of the trials; its "
                                 "RMSE is over those alone (a selected sample) and no "
                                 "efficiency is given below "
                                 f"{MIN_SOLVED_FOR_EFFICIENCY:.0%}")
        cv_frac = np.sum(cv & solved, axis=1) / np.maximum(np.sum(solved, axis=1), 1)
        for pi in np.flatnonzero(~np.any(solved, axis=1)):
            if m in points[pi]["ok"] and nan_ok:
                notes.append(f"point {pi}: {m} solved no trial (too few detected crossings; "
                             "see the detector's pd per pair)")
        if not nan_ok:
            for pi in np.flatnonzero(~np.all(solved, axis=1)):
                if m in points[pi]["ok"]:
                    notes.append(f"point {pi}: {m} refused the measured stations of "
                                 f"{int(np.sum(~solved[pi]))} of {trials} trials (a "
                                 "borderline geometry: its chunks' stations, not the check's "
                                 "draws); its RMSE is over the others (a selected sample)"
                                 + ("" if frac[pi] >= MIN_SOLVED_FOR_EFFICIENCY or
                                    not np.any(solved[pi]) else
                                    ", and no efficiency is given below "
                                    f"{MIN_SOLVED_FOR_EFFICIENCY:.0%} solved"))
        out["methods"][m] = dict(theta=th, rmse=np.sqrt(mse), bias=bias_m,
                                 efficiency=eff, cv_fraction=cv_frac, success_fraction=frac)
    refused = {m: why for p in points for m, why in p["refused"].items()}
    primary = next(m for m in names if m in out["methods"])
    summary = dict(trials=trials, seed=seed, sweep=None if sweep is None else sweep[0],
                   point_seeds=point_seeds(points, seed, sweep) if _sweeps_seed(sweep)
                   else None,
                   primary_method=primary, model=model,
                   points=_points(out, primary), refused=refused,
                   methods={m: _points(out, m) for m in out["methods"]}, notes=notes,
                   crlb={c: [dict(value=_v(out, i), std_pos_m=_l(out["crlb"][c][i, 0:3]),
                                  std_vel_mps=_l(out["crlb"][c][i, 3:6]),
                                  std_acc_mps2=_l(out["crlb"][c][i, 6:9]))
                             for i in range(n_pt)] for c in out["crlb"]})
    out["summary"] = summary
    out["scenarios"] = [p["sc"] for p in points]
    return out


MIN_SOLVED_FOR_EFFICIENCY = 0.9
UNOBSERVABLE_FACTOR = 100.0


def unobservable_3d(std, rx_pos_m, target_pos_m):
    """Whether a 3-D bound's position sigmas (std[:3], m) exceed UNOBSERVABLE_FACTOR times
    the target's distance to the nearest receiver: out-of-plane motion unobservable in
    practice."""
    scale = float(np.min(np.linalg.norm(np.asarray(rx_pos_m, float)
                                        - np.asarray(target_pos_m, float), axis=1)))
    return bool(np.any(np.asarray(std)[:3] > UNOBSERVABLE_FACTOR * scale))
OFF_PLANE_TOL_S = 1e-6  # a projection that moves a crossing by more is another trajectory


def _all_errors_zero(err):
    return all(np.all(np.asarray(x, float) == 0) for x in (
        err.crossing_time_s, err.receiver_pos_m, err.transmitter_pos_m))


def off_plane(sc, used, tol_s=OFF_PLANE_TOL_S, tol_m=np.inf):
    """(distance m, largest crossing-time change s) when the true trajectory (at t = 0) is
    off the plane of the stations of the used pairs by more than tol_m, or by enough to
    move a crossing by more than tol_s once projected on it (the plane bound is of that
    projection), else None."""
    from fsrsim.estimators import plane_basis
    from fsrsim.geometry import PairGeometry, crossing_times_s

    n_idx, k_idx = np.nonzero(np.isfinite(used))
    if np.unique(k_idx).size < 2:
        return None  # (no plane: the plane bound refuses it by itself)
    tx, rx = np.asarray(sc.tx_pos_m, float), np.asarray(sc.rx_pos_m, float)
    txv = np.asarray(sc.tx_vel_mps, float)
    o, ex, ey = (x[0] for x in plane_basis(rx[np.unique(k_idx)][None],
                                           (tx + txv * np.nanmean(used))[np.unique(n_idx)][None]))
    nrm = np.cross(ex, ey)
    p, v, a = (np.asarray(x, float) for x in (sc.target_pos_m, sc.target_vel_mps,
                                              sc.target_acc_mps2))

    def proj(x, point):
        return x - ((x - o) @ nrm) * nrm if point else x - (x @ nrm) * nrm
    geom = PairGeometry(tx, txv, rx)
    t1 = crossing_times_s(geom, proj(p, True), proj(v, False), proj(a, False), 0.0, 0.0,
                          float(np.nanmax(used)) + 10.0)
    with np.errstate(invalid="ignore"):
        dt = np.abs(np.where(np.isfinite(used), t1 - used, 0.0))
    dt = np.where(np.isnan(dt), np.inf, dt)  # a crossing the projection loses
    worst = float(np.max(dt))
    dist = float(abs((p - o) @ nrm))
    if worst <= tol_s and dist <= tol_m:
        return None
    return dist, worst


def _l(x):
    return [h5io.json_float(v) for v in x]


def _v(out, i):
    return h5io.json_float(out["values"][i])


def _points(out, m):
    r = out["methods"][m]
    return [dict(value=_v(out, i), rmse_pos_m=_l(r["rmse"][i, 0:3]),
                 rmse_vel_mps=_l(r["rmse"][i, 3:6]), rmse_acc_mps2=_l(r["rmse"][i, 6:9]),
                 bias_pos_m=_l(r["bias"][i, 0:3]), efficiency=_l(r["efficiency"][i]),
                 cv_fraction=float(r["cv_fraction"][i]),
                 success_fraction=float(r["success_fraction"][i]))
            for i in range(len(out["values"]))]


def _provenance_rng(out, base: Scenario):
    """The provenance's chunk size and random streams, of the level that ran."""
    if out["summary"].get("level") == "signal":
        return dict(chunk_trials=int(base.montecarlo["signal_chunk_trials"]),
                    rng="trial i simulated with seed fsrsim.montecarlo.trial_seed(seed, i) "
                    "= SeedSequence(seed, spawn_key=(0x516, i)), whatever its chunk")
    return dict(chunk_trials=int(base.montecarlo["chunk_trials"]),
                rng="numpy PCG64, SeedSequence(seed, spawn_key=(chunk,))")


def write(path, out, base: Scenario, overwrite=False, store_trials=True):

    with h5io.atomic_h5(path, overwrite) as f:
        h5io.write_header(f, "fsrsim/montecarlo", "montecarlo", "simulation", base,
                          out["summary"]["seed"],
                          extra=_provenance_rng(out, base))
        sw = f.create_group("sweep")
        sw.attrs["key"] = out["summary"]["sweep"] or ""
        sw.attrs["model"] = out["summary"]["model"]
        sw.attrs["trials"] = out["summary"]["trials"]
        h5io.put(sw, "value", out["values"], "see key", "value of the swept key at each point "
                 "(NaN without a sweep)", ["point"])
        h5io.put(sw, "truth_theta", out["truth_theta"], "see /methods param_units",
                 "true position and velocity at the first crossing, acceleration",
                 ["point", "p"])
        h5io.put(sw, "crossing_time_s", out["crossing_time_s"], "s",
                 "true crossing times; NaN where none", ["point", "tx", "rx"])
        h5io.put(sw, "t_first_s", out["t_first_s"], "s", "true first crossing time", ["point"])
        h5io.put(sw, "scenario_resolved_json",
                 [sc.resolved_json() for sc in out["scenarios"]], "1",
                 "resolved scenario of each point", ["point"])
        tg = f.create_group("trials")
        h5io.put(tg, "chunk", out["chunk"], "1", "random-stream chunk (spawn key) of each trial "
                 "(reproduce any trial from the seed and this key)", ["trial"])
        cg = f.create_group("crlb")
        for c, std in out["crlb"].items():
            h5io.put(cg, f"{c}_std", std, "see /methods param_units",
                     f"square root of the Cramer-Rao bound ({c} parameterisation)",
                     ["point", "p"])
        mg = f.create_group("methods")
        h5io.put(mg, "param_names", list(h5io.PARAM_NAMES), "1", "parameter names", ["p"])
        h5io.put(mg, "param_units", list(h5io.PARAM_UNITS), "1", "parameter units", ["p"])
        for m, r in out["methods"].items():
            g = mg.create_group(m)
            g.attrs["description"] = METHODS[m]
            if store_trials:
                h5io.put(g, "theta", r["theta"], "see param_units", "estimate of every trial",
                         ["point", "trial", "p"], compress=True)
            h5io.put(g, "rmse", r["rmse"], "see param_units", "root mean square error",
                     ["point", "p"])
            h5io.put(g, "bias", r["bias"], "see param_units", "mean error", ["point", "p"])
            h5io.put(g, "efficiency", r["efficiency"], "1",
                     "CRLB / MSE per parameter (plane bound for plane methods, 3-D for 3-D)",
                     ["point", "p"])
            h5io.put(g, "cv_fraction", r["cv_fraction"], "1",
                     "fraction of trials where the constant-velocity model was kept", ["point"])
            h5io.put(g, "success_fraction", r["success_fraction"], "1",
                     "fraction of trials the estimator solved (signal level: enough "
                     "detections)", ["point"])
        if "signal" in out:
            sg = f.create_group("signal")
            s = out["signal"]
            sg.attrs["p_fa"] = s["p_fa"]
            # the stated prior (NaN: none)
            sg.attrs.update(prior_attrs(s.get("max_accel_mps2"), s.get("min_speed_mps"),
                                        s.get("constant_speed", False)))
            sg.attrs["fidelity"] = "correlator"
            for name, units, desc, dims in (
                    ("detected_time_s", "s", "detected crossing time of every trial; NaN "
                     "where not detected", ["point", "trial", "tx", "rx"]),
                    ("detected_sigma_s", "s", "the detector's 1-sigma", ["point", "trial",
                                                                        "tx", "rx"]),
                    ("true_time_s", "s", "true crossing times", ["point", "tx", "rx"]),
                    ("pd", "1", "detection probability", ["point", "tx", "rx"]),
                    ("bias_s", "s", "mean detected - true", ["point", "tx", "rx"]),
                    ("rmse_s", "s", "RMS detected - true", ["point", "tx", "rx"]),
                    ("mean_sigma_s", "s", "mean reported 1-sigma over the detections "
                     "that have one", ["point", "tx", "rx"]),
                    ("sigma_missing", "1", "detections without a reported 1-sigma (a "
                     "failed fit)", ["point", "tx", "rx"])):
                h5io.put(sg, name, s[name], units, desc, dims, compress=name.startswith(
                    "detected"))
        h5io.put(f, "summary_json", h5io.json_text(out["summary"]), "1", "the JSON summary")
