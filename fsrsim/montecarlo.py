"""Crossing-time-level Monte Carlo of the estimators, vectorised over trials.

Each trial perturbs the true crossing times by N(0, sigma_t^2), every receiver coordinate
by N(0, sigma_rx^2) and every transmitter coordinate by N(0, sigma_tx^2) (the paper's
section 4 error model: Table 2 and 3), runs the estimators on the perturbed inputs and
scores them against the true position and velocity at the first crossing and the true
acceleration (paper eqs. 12-14).

Randomness: trials are grouped in chunks of a fixed size; chunk c draws from
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(c,)))`` its standard normals in a
fixed order (times, receivers, transmitters). Results therefore do not depend on the
number of workers, and every point of a sweep sees the same standard normals (common
random numbers), which makes sweep curves smooth and differences between points exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .estimators import Crossings, GeometryError, estimate, single
from .geometry import PairGeometry, crossing_times_s, refine_crossing_times_s, target_state

CHUNK_TRIALS = 4096


@dataclass(frozen=True)
class Network:
    """Stations. tx_pos_m (n_tx, 3) at t = 0, tx_vel_mps (n_tx, 3), rx_pos_m (n_rx, 3)."""

    tx_pos_m: np.ndarray
    tx_vel_mps: np.ndarray
    rx_pos_m: np.ndarray
    tx_id: tuple = ()
    rx_id: tuple = ()


@dataclass(frozen=True)
class Target:
    """Target state at t = 0: pos_m, vel_mps, acc_mps2 (3,) each."""

    pos_m: np.ndarray
    vel_mps: np.ndarray
    acc_mps2: np.ndarray


@dataclass(frozen=True)
class Errors:
    """1-sigma of the crossing times (s; a number or (n_tx, n_rx)) and of each station
    coordinate (m, per axis)."""

    crossing_time_s: object
    receiver_pos_m: float
    transmitter_pos_m: float


@dataclass(frozen=True)
class Truth:
    crossing_time_s: np.ndarray  # (n_tx, n_rx), NaN where no crossing
    t_first_s: float
    first_pair: tuple
    theta: np.ndarray  # (9,) pos, vel at the first crossing, acc


def truth(net: Network, tgt: Target, duration_s: float) -> Truth:
    """True crossing times in [0, duration_s] and the state at the first crossing."""
    geom = PairGeometry(net.tx_pos_m, net.tx_vel_mps, net.rx_pos_m)
    tc = crossing_times_s(geom, tgt.pos_m, tgt.vel_mps, tgt.acc_mps2, 0.0, 0.0, duration_s)
    if not np.any(np.isfinite(tc)):
        return Truth(tc, np.nan, (-1, -1), np.full(9, np.nan))
    i = int(np.nanargmin(tc))
    nf, kf = divmod(i, tc.shape[1])
    t1 = tc[nf, kf]
    P, V = target_state(tgt.pos_m, tgt.vel_mps, tgt.acc_mps2, t1)
    return Truth(tc, t1, (nf, kf), np.concatenate([P, V, tgt.acc_mps2]))


def draws(seed: int, chunk: int, n: int, n_tx: int, n_rx: int):
    """Standard normals of one chunk: (n, n_tx, n_rx), (n, n_rx, 3), (n, n_tx, 3)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(chunk,)))
    z_t = rng.standard_normal((n, n_tx, n_rx))
    z_rx = rng.standard_normal((n, n_rx, 3))
    z_tx = rng.standard_normal((n, n_tx, 3))
    return z_t, z_rx, z_tx


def perturbed(net: Network, tr: Truth, err: Errors, z_t, z_rx, z_tx) -> Crossings:
    """The batch of measured inputs for standard normals z_* (see ``draws``)."""
    n_tx, n_rx = tr.crossing_time_s.shape
    return Crossings(
        tx_pos_m=net.tx_pos_m[None] + err.transmitter_pos_m * z_tx,
        tx_vel_mps=np.asarray(net.tx_vel_mps, float),
        rx_pos_m=net.rx_pos_m[None] + err.receiver_pos_m * z_rx,
        time_s=tr.crossing_time_s[None] + err.crossing_time_s * z_t,
        sigma_s=np.broadcast_to(np.asarray(err.crossing_time_s, float), (n_tx, n_rx)).copy(),
        rx_sigma_m=np.full(n_rx, float(err.receiver_pos_m)),
        tx_sigma_m=np.full(n_tx, float(err.transmitter_pos_m)),
        tx_id=tuple(net.tx_id), rx_id=tuple(net.rx_id))


def chunk_sizes(n_trials: int, chunk_trials: int = CHUNK_TRIALS):
    full, rest = divmod(n_trials, chunk_trials)
    return [chunk_trials] * full + ([rest] if rest else [])


def run_chunk(net, tr, err, methods, model, seed, chunk, n, alpha=0.01):
    """Estimates of one chunk: {method: theta (n, 9)} plus the chosen model per trial."""
    n_tx, n_rx = tr.crossing_time_s.shape
    z = draws(seed, chunk, n, n_tx, n_rx)
    cr = perturbed(net, tr, err, *z)
    out = {}
    for m in methods:
        if m == "paper" and model in ("ca", "cv") and not np.any(np.asarray(cr.tx_vel_mps)):
            # (the kernel takes each satellite at one position: static satellites only)
            out[m] = (_paper_fast(cr, model), np.full(n, model == "cv"))
            continue
        try:
            e = estimate(cr, m, model, alpha, covariance=False)
        except GeometryError:
            # this chunk's measured stations refuse what check_methods' draws accepted (a
            # borderline network: ml3d's coplanarity test, a rank at the solution): its
            # trials unsolved (NaN), not the whole run failed (exit 2)
            out[m] = (np.full((n, 9), np.nan), np.zeros(n, bool))
            continue
        theta = e.theta
        conv = e.extra.get("converged")
        if conv is not None and not np.all(conv):
            # a fit that ended on its evaluation budget is no estimate: unsolved (NaN),
            # counted as such, not scored as if it were one
            theta = np.where(np.asarray(conv)[:, None], theta, np.nan)
        out[m] = (theta, e.model == "cv")
    return out


def _paper_fast(cr: Crossings, model: str):
    """The paper's estimator through the compiled kernel (no covariance needed here)."""
    n_idx, k_idx = np.nonzero(cr.used)
    t = cr.time_s[:, n_idx, k_idx]
    tx_now = cr.tx_pos_m + np.asarray(cr.tx_vel_mps) * np.mean(t, axis=-1)[:, None, None]
    # only the stations of used pairs: the plane is that of the crossed baselines
    un, n_sub = np.unique(n_idx, return_inverse=True)
    uk, k_sub = np.unique(k_idx, return_inverse=True)
    theta, _ = kernels.paper_batch(tx_now[:, un], cr.rx_pos_m[:, uk], t, n_sub, k_sub,
                                   6 if model == "ca" else 4)
    return theta


CHECK_DRAWS = 64


def check_methods(net, tr, err, methods, model):
    """Split methods into those that can solve this geometry and those refused (with why)."""
    n_tx, n_rx = tr.crossing_time_s.shape
    # a batch of draws, as a chunk is (ml3d's coplanarity test takes the mean chi-square of
    # a batch: decided here as the chunks will)
    cr = perturbed(net, tr, err, *draws(0, 0, CHECK_DRAWS, n_tx, n_rx))
    # and the true geometry itself: the draws' station errors can make a degenerate one
    # (two satellites at one position) solvable, which then gave 1e4 m errors, exit 0
    cr0 = perturbed(net, tr, err, *(np.zeros_like(z) for z in draws(0, 0, 1, n_tx, n_rx)))
    ok, refused = [], {}
    for m in methods:
        # the true geometry first (one trial, cheap): where it is degenerate the batch of
        # draws is not worth fitting (mlplane had polished the 42 nearly degenerate draws of
        # two satellites at one position for 60 s before the truth refused it at once)
        try:
            estimate(cr0, m, model, covariance=False)
        except GeometryError as exc:
            refused[m] = f"on the true stations and crossing times: {exc}"
            continue
        try:
            estimate(cr, m, model, covariance=False)
            ok.append(m)
        except GeometryError as exc:
            refused[m] = str(exc)
    return ok, refused


def summarise(theta, truth_theta):
    """RMSE, bias and MSE per parameter (paper eqs. 12-14). theta (n, 9)."""
    err = theta - truth_theta[None]
    mse = np.mean(err**2, axis=0)
    return dict(rmse=np.sqrt(mse), bias=np.mean(err, axis=0), mse=mse)


def detection_stats(error_s, sigma_s, axis=0):
    """The detector's statistics over trials along ``axis``.

    error_s: detected - true (s), NaN where not detected; sigma_s: the reported 1-sigma (s),
    same shape, NaN where not detected or where a detection came without one (its fit
    failed). Returns a dict of arrays (the axis removed): pd (detected fraction), n_detected,
    bias_s and rmse_s over the detected trials (NaN where none), mean_sigma_s over the
    detected trials that have a sigma (NaN where none), and sigma_missing, the number of
    detected trials without a sigma (so that a mean over the others is not mistaken for one
    over all)."""
    e = np.asarray(error_s, float)
    s = np.asarray(sigma_s, float)
    if e.shape != s.shape:
        raise ValueError(f"error_s {e.shape} and sigma_s {s.shape} differ in shape")
    det = np.isfinite(e)
    has = det & np.isfinite(s)
    n_det = np.sum(det, axis=axis)
    n_sig = np.sum(has, axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        bias = np.where(n_det > 0, np.sum(np.where(det, e, 0.0), axis=axis) / n_det, np.nan)
        rmse = np.where(n_det > 0, np.sqrt(np.sum(np.where(det, e * e, 0.0), axis=axis)
                                           / n_det), np.nan)
        msig = np.where(n_sig > 0, np.sum(np.where(has, s, 0.0), axis=axis) / n_sig, np.nan)
    return dict(pd=n_det / e.shape[axis], n_detected=n_det, bias_s=bias, rmse_s=rmse,
                mean_sigma_s=msig, sigma_missing=n_det - n_sig)


# ------------------------------------------------------------------ signal level


def trial_seed(seed: int, trial: int) -> int:
    """The simulation seed of a trial (noise and bits of every pair), keyed by its index in
    the whole run, so that neither the chunk size nor the number of workers changes it."""
    return int(np.random.SeedSequence(seed, spawn_key=(0x516, trial)).generate_state(1)[0])


def surveyed_stations(seed: int, trial: int, rx_pos_m, tx_pos_m, rx_sigma_m, tx_sigma_m):
    """The station positions as measured (surveyed receivers, broadcast-ephemeris
    satellites) in trial `trial` of a run seeded `seed`: every coordinate of the true
    positions plus its station's 1-sigma times a standard normal, drawn from
    ``default_rng(SeedSequence(seed, spawn_key=(0x57A, trial)))``, receivers (n_rx, 3) first,
    then transmitters (n_tx, 3). Returns (rx (n_rx, 3), tx (n_tx, 3)). The signal-level
    Monte Carlo's trials and ``fsr simulate`` / ``run`` / ``record`` (trial 0) draw their
    stations here. A sigma of 0 leaves a position exact (the draws are taken all the same,
    so one station's sigma does not change another's draw)."""
    rx_pos_m = np.asarray(rx_pos_m, float)
    tx_pos_m = np.asarray(tx_pos_m, float)
    rx_s = np.broadcast_to(np.asarray(rx_sigma_m, float), rx_pos_m.shape[:1])[:, None]
    tx_s = np.broadcast_to(np.asarray(tx_sigma_m, float), tx_pos_m.shape[:1])[:, None]
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x57A, trial)))
    rx = rx_pos_m + rx_s * rng.standard_normal(rx_pos_m.shape)
    tx = tx_pos_m + tx_s * rng.standard_normal(tx_pos_m.shape)
    return rx, tx


def signal_chunk(payload):
    """One chunk of the signal-level Monte Carlo: for each trial a new noise and bit
    realisation of the correlator fidelity over the scene's noiseless signal, the detector
    on every pair, then the estimators on the detected crossings (with the stations
    perturbed by the [errors] of the scenario). payload: dict (see pipeline/montecarlo.py).

    Returns {method: (theta (n, 9), the estimated trajectory where it crosses the baseline of
    the true first crossing (its stations as the estimator had them), NaN where the
    estimator refused; model-cv flags (n,))} and 'detections': (time_s, sigma_s (n, n_tx,
    n_rx) NaN where not detected). Trials are keyed by their index in the run (payload
    i0 + j), not by the chunk."""
    from . import detection, simulate

    p = payload
    Sm, spec, tx_id, rx_id = p["Sm"], p["spec"], p["tx_id"], p["rx_id"]
    n_tx, n_rx, n_t = Sm.shape
    t = p["t_s"]
    n = p["n"]
    out = {m: (np.full((n, 9), np.nan), np.zeros(n, bool)) for m in p["methods"]}
    times = np.full((n, n_tx, n_rx), np.nan)
    sigmas = np.full((n, n_tx, n_rx), np.nan)
    i0 = int(p.get("i0", 0))
    nf, kf = p["first_pair"]
    for j in range(n):
        s = trial_seed(p["seed"], i0 + j)
        prompt, _ = simulate.correlator_realisation(Sm, spec, tx_id, rx_id, seed=s)
        for a in range(n_tx):
            for b in range(n_rx):
                d = detection.detect(t, prompt[a, b], p["wavelength_m"], spec.t_int_s,
                                     p_fa=p["p_fa"], bit_period=p["bit_period"][a],
                                     chirp_slope=p.get("chirp_slope", True),
                                     code_chip_ratio=p.get("code_chip_ratio"),
                                     **p.get("prior", {}))
                if d.detected and np.isfinite(d.time_s):  # (a failed fit: sigma NaN)
                    times[j, a, b] = d.time_s
                    sigmas[j, a, b] = d.sigma_s
        rx, tx = surveyed_stations(p["seed"], i0 + j, p["rx_pos_m"], p["tx_pos_m"],
                                   p["rx_sigma_m"], p["tx_sigma_m"])
        # the estimators take the detections with a sigma, as `fsr estimate` does (a failed
        # fit's detection had been dropped as a miss: pd and sigma_missing were wrong)
        ok = np.isfinite(times[j]) & np.isfinite(sigmas[j])
        cr = single(tx, rx, np.where(ok, times[j], np.nan), np.where(ok, sigmas[j], 1.0),
                    p["rx_sigma_m"], p["tx_sigma_m"], p["tx_vel_mps"], tx_id, rx_id)
        # the estimates are scored where they cross the true first pair's baseline (the
        # estimand of the crossing level and of the bound; an estimate's own reference is
        # the first *detected* crossing, which may be another baseline's)
        geom = PairGeometry(tx[None], np.broadcast_to(p["tx_vel_mps"], tx.shape)[None],
                            rx[None])
        guess = np.full((1, n_tx, n_rx), np.nan)
        guess[0, nf, kf] = p["t_first_s"]
        for m in p["methods"]:
            try:
                e = estimate(cr, m, p["model"], p["alpha"], covariance=False)
            except GeometryError:
                continue
            t_c = refine_crossing_times_s(geom, e.pos_m, e.vel_mps, e.acc_mps2, e.t_ref_s,
                                          guess)[0, nf, kf]
            if not np.isfinite(t_c):
                continue
            P, V = target_state(e.pos_m[0], e.vel_mps[0], e.acc_mps2[0], t_c - e.t_ref_s[0])
            out[m][0][j] = np.concatenate([P, V, e.acc_mps2[0]])
            out[m][1][j] = e.model[0] == "cv"
    out["detections"] = (times, sigmas)
    return out
