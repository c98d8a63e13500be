"""`fsr simulate`: a scenario -> a correlations file (DESIGN.md sections 2 and 5).

The computation is ``fsrsim.simulate.simulate`` on the scenario's ``fsrsim.scene.Scene``;
this module builds them, shows progress, and writes the file with its truth and provenance.
"""

from __future__ import annotations

import numpy as np

from fsrsim import montecarlo as mc, signals, simulate as simmod

from . import h5io
from .executor import progress_bar


def stations(sc, exact=False):
    """The scenario's stations as its receivers would know them: (rx_pos_m, tx_pos_m,
    rx_sigma_m (n_rx,), tx_sigma_m (n_tx,)). With [errors] receiver_pos_m or
    transmitter_pos_m above 0, each coordinate is the true one plus that sigma times a
    standard normal (``fsrsim.montecarlo.surveyed_stations``, the scenario's seed, trial 0:
    the signal-level Monte Carlo's first trial draws the same), and the sigmas are stated
    with them. exact: the true positions with zero sigmas (``--exact-stations``)."""
    n_rx, n_tx = len(sc.rx_id), len(sc.tx_id)
    err = sc.error_model()
    if exact:
        return (np.array(sc.rx_pos_m, float), np.array(sc.tx_pos_m, float), np.zeros(n_rx),
                np.zeros(n_tx))
    rs, ts = np.full(n_rx, float(err.receiver_pos_m)), np.full(n_tx, float(err.transmitter_pos_m))
    rx, tx = mc.surveyed_stations(sc.seed, 0, sc.rx_pos_m, sc.tx_pos_m, rs, ts)
    return rx, tx, rs, ts


def run(sc, fidelity=None, truth_field=False, progress=True, exact_stations=False):
    """Simulate a validated Scenario: (correlations dict, truth dict). The signal is that of
    the true stations; the file's /geometry holds them as measured (`stations`), /truth the
    true ones."""
    spec = sc.sim_spec(fidelity, truth_field)
    scene = sc.scene()
    n_pairs = len(sc.tx_id) * len(sc.rx_id)
    with progress_bar(n_pairs, f"simulate ({spec.fidelity})", "pair", progress) as bar:
        r = simmod.simulate(scene, spec, sc.tx_id, sc.rx_id, progress=bar.update)
    sig = signals.get(spec.signal)
    rx_m, tx_m, rx_sig, tx_sig = stations(sc, exact_stations)
    c = dict(tx_id=sc.tx_id, rx_id=sc.rx_id, tx_pos_m=tx_m, tx_vel_mps=sc.tx_vel_mps,
             rx_pos_m=rx_m, rx_pos_sigma_m=rx_sig, tx_pos_sigma_m=tx_sig, t_s=r["t_s"], prompt=r["prompt"], early=r["early"],
             late=r["late"], cn0_dbhz=r["cn0_dbhz"], bit_period_s=r["bit_period_s"],
             t_int_s=spec.t_int_s, wavelength_m=sig.wavelength_m, signal=spec.signal,
             normalization="direct_unit (model)", fidelity=spec.fidelity,
             source=f"simulation:{sc.name}")
    cr = r["crossings"]
    pl = scene.planform
    nb = max(b.size for b in r["bits"])
    bits = np.zeros((len(r["bits"]), nb), np.int8)
    for i, b in enumerate(r["bits"]):
        bits[i, :b.size] = b
    pos, _ = scene.trajectory(r["t_s"])
    truth = dict(crossing_time_s=cr.crossing_time_s, closest_time_s=cr.closest_time_s,
                 miss_distance_m=cr.miss_distance_m, fresnel_distance_m=cr.fresnel_distance_m,
                 chirp_rate_hzps=cr.chirp_rate_hzps,
                 target_pos_m=np.array(sc.target_pos_m, float),
                 target_vel_mps=np.array(sc.target_vel_mps, float),
                 target_acc_mps2=np.array(sc.target_acc_mps2, float),
                 tx_pos_m=np.array(sc.tx_pos_m, float), rx_pos_m=np.array(sc.rx_pos_m, float),
                 trajectory_pos_m=pos, planform_vertices_m=np.concatenate(pl.polygons),
                 planform_starts=np.cumsum([0] + [p.shape[0] for p in pl.polygons]),
                 planform_signs=np.array(pl.signs, np.int8), data_bits=bits,
                 field=r["field"])
    return c, truth


def write(path, sc, c, truth, overwrite=False):
    h5io.write_correlations(path, c, overwrite=overwrite, stage="simulate", scenario=sc,
                            truth=truth)
