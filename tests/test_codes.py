"""Spreading codes against published facts and Gold-code theory."""

import numpy as np
import pytest

from fsrsim import codes
from fsrsim.signals import NH20, SIGNALS, get

# IS-GPS-200 Table 3-Ia, "First 10 Chips Octal" of the C/A code, PRN 1-37
ICD_CA_FIRST10_OCTAL = (
    "1440", "1620", "1710", "1744", "1133", "1455", "1131", "1454", "1626", "1504", "1642",
    "1750", "1764", "1772", "1775", "1776", "1156", "1467", "1633", "1715", "1746", "1763",
    "1063", "1706", "1743", "1761", "1770", "1774", "1127", "1453", "1625", "1712", "1745",
    "1713", "1134", "1456", "1713")


@pytest.mark.parametrize("prn", range(1, 38))
def test_ca_first_ten_chips_match_is_gps_200(prn):
    c = codes.chips("gps-l1ca", prn)
    assert c.dtype == np.int8 and c.shape == (1023,) and set(np.unique(c)) <= {0, 1}
    assert codes.octal_first_chips(c) == ICD_CA_FIRST10_OCTAL[prn - 1]


def _periodic_corr(a, b):
    return np.real(np.fft.ifft(np.fft.fft(a) * np.conj(np.fft.fft(b)))).round().astype(int)


def test_ca_gold_correlation_is_three_valued():
    """Off-peak auto- and all cross-correlations of the C/A Gold family: -65, -1 or 63."""
    cs = [codes.bipolar("gps-l1ca", p).astype(float) for p in range(1, 33)]
    for i, a in enumerate(cs):
        ac = _periodic_corr(a, a)
        assert ac[0] == 1023 and set(ac[1:]) <= {-65, -1, 63}
        for b in cs[i + 1:i + 4]:
            assert set(_periodic_corr(a, b)) <= {-65, -1, 63}


def _full_gold(n, g1_fb, g2_fb, init1, init2, taps=None):
    L = 2**n - 1
    return (codes.lfsr(n, g1_fb, init1, L) ^ codes.lfsr(n, g2_fb, init2, L, taps)) * -2.0 + 1


def test_b1i_polynomials_and_taps_form_a_gold_family():
    """Untruncated (2047 chips), B1I's G1/G2 with each PRN's output taps are members of a Gold
    family of degree 11: periodic correlations take only -65, -1 and 63. This checks the
    polynomials, the initial phase and the tap table (including the three-tap PRNs 38-63)."""
    fam = [_full_gold(11, (1, 7, 8, 9, 10, 11), (1, 2, 3, 4, 5, 8, 9, 11), "01010101010",
                      "01010101010", tuple(t for t in codes.B1I_TAPS[p - 1] if t))
           for p in (1, 2, 17, 37, 38, 45, 54, 63)]
    for i, a in enumerate(fam):
        assert set(_periodic_corr(a, a)[1:]) <= {-65, -1, 63}
        for b in fam[i + 1:]:
            assert set(_periodic_corr(a, b)) <= {-65, -1, 63}
    # and the ranging code is the first 2046 chips of that sequence
    full = (1 - fam[0]) / 2
    np.testing.assert_array_equal(codes.chips("bds-b1i", 1), full[:2046].astype(np.int8))


def test_b3i_polynomials_form_a_gold_family():
    """Without the G1 reset (8191 chips), B3I's G1 and G2 from any initial state give Gold
    sequences of degree 13: correlations -129, -1 or 127."""
    fam = [_full_gold(13, (1, 3, 4, 13), (1, 5, 6, 7, 9, 10, 12, 13), "1" * 13,
                      codes.B3I_G2_INIT[p - 1]) for p in (1, 30, 63)]
    for i, a in enumerate(fam):
        assert set(_periodic_corr(a, a)[1:]) <= {-129, -1, 127}
        for b in fam[i + 1:]:
            assert set(_periodic_corr(a, b)) <= {-129, -1, 127}
    # the ranging code: G1 reset to all ones after 8190 chips
    c = codes.chips("bds-b3i", 30)
    g1 = codes.lfsr(13, (1, 3, 4, 13), "1" * 13, 8191)
    g2 = codes.lfsr(13, (1, 5, 6, 7, 9, 10, 12, 13), codes.B3I_G2_INIT[29], 10230)
    np.testing.assert_array_equal(c[:8190], (g1[:8190] ^ g2[:8190]))
    np.testing.assert_array_equal(c[8190:], (g1[:2040] ^ g2[8190:]))


@pytest.mark.parametrize("signal", ["bds-b1i", "bds-b3i"])
def test_beidou_codes_distinct_and_balanced(signal):
    n = get(signal).code_length
    cs = np.array([codes.chips(signal, p) for p in range(1, 64)])
    assert cs.shape == (63, n)
    assert len({c.tobytes() for c in cs}) == 63
    ones = cs.sum(axis=1)
    assert np.all(np.abs(ones - n / 2) < 0.02 * n)


def test_registry_and_secondary_codes():
    assert get("gps-l1ca").wavelength_m == pytest.approx(0.190294, abs=1e-6)
    assert get("bds-b3i").wavelength_m == pytest.approx(0.236332, abs=1e-6)
    assert get("bds-b3i").code_period_s == pytest.approx(1e-3)
    assert "".join(map(str, NH20)) == "00000100110101001110"  # BDS ICD D1 NH code
    assert SIGNALS["bds-b1i"].secondary_code(6) == NH20
    assert SIGNALS["bds-b1i"].secondary_code(3) == ()  # GEO: D2, no NH code
    assert SIGNALS["gps-l1ca"].secondary_code(1) == ()


@pytest.mark.parametrize("signal, prn", [("gps-l1ca", 0), ("gps-l1ca", 38), ("bds-b3i", 64),
                                         ("gps-l1ca", 1.5), ("galileo-e1", 1)])
def test_bad_signal_or_prn(signal, prn):
    with pytest.raises(ValueError, match="PRN|unknown signal"):
        codes.chips(signal, prn)
