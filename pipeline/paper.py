"""`fsr paper-figures`: the eight Monte Carlo sweeps of the paper's section 4 (Figures 3-6).

Error sweeps (Figure 3) vary one error source with the other two set to zero; the
structure and motion sweeps (Figures 4-6) keep Table 3's errors, as the paper says
("the error setting is shown in Table 3"). Each sweep writes ``NAME.h5`` and ``NAME.png``
in the output folder; ``paper_comparison.md`` and ``summary.json`` set our numbers beside
the paper's statements.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import folders, h5io
from . import montecarlo as mcstage
from . import plots
from .config import ConfigError, with_overrides_raw

ZERO = dict(crossing_time_s="errors.crossing_time_s", receiver_pos_m="errors.receiver_pos_m",
            transmitter_pos_m="errors.transmitter_pos_m")

SWEEPS = {
    "fig3_crossing_time": ("errors.crossing_time_s", list(np.round(np.arange(0, 14) * 1e-4, 6)),
                           ("receiver_pos_m", "transmitter_pos_m")),
    "fig3_receiver_error": ("errors.receiver_pos_m", list(np.arange(0, 11) * 0.5),
                            ("crossing_time_s", "transmitter_pos_m")),
    "fig3_satellite_error": ("errors.transmitter_pos_m", list(np.arange(0, 11) * 100.0),
                             ("crossing_time_s", "receiver_pos_m")),
    "fig4_receiver_spacing": ("geometry.rx_spacing_m", list(np.arange(1, 11) * 100.0), ()),
    "fig4_satellite_spacing": ("geometry.tx_spacing_m",
                               [10e3, 30e3, 50e3, 70e3, 100e3, 200e3, 400e3, 600e3, 800e3,
                                1000e3], ()),
    "fig4_height": ("target.height_m", list(np.arange(1, 11) * 1000.0), ()),
    "fig6_speed": ("target.speed_mps", list(np.arange(1, 11) * 100.0), ()),
    "fig6_acceleration": ("target.acceleration_mps2", list(np.arange(1, 11) * 10.0), ()),
}


def reproduce(sc, raw, out_dir, trials, seed, workers=0, overwrite=False, progress=True,
              only=None):
    out_dir = Path(out_dir)
    names = list(SWEEPS) if not only else [s.strip() for s in only.split(",")]
    for n in names:
        if n not in SWEEPS:
            raise ConfigError(f"--only: unknown sweep {n!r}; known: {', '.join(SWEEPS)}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:  # (a name twice had deleted its own outputs in the staged move, exit 0)
        raise ConfigError(f"--only: {', '.join(dup)} named more than once")
    files = [n + ext for n in names for ext in (".h5", ".png")] + [
        "summary.json", "paper_comparison.md"]
    folders.refuse_existing(out_dir, files, overwrite, inputs=[sc.source])
    for f in files:
        if (out_dir / f).is_dir():
            raise h5io.OutputExists(f"{out_dir / f}: exists and is a folder")
    res = dict(trials=trials, seed=seed, scenario=str(sc.source), sweeps={})
    # every sweep into a staging folder, moved in when all are complete (a failure mid-way
    # leaves the folder as it was)
    with folders.staged_folder(out_dir, files, what="the paper's figures") as stage:
        for n in names:
            key, values, zeros = SWEEPS[n]
            ov = list(sc.overrides) + [(ZERO[z], "0.0") for z in zeros]
            base = with_overrides_raw(raw, sc.source, sc.text, ov)
            out = mcstage.run(base, raw, trials, seed, (key, values), "all", "ca", workers,
                              progress)
            mcstage.write(stage / f"{n}.h5", out, base, True, store_trials=False)
            plots.save_atomic(plots.sweep_figure, out, stage / f"{n}.png",
                              f"{sc.name}: {n} ({key})")
            res["sweeps"][n] = out["summary"]
        (stage / "summary.json").write_text(h5io.json_text(res, indent=1))
        (stage / "paper_comparison.md").write_text(markdown_table(res) + "\n"
                                                   + sweep_tables(res))
    return res


def _p(summary, method, value, part="rmse_pos_m"):
    """RMSE vector of `method` at the sweep point nearest `value`."""
    pts = summary["methods"].get(method)
    if not pts:
        return None
    vals = np.array([p["value"] for p in pts])
    i = int(np.argmin(np.abs(vals - value)))
    return pts[i][part]


def _norm(v):
    return None if v is None else float(np.sqrt(np.sum(np.square(v))))


def _f(x, d=0):
    return "-" if x is None else f"{x:.{d}f}"


def markdown_table(res):
    s = res["sweeps"]
    rows = []

    def add(claim, paper, name, value, part="rmse_pos_m", comp=None):
        if name not in s:
            return
        sm = s[name]
        ours = _p(sm, "paper", value, part)
        vals = [ours[comp]] if comp is not None else [_norm(ours)]
        best = None
        for m in sm["methods"]:
            if m == "paper":
                continue
            r = _p(sm, m, value, part)
            x = r[comp] if comp is not None else _norm(r)
            if x is not None and (best is None or x < best[1]):
                best = (m, x)
        crlb = sm["crlb"]["plane"]
        vv = np.array([c["value"] for c in crlb])
        i = int(np.argmin(np.abs(vv - value)))
        cr = crlb[i]["std_pos_m"] if part == "rmse_pos_m" else (
            crlb[i]["std_vel_mps"] if part == "rmse_vel_mps" else crlb[i]["std_acc_mps2"])
        crv = (cr[comp] if comp is not None else _norm(cr)) if cr[0] is not None else None
        rows.append(f"| {claim} | {paper} | {_f(vals[0], 1)} | "
                    + (f"{best[0]} {_f(best[1], 1)}" if best else "-") + f" | {_f(crv, 1)} |")

    add("position, crossing-time error 1.3 ms (3-D RMSE, m)", "< 100", "fig3_crossing_time",
        1.3e-3)
    add("position, receiver error 5 m (3-D RMSE, m)", "< 280", "fig3_receiver_error", 5.0)
    add("position, satellite error 1000 m (3-D RMSE, m)", "< 100", "fig3_satellite_error",
        1000.0)
    add("velocity, crossing-time error 1.3 ms (3-D RMSE, m/s)", "> 200", "fig3_crossing_time",
        1.3e-3, "rmse_vel_mps")
    add("velocity, receiver error 5 m (3-D RMSE, m/s)", "> 200", "fig3_receiver_error", 5.0,
        "rmse_vel_mps")
    add("acceleration, receiver error 5 m (3-D RMSE, m/s^2)", "> 200", "fig3_receiver_error",
        5.0, "rmse_acc_mps2")
    add("z0 at 10 km height (RMSE, m)", "420.5 (4.2 %)", "fig4_height", 10000.0, comp=2)
    add("z0 at 7 km, 350 m/s, Table 3 errors (RMSE, m)", "about 260", "fig4_height", 7000.0,
        comp=2)
    add("z0 at 1000 m/s (RMSE, m)", "about 260", "fig6_speed", 1000.0, comp=2)
    add("position, receiver spacing 500 m (3-D RMSE, m)", "flattens beyond 500 m",
        "fig4_receiver_spacing", 500.0)
    add("position, receiver spacing 1000 m (3-D RMSE, m)", "", "fig4_receiver_spacing", 1000.0)
    add("position, satellite spacing 70 km (3-D RMSE, m)", "flattens beyond 70 km",
        "fig4_satellite_spacing", 70e3)
    add("position, satellite spacing 1000 km (3-D RMSE, m)", "", "fig4_satellite_spacing",
        1000e3)
    add("acceleration, satellite spacing 1000 km (3-D RMSE, m/s^2)", "about 10 per axis",
        "fig4_satellite_spacing", 1000e3, "rmse_acc_mps2")
    add("position, acceleration 10 m/s^2 (3-D RMSE, m)", "little effect", "fig6_acceleration",
        10.0)
    add("position, acceleration 100 m/s^2 (3-D RMSE, m)", "little effect", "fig6_acceleration",
        100.0)
    head = [f"Trials per point: {res['trials']}, seed {res['seed']}, scenario "
            f"{res['scenario']}.", "",
            "| quantity | paper | ours, method `paper` | best other estimator | CRLB (plane) |",
            "|---|---|---|---|---|"]
    return "\n".join(head + rows) + "\n"


def sweep_tables(res):
    """Per-sweep tables: the paper's estimator at every point, beside the plane CRLB."""
    from .plots import AXES

    out = []
    for name, sm in res["sweeps"].items():
        label, scale = AXES.get(sm["sweep"], (sm["sweep"], 1.0))
        out += [f"### {name}: {label}", "",
                "| value | RMSE x0 | y0 | z0 (m) | CRLB z0 (m) | RMSE v, 3-D (m/s) | "
                "RMSE a, 3-D (m/s^2) | efficiency z0 |", "|---|---|---|---|---|---|---|---|"]
        for p, c in zip(sm["methods"]["paper"], sm["crlb"]["plane"]):
            r = p["rmse_pos_m"]
            out.append(f"| {p['value'] * scale:.4g} | {_f(r[0], 2)} | {_f(r[1], 2)} | "
                       f"{_f(r[2], 1)} | {_f(c['std_pos_m'][2], 1)} | "
                       f"{_f(_norm(p['rmse_vel_mps']), 1)} | {_f(_norm(p['rmse_acc_mps2']), 1)}"
                       f" | {_f(p['efficiency'][2], 2)} |")
        out.append("")
    return "\n".join(out)
