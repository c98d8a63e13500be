"""Spreading codes: GPS L1 C/A (PRN 1-37), BeiDou B1I and B3I (PRN 1-63).

``chips(signal, prn)`` returns the primary code as int8 logic levels 0/1 in the ICD's order
(chip 0 first); logic 0 is modulated as +1 and 1 as -1 (``bipolar``).

Shift registers are written with stages numbered 1..n as in the ICDs: a polynomial term
x^k feeds back stage k, the new value enters stage 1, and the output is stage n.

References
- IS-GPS-200: C/A = G1 xor G2 delayed; G1 = 1 + x^3 + x^10, G2 = 1 + x^2 + x^3 + x^6 + x^8
  + x^9 + x^10, both starting all ones; per-PRN G2 delay (Table 3-Ia).
- BDS-SIS-ICD-B1I-3.0: G1 = 1 + x + x^7 + x^8 + x^9 + x^10 + x^11, G2 = 1 + x + x^2 + x^3 +
  x^4 + x^5 + x^8 + x^9 + x^11, both starting 01010101010 (stage 1 first); G2's output is the
  sum of two stages (PRN 1-37) or three (PRN 38-63); 2047 chips truncated to 2046.
- BDS-SIS-ICD-B3I-1.0: G1 = 1 + x + x^3 + x^4 + x^13 starting all ones and reset after 8190
  chips; G2 = 1 + x + x^5 + x^6 + x^7 + x^9 + x^10 + x^12 + x^13 from a per-PRN initial
  state (Table 4-1, stage 1 first); 10230 chips.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .signals import get

# IS-GPS-200 Table 3-Ia: G2 delay (chips) of PRN 1-37
CA_G2_DELAY = (5, 6, 7, 8, 17, 18, 139, 140, 141, 251, 252, 254, 255, 256, 257, 258, 469, 470,
               471, 472, 473, 474, 509, 512, 513, 514, 515, 516, 859, 860, 861, 862, 863, 950,
               947, 948, 950)

# BDS-SIS-ICD-B1I-3.0 Table 5-2: G2 stages summed for the output of PRN 1-63 (third 0 = none)
B1I_TAPS = tuple(zip(
    (1, 1, 1, 1, 1, 1, 1, 1, 2, 3, 3, 3, 3, 3, 3, 3, 4, 4, 4, 4, 4, 4, 5, 5, 5, 5, 5, 6, 6, 6,
     6, 8, 8, 8, 9, 9, 10, 2, 3, 3, 3, 3, 3, 4, 4, 5, 5, 5, 5, 6, 8, 9, 9, 3, 5, 7, 4, 4, 5, 5,
     5, 5, 6),
    (3, 4, 5, 6, 8, 9, 10, 11, 7, 4, 5, 6, 8, 9, 10, 11, 5, 6, 8, 9, 10, 11, 6, 8, 9, 10, 11, 8,
     9, 10, 11, 9, 10, 11, 10, 11, 11, 7, 4, 6, 8, 10, 11, 5, 9, 6, 8, 10, 11, 9, 9, 10, 11, 7,
     7, 9, 5, 9, 6, 8, 10, 11, 9),
    (0,) * 37 + (1,) * 16 + (2,) * 3 + (3,) * 7))

# BDS-SIS-ICD-B3I-1.0 Table 4-1: G2 initial state of PRN 1-63, stage 1 first
B3I_G2_INIT = (
    "1010111111111", "1111000101011", "1011110001010", "1111111111011", "1100100011111",
    "1001001100100", "1111111010010", "1110111111101", "1010000000010", "0010000011011",
    "1110101110000", "0010110011110", "0110010010101", "0111000100110", "1000110001001",
    "1110001111100", "0010011000101", "0000011101100", "1000101010111", "0001011011110",
    "0010000101101", "0010110001010", "0001011001111", "0011001100010", "0011101001000",
    "0100100101001", "1011011010011", "1010111100010", "0001011110101", "0111111111111",
    "0110110001111", "1010110001001", "1001010101011", "1100110100101", "1101001011101",
    "1111101110100", "0010101100111", "1110100010000", "1101110010000", "1101011001110",
    "1000000110100", "0101111011001", "0110110111100", "1101001110001", "0011100100010",
    "0101011000101", "1001111100110", "1111101001000", "0000101001001", "1000010101100",
    "1111001001100", "0100110001111", "0000000011000", "1000000000100", "0011010100110",
    "1011001000110", "0111001111000", "0010111001010", "1100111110110", "1001001000101",
    "0111000100000", "0011001000010", "0010001001110")


def lfsr(n_stages, feedback, init, length, taps=None):
    """Output of a Fibonacci shift register, stages 1..n (ICD numbering).

    feedback: stages summed into stage 1 at each shift; init: initial bits of stages 1..n;
    taps: stages summed for the output (default: stage n). Returns int8 (length,).
    """
    s = [0] + [int(b) for b in init]  # s[k] is stage k
    taps = taps or (n_stages,)
    out = np.empty(length, np.int8)
    for i in range(length):
        v = 0
        for t in taps:
            v ^= s[t]
        out[i] = v
        f = 0
        for t in feedback:
            f ^= s[t]
        s[2:] = s[1:-1]
        s[1] = f
    return out


def _check(signal, prn):
    sig = get(signal)
    if isinstance(prn, bool) or not isinstance(prn, (int, np.integer)) or prn not in sig.prns:
        raise ValueError(f"{signal}: PRN {prn!r} is not defined (PRNs {sig.prns[0]}-"
                         f"{sig.prns[-1]})")
    return sig


@lru_cache(maxsize=None)
def _chips(signal: str, prn: int) -> bytes:
    if signal == "gps-l1ca":
        g1 = lfsr(10, (3, 10), "1" * 10, 1023)
        g2 = lfsr(10, (2, 3, 6, 8, 9, 10), "1" * 10, 1023)
        code = g1 ^ np.roll(g2, CA_G2_DELAY[prn - 1])
    elif signal == "bds-b1i":
        a, b, c = B1I_TAPS[prn - 1]
        g1 = lfsr(11, (1, 7, 8, 9, 10, 11), "01010101010", 2046)
        g2 = lfsr(11, (1, 2, 3, 4, 5, 8, 9, 11), "01010101010", 2046,
                  taps=(a, b, c) if c else (a, b))
        code = g1 ^ g2
    elif signal == "bds-b3i":
        g1 = lfsr(13, (1, 3, 4, 13), "1" * 13, 8190)
        g1 = np.concatenate([g1, g1[: 10230 - 8190]])  # reset to all ones after 8190 chips
        g2 = lfsr(13, (1, 5, 6, 7, 9, 10, 12, 13), B3I_G2_INIT[prn - 1], 10230)
        code = g1 ^ g2
    else:  # pragma: no cover - _check refuses other names
        raise ValueError(signal)
    return code.astype(np.int8).tobytes()


def chips(signal: str, prn: int) -> np.ndarray:
    """Primary code of ``signal`` for ``prn``: int8 0/1, chip 0 first (ICD order)."""
    _check(signal, prn)
    return np.frombuffer(_chips(signal, int(prn)), np.int8).copy()


def bipolar(signal: str, prn: int) -> np.ndarray:
    """The code as modulated: logic 0 -> +1, logic 1 -> -1 (float32)."""
    return (1.0 - 2.0 * chips(signal, prn)).astype(np.float32)


def octal_first_chips(code, n=10) -> str:
    """The first n chips as an octal string (IS-GPS-200 Table 3-Ia prints 10 as 4 digits)."""
    v = 0
    for b in code[:n]:
        v = (v << 1) | int(b)
    return format(v, "o")
