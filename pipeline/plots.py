"""Figures (PNG). matplotlib is imported lazily, with the Agg backend, only here."""

from __future__ import annotations

import numpy as np

from fsrsim.estimators import DIM

# how each sweep key is shown: (label, scale to the axis unit)
AXES = {
    "errors.crossing_time_s": ("crossing-time error (us)", 1e6),
    "errors.receiver_pos_m": ("receiver position error (m)", 1.0),
    "errors.transmitter_pos_m": ("satellite position error (m)", 1.0),
    "geometry.rx_spacing_m": ("receiver spacing (m)", 1.0),
    "geometry.tx_spacing_m": ("satellite spacing (km)", 1e-3),
    "target.height_m": ("target height (m)", 1.0),
    "target.speed_mps": ("target speed (m/s)", 1.0),
    "target.acceleration_mps2": ("target acceleration (m/s^2)", 1.0),
}


FIGURE_FORMATS = ("png", "pdf", "svg", "jpg", "jpeg", "tif", "tiff", "eps", "ps", "webp")


def check_figure_path(path):
    """Refuse (InputError, exit 2) a figure path whose format matplotlib cannot write or whose
    folder cannot be written, before any work is done."""
    import os
    from pathlib import Path

    from .h5io import InputError

    path = Path(path)
    ext = path.suffix.lower().lstrip(".")
    if ext not in FIGURE_FORMATS:
        raise InputError(f"{path}: a figure needs one of the suffixes "
                         f"{', '.join('.' + e for e in FIGURE_FORMATS)}")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, not a figure file")
    folder = path.resolve().parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise InputError(f"{path}: cannot write in {folder}")
    return path


def _draw(fn, out, path, title):
    """Draw with fn into NAME.partial.EXT beside path (its folder made); returns that."""
    from pathlib import Path

    from .h5io import InputError

    path = Path(path)
    tmp = path.with_name(path.stem + ".partial" + (path.suffix or ".png"))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fn(out, tmp, title)
    except BaseException as exc:
        if tmp.exists():
            tmp.unlink()
        if isinstance(exc, OSError):
            raise InputError(f"{path}: the figure could not be written ({exc})") from None
        raise
    return tmp


def save_atomic(fn, out, path, title):
    """Draw with fn into NAME.partial.EXT and rename it to path when complete."""
    with staged_figure(fn, out, path, title):
        pass
    return path


class staged_figure:
    """Draw the figure now (into NAME.partial.EXT) and give it its name only when the
    with-block (the stage's HDF5 output) completes: a failure of either leaves neither.

        with plots.staged_figure(fn, out, fig, title):
            write_the_hdf5()
    """

    def __init__(self, fn, out, path, title):
        self.path = path
        self.tmp = _draw(fn, out, path, title)

    def __enter__(self):
        return self.path

    def __exit__(self, exc_type, exc, tb):
        import os

        try:
            if exc_type is None:
                os.replace(self.tmp, self.path)
        finally:
            if self.tmp.exists():
                self.tmp.unlink()
        return False


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def sweep_figure(out, path, title=""):
    """The paper's layout: (a) RMSE of x0, y0, z0; (b) of velocity and acceleration; plus
    (c) every estimator's position RMSE against the Cramer-Rao bound."""
    plt = _plt()
    s = out["summary"]
    key = s["sweep"]
    label, scale = AXES.get(key, (key or "", 1.0))
    x = out["values"] * scale
    prim = s["primary_method"]
    r = out["methods"][prim]["rmse"]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.3))
    mk = dict(marker="o", ms=3)
    for j, c in enumerate("xyz"):
        ax[0].plot(x, r[:, j], label=f"RMSE {c}0", **mk)
    bound = out["crlb"]["plane" if DIM[prim] == 2 else "3d"]
    if np.all(np.isfinite(bound[:, 2])):
        ax[0].plot(x, bound[:, 2], "k--", lw=1, label="CRLB z0")
    ax[0].set_ylabel("position RMSE (m)")
    ax[0].set_title(f"(a) initial position, method '{prim}'")
    for j, c in enumerate("xyz"):
        ax[1].plot(x, r[:, 3 + j], label=f"v{c} (m/s)", **mk)
    for j, c in enumerate("xyz"):
        ax[1].plot(x, r[:, 6 + j], ls=":", label=f"a{c} (m/s^2)", **mk)
    ax[1].set_ylabel("RMSE")
    ax[1].set_title("(b) velocity and acceleration")
    for m, rr in out["methods"].items():
        if np.all(np.isnan(rr["rmse"][:, 0])):
            continue
        ax[2].plot(x, np.sqrt(np.sum(rr["rmse"][:, 0:3] ** 2, axis=1)), label=m, **mk)
    for c, ls in (("plane", "k--"), ("3d", "k:")):
        b = out["crlb"][c]
        if np.all(np.isfinite(b[:, 0])):
            ax[2].plot(x, np.sqrt(np.sum(b[:, 0:3] ** 2, axis=1)), ls, lw=1,
                       label=f"CRLB ({c})")
    ax[2].set_ylabel("3-D position RMSE (m)")
    ax[2].set_title("(c) estimators against the bound")
    for a in ax:
        a.set_xlabel(label)
        a.grid(alpha=0.3)
        _legend(a, fontsize=7)
    fig.suptitle(f"{title}  ({s['trials']} trials, seed {s['seed']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _legend(a, **kw):
    """A legend where something is drawn; else a word that nothing is (no solved trial, no
    bound: matplotlib warns on an empty legend, which failed the command under -W error)."""
    if a.get_legend_handles_labels()[0]:
        a.legend(**kw)
    else:
        a.text(0.5, 0.5, "no solved trial", ha="center", va="center", transform=a.transAxes)


def point_figure(out, path, title=""):
    """One scenario, no sweep: the distribution of each estimator's position error."""
    plt = _plt()
    s = out["summary"]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.3))
    for m, rr in out["methods"].items():
        err = rr["theta"][0, :, 0:3] - out["truth_theta"][0, None, 0:3]
        if np.all(np.isnan(err)):
            continue
        for j, c in enumerate("xyz"):
            lim = np.nanpercentile(np.abs(err[:, j]), 99.5)
            ax[j].hist(err[:, j], bins=60, range=(-lim, lim), histtype="step",
                       label=f"{m} (RMSE {rr['rmse'][0, j]:.3g} m)")
    for j, c in enumerate("xyz"):
        for kind in ("plane", "3d"):  # (no plane bound for a truth off the plane)
            b = out["crlb"][kind][0, j]
            if np.isfinite(b):
                ax[j].axvline(b, color="k", ls="--", lw=1, label=f"+-CRLB {kind} {b:.3g} m")
                ax[j].axvline(-b, color="k", ls="--", lw=1)
                break
        ax[j].set_xlabel(f"error of {c}0 at the first crossing (m)")
        ax[j].set_ylabel("trials")
        _legend(ax[j], fontsize=7)
        ax[j].grid(alpha=0.3)
    fig.suptitle(f"{title}  ({s['trials']} trials, seed {s['seed']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ correlations files


def _pair_label(c, n, k):
    return f"{c['tx_id'][n]}-{c['rx_id'][k]}"


def signature_figure(arg, path, title=""):
    """The signature of one pair: |C| and the phase of C (data bits wiped with the truth's
    bits when the file has them, else by the sign of the real part per bit) against time,
    with the true crossing (and a detected one when given). arg: (correlations dict, n, k,
    detected time or None)."""
    c, n, k, t_det, window_s = arg
    plt = _plt()
    t = c["t_s"]
    y = np.asarray(c["prompt"][n, k], complex)
    y = y * _bit_signs(c, n, y)
    truth = c.get("truth") or {}
    tc = truth.get("crossing_time_s")
    fig, ax = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    ax[0].plot(t, np.abs(y), lw=0.4, color="0.6", label="|C|")
    ax[1].plot(t, np.degrees(np.angle(y)), lw=0.4, color="0.6", label="arg C")
    m = max(1, int(round(0.02 / max(float(t[1] - t[0]) if t.size > 1 else 1e-3, 1e-9))))
    if t.size > 2 * m:  # 20 ms moving mean of the bit-wiped prompt
        ys = _moving_mean(y, m)
        ax[0].plot(t, np.abs(ys), lw=0.8, color="k", label="|C|, 20 ms mean")
        ax[1].plot(t, np.degrees(np.angle(ys)), lw=0.8, color="k", label="20 ms mean")
    if "field" in truth:
        u = 1.0 + truth["field"][n, k]
        ax[0].plot(t, np.abs(u), lw=1.0, color="C1", label="|1 + S| (truth, noiseless)")
        ax[1].plot(t, np.degrees(np.angle(u)), lw=1.0, color="C1", label="arg (1 + S)")
    if window_s and tc is not None and np.isfinite(tc[n, k]):
        ax[1].set_xlim(tc[n, k] - window_s, tc[n, k] + window_s)
    for a in ax:
        if tc is not None and np.isfinite(tc[n, k]):
            a.axvline(tc[n, k], color="C3", ls="--", lw=1, label="true crossing")
        if t_det is not None and np.isfinite(t_det):
            a.axvline(t_det, color="C0", ls=":", lw=1.2, label="detected crossing")
        a.grid(alpha=0.3)
    ax[0].set_ylabel("|C| (direct = 1)")
    ax[1].set_ylabel("phase (deg)")
    ax[1].set_xlabel("time (s)")
    ax[0].legend(loc="upper right", fontsize=7)
    sub = f"{c['attrs'].get('signal', '')}, {c['attrs'].get('fidelity', '')}"
    ax[0].set_title(title or f"{_pair_label(c, n, k)} ({sub})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)  # the format from the suffix
    plt.close(fig)


def _moving_mean(y, m):
    """Mean over m samples centred on each one (fewer at the ends, no zero padding)."""
    k = np.ones(m)
    return np.convolve(y, k, mode="same") / np.convolve(np.ones(y.size), k, mode="same")


def _bit_signs(c, n, y):
    """+-1 per sample: the truth's data bits when present, else sign(Re) per bit period."""
    from .h5io import bit_period_s, spacing_s

    # the period as the detector reads it (NaN: 20 ms; it had been exit 1), in samples of
    # the spacing, one bit when it is longer than the record (a period of 1e6 s had asked
    # for 745 GiB)
    per = int(min(max(1, round(bit_period_s(c, n) / spacing_s(c["t_s"]))), max(y.size, 1)))
    truth = c.get("truth") or {}
    if "data_bits" in truth:  # ((n_tx, any) numbers: `h5io.read_correlations` checks it)
        b = np.repeat(np.asarray(truth["data_bits"][n], float), per)[: y.size]
        if b.size == y.size:
            return b
    m = np.arange(y.size) // per
    s = np.sign(np.bincount(m, weights=y.real))
    s[s == 0] = 1
    return s[m]


def geometry_figure(c, path, title=""):
    """The scene seen from above (East, North) and from the side (East, Up): receivers,
    the baselines towards the satellites drawn to the target's height, the true trajectory
    with the crossing points."""
    plt = _plt()
    rx = np.asarray(c["rx_pos_m"], float)
    tx = np.asarray(c["tx_pos_m"], float)
    truth = c.get("truth") or {}
    traj = truth.get("trajectory_pos_m")
    h = float(np.max(traj[:, 2])) * 1.2 if traj is not None else 10e3
    fig, ax = plt.subplots(1, 2, figsize=(13, 5.5))
    for (i, j), a, lab in (((0, 1), ax[0], ("East (km)", "North (km)")),
                           ((0, 2), ax[1], ("East (km)", "Up (km)"))):
        a.plot(rx[:, i] / 1e3, rx[:, j] / 1e3, "k^", label="receivers")
        for k in range(rx.shape[0]):
            a.annotate(c["rx_id"][k], (rx[k, i] / 1e3, rx[k, j] / 1e3), fontsize=7)
            for n in range(tx.shape[0]):
                if not np.all(np.isfinite(tx[n])):
                    continue
                u = tx[n] - rx[k]
                s = h / u[2] if u[2] > 0 else 0.0
                e = rx[k] + s * u
                a.plot([rx[k, i] / 1e3, e[i] / 1e3], [rx[k, j] / 1e3, e[j] / 1e3],
                       color=f"C{n % 10}", lw=0.8, alpha=0.7,
                       label=c["tx_id"][n] if k == 0 else None)
        if traj is not None:
            a.plot(traj[:, i] / 1e3, traj[:, j] / 1e3, color="k", lw=1.5, label="trajectory")
            tc = truth.get("crossing_time_s")
            if tc is not None:
                t = c["t_s"]
                for tcv in tc[np.isfinite(tc)]:
                    m = int(np.clip(np.searchsorted(t, tcv), 0, t.size - 1))
                    a.plot(traj[m, i] / 1e3, traj[m, j] / 1e3, "r.", ms=6)
        a.set_xlabel(lab[0])
        a.set_ylabel(lab[1])
        a.grid(alpha=0.3)
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[0].legend(fontsize=7, loc="best")
    ax[0].set_title(title or "scene (baselines drawn up to the target's height; red: "
                    "crossings)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)  # the format from the suffix
    plt.close(fig)


def report_figure(arg, path, title=""):
    """One page: the scene from above with the true and estimated track and the position's
    1-sigma ellipse; up to four signatures; the crossing-time errors with their 1-sigma;
    the estimate against the truth. arg: (correlations dict, detections dict, run summary)."""
    c, d, s = arg
    plt = _plt()
    fig = plt.figure(figsize=(14, 9.5))
    gs = fig.add_gridspec(3, 4, hspace=0.45, wspace=0.35)
    truth = c.get("truth") or {}
    est = s.get("estimate")
    # (a) geometry, East-Up and East-North
    ax = fig.add_subplot(gs[0:2, 0:2])
    rx = np.asarray(c["rx_pos_m"], float)
    ax.plot(rx[:, 0] / 1e3, rx[:, 1] / 1e3, "k^", label="receivers")
    traj = truth.get("trajectory_pos_m")
    if traj is not None:
        ax.plot(traj[:, 0] / 1e3, traj[:, 1] / 1e3, "k-", lw=1, label="true track")
    if est is not None:
        from fsrsim.geometry import target_state

        t = np.asarray(c["t_s"], float)
        tau = t - est["t_ref_s"]
        P, _ = target_state(np.array(est["pos_m"]), np.array(est["vel_mps"]),
                            np.array(est["acc_mps2"]), tau)
        ax.plot(P[:, 0] / 1e3, P[:, 1] / 1e3, "C0--", lw=1.2, label=f"estimate ({est['method']})")
        cov = np.array(est["cov"])[:2, :2]
        w, V = np.linalg.eigh(cov)
        w = np.maximum(w, 0.0)  # a rank-1 E/N covariance (a vertical plane): a segment
        if np.all(np.isfinite(w)) and np.any(w > 0):
            a = np.linspace(0, 2 * np.pi, 100)
            e = (V @ (np.sqrt(w)[:, None] * np.stack([np.cos(a), np.sin(a)])))
            p0 = np.array(est["pos_m"])
            ax.plot((p0[0] + e[0]) / 1e3, (p0[1] + e[1]) / 1e3, "C0", lw=1,
                    label="1-sigma (E, N)")
            ax.plot(p0[0] / 1e3, p0[1] / 1e3, "C0o", ms=4)
        if s.get("truth"):
            pt = np.array(s["truth"]["pos_m"])
            ax.plot(pt[0] / 1e3, pt[1] / 1e3, "kx", ms=8, label="true position at t_ref")
    ax.set_xlabel("East (km)")
    ax.set_ylabel("North (km)")
    span = np.concatenate([rx[:, :2], np.array([est["pos_m"][:2]])]) if est else rx[:, :2]
    lo, hi = span.min(axis=0) / 1e3 - 1.0, span.max(axis=0) / 1e3 + 1.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or "scene, track and estimate", fontsize=10)
    # (b) signatures
    tc = truth.get("crossing_time_s")
    pairs = [tuple(x) for x in np.argwhere(d["detected"])][:4] or [(0, 0)]
    for i, (n, k) in enumerate(pairs):
        a2 = fig.add_subplot(gs[i // 2, 2 + i % 2])
        y = np.asarray(c["prompt"][n, k])
        if np.iscomplexobj(y):
            y = y * _bit_signs(c, n, y)
        t = c["t_s"]
        m = max(1, int(round(0.02 / (t[1] - t[0])))) if t.size > 1 else 1
        ys = _moving_mean(np.abs(y), m)
        a2.plot(t, ys, lw=0.6, color="k")
        td = d["crossing_time_s"][n, k]
        if np.isfinite(td):
            a2.axvline(td, color="C0", ls=":", label="detected")
            a2.set_xlim(td - 1.5, td + 1.5)
        if tc is not None and np.isfinite(tc[n, k]):
            a2.axvline(tc[n, k], color="C3", ls="--", lw=0.8, label="true")
        a2.set_title(f"{c['tx_id'][n]}-{c['rx_id'][k]}: |C|, 20 ms mean", fontsize=8)
        a2.tick_params(labelsize=7)
        if i == 0 and a2.get_legend_handles_labels()[0]:
            a2.legend(fontsize=6)
    # (c) crossing-time errors
    a3 = fig.add_subplot(gs[2, 0:2])
    lab, err, sig = [], [], []
    for n in range(len(c["tx_id"])):
        for k in range(len(c["rx_id"])):
            if d["detected"][n, k]:
                lab.append(f"{c['tx_id'][n]}-{c['rx_id'][k]}")
                e = (d["crossing_time_s"][n, k] - tc[n, k]) if tc is not None else np.nan
                err.append(e * 1e3)
                sig.append(d["crossing_time_sigma_s"][n, k] * 1e3)
    x = np.arange(len(lab))
    if lab:
        if tc is not None:
            a3.errorbar(x, err, yerr=sig, fmt="o", ms=4, capsize=3)
            a3.axhline(0, color="k", lw=0.6)
            a3.set_ylabel("detected - true (ms), 1-sigma")
        else:
            a3.bar(x, sig)
            a3.set_ylabel("1-sigma (ms)")
        a3.set_xticks(x, lab, rotation=45, fontsize=7)
    a3.set_title("crossing times", fontsize=9)
    a3.grid(alpha=0.3)
    # (d) the estimate in numbers
    a4 = fig.add_subplot(gs[2, 2:4])
    a4.axis("off")
    lines = []
    if est is None:
        lines.append(f"no estimate: {s.get('estimate_refused')}")
    else:
        std = np.sqrt(np.diag(np.array(est["cov"])))
        lines.append(f"method {est['method']}, model {est['model']}, t_ref = "
                     f"{est['t_ref_s']:.4f} s")
        for name, sl, u in (("pos", slice(0, 3), "m"), ("vel", slice(3, 6), "m/s"),
                            ("acc", slice(6, 9), "m/s2")):
            v = np.array(est[{"pos": "pos_m", "vel": "vel_mps", "acc": "acc_mps2"}[name]])
            lines.append(f"{name} " + "  ".join(f"{a:10.2f}+-{b:.2g}" for a, b in
                                                zip(v, std[sl])) + f" {u}")
        if s.get("truth"):
            tr = s["truth"]
            lines.append("truth pos " + "  ".join(f"{a:10.2f}" for a in tr["pos_m"]))
            lines.append("truth vel " + "  ".join(f"{a:10.2f}" for a in tr["vel_mps"]))
            lines.append("error pos " + "  ".join(f"{a:10.2f}" for a in s["error_pos_m"])
                         + (f"   (Mahalanobis {s['error_mahalanobis_pos']:.2f})"
                            if s.get("error_mahalanobis_pos") is not None else ""))
    a4.text(0, 1, "\n".join(lines), va="top", family="monospace", fontsize=8)
    fig.savefig(path, dpi=100)  # the format from the suffix
    plt.close(fig)


def tfmap_figure(arg, path, title=""):
    """A pair's detection map (cell power over the mean cell, dB) with the ridge the detector
    followed (f = -mu (t - t0) through its coarse zero crossing), the detected crossing and
    the true one. arg: (correlations dict, n, k, Detection with its tf_map)."""
    c, n, k, d = arg
    plt = _plt()
    m = d.tf_map
    fig, ax = plt.subplots(figsize=(10, 5))
    # FFT bins from 0 to fs: fold the upper half to negative frequencies
    fs = 1.0 / float(c["t_s"][1] - c["t_s"][0])
    f = np.where(m.f_hz >= fs / 2, m.f_hz - fs, m.f_hz)
    order = np.argsort(f)
    f = f[order]
    p = 10 * np.log10(np.maximum(m.power[:, order].T, 1e-3))
    dt = m.t_s[1] - m.t_s[0] if m.t_s.size > 1 else 1.0
    df = f[1] - f[0] if f.size > 1 else 1.0
    im = ax.imshow(p, origin="lower", aspect="auto", cmap="viridis",
                   extent=[m.t_s[0] - dt / 2, m.t_s[-1] + dt / 2, f[0] - df / 2,
                           f[-1] + df / 2], vmin=0, vmax=max(3.0, float(np.max(p))))
    fig.colorbar(im, ax=ax, label="cell power / mean (dB)")
    t = np.linspace(m.t_s[0], m.t_s[-1], 200)
    if np.isfinite(d.coarse_time_s) and np.isfinite(d.coarse_chirp_rate_hzps):
        fr = -d.coarse_chirp_rate_hzps * (t - d.coarse_time_s)
        ok = (fr >= f[0]) & (fr <= f[-1])
        ax.plot(t[ok], fr[ok], "w--", lw=1, label="ridge (coarse)")
    if np.isfinite(d.time_s):
        ax.axvline(d.time_s, color="C1", lw=1.2, label=f"detected {d.time_s:.4f} s")
    tc = (c.get("truth") or {}).get("crossing_time_s")
    if tc is not None and np.isfinite(tc[n, k]):
        ax.axvline(tc[n, k], color="C3", ls=":", lw=1.2, label=f"true {tc[n, k]:.4f} s")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("frequency (Hz)")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title or f"{c['tx_id'][n]}-{c['rx_id'][k]}: detection map "
                 f"({'detected' if d.detected else 'not detected'}, p = {d.p_value:.2g})",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)  # the format from the suffix
    plt.close(fig)
