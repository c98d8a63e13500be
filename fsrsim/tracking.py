"""Tracking: a carrier loop (FLL pull-in, then a second-order PLL) and a carrier-aided code
loop (DLL) closed one code period at a time, bit synchronisation, data wipe-off (bits from
the prompt after bit sync) and C/N0 estimation.

The loop calls ``correlate(m, replica)`` for block m with the replica's block parameters
(code phase at the block start in chips, chip rate, carrier phase in cycles, carrier
frequency) and receives early, prompt and late; the synthetic closed loop feeds it from
``fsrsim.synth.correlate``.

Discriminators: Costas atan(Q/I) for the phase (insensitive to data bits), the
cross-product/dot frequency discriminator over consecutive prompts (FLL, during pull-in),
normalised early-minus-late envelope for the code. Loop filters: first-order FLL,
second-order PLL, first-order carrier-aided DLL. A second-order PLL keeps a static phase
error of (Doppler rate) / w0^2 (0.025 cycle for 20 Hz/s at 15 Hz). Measured in
tests/test_tracking.py: locked and every bit right from 35 to 50 dB-Hz; at 30 dB-Hz the
1 ms FLL pull-in from a 150 Hz error fails (longer coherent pull-in is the next step).
C/N0: the narrowband-wideband power ratio over 20 ms windows.

References: E. D. Kaplan, C. J. Hegarty, Understanding GPS/GNSS, 3rd ed., chapter 8.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LoopConfig:
    pll_bw_hz: float = 15.0
    fll_bw_hz: float = 10.0
    dll_bw_hz: float = 2.0
    pull_in_ms: int = 200  # FLL only, then PLL
    spacing_chips: float = 0.5


@dataclass
class TrackResult:
    prompt: np.ndarray  # (n_ms,) complex, secondary code wiped off when one was given
    early: np.ndarray
    late: np.ndarray
    doppler_hz: np.ndarray  # (n_ms,) carrier frequency of the replica
    code_phase_chips: np.ndarray  # (n_ms,) replica code phase at each block start
    carrier_phase_cycles: np.ndarray
    bit_start_ms: int  # offset of the data-bit edges in blocks (0 .. bit period - 1)
    bits: np.ndarray  # (n_bits,) +-1 from the prompt, after bit sync
    cn0_dbhz: np.ndarray  # (n_windows,) NWPR estimates over 20 ms


def cn0_nwpr(prompt, T_s, M=20):
    """C/N0 (dB-Hz) by the narrowband-wideband power ratio over windows of M blocks aligned
    with the data bits (each window one bit)."""
    n = prompt.size // M
    x = prompt[: n * M].reshape(n, M)
    wbp = np.sum(np.abs(x) ** 2, axis=1)
    nbp = np.abs(np.sum(x, axis=1)) ** 2
    np_ = np.mean(nbp / wbp)
    ratio = (np_ - 1.0) / (M - np_) / T_s
    return 10 * np.log10(ratio) if ratio > 0 else -np.inf


def nh_sync(prompt, nh):
    """Offset o of a secondary code (0/1 chips, one per block): the block m carries chip
    nh[(m - o) % len(nh)]. Chosen where the wiped prompt is most constant over each
    code-length window (the data bit is constant within one secondary-code period)."""
    L = len(nh)
    c = 1.0 - 2.0 * np.asarray(nh, float)
    n = prompt.size // L * L
    best, o_best = -1.0, 0
    for o in range(L):
        w = prompt[:n] * np.roll(np.tile(c, n // L), o)
        score = np.sum(np.abs(w.reshape(-1, L).sum(axis=1)))
        if score > best:
            best, o_best = score, o
    return o_best


def bit_sync(prompt, period=20):
    """Offset of the bit edges: the phase (mod period) with the most sign changes of I."""
    s = np.sign(prompt.real)
    change = np.nonzero(s[1:] != s[:-1])[0] + 1
    hist = np.bincount(change % period, minlength=period)
    return int(np.argmax(hist))


def track(correlate, n_ms, code_period_s, code_length, chip_rate_hz, carrier_hz,
          doppler0_hz, code0_chips, cfg: LoopConfig = LoopConfig(), bit_period=20,
          block_s=None, secondary=()):
    """Close the loops for n_ms blocks from an acquisition (Doppler, code phase in chips).

    block_s: the duration of one block (default one code period); a recording cut into
    blocks of a whole number of samples has blocks slightly off the code period. Bits and
    C/N0 assume one block per code period and GPS-like 20 ms bits without a secondary code
    (BeiDou's NH20 is not wiped off yet)."""
    T = code_period_s if block_s is None else block_s
    f = doppler0_hz  # carrier NCO frequency (Hz)
    phase = 0.0  # carrier phase at the block start (cycles)
    code = code0_chips  # replica code phase at the block start (chips)
    code_rate_aid = chip_rate_hz / carrier_hz
    # loop filter coefficients (Kaplan & Hegarty table 8.23)
    w0p = cfg.pll_bw_hz / 0.53  # second-order PLL
    w0f = cfg.fll_bw_hz / 0.25  # first-order FLL (frequency-error input)
    w0d = cfg.dll_bw_hz * 4.0  # first-order DLL
    acc = f  # PLL integrator (frequency)
    out = {k: np.empty(n_ms, complex) for k in ("E", "P", "L")}
    dopp, codes_, phases = np.empty(n_ms), np.empty(n_ms), np.empty(n_ms)
    prev = None
    for m in range(n_ms):
        rate = chip_rate_hz + code_rate_aid * f
        e, p, l_ = correlate(m, (code, rate, phase, f))
        out["E"][m], out["P"][m], out["L"][m] = e, p, l_
        dopp[m], codes_[m], phases[m] = f, code, phase
        # frequency discriminator (cycles/s) on consecutive prompts, data-sign insensitive
        ferr = 0.0
        if prev is not None:
            cross = prev.real * p.imag - prev.imag * p.real
            dot = prev.real * p.real + prev.imag * p.imag
            ferr = math.atan(cross / dot) / (2 * math.pi * T) if dot != 0 else 0.0
        prev = p
        # phase discriminator (cycles), Costas
        perr = math.atan(p.imag / p.real) / (2 * math.pi) if p.real != 0 else 0.0
        if m < cfg.pull_in_ms:
            acc += w0f * T * ferr
            f = acc
        else:
            acc += w0p**2 * T * perr
            f = acc + 1.414 * w0p * perr
        # code discriminator (chips), normalised early-minus-late envelope
        ea, la = abs(e), abs(l_)
        cerr = (1 - cfg.spacing_chips) * (ea - la) / (ea + la) if ea + la > 0 else 0.0
        # advance to the next block: carrier-aided code NCO, plus the DLL's correction
        phase = (phase + dopp[m] * T) % 1.0
        code = code + rate * T + w0d * T * cerr
        code -= code_length * math.floor(code / code_length)
    P = out["P"]
    nh_offset = None
    if len(secondary):
        Ls = len(secondary)
        nh_offset = nh_sync(P[cfg.pull_in_ms:], secondary)
        m = np.arange(n_ms)
        o = (nh_offset + cfg.pull_in_ms) % Ls  # offset relative to block 0
        P = P * (1.0 - 2.0 * np.asarray(secondary, float))[(m - o) % Ls]
        bit_period = Ls
        start = cfg.pull_in_ms + ((o - cfg.pull_in_ms) % Ls)
    else:
        k0 = bit_sync(P[cfg.pull_in_ms:], bit_period)
        start = cfg.pull_in_ms + k0
    nb = (n_ms - start) // bit_period
    sums = P[start:start + nb * bit_period].reshape(nb, bit_period).sum(axis=1)
    bits = np.sign(sums.real)
    # C/N0 over windows of about 0.5 s of whole bits, once the PLL has settled (about 4 / B_L
    # after the switch from the FLL)
    win = 500 // bit_period * bit_period
    settle = int(math.ceil(4.0 / cfg.pll_bw_hz / T / bit_period)) * bit_period
    first = start + settle
    cn0 = np.array([cn0_nwpr(P[s:s + win], T, M=bit_period) for s in
                    range(first, start + nb * bit_period - win + 1, win)])
    return TrackResult(P, out["E"], out["L"], dopp, codes_, phases, start % bit_period,
                       bits, cn0)
