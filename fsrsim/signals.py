"""Registry of the GNSS signals fsrsim knows: carrier, chip rate, code length, data rate,
secondary code. Used everywhere instead of literals.

References: IS-GPS-200 (GPS L1 C/A); BDS-SIS-ICD-B1I-3.0 and BDS-SIS-ICD-B3I-1.0 (BeiDou).
"""

from __future__ import annotations

from dataclasses import dataclass

C_MPS = 299_792_458.0  # speed of light (m/s), exact by definition

# BeiDou D1 Neumann-Hoffman code (20 bits, one per 1 ms code period, on MEO/IGSO D1 data):
# 0 0 0 0 0 1 0 0 1 1 0 1 0 1 0 0 1 1 1 0 (BDS-SIS-ICD-B1I-3.0 section 5.1.3.1)
NH20 = (0, 0, 0, 0, 0, 1, 0, 0, 1, 1, 0, 1, 0, 1, 0, 0, 1, 1, 1, 0)
BDS_GEO_PRNS = frozenset({1, 2, 3, 4, 5, 59, 60, 61, 62, 63})  # D2 message, no NH code


@dataclass(frozen=True)
class Signal:
    """One GNSS signal. Units in the names; SI."""

    name: str
    carrier_hz: float
    chip_rate_hz: float
    code_length: int
    prns: tuple  # valid PRNs
    data_rate_bps: float
    description: str

    @property
    def wavelength_m(self) -> float:
        return C_MPS / self.carrier_hz

    @property
    def code_period_s(self) -> float:
        return self.code_length / self.chip_rate_hz

    @property
    def code_carrier_ratio(self) -> float:
        """Chip rate over carrier frequency (code delay in chips per carrier cycle)."""
        return self.chip_rate_hz / self.carrier_hz

    def bit_period_s(self, prn: int) -> float:
        """Data-bit period: 20 ms (GPS LNAV, BeiDou D1), 2 ms (BeiDou D2 on GEO PRNs)."""
        return 2e-3 if self.name.startswith("bds-") and prn in BDS_GEO_PRNS else 20e-3

    @property
    def has_secondary_code(self) -> bool:
        """Whether any of its PRNs carries a secondary code (BeiDou's NH20 on MEO/IGSO)."""
        return any(self.secondary_code(p) for p in self.prns)

    def secondary_code(self, prn: int) -> tuple:
        """Secondary code chips (0/1, one per code period); () when there is none."""
        if self.name.startswith("bds-") and prn not in BDS_GEO_PRNS:
            return NH20
        return ()


SIGNALS = {
    "gps-l1ca": Signal("gps-l1ca", 1575.42e6, 1.023e6, 1023, tuple(range(1, 38)), 50.0,
                       "GPS L1 C/A, BPSK(1), 1 ms Gold code"),
    "bds-b1i": Signal("bds-b1i", 1561.098e6, 2.046e6, 2046, tuple(range(1, 64)), 50.0,
                      "BeiDou B1I, BPSK(2), 1 ms truncated Gold code; D1 50 bit/s with NH20 "
                      "on MEO/IGSO, D2 500 bit/s on GEO"),
    "bds-b3i": Signal("bds-b3i", 1268.52e6, 10.23e6, 10230, tuple(range(1, 64)), 50.0,
                      "BeiDou B3I, BPSK(10), 1 ms truncated Gold code; D1 with NH20 on "
                      "MEO/IGSO, D2 on GEO"),
}


def get(name: str) -> Signal:
    """The signal of that name, or a ValueError that lists the known ones."""
    try:
        return SIGNALS[name]
    except KeyError:
        raise ValueError(f"unknown signal {name!r}; known: {', '.join(SIGNALS)}") from None
