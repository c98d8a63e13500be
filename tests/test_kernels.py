"""Every compiled kernel against its numpy twin."""

import os

import numpy as np
import pytest

from fsrsim import kernels
from fsrsim import montecarlo as mc
from fsrsim.estimators import estimate

from conftest import SCENARIOS


@pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="without numba paper_batch is the twin")
@pytest.mark.parametrize("name, n_par", [("paper_table3", 6), ("paper_3t3r", 6),
                                         ("network_4x4", 6), ("paper_3t2r", 4)])
def test_paper_kernel_matches_numpy_twin(name, n_par):
    """The compiled kernel itself (not `paper_batch`, which recomputes the trials whose
    power iteration did not settle with the twin): every trial settles, and agrees."""
    from pipeline.config import load

    sc = load(SCENARIOS / f"{name}.toml")
    net, tgt, err = sc.network(), sc.target(), sc.error_model()
    tr = mc.truth(net, tgt, sc.duration_s)
    cr = mc.perturbed(net, tr, err, *mc.draws(3, 0, 500, *tr.crossing_time_s.shape))
    n_idx, k_idx = np.nonzero(cr.used)
    t = cr.time_s[:, n_idx, k_idx]
    B = t.shape[0]
    a, ta, ok = np.empty((B, 9)), np.empty(B), np.empty(B, np.bool_)
    kernels._paper_kernel(np.ascontiguousarray(cr.tx_pos_m, float),
                          np.ascontiguousarray(cr.rx_pos_m, float), np.ascontiguousarray(t),
                          n_idx.astype(np.int64), k_idx.astype(np.int64), n_par, a, ta, ok)
    assert ok.all()
    b, tb = kernels.paper_batch_numpy(cr.tx_pos_m, cr.rx_pos_m, t, n_idx, k_idx, n_par)
    np.testing.assert_array_equal(ta, tb)
    scale = np.array([1e3] * 3 + [1e2] * 3 + [1e1] * 3)  # m, m/s, m/s^2
    # to 10 um, 1 um/s and 0.1 um/s^2: the kernel solves the normal equations, the twin QR
    np.testing.assert_allclose(a / scale, b / scale, rtol=0, atol=1e-8)
    # and the twin is the estimator's 'paper' method
    e = estimate(cr, "paper", "ca" if n_par == 6 else "cv")
    np.testing.assert_allclose(e.theta / scale, b / scale, rtol=0, atol=1e-9)


@pytest.mark.skipif(bool(os.environ.get("FSRSIM_NO_NUMBA")), reason="numpy twin requested")
def test_kernel_is_compiled():
    assert kernels.HAVE_NUMBA, "numba is a dependency; the compiled path must be tested"
