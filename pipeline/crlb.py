"""`fsr crlb`: the detector against the crossing-time Cramer-Rao bound, by Monte Carlo over
C/N0, for one pair of a scenario (DESIGN.md section 3, PHYSICS.md section 2.2).

The pair's noiseless prompt signal is the scenario's (correlator fidelity: the 3-D scene,
the planform, sinc and sampled-code factors); each trial adds a new noise and data-bit
realisation at the point's C/N0 and runs ``fsrsim.detection.detect``. The bound is
``fsrsim.detection.crossing_time_crlb`` of the same signal shifted in time, over the
detector's fit window t0 +- W with W = min(2 s, 0.45 / (dt mu)) (mu the true chirp rate)
cut to the record, with the direct path's degree-2 polynomial as nuisance, as the fit has,
and the along-track acceleration too unless ``constant_speed`` (the default detector fits
it; with it unknown the bound is about 1.5 times the constant-speed one, docs/detection.md).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from fsrsim import detection, montecarlo as mc, scene as scenemod, signals
from fsrsim import simulate as simmod

from . import h5io
from .executor import progress_bar


def pair_index(sc, spec_pair, crossings):
    """The pair named (or the first crossed one), which must be crossed."""
    from .config import ConfigError, parse_pair

    tc = crossings.crossing_time_s
    if spec_pair is None:
        ok = np.argwhere(np.isfinite(tc))
        if ok.size == 0:
            raise ConfigError(f"{sc.source}: the target crosses no baseline within the "
                              "scenario's duration")
        return tuple(int(x) for x in ok[0])
    n, k = parse_pair(spec_pair, sc.tx_id, sc.rx_id)
    if not np.isfinite(tc[n, k]):
        raise ConfigError(f"--pair {spec_pair}: the target does not cross this baseline "
                          "within the scenario's duration")
    return n, k


def run(sc, cn0_list, trials, seed, pair=None, p_fa=1e-3, amplitude_only=False,
        progress=True, constant_speed=False, max_accel_mps2=None, min_speed_mps=None):
    """The detector (with the stated prior of ``detect.prior_kw``, if any) on `trials`
    correlator-level realisations of one pair per C/N0, against the crossing-time bound
    and the detection probability predicted from the noiseless signal; trials 0: the bound
    and the prediction alone."""
    from .detect import prior_kw

    prior = prior_kw(max_accel_mps2, min_speed_mps)
    spec = sc.sim_spec("correlator")
    scene = sc.scene()
    cr = scenemod.crossings(scene, 0.0, sc.duration_s)
    n, k = pair_index(sc, pair, cr)
    t = simmod.interval_centres(spec)
    t0 = float(cr.crossing_time_s[n, k])
    mu = float(cr.chirp_rate_hzps[n, k])
    win = simmod.bound_window(t, t0, mu)
    Sm = simmod.pair_signal(scene, spec, n, k, t)[0][None, None]  # this pair only

    sg = signals.get(spec.signal)
    ratio = sg.code_carrier_ratio
    per = detection.samples_per_bit(sg.bit_period_s(spec.prn[n]), spec.t_int_s)
    rows = []
    errs = np.full((len(cn0_list), trials), np.nan)
    sig = np.full((len(cn0_list), trials), np.nan)
    bar = progress_bar(len(cn0_list) * trials, "crlb", "trial", progress)
    for i, cn0 in enumerate(cn0_list):
        s_i = dataclasses.replace(spec, cn0_dbhz=tuple(float(cn0) for _ in spec.prn))
        # the bound from the exact signal (shifted by re-evaluating the scene, not by
        # interpolating), the along-track acceleration a nuisance as the default detector
        # fits it (`fsrsim.simulate.pair_time_crlb`)
        bound = simmod.pair_time_crlb(scene, spec, n, k, t0, mu, cn0, t_s=t,
                                      constant_speed=constant_speed,
                                      amplitude_only=amplitude_only)[0]
        # the noise of a point is keyed by its C/N0 (milli-dB-Hz), not by its place in the
        # --cn0 list: 45 dB-Hz draws the same trials in "--cn0 45" and "--cn0 40,45"
        key = int(round(1000 * float(cn0)))
        # (spawn keys are non-negative: a C/N0 below 0 dB-Hz keys its own branch, 0xC71C)
        branch = (0xC71B, key) if key >= 0 else (0xC71C, -key)
        for j in range(trials):
            ts = int(np.random.SeedSequence(seed, spawn_key=branch + (j,)).generate_state(1)[0])
            prompt, _ = simmod.correlator_realisation(Sm, s_i, (sc.tx_id[n],), (sc.rx_id[k],),
                                                      seed=ts)
            y = np.abs(prompt[0, 0]) if amplitude_only else prompt[0, 0]
            d = detection.detect(t, y, scene.wavelength_m, spec.t_int_s, p_fa=p_fa,
                                 amplitude_only=amplitude_only,
                                 bit_period=None if amplitude_only else per,
                                 chirp_slope=not constant_speed,
                                 code_chip_ratio=ratio, **prior)
            if d.detected and math.isfinite(d.time_s):
                errs[i, j] = d.time_s - t0
                sig[i, j] = d.sigma_s
            bar.update()
        if trials:
            st = mc.detection_stats(errs[i], sig[i])
        else:  # (the bound and the predicted pd alone: no Monte Carlo)
            st = dict(rmse_s=math.nan, bias_s=math.nan, pd=None, mean_sigma_s=math.nan,
                      n_detected=0, sigma_missing=0)
        # the test's probability from the noiseless signal, where the trials have their
        # crossing (`fsrsim.detection.detection_probability`)
        pd_pred = simmod.pair_detection_probability(scene, spec, n, k, float(cn0), p_fa,
                                                    amplitude_only, t_s=t)
        rows.append(dict(cn0_dbhz=float(cn0), crlb_s=float(bound),
                         rmse_s=h5io.json_float(st["rmse_s"]),
                         bias_s=h5io.json_float(st["bias_s"]),
                         pd=None if st["pd"] is None else float(st["pd"]),
                         pd_predicted=float(pd_pred),
                         mean_sigma_s=h5io.json_float(st["mean_sigma_s"]),
                         detected=int(st["n_detected"]),
                         sigma_missing=int(st["sigma_missing"])))
    bar.close()
    return dict(points=rows, pair=dict(tx=sc.tx_id[n], rx=sc.rx_id[k]), trials=trials,
                bound_nuisance=[] if constant_speed else ["along-track acceleration"],
                seed=seed, p_fa=p_fa, amplitude_only=bool(amplitude_only),
                max_accel_mps2=max_accel_mps2, min_speed_mps=min_speed_mps,
                window_s=[float(win[0]), float(win[1])], true_time_s=t0, chirp_rate_hzps=mu,
                fresnel_distance_m=float(cr.fresnel_distance_m[n, k]),
                miss_distance_m=float(cr.miss_distance_m[n, k]), signal=spec.signal,
                errors_s=errs, sigmas_s=sig)


def write(path, sc, out, overwrite=False):

    from .detect import prior_attrs

    with h5io.atomic_h5(path, overwrite) as f:
        h5io.write_header(f, "fsrsim/crlb", "crlb", "simulation", sc, out["seed"],
                          extra=dict(p_fa=out["p_fa"], pair=f"{out['pair']['tx']}-"
                                     f"{out['pair']['rx']}", window_s=out["window_s"],
                                     amplitude_only=out["amplitude_only"],
                                     **prior_attrs(out.get("max_accel_mps2"),
                                                   out.get("min_speed_mps"),
                                                   out.get("bound_nuisance") == [])))
        g = f.create_group("crlb")
        pts = out["points"]

        def col(k):
            return np.array([np.nan if p[k] is None else p[k] for p in pts], float)

        h5io.put(g, "cn0_dbhz", col("cn0_dbhz"), "dB-Hz", "C/N0 of each point", ["point"])
        h5io.put(g, "crlb_s", col("crlb_s"), "s", "Cramer-Rao bound of the crossing time over "
                 "the fit window (attribute window_s of /provenance)", ["point"])
        h5io.put(g, "rmse_s", col("rmse_s"), "s", "RMS error of the detected trials",
                 ["point"])
        h5io.put(g, "bias_s", col("bias_s"), "s", "mean error of the detected trials",
                 ["point"])
        h5io.put(g, "pd", col("pd"), "1", "detection probability (the trials' detected "
                 "fraction)", ["point"])
        h5io.put(g, "pd_predicted", col("pd_predicted"), "1", "the detector's test's "
                 "probability of detection, from the noiseless signal "
                 "(fsrsim.detection.detection_probability)", ["point"])
        h5io.put(g, "mean_sigma_s", col("mean_sigma_s"), "s", "mean reported 1-sigma over "
                 "the detected trials that have one", ["point"])
        h5io.put(g, "sigma_missing", col("sigma_missing").astype(np.int64), "1",
                 "detected trials without a reported 1-sigma (a failed fit)", ["point"])
        h5io.put(g, "error_s", out["errors_s"], "s", "detected - true of every trial (NaN: "
                 "not detected)", ["point", "trial"])
        h5io.put(g, "sigma_s", out["sigmas_s"], "s", "the detector's 1-sigma of every trial",
                 ["point", "trial"])
        summ = {k: v for k, v in out.items() if k not in ("errors_s", "sigmas_s")}
        h5io.put(f, "summary_json", h5io.json_text(summ), "1", "the JSON summary")


def figure(out, path, title=""):
    from .plots import _plt

    plt = _plt()
    pts = out["points"]
    x = [p["cn0_dbhz"] for p in pts]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    ax[0].semilogy(x, [p["crlb_s"] * 1e3 for p in pts], "k-", label="CRLB")
    ax[0].semilogy(x, [1.5 * p["crlb_s"] * 1e3 for p in pts], "k:", lw=0.8, label="1.5 CRLB")
    if out["trials"]:  # (--trials 0: the bound alone)
        ax[0].semilogy(x, [np.nan if p["rmse_s"] is None else p["rmse_s"] * 1e3
                           for p in pts], "C0o-", label="detector RMSE")
        ax[0].semilogy(x, [np.nan if p["bias_s"] is None else abs(p["bias_s"]) * 1e3
                           for p in pts], "C1s--", ms=4, label="|bias|")
    ax[0].set_xlabel("C/N0 (dB-Hz)")
    ax[0].set_ylabel("crossing time (ms)")
    ax[0].grid(alpha=0.3, which="both")
    ax[0].legend(fontsize=8)
    if out["trials"]:
        ax[1].plot(x, [p["pd"] for p in pts], "C2o", label="measured")
    ax[1].plot(x, [p["pd_predicted"] for p in pts], "k-", lw=0.8,
               label="predicted from the noiseless signal")
    ax[1].legend(fontsize=8)
    ax[1].set_xlabel("C/N0 (dB-Hz)")
    ax[1].set_ylabel("detection probability")
    ax[1].set_ylim(-0.02, 1.02)
    ax[1].grid(alpha=0.3)
    fig.suptitle(title or f"{out['pair']['tx']}-{out['pair']['rx']} ({out['signal']}), "
                 f"{out['trials']} trials a point, window {out['window_s'][0]:.2f}-"
                 f"{out['window_s'][1]:.2f} s", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)  # the format from the suffix
    plt.close(fig)
