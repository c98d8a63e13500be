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


def save_atomic(fn, out, path, title):
    """Draw with fn into NAME.partial.png and rename it to path when complete."""
    import os
    from pathlib import Path

    path = Path(path)
    tmp = path.with_name(path.stem + ".partial" + (path.suffix or ".png"))
    try:
        fn(out, tmp, title)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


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
        a.legend(fontsize=7)
    fig.suptitle(f"{title}  ({s['trials']} trials, seed {s['seed']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
        b = out["crlb"]["plane"][0, j]
        if np.isfinite(b):
            ax[j].axvline(b, color="k", ls="--", lw=1, label=f"+-CRLB plane {b:.3g} m")
            ax[j].axvline(-b, color="k", ls="--", lw=1)
        ax[j].set_xlabel(f"error of {c}0 at the first crossing (m)")
        ax[j].set_ylabel("trials")
        ax[j].legend(fontsize=7)
        ax[j].grid(alpha=0.3)
    fig.suptitle(f"{title}  ({s['trials']} trials, seed {s['seed']})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
