"""`fsr estimate`: a detections file -> the target's motion (the estimators of
``fsrsim.estimators`` on the detected crossings) and its JSON summary."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2 as chi2_dist

from fsrsim.estimators import GeometryError, estimate, single
from fsrsim.geometry import target_state


def usable(d):
    """The detections the estimators take: detected with a finite time and a finite,
    non-negative 1-sigma. A detection whose fit failed (the matched filter's time, sigma
    NaN: `fsrsim.detection.Detection`) has no weight to give, and is left out (named in the
    summary's ``left_out``); until session 15 it made the whole estimate fail."""
    sig = np.asarray(d["crossing_time_sigma_s"], float)
    with np.errstate(invalid="ignore"):
        return (np.asarray(d["detected"], bool) & np.isfinite(d["crossing_time_s"])
                & np.isfinite(sig) & (sig >= 0))


def left_out(d):
    """Ids 'TX-RX' of the detections `usable` leaves out."""
    bad = np.asarray(d["detected"], bool) & ~usable(d)
    return [f"{d['tx_id'][n]}-{d['rx_id'][k]}" for n, k in np.argwhere(bad)]


def from_detections(d, method, model, alpha=0.01):
    """The estimate (B = 1) of a detections dict (``h5io.read_detections``), from its
    `usable` detections."""
    ok = usable(d)
    t = np.where(ok, d["crossing_time_s"], np.nan)
    sig = np.where(ok, d["crossing_time_sigma_s"], 0.0)
    cr = single(d["tx_pos_m"], d["rx_pos_m"], t, sig, d["rx_pos_sigma_m"], d["tx_pos_sigma_m"],
                d["tx_vel_mps"], d["tx_id"], d["rx_id"])
    try:
        est = estimate(cr, method, model, alpha)
    except np.linalg.LinAlgError as exc:  # e.g. stations all at one point, times of 1e300
        raise GeometryError(f"method '{method}': the detections' geometry or times leave the "
                            f"fit numerically degenerate ({exc})") from None
    lost = int(np.asarray(est.extra.get("pairs_not_crossed", [0]))[0])
    if lost:
        raise GeometryError(f"method '{est.method}': its best fit does not cross {lost} of "
                            f"the {int(np.sum(est.used))} used baselines near their measured "
                            "times, so no trajectory of its model fits these crossings (the "
                            "stations' positions, the ids or the times are inconsistent, or "
                            "the target passes far beside the baselines)")
    return est


CHI2_P_WARN = 1e-3  # a fit this improbable under its own model is said to be so


def fit_warnings(s):
    """Warnings on an estimate's summary: its chi-square improbable under the model (the
    detections do not fit it; its covariance, which assumes they do, is then too small)."""
    out = []
    if s.get("converged") is False:
        out.append(f"{s['method']}: the fit did not converge (its optimiser ended on its "
                   "evaluation budget): the estimate is where it stopped, not a solution")
    p = s.get("chi2_p_value")
    if p is None or not p < CHI2_P_WARN:
        return out
    return out + [f"{s['method']}: chi-square {s['chi2']:.4g} on {s['dof']} degrees of freedom "
            f"(p = {p:.2g}): the crossing times do not fit the model within their sigmas, "
            "and the stated covariance, which assumes they do, understates the error (an "
            "outlier, an asymmetric planform's offset centre, stations off their stated "
            "positions, or baselines the target passes beside: docs/estimators.md)"]


def summary(d, est):
    """The JSON of `fsr estimate` (DESIGN.md section 7), with the error against /truth."""
    s = dict(method=est.method, model=str(est.model[0]), t_ref_s=float(est.t_ref_s[0]),
             pos_m=est.pos_m[0].tolist(), vel_mps=est.vel_mps[0].tolist(),
             acc_mps2=est.acc_mps2[0].tolist(), cov=est.cov[0].tolist(),
             std_pos_m=np.sqrt(np.diag(est.cov[0])[0:3]).tolist(),
             chi2=float(est.chi2[0]), dof=int(est.dof),
             chi2_p_value=(float(chi2_dist.sf(float(est.chi2[0]), int(est.dof)))
                           if int(est.dof) > 0 and np.isfinite(est.chi2[0]) else None),
             used=[f"{d['tx_id'][n]}-{d['rx_id'][k]}" for n, k in np.argwhere(est.used)],
             left_out=left_out(d))
    if "converged" in est.extra:
        s["converged"] = bool(np.asarray(est.extra["converged"])[0])
    tr = d.get("truth")
    if tr is not None and not ("crossing_time_s" in tr and "target_pos_m" in tr):
        tr = None  # (a partial truth: no first crossing or no state to score against)
    tc = None if tr is None else np.where(est.used, tr["crossing_time_s"], np.nan)
    if tc is not None and np.any(np.isfinite(tc)):  # (detections only on uncrossed
        t1 = float(np.nanmin(tc))  # baselines: no true first crossing to compare with)
        P, V = target_state(tr["target_pos_m"], tr["target_vel_mps"], tr["target_acc_mps2"], t1)
        th = np.concatenate([P, V, tr["target_acc_mps2"]])
        s["truth"] = dict(t_ref_s=t1, pos_m=P.tolist(), vel_mps=V.tolist(),
                          acc_mps2=list(map(float, tr["target_acc_mps2"])))
        s["truth_theta"] = th.tolist()
        s["error_theta"] = (est.theta[0] - th).tolist()
        s["error_pos_m"] = (est.pos_m[0] - P).tolist()
    return s
