"""The fused synthesis + correlation kernel: its numpy twin, and closed forms."""

import numpy as np
import pytest

from fsrsim import codes, synth

FS = 4.092e6
N = 4092


def _blocks(n=6, **kw):
    return synth.static_blocks(n, 1023, 1.023e6, FS, **kw)


@pytest.mark.parametrize("cn0", [None, 40.0])
def test_kernel_matches_numpy_twin(cn0):
    code = codes.bipolar("gps-l1ca", 3).astype(float)
    b = _blocks(5, code0_chips=100.3, doppler_hz=1234.5, phase0_cycles=0.2,
                bits=[1, -1, 1, 1, -1], scatter_amp=0.3 - 0.1j, scatter_delay_chips=0.15,
                scatter_doppler_hz=7.0, replica_code_error_chips=0.1,
                replica_doppler_error_hz=20.0)
    a = synth.correlate(code, FS, N, b, cn0_dbhz=cn0, seed=9, channel=2)
    t = synth.correlate_numpy(code, FS, N, b, cn0_dbhz=cn0, seed=9, channel=2)
    np.testing.assert_allclose(a, t, rtol=0, atol=1e-9)


def test_noiseless_prompt_and_sampled_triangle():
    """Aligned replica: P = bit exactly; E = L = 1 - 2 d p (p transitions per chip) at 4
    samples per chip with d = 0.5 chip = 2 samples (the sampled correlation in closed form;
    sample instants kept off the chip boundaries, where floor() breaks ties either way)."""
    c = codes.bipolar("gps-l1ca", 1).astype(float)
    out = synth.correlate(c, FS, N, _blocks(3, code0_chips=17.1, bits=[1, -1, 1]))
    np.testing.assert_allclose(out[:, 1], [1, -1, 1], atol=1e-12)
    p = np.sum(c != np.roll(c, 1)) / 1023
    np.testing.assert_allclose(out[0, 0].real, 1 - 2 * 0.5 * p, atol=1e-12)
    np.testing.assert_allclose(out[0, 2].real, 1 - 2 * 0.5 * p, atol=1e-12)


def test_prompt_noise_variance_is_one_over_cn0_t():
    """w ~ CN(0, 1 / (C/N0 T)) on the prompt (DESIGN.md section 2): 1500 blocks, 4 sigma."""
    c = codes.bipolar("gps-l1ca", 5).astype(float)
    n = 1500
    b = _blocks(n, scatter_amp=0.0)
    b[:, 5] = 0.0  # signal off: noise alone
    out = synth.correlate(c, FS, N, b, cn0_dbhz=40.0, seed=1)
    var = np.mean(np.abs(out[:, 1]) ** 2)
    want = 1.0 / (10**4 * 1e-3)
    assert abs(var / want - 1) < 4 * np.sqrt(1.0 / n)
    # the noise is keyed by the absolute block index: the same whatever the chunking
    again = synth.correlate(c, FS, N, b[700:720], cn0_dbhz=40.0, seed=1, block0=700)
    np.testing.assert_array_equal(again, out[700:720])
    other = synth.correlate(c, FS, N, b[700:720], cn0_dbhz=40.0, seed=1, channel=1,
                            block0=700)
    assert abs(np.corrcoef(other[:, 1].real, out[700:720, 1].real)[0, 1]) < 0.8
