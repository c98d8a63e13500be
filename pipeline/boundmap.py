"""`fsr boundmap`: the Cramer-Rao bound of the target's motion over where it passes, for
designing a network (DESIGN.md section 5; PHYSICS.md section 2.2 for the crossing times).

The scenario's trajectory is moved, as a whole, by every offset of a grid across its
track: ``across`` horizontally (to the left of the velocity's horizontal direction, m) and
``up`` (m); its velocity and acceleration kept. (An offset along the track only moves the
crossings in time.) At each offset: the pairs the moved trajectory crosses (the Doppler-zero
instant within the record, the miss within the forward-scatter region:
`fsrsim.scene.crossings`), each crossed pair's crossing-time sigma, and the bound of the
estimators' reported state (`fsrsim.crlb.motion_crlb`: position and velocity at the first
crossing and the acceleration, in the paper's plane and in 3-D, the stations' sigmas as
nuisances).

The crossing-time sigma is either the scenario's ``[errors] crossing_time_s`` (``scenario``:
the paper's model, one sigma for every crossed pair, however far the target passes from
the baseline) or each pair's own signal-level bound (``signal``:
`fsrsim.simulate.pair_time_crlb`, the Fresnel signature of the scenario's planform on that
baseline at its C/N0 and miss distance, over the detector's fit window with the along-track
acceleration a nuisance, as `fsr crlb` states it). The signature weakens quickly as the
target passes beside the baseline rather than through it (at 1 km from the paper's
baselines its bound is 0.9 to 1.6 s against 0.41 ms through them), so the signal map shows
the swath over which a network can time the crossings at all.

A crossed pair counts only if the detector would detect it: its detection probability
(`detection_probabilities`: the detector's max-cell test on the pair's noiseless
correlator-level signal at its C/N0, the crossing's place across a detection window
averaged) at least ``min_pd`` (default 0.9 with the signal's sigma; 0, every crossed pair,
with the scenario's, the paper's model, where the probability is computed only if a
min_pd is given). On the paper's scenario the pairs are detected with pd 1 through the
baselines and 0.09 to 0.10 at 50 m beside them.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fsrsim import scene as scenemod, simulate as simmod
from fsrsim.crlb import motion_crlb
from fsrsim.estimators import GeometryError

from . import h5io
from .config import ConfigError
from .executor import progress_bar
from .montecarlo import UNOBSERVABLE_FACTOR, off_plane, unobservable_3d

TIME_SIGMAS = ("scenario", "signal")
MAX_POINTS = 100_000
MIN_PD = {"scenario": 0.0, "signal": 0.9}  # default --min-pd: the scenario's error model
# counts every crossed pair, as the paper's does; the signal's only those the detector's test
# detects with at least this probability
ALIGNMENTS = 8  # the crossing's places across one detection window that pd is averaged over


def parse_axis(spec: str, name: str) -> np.ndarray:
    """'A:B:N' (N evenly spaced offsets from A to B, metres) or 'V1,V2,...'."""
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            a, b, n_f = float(a), float(b), float(n)
            if not np.isfinite(n_f) or n_f != int(n_f) or n_f < 1:
                raise ValueError
            if n_f > MAX_POINTS:  # (before the array: 1e9 had been killed for memory)
                vals = None
            else:
                vals = np.linspace(a, b, int(n_f))
        else:
            vals = np.array([float(x) for x in spec.split(",") if x.strip()])
    except ValueError:
        raise ConfigError(f"{name}: expected START:STOP:COUNT (COUNT a whole number >= 1) or "
                          f"values separated by commas (metres), found {spec!r}") from None
    if vals is None:
        raise ConfigError(f"{name}: {spec!r} asks for more than {MAX_POINTS} offsets")
    if vals.size == 0 or not np.all(np.isfinite(vals)):
        raise ConfigError(f"{name}: expected finite offsets in metres, found {spec!r}")
    if np.unique(vals).size != vals.size:
        raise ConfigError(f"{name}: an offset is given twice, in {spec!r}")
    return np.sort(vals)


def across_axis(vel_mps):
    """The horizontal unit vector to the left of the velocity's horizontal direction."""
    v = np.asarray(vel_mps, float)
    h = np.hypot(v[0], v[1])
    if not h > 0:
        raise ConfigError("target.vel_mps: a vertical (or zero) velocity has no across-track "
                          "direction")
    return np.array([-v[1] / h, v[0] / h, 0.0])


def run(sc, across_m, up_m, time_sigma="scenario", model="ca", progress=True, min_pd=None,
        p_fa=1e-3):
    """The bound at every offset of the grid (up rows, across columns); see the module
    docstring. Only the crossed pairs whose detection probability (`detection_probabilities`,
    at the detector's p_fa) is at least min_pd count (0: every crossed pair; None: MIN_PD of
    the time sigma). Returns a dict of arrays and the JSON summary."""
    if time_sigma not in TIME_SIGMAS:
        raise ConfigError(f"--time-sigma: expected one of {', '.join(TIME_SIGMAS)}, found "
                          f"{time_sigma!r}")
    min_pd = MIN_PD[time_sigma] if min_pd is None else float(min_pd)
    # (the scenario's sigma counting every crossed pair needs no pd: about 0.35 s a pair)
    with_pd = time_sigma == "signal" or min_pd > 0
    if not (np.isfinite(min_pd) and 0.0 <= min_pd <= 1.0):
        raise ConfigError(f"--min-pd: expected a probability in [0, 1], found {min_pd}")
    if model == "cv" and np.any(np.asarray(sc.target_acc_mps2, float) != 0):
        raise ConfigError("--model cv with an accelerating target (target.acc_mps2 "
                          f"{list(sc.target_acc_mps2)}): the constant-velocity bound would be "
                          "of another trajectory; use --model ca")
    across = np.asarray(across_m, float)
    up = np.asarray(up_m, float)
    if across.size * up.size > MAX_POINTS:
        raise ConfigError(f"--across-m x --up-m: {across.size} x {up.size} offsets, more "
                          f"than {MAX_POINTS}")
    side = across_axis(sc.target_vel_mps)
    # (the correlator-level spec only where a signal is computed: the scenario's sigma
    # with every pair counted takes any scenario fsr montecarlo takes)
    spec = sc.sim_spec("correlator") if with_pd else None
    err = sc.error_model()
    n_tx, n_rx = len(sc.tx_id), len(sc.rx_id)
    shape = (up.size, across.size)
    std = {c: np.full(shape + (9,), np.nan) for c in ("plane", "3d")}
    tcs = np.full(shape + (n_tx, n_rx), np.nan)
    sig = np.full(shape + (n_tx, n_rx), np.nan)
    miss = np.full(shape + (n_tx, n_rx), np.nan)
    pds = np.full(shape + (n_tx, n_rx), np.nan)
    off_m = np.zeros(shape)  # 0 where the plane's model holds (see `montecarlo.off_plane`)
    why = {}
    n_far = 0  # offsets whose 3-D bound is beyond UNOBSERVABLE_FACTOR x the distance
    few = {}  # bound -> (offsets with fewer counted crossings than its unknowns, unknowns)
    p0 = np.asarray(sc.target_pos_m, float)
    crlb_model = "cv" if model == "cv" else "ca"
    bar = progress_bar(across.size * up.size, "boundmap", "offset", progress)
    for i, du in enumerate(up):
        for j, da in enumerate(across):
            moved = dataclasses.replace(sc, target_pos_m=tuple(p0 + da * side + [0, 0, du]))
            scene = moved.scene()
            cr = scenemod.crossings(scene, 0.0, sc.duration_s)
            tc = cr.crossing_time_s  # NaN: not crossed (outside the record or the region)
            tcs[i, j] = tc
            miss[i, j] = np.where(np.isfinite(tc), cr.miss_distance_m, np.nan)
            if time_sigma == "scenario":
                s = np.broadcast_to(err.crossing_time_s, tc.shape).astype(float)
            else:
                s = _signal_sigmas(scene, spec, cr)
            s = np.where(np.isfinite(tc), s, np.nan)
            sig[i, j] = s
            if with_pd:
                pds[i, j] = detection_probabilities(scene, spec, cr, p_fa)
            use = np.where(_counted(s, pds[i, j], min_pd), tc, np.nan)
            if not np.any(np.isfinite(use)):  # nothing crossed here: no bound (NaN)
                bar.update()
                continue
            off = off_plane(moved, use)
            if off is not None:
                off_m[i, j] = off[0]
            for c in std:
                if c == "plane" and off is not None:
                    continue  # (the plane's model does not hold there: no plane bound)
                try:
                    r = motion_crlb(sc.tx_pos_m, sc.tx_vel_mps, sc.rx_pos_m, moved.target_pos_m,
                                    sc.target_vel_mps, sc.target_acc_mps2, 0.0, use,
                                    np.where(np.isfinite(use), s, np.nan),
                                    err.receiver_pos_m, err.transmitter_pos_m,
                                    model=crlb_model, constraint=c)
                    st = np.where(np.isfinite(r["std"]), r["std"], np.inf)
                    if np.sum(np.isfinite(use)) < r["n_par"]:
                        # too few crossings to solve for the motion at all: said so (it
                        # had been reported as a bound beyond 100 x the distance)
                        st[:] = np.inf
                        few[c] = (few.get(c, (0, 0))[0] + 1, int(r["n_par"]))
                    # (the Monte Carlo's rule for the 3-D bound)
                    elif c == "3d" and unobservable_3d(st, sc.rx_pos_m, moved.target_pos_m):
                        st[:] = np.inf
                        n_far += 1
                    std[c][i, j] = st
                except (GeometryError, ValueError) as exc:
                    why.setdefault(c, str(exc))
            bar.update()
    bar.close()
    n_crossed = np.sum(np.isfinite(sig), axis=(-1, -2))
    n_used = np.sum(_counted(sig, pds, min_pd), axis=(-1, -2))
    if not np.any(n_crossed):
        for c in std:
            why.setdefault(c, "the target crosses no baseline at any offset (within the "
                           "record and the forward-scatter region)")
    elif not np.any(n_used):
        for c in std:
            why.setdefault(c, f"no crossed pair is detected with probability >= {min_pd:g} "
                           "at any offset (/boundmap/pd; --min-pd 0 counts every crossed "
                           "pair)")
    for c, (k, n_par) in few.items():
        lo, hi = (int(x) for x in (np.min(n_used[n_used > 0]), np.max(n_used)))
        why.setdefault(c, f"at {k} of {off_m.size} offsets fewer crossings are counted "
                       f"({lo}" + (f" to {hi}" if hi > lo else "") + f" over the grid) than "
                       f"the {'plane' if c == 'plane' else '3-D'} bound's {n_par} unknowns "
                       f"(model {crlb_model}): no bound there (inf)"
                       + ("; --model cv has fewer" if crlb_model == "ca" else ""))
    if n_far:
        why.setdefault("3d", f"at {n_far} of {off_m.size} offsets the 3-D bound of the "
                       f"position is beyond {UNOBSERVABLE_FACTOR:g} x the target's distance "
                       "to the receivers: unobservable in practice (inf)")
    n_off = int(np.sum(off_m > 0))
    if n_off:
        why.setdefault("plane", f"at {n_off} of {off_m.size} offsets the target is off the "
                       "plane of the baselines it crosses (the plane's methods' model does "
                       "not hold: no plane bound there; /boundmap/off_plane_m)")
    summary = dict(time_sigma=time_sigma, model=crlb_model, across_m=across.tolist(),
                   up_m=up.tolist(), across_axis_enu=side.tolist(), n_tx=n_tx, n_rx=n_rx,
                   signal=sc.signal["name"] if time_sigma == "signal" else None,
                   planform=(sc.target_planform if not sc.parts else "parts")
                   if time_sigma == "signal" else None, min_pd=float(min_pd), p_fa=float(p_fa),
                   pd_computed=bool(with_pd),
                   pairs_crossed=int(np.sum(n_crossed)), pairs_used=int(np.sum(n_used)),
                   not_bounded=why)
    for c in std:
        h = np.hypot(std[c][..., 0], std[c][..., 1])
        fin = np.isfinite(h)
        summary[f"{c}_horizontal_pos_std_m"] = dict(
            best=float(np.min(h[fin])) if np.any(fin) else None,
            median=float(np.median(h[fin])) if np.any(fin) else None,
            bounded=int(np.sum(fin)))
        if not np.any(fin) and np.any(np.isinf(h)) and c not in why:
            why[c] = ("unobservable at every offset (3-D: stations in one plane)" if c == "3d"
                      else "unobservable at every offset")
    return dict(across_m=across, up_m=up, std=std, crossing_time_s=tcs, sigma_s=sig,
                miss_m=miss, n_crossed=n_crossed, pd=pds, n_used=n_used, off_plane_m=off_m,
                summary=summary,
                tx_id=list(sc.tx_id), rx_id=list(sc.rx_id))


def _signal_sigmas(scene, spec, cr):
    """Each crossed pair's signal-level crossing-time bound (s; NaN where not crossed, or
    where the fit window holds fewer than 2 intervals: the record's edge)."""
    tc = cr.crossing_time_s
    out = np.full(tc.shape, np.nan)
    for n, k in zip(*np.nonzero(np.isfinite(tc))):
        try:
            out[n, k] = simmod.pair_time_crlb(scene, spec, n, k, float(tc[n, k]),
                                              float(cr.chirp_rate_hzps[n, k]),
                                              float(spec.cn0_dbhz[n]))[0]
        except ValueError:
            pass
    return out


def _counted(sigma_s, pd, min_pd):
    """The pairs the bound counts: crossed with a sigma, and detected with pd >= min_pd
    (every crossed one with min_pd 0, where pd may not have been computed)."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(sigma_s) & ((pd >= min_pd) | (min_pd == 0))


def detection_probabilities(scene, spec, cr, p_fa):
    """Each crossed pair's probability that the detector's test detects it (NaN where not
    crossed): `fsrsim.simulate.pair_detection_probability` at the pair's C/N0, averaged
    over ALIGNMENTS places of the crossing across one detection window."""
    tc = cr.crossing_time_s
    out = np.full(tc.shape, np.nan)
    for n, k in zip(*np.nonzero(np.isfinite(tc))):
        out[n, k] = simmod.pair_detection_probability(scene, spec, n, k, float(spec.cn0_dbhz[n]),
                                                      p_fa, alignments=ALIGNMENTS)
    return out


def write(path, sc, out, overwrite=False):
    with h5io.atomic_h5(path, overwrite) as f:
        h5io.write_header(f, "fsrsim/boundmap", "boundmap", "simulation", sc, None,
                          extra=dict(time_sigma=out["summary"]["time_sigma"],
                                     model=out["summary"]["model"],
                                     min_pd=out["summary"]["min_pd"],
                                     p_fa=out["summary"]["p_fa"]))
        g = f.create_group("boundmap")
        h5io.put(g, "across_m", out["across_m"], "m", "horizontal offset of the trajectory "
                 "to the left of its track (attribute across_axis_enu)", ["across"])
        g["across_m"].attrs["across_axis_enu"] = out["summary"]["across_axis_enu"]
        h5io.put(g, "up_m", out["up_m"], "m", "vertical offset of the trajectory", ["up"])
        for c, what in (("plane", "the paper's plane (paper, wls, gls, mlplane)"),
                        ("3d", "3-D (line3d, ml3d)")):
            h5io.put(g, f"std_{c}", out["std"][c], "m, m/s, m/s^2",
                     f"bound (1 sigma) of position at the first crossing (E, N, U), velocity "
                     f"there, acceleration; {what}; NaN: not enough crossings, inf: "
                     "unobservable", ["up", "across", "state"])
        h5io.put(g, "crossing_time_s", out["crossing_time_s"], "s",
                 "true crossing time of each pair (NaN: not crossed)",
                 ["up", "across", "tx", "rx"])
        h5io.put(g, "sigma_s", out["sigma_s"], "s", "crossing-time sigma of each crossed "
                 "pair (the bound uses those with pd >= min_pd)", ["up", "across", "tx", "rx"])
        h5io.put(g, "pd", out["pd"], "1", "probability that the detector's test detects "
                 "each crossed pair at its C/N0 (at p_fa, the crossing's place across a "
                 "detection window averaged)", ["up", "across", "tx", "rx"])
        h5io.put(g, "miss_m", out["miss_m"], "m", "miss distance of each crossed pair "
                 "(closest approach to the baseline)", ["up", "across", "tx", "rx"])
        h5io.put(g, "n_crossed", out["n_crossed"].astype(np.int64), "1",
                 "pairs crossed", ["up", "across"])
        h5io.put(g, "n_used", out["n_used"].astype(np.int64), "1",
                 "pairs crossed and detected with pd >= min_pd: those the bound uses",
                 ["up", "across"])
        h5io.put(g, "off_plane_m", out["off_plane_m"], "m", "distance of the trajectory from "
                 "the plane of the baselines it crosses where that moves a crossing by more "
                 "than 1 us once projected (no plane bound there), else 0", ["up", "across"])
        h5io.put(f, "summary_json", h5io.json_text(out["summary"]), "1", "the JSON summary")


def _edges(v):
    """Cell edges around sorted centres v (any spacing)."""
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def figure(out, path, title=""):
    from .plots import _plt

    plt = _plt()
    e, n = out["across_m"], out["up_m"]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.2))
    panels = []
    for c, what in (("plane", "the plane's methods"), ("3d", "3-D methods")):
        s = out["std"][c]
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.log10(np.hypot(s[..., 0], s[..., 1]))
        panels.append((np.where(np.isfinite(z), z, np.nan),
                       f"log10 horizontal position sigma (m), {what}"))
    panels.append((out["n_used"].astype(float),
                   f"pairs used (crossed, pd >= {out['summary']['min_pd']:g})"))
    for a, (z, label) in zip(ax, panels):
        a.set_title(label, fontsize=9)
        if e.size > 1 and n.size > 1:
            im = a.pcolormesh(_edges(e), _edges(n), z, cmap="viridis", shading="flat")
            fig.colorbar(im, ax=a)
            a.set_xlabel("across-track offset (m, left of the track)")
            a.set_ylabel("up offset (m)")
        else:
            x = e if e.size > 1 else n
            a.plot(x, z.ravel(), "C0o-")
            a.set_xlim(x[0] - 0.05 * (np.ptp(x) or 1.0), x[-1] + 0.05 * (np.ptp(x) or 1.0))
            a.set_xlabel("across-track offset (m)" if e.size > 1 else "up offset (m)")
        if not np.any(np.isfinite(z)):
            a.text(0.5, 0.5, "not bounded", ha="center", va="center", transform=a.transAxes)
    fig.suptitle(title or f"motion bound over the trajectory's offset (crossing-time sigma: "
                 f"{out['summary']['time_sigma']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
