"""`fsr run` (simulate, detect, estimate into one folder) and `fsr replay` (detect and
estimate a stored correlations file), with the JSON summary and the one-page report
(DESIGN.md sections 1 and 7).

Folder: ``correlations.h5`` (run only), ``detections.h5``, ``estimate.h5``,
``summary.json``, ``report.png``. The stages write into a staging folder of this run's own
beside DIR (``.DIR.partial-XXXX/``, `staged_folder`); only when all of them have finished
are the files moved into DIR (and a file of a previous run that this
one does not produce, e.g. an estimate now refused, removed), so a failed or killed run
leaves DIR as it was. All outputs are checked before any work: an existing folder is
refused whole unless ``--overwrite``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from fsrsim import estimators
from fsrsim.estimators import GeometryError

from . import detect as detstage
from . import estimate as eststage
from . import h5io
from .folders import refuse_existing, staged_folder

NAMES = ("correlations.h5", "detections.h5", "estimate.h5", "summary.json", "report.png")


def outputs(folder, with_correlations=True):
    folder = Path(folder)
    return [folder / n for n in NAMES if with_correlations or n != "correlations.h5"]


def check_outputs(folder, overwrite, with_correlations=True, inputs=()):
    """Refuse, before any work, existing outputs without overwrite and an output that is
    one of the inputs (`folders.refuse_existing`; a replay's source correlations.h5 in the
    folder is kept, `staging`)."""
    refuse_existing(folder, [p.name for p in outputs(folder, with_correlations)], overwrite,
                    inputs=inputs)


def staging(folder, with_correlations=True, source=None, overwrite=True):
    """The stages' staging folder (`staged_folder`); its files replace DIR's when the block
    ends normally (also with an exit code of 2: a refused estimate is a complete result),
    and a previous run's output this run did not produce is removed: for a replay
    (with_correlations False) also a previous `fsr run`'s correlations.h5, which is not the
    replay's (another file's detections beside it, before session 14), unless it is the
    replay's source."""
    stale = ()
    if not with_correlations and overwrite:  # (without --overwrite, a file of that name
        # there is not this command's to remove)
        old = Path(folder) / "correlations.h5"
        if source is None or not (old.exists() and Path(source).exists()
                                  and old.resolve() == Path(source).resolve()):
            stale = ("correlations.h5",)
    return staged_folder(folder, [p.name for p in outputs(folder, with_correlations)], stale)


def detect_and_estimate(corr_path, folder, method, model, alpha, p_fa, overwrite,
                        amplitude_only=None, progress=False, constant_speed=False,
                        final_folder=None, max_accel_mps2=None, min_speed_mps=None,
                        workers=1):
    """Detect the correlations file into folder/detections.h5, estimate into
    folder/estimate.h5; returns (correlations dict, detections dict, estimate summary or
    None with the reason, per-pair detections). final_folder: where folder's files will
    live (folder being a staging folder): the provenance names the parents there.
    max_accel_mps2, min_speed_mps: the detector's stated prior (`detect.prior_kw`).
    workers: processes for the detection (`detect.detect_all`)."""
    prior = dict(max_accel_mps2=max_accel_mps2, min_speed_mps=min_speed_mps)
    folder = Path(folder)

    def shown(p):
        p = Path(p)
        return (Path(final_folder) / p.name if final_folder is not None
                and p.resolve().parent == folder.resolve() else p)
    c = h5io.read_correlations(corr_path)
    det, res = detstage.detect_all(c, p_fa, amplitude_only, progress=progress,
                                   constant_speed=constant_speed, workers=workers, **prior)
    det_path = folder / "detections.h5"
    detstage.write(det_path, c, det, res, p_fa, overwrite, constant_speed=constant_speed,
                   parent_shown=shown(corr_path), **prior)
    used = det["detected"]
    bad = [f"{c['tx_id'][n]}" for n in range(len(c["tx_id"]))
           if used[n].any() and not np.all(np.isfinite(c["tx_pos_m"][n]))]
    if bad:
        return c, dict(det, truth=detstage.truth_of(c)), det, None, (
            f"{corr_path}: the positions of transmitters {', '.join(bad)} are unknown (NaN "
            "in /geometry/tx_pos_m): crossings detected, but no estimate without them")
    d = h5io.read_detections(det_path)
    try:
        est = eststage.from_detections(d, method, model, alpha)
    except GeometryError as exc:
        return c, d, det, None, str(exc)
    s = eststage.summary(d, est)
    h5io.write_estimate(folder / "estimate.h5", d, est, s, overwrite, parent_path=det_path,
                        parent_shown=shown(det_path))
    return c, d, det, s, None


def summary(c, d, det, est_summary, why):
    """The JSON of `fsr run` / `fsr replay`: estimate, truth, error_pos_m; the crossings."""
    out = dict(detect=detstage.summary(c, det))
    if est_summary is None:
        out["estimate"] = None
        out["estimate_refused"] = why
        return out
    s = dict(est_summary)
    truth = s.pop("truth", None)
    err = s.pop("error_pos_m", None)
    s.pop("truth_theta", None)
    s.pop("error_theta", None)
    out["estimate"] = s
    if truth is not None:
        out["truth"] = truth
        out["error_pos_m"] = err
        # in the position covariance's range (rank 1 for wls and gls at the reference
        # crossing: `estimators.error_mahalanobis`); None where it has none
        dist, rank, outside = estimators.error_mahalanobis(err, np.array(s["cov"])[:3, :3])
        out["error_mahalanobis_pos"] = dist if math.isfinite(dist) else None
        out["error_mahalanobis_dof"] = rank
        out["error_outside_cov_m"] = outside if math.isfinite(outside) else None
    return out


def write_summary(folder, obj):
    p = Path(folder) / "summary.json"
    tmp = p.with_name(p.name + ".partial")
    tmp.write_text(h5io.json_text(obj, indent=1))
    os.replace(tmp, p)
    return p
