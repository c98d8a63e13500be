"""Tracking: carrier and code loops closed one code period (block) at a time, bit (or
secondary-code) synchronisation, then coherent integration over whole bits; data bits,
C/N0 and lock indicators.

The loop calls ``correlate(m, replica)`` for block m with the replica's block parameters
(code phase at the block start in chips, chip rate, carrier phase in cycles, carrier
frequency) and receives early, prompt and late; the synthetic closed loop feeds it from
``fsrsim.synth.correlate``. Standard receiver design (E. D. Kaplan, C. J. Hegarty,
Understanding GPS/GNSS, 3rd ed., chapter 8), in three stages, preceded by a stage 0 for
BeiDou (records of at least ``nh_search_ms`` + ``pull_in_ms`` blocks):

0. A secondary code (D1's NH20): over the first ``nh_search_ms`` blocks (200) the carrier NCO
   is held and ``nh_search`` finds the NH phase and the residual frequency jointly from the
   1 ms early, prompt and late (20 NH offsets x a zero-padded DFT of each 20-block window,
   squared and averaged: noncoherent over windows, coherent within one bit); the running
   estimate (every 20 blocks from the third) aids the code NCO and the DLL, on each window's
   NH- and frequency-wiped early and late sums. Then the NCO jumps to the estimate, the NH
   is wiped from every later block, stage 1 is skipped and the loops run as for GPS. Short
   bits (D2, 2 ms, no NH): ``squared_search``, the spectrum of the squared prompts (data
   wiped, a tone at twice the frequency, +-250 Hz), then the bit edges by power
   (``bit_sync_power``), so that stage 2 sums whole bits.
1. FLL pull-in (``pull_in_ms`` blocks, 200): the discriminator is the angle of the summed
   products conj(S_k-1) S_k of consecutive coherent sums of tc blocks (cross and dot summed
   before the arctangent; range +-1/(2 tc T)). tc grows as the error shrinks below each
   step's range: 1 block over the first quarter (one update, +-500 Hz), then 2 (+-250 Hz,
   updates every 20 ms) and 5 (+-100 Hz). A data edge flips at most one product in four;
   with a secondary code (or bits shorter than 4 sums) tc stays 1 and each product is
   folded into the right half-plane (cross sign(dot), |dot|: +-250 Hz). First-order loop
   whose gain is the Kalman gain of a random-walk frequency (prior ``acq_sigma_hz``,
   process noise from ``doppler_rate_hz_s``, each measurement's variance from the scatter
   of its products), i.e. a bandwidth that starts wide and narrows as fast as the
   measured discriminator SNR allows, kept between ``fll_narrow_bw_hz`` and ``fll_bw_hz``.
   Measured at 30 dB-Hz from 150 Hz: 3 Hz RMS (7 Hz worst of 30 seeds) after 200 ms.
2. FLL-assisted PLL on coherent sums of ``pll_coherent_ms`` blocks (5, not bit-aligned: a
   sum across a data edge only loses amplitude; 1 with a secondary code), Costas
   discriminator atan(Q/I), the FLL assist on consecutive sums (folded). Second-order PLL
   (20 Hz, B_L T = 0.1) with a first-order FLL assist (1 Hz) until phase lock, since
   third-order loops pull in poorly; third order (no static error under a Doppler ramp)
   from phase lock, whose detector is Van Dierendonck's: low-passed |I| above
   ``lock_ratio`` times low-passed |Q| (100 ms). From phase lock the PLL bandwidth narrows
   exponentially (``pll_narrow_s``) to ``pll_narrow_bw_hz`` and the FLL assist to
   ``fll_narrow_assist_bw_hz``. After ``bit_sync_ms`` of uninterrupted lock: bit
   synchronisation (the edge offset maximising the sum of |sum of I| over bit windows) or
   NH synchronisation (the offset making the wiped prompt constant over each code period).
3. From the next bit edge: coherent integration over ``coherent_ms`` blocks aligned with the
   bits (20 for GPS and BeiDou D1 after the NH20 wipe-off, 2 for D2), the PLL bandwidth at
   most ``max_bt`` / T_int (10 Hz at 20 ms, narrowing to 5 Hz: B_L T 0.2 to 0.1), the FLL
   assist (while nonzero) on the two halves of each interval (the same bit: atan2, range
   +-1/T_int), the DLL on the coherent early and late sums at ``dll_narrow_bw_hz``. A lock
   lost for ``lock_loss_ms`` returns to stage 2.

Third-order filter coefficients: see _A3 below (not the table's 1.1/2.4). The DLL is first
order and carrier aided throughout (the code NCO advances at the chip rate plus the carrier
NCO's Doppler times chip rate / carrier), normalised early-minus-late envelope
discriminator, ``dll_bw_hz`` on 1 ms (stage 1) or stage-2 sums, ``dll_narrow_bw_hz`` in
stage 3. Phase-lock indicator ``pli``: low-passed (I^2 - Q^2) / (I^2 + Q^2) of the coherent
sums, an estimate of cos(2 phase error). C/N0 (``cn0_quadrature``): signal power from the
bit sums, noise power from the prompts' quadrature part after each bit's phase is removed,
in windows of ``cn0_window_ms`` from the start of stage 3; ``cn0_nwpr``, the
narrowband-wideband power ratio, is kept.

Measured in tests/test_tracking.py (synthetic GPS L1 C/A, started 150 Hz and 0.2 chip off,
20 Hz/s; BeiDou B3I and B1I MEO with NH20, started up to 250 Hz and 0.3 chip off): every
bit right, final Doppler within 1 Hz, code RMS below 0.05 chip and C/N0 within 1 dB from 30
to 50 dB-Hz for every noise seed tried; D2 from 35 dB-Hz; see docs/signals.md.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

# loop-filter coefficients. First order: B_L = w0 / 4. Second order: Kaplan & Hegarty table
# 8.23 (a2 = 1.414, zeta = 0.707, B_L = 0.53 w0). Third order: s^3 + b3 w0 s^2 + a3 w0^2 s +
# w0^3 with a3 = b3 = 2, i.e. poles (s + w0)(s^2 + w0 s + w0^2), zeta = 0.5, and B_L = w0
# (a3 b3^2 + a3^2 - b3) / (4 (a3 b3 - 1)) = 0.833 w0. The table's a3 = 1.1, b3 = 2.4 (B_L =
# 0.7845 w0) leave a complex pole pair at zeta = 0.22, which rings for seconds in a 5 Hz
# loop: measured here, +-0.1 cycle of phase error after the switch to 20 ms integration,
# noiseless. Checked on the discrete loop (phase averaged over the interval, NCO held for
# it): poles inside the unit circle, zeta >= 0.5 up to B_L T = 0.2, where the noise
# bandwidth grows to 1.7 B_L (1.25 B_L at B_L T = 0.1).
_A2, _K2 = 1.414, 0.53
_A3, _B3, _K3 = 2.0, 2.0, 10.0 / 12.0


@dataclass(frozen=True)
class LoopConfig:
    pll_bw_hz: float = 20.0  # stage 2 PLL bandwidth until phase lock
    fll_bw_hz: float = 10.0  # stage 1 FLL: largest bandwidth (caps the Kalman gain)
    dll_bw_hz: float = 2.0  # DLL in stages 1 and 2
    pull_in_ms: int = 200  # stage 1: FLL only, then the FLL-assisted PLL
    spacing_chips: float = 0.5
    fll_narrow_bw_hz: float = 1.0  # stage 1 FLL: smallest bandwidth
    acq_sigma_hz: float = 150.0  # stage 1: prior standard deviation of the Doppler error
    doppler_rate_hz_s: float = 20.0  # stage 1: design Doppler rate (process noise)
    fll_update_ms: int = 20  # stage 1: blocks per FLL update (after the first quarter)
    fll_coherent_ms: int = 2  # stage 1, second step: blocks per coherent sum
    pll_coherent_ms: int = 5  # stage 2 (and stage 1's last step): blocks per coherent sum
    fll_assist_bw_hz: float = 1.0  # stage 2 FLL assist until phase lock
    pull_in_order: int = 2  # stage 2 PLL order until phase lock (then 3)
    lock_ratio: float = 1.5  # phase lock: low-passed |I| > lock_ratio low-passed |Q|
    bit_sync_ms: int = 300  # uninterrupted phase lock (blocks) used for bit / NH sync
    coherent_ms: int = 20  # stage 3 coherent integration (the largest divisor of the bit)
    pll_narrow_bw_hz: float = 5.0  # from phase lock the PLL narrows to this ...
    pll_narrow_s: float = 0.5  # ... exponentially, with this time constant
    fll_narrow_assist_bw_hz: float = 0.0  # ... and the FLL assist to this
    max_bt: float = 0.2  # stage 3: PLL bandwidth at most max_bt / integration time
    dll_narrow_bw_hz: float = 0.5  # stage 3 DLL
    lock_loss_ms: int = 200  # stage 3: unlocked this long, back to stage 2
    cn0_window_ms: int = 1000
    nh_search_ms: int = 200  # stage 0 (secondary code): blocks of the joint NH-phase and
    # frequency search (0: none, the NH found once phase locked on 1 ms sums)


@dataclass
class TrackResult:
    prompt: np.ndarray  # (n_ms,) complex, secondary code wiped off when one was given
    early: np.ndarray  # (n_ms,) the same, early and late
    late: np.ndarray
    doppler_hz: np.ndarray  # (n_ms,) carrier frequency of the replica
    code_phase_chips: np.ndarray  # (n_ms,) replica code phase at each block start
    carrier_phase_cycles: np.ndarray
    bit_start_ms: int  # offset of the data-bit edges in blocks (0 .. bit period - 1)
    bits: np.ndarray  # (n_bits,) +-1 from the prompt, after bit sync
    cn0_dbhz: np.ndarray  # (n_windows,) estimates over cn0_window_ms (cn0_quadrature)
    bits_first_ms: int = 0  # block index of the first block of bits[0] (bits start at the
    # phase-locked bit-sync segment; without sync in the loop, after the pull-in)
    pli: np.ndarray = field(default_factory=lambda: np.empty(0))  # (n_ms,) phase-lock
    # indicator, cos(2 phase error) low-passed (NaN during the FLL pull-in)
    locked: np.ndarray = field(default_factory=lambda: np.empty(0, bool))  # (n_ms,) the
    # phase-lock detector's decision
    coherent_start_ms: int = -1  # block where whole-bit integration (last) began, -1: never
    coherent_ms: int = 1  # blocks per coherent sum in the last stage reached


def _check_cn0_args(name, prompt, T_s, M):
    """The prompt as a 1-D array; ValueError naming a NaN sample, a T_s that is not
    a positive time or an M that is not a whole number >= 2 (-inf dB-Hz, "no signal", or a
    ZeroDivisionError, had come back instead)."""
    x = np.asarray(prompt)
    if x.ndim != 1:
        raise ValueError(f"{name}: prompt must be 1-D, found shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: prompt holds NaN or infinite samples")
    if not (isinstance(T_s, numbers.Real) and math.isfinite(T_s) and T_s > 0):
        raise ValueError(f"{name}: T_s must be a positive time (s), found {T_s!r}")
    if not (isinstance(M, numbers.Integral) and M >= 2):
        raise ValueError(f"{name}: M must be a whole number of blocks >= 2, found {M!r}")
    return x


def cn0_nwpr(prompt, T_s, M=20):
    """C/N0 (dB-Hz) by the narrowband-wideband power ratio over windows of M blocks aligned
    with the data bits (each window one bit)."""
    prompt = _check_cn0_args("cn0_nwpr", prompt, T_s, M)
    n = prompt.size // M
    if n == 0:
        return -np.inf
    x = prompt[: n * M].reshape(n, M)
    wbp = np.sum(np.abs(x) ** 2, axis=1)
    nbp = np.abs(np.sum(x, axis=1)) ** 2
    np_ = np.mean(nbp / wbp)
    ratio = (np_ - 1.0) / (M - np_) / T_s
    return 10 * np.log10(ratio) if ratio > 0 else -np.inf


def cn0_quadrature(prompt, T_s, M=20):
    """C/N0 (dB-Hz) from windows of M blocks aligned with the data bits: the noise power from
    the quadrature part of the prompts once each bit's phase (that of its sum) is removed,
    2 sum Q^2 / (n (M - 1)) (one degree of freedom per bit goes to the phase), the signal
    power from the bit sums, (mean |sum|^2 - M noise) / M^2. Unlike the narrowband-wideband
    ratio, the noise estimate ignores amplitude changes within a bit (on the I axis): a
    sampled code's correlation steps by a sample's share whenever the replica's and the
    signal's code phases straddle a sample instant, which biases the NWPR low by 0.2-0.5 dB
    from 45 dB-Hz up (measured here, 2 and 4 samples per chip)."""
    prompt = _check_cn0_args("cn0_quadrature", prompt, T_s, M)
    n = prompt.size // M
    if n == 0:
        return -np.inf
    x = prompt[: n * M].reshape(n, M)
    S = x.sum(axis=1)
    q = (x * np.exp(-1j * np.angle(S))[:, None]).imag
    noise = 2.0 * np.sum(q**2) / (n * (M - 1))
    sig = (np.mean(np.abs(S) ** 2) - M * noise) / M**2
    return 10 * np.log10(sig / (noise * T_s)) if sig > 0 and noise > 0 else -np.inf


def nh_search(prompt, nh, T_s, n_fft=None):
    """Joint secondary-code phase and frequency search on prompts that are not yet phase
    (or frequency) locked: offset o (block m carries chip nh[(m - o) % L]) and the residual
    frequency (Hz, signal minus replica, within +-1/(2 T_s)).

    For each of the L offsets the prompt is cut into windows of L blocks starting at the
    code's first chip (for BeiDou D1 these are also the data bits, so within a window the
    only sign changes are the secondary code's), the code is wiped off, and each window's
    zero-padded DFT (n_fft points, default 10 L: 5 Hz for NH20 at 1 ms) is squared and
    averaged over the windows (noncoherent). The largest cell gives o and the frequency,
    refined by a parabola through the log powers of its neighbours. Noise-free, a wrong
    offset of NH20 reaches at most 0.32 of the right one's power (at +-500 Hz; 0.2 within
    +-150 Hz), averaged over random bits. prompt: (n,), or (k, n) for k correlators (early,
    prompt, late: their grids summed, which keeps the search robust to a code error of a
    quarter chip and more). Returns (o, frequency_hz, peak / mean power)."""
    L = len(nh)
    c = 1.0 - 2.0 * np.asarray(nh, float)
    n_fft = n_fft or 10 * L
    x = np.atleast_2d(np.asarray(prompt, complex))
    grid = np.zeros((L, n_fft))
    for o in range(L):
        n = (x.shape[1] - o) // L
        if n < 1:
            continue
        w = x[:, o:o + n * L].reshape(x.shape[0], n, L) * c
        grid[o] = np.mean(np.abs(np.fft.fft(w, n_fft, axis=2)) ** 2, axis=(0, 1))
    o, k = np.unravel_index(np.argmax(grid), grid.shape)
    freq = _peak_cycles(grid[o], k) / T_s
    mean = np.mean(grid)
    return int(o), float(freq), float(grid[o, k] / mean) if mean > 0 else 0.0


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


def squared_search(prompt, T_s, n_fft=None):
    """Residual frequency (Hz, within +-1/(4 T_s)) of a BPSK prompt with unknown, short
    bits: squaring wipes the data, leaving a tone at twice the frequency, found as the peak
    of the zero-padded spectrum (n_fft, default 10 times the length rounded up to a power of
    two) of the squared prompts, refined by a parabola through the log powers. prompt: (n,)
    or (k, n), the k correlators' spectra summed. At 30 dB-Hz (0 dB per 1 ms) the square's
    SNR is -7.8 dB per block, 15 dB over 200 blocks."""
    x = np.atleast_2d(np.asarray(prompt, complex)) ** 2
    n_fft = n_fft or 1 << int(math.ceil(math.log2(10 * x.shape[1])))
    spec = np.sum(np.abs(np.fft.fft(x, n_fft, axis=1)) ** 2, axis=0)
    return float(_peak_cycles(spec, int(np.argmax(spec))) / (2 * T_s))


def _peak_cycles(spec, k):
    """The frequency (cycles a sample) of the peak at bin k of a power spectrum (n,),
    refined by a parabola through the log powers of bins k - 1, k, k + 1 (cyclic)."""
    n = spec.size
    a, b, c = np.log(np.maximum(spec[[(k - 1) % n, k, (k + 1) % n]], 1e-300))
    den = a - 2 * b + c
    delta = 0.5 * (a - c) / den if den < 0 else 0.0
    return np.fft.fftfreq(n)[k] + delta / n


def bit_sync_power(prompt, period):
    """Offset of the bit edges (relative to prompt[0]) without phase lock: the one
    maximising the mean power of the bit-window sums (a window across an edge loses its
    power half the time). Frequency errors well below 1 / (period T) only scale all."""
    x = np.asarray(prompt, complex)
    best, o_best = -1.0, 0
    for o in range(period):
        n = (x.size - o) // period
        if n < 1:
            continue
        score = np.mean(np.abs(x[o:o + n * period].reshape(n, period).sum(axis=1)) ** 2)
        if score > best:
            best, o_best = score, o
    return o_best


def bit_sync(prompt, period=20):
    """Offset of the bit edges (0 .. period - 1, relative to prompt[0]): the one maximising
    the sum over bit windows of |sum of I| (a phase-locked prompt's log-likelihood with
    unknown equiprobable bits, sum of log cosh, in its high bit-SNR form)."""
    x = np.asarray(prompt).real
    best, o_best = -1.0, 0
    for o in range(period):
        n = (x.size - o) // period
        if n < 1:
            continue
        score = np.sum(np.abs(x[o:o + n * period].reshape(n, period).sum(axis=1))) / n
        if score > best:
            best, o_best = score, o
    return o_best


class _CarrierFilter:
    """FLL-assisted PLL filter (structure of Kaplan & Hegarty fig. 8.23), bilinear
    integrators for the rate w (Hz/s) and the frequency x (Hz); phase error in cycles,
    frequency error in Hz. Third order: a third-order PLL with a second-order FLL assist;
    second order: a second-order PLL with a first-order FLL assist (the rate w held). With
    the PLL bandwidth zero, an FLL of that order."""

    def __init__(self, f0):
        self.w = 0.0
        self.x = f0

    def update(self, T, perr, ferr, pll_bw, fll_bw, order=3):
        if order == 3:
            w0p, w0f = pll_bw / _K3, fll_bw / _K2
            w = self.w + T * (w0p**3 * perr + w0f**2 * ferr)
            x = self.x + T * (0.5 * (self.w + w) + _A3 * w0p**2 * perr + _A2 * w0f * ferr)
            f = 0.5 * (self.x + x) + _B3 * w0p * perr
            self.w = w
        else:
            w0p, w0f = pll_bw / _K2, fll_bw / 0.25
            x = self.x + T * (self.w + w0p**2 * perr + w0f * ferr)
            f = 0.5 * (self.x + x) + _A2 * w0p * perr
        self.x = x
        return f


def _costas(p):
    """Phase error (cycles), insensitive to the data sign: atan(Q / I) / 2 pi."""
    return math.atan(p.imag / p.real) / (2 * math.pi) if p.real != 0 else 0.0


def _largest_divisor(n, cap):
    return max(d for d in range(1, max(1, min(n, cap)) + 1) if n % d == 0)


def _envelope_dll(e, l_, d):
    """Normalised early-minus-late envelope (chips; unit slope for |error| < d)."""
    ea, la = abs(e), abs(l_)
    return (1 - d) * (ea - la) / (ea + la) if ea + la > 0 else 0.0


def track(correlate, n_ms, code_period_s, code_length, chip_rate_hz, carrier_hz,
          doppler0_hz, code0_chips, cfg: LoopConfig = LoopConfig(), bit_period=20,
          block_s=None, secondary=()):
    """Close the loops for n_ms blocks from an acquisition (Doppler, code phase in chips).

    block_s: the duration of one block (default one code period); a recording cut into
    blocks of a whole number of samples has blocks slightly off the code period. Bits and
    C/N0 assume one block per code period. ``correlate(m, (code, rate, phase, f))`` returns
    E, P, L of block m, the replica's code phase (chips), code rate, carrier phase (cycles)
    and frequency (Hz) at its start, or E, P, L and the block's own duration (s), which
    then advances the replica to the next block (blocks cut at the code epochs, of a
    sample more or less: `fsr ingest`). secondary: the secondary code (0/1, one chip per
    block, e.g. BeiDou's NH20), found once phase locked and wiped off; its period is then
    the bit period."""
    T = code_period_s if block_s is None else block_s
    if len(secondary):
        bit_period = len(secondary)
    nh_c = 1.0 - 2.0 * np.asarray(secondary, float) if len(secondary) else None
    # short bits (D2, 2 ms, no secondary code): 1 ms sums leave the lock detector below its
    # threshold at 30 dB-Hz (E|I| / E|Q| = 1.46 at 0 dB), so stage 0 finds the frequency
    # and the bit edges first and stage 2 sums whole bits
    short = nh_c is None and 1 < bit_period < 4 * cfg.pll_coherent_ms
    # stage 0 (a secondary code or short bits, and a record long enough): the joint
    # NH/frequency search, or the squared prompt's spectrum and the bit edges by power
    n0 = cfg.nh_search_ms // bit_period * bit_period if nh_c is not None or short else 0
    if n0 < max(3 * bit_period, 60) or n_ms < n0 + cfg.pull_in_ms:
        n0 = 0
    nh_off = None  # the secondary code's offset, once known: wiped from then on
    # sign flips every block until the secondary code is known (without stage 0)
    flips = nh_c is not None and n0 == 0
    # stage 2 sums: not aligned with the bits, so at most a quarter of a bit
    n2 = 1 if flips or bit_period < 4 * cfg.pll_coherent_ms else max(1, cfg.pll_coherent_ms)
    if short and n0:
        n2 = bit_period
    edge = None  # bit edges found by power (short bits)
    n3 = _largest_divisor(bit_period, cfg.coherent_ms)  # stage 3 sums, aligned
    code_rate_aid = chip_rate_hz / carrier_hz
    d = cfg.spacing_chips
    q = 0 if n0 else cfg.pull_in_ms  # stage 1 (none after stage 0: its estimate is finer)
    # stage 1 steps: first block, (tc, blocks per update, fold)
    step_at = {}
    for m0, tc_, upd_ in ((0, 1, q // 4), (q // 4, cfg.fll_coherent_ms, cfg.fll_update_ms),
                          (q // 4 + 3 * q // 8, cfg.pll_coherent_ms, cfg.fll_update_ms)):
        fold_ = flips or bit_period < 4 * max(1, tc_)
        tc_ = 1 if fold_ else max(1, tc_)
        if m0 < q:
            step_at[m0] = (tc_, max(tc_, upd_ // tc_ * tc_), fold_)

    filt = _CarrierFilter(doppler0_hz)
    f = doppler0_hz  # carrier NCO frequency (Hz)
    phase = 0.0  # carrier phase at the block start (cycles)
    code = code0_chips  # replica code phase at the block start (chips)
    out = {k: np.empty(n_ms, complex) for k in ("E", "P", "L")}
    dopp, codes_, phases = np.empty(n_ms), np.empty(n_ms), np.empty(n_ms)
    pli = np.full(n_ms, np.nan)
    locked = np.zeros(n_ms, bool)
    # stage 1 state
    tc, upd, fold = 1, 1, True
    var_f = cfg.acq_sigma_hz**2  # variance of the NCO frequency's error (Hz^2)
    s1, n1, n_blk, n_pairs = 0j, 0, 0, 0
    zr = zi = zz = 0.0  # summed products and their |.|^2
    prev = None  # previous coherent sum (stages 1 and 2)
    # stages 2 and 3
    sE = sP = sL = sH = 0j  # coherent sums (sH: the prompt's first half in stage 3)
    k2 = 0  # blocks in the current stage-2 sum
    lp_d = lp_p = lp_i = lp_q = 0.0  # low-passed I^2 - Q^2, I^2 + Q^2, |I|, |Q|
    lock_ms = 0  # consecutive phase-locked blocks (stage 2)
    unlock_ms = 0  # consecutive unlocked blocks (stage 3)
    lock0 = 0  # first block of the current lock
    offset = None  # bit edges: block m starts a bit when (m - offset) % bit_period == 0
    sync0 = None  # first block of the first bit-sync segment
    coh0 = -1  # first block of stage 3 (-1: not in stage 3)

    def narrowing(m):  # 1 until phase lock, then decaying exponentially to 0
        if coh0 < 0 and lock_ms == 0:
            return 1.0
        return math.exp(-(m - lock0) * T / cfg.pll_narrow_s)

    def lock_update(s, Tc):  # the low-passed lock statistics (100 ms) of a coherent sum
        nonlocal lp_d, lp_p, lp_i, lp_q
        k_lp = min(1.0, Tc / 0.1)
        lp_d += k_lp * (s.real**2 - s.imag**2 - lp_d)
        lp_p += k_lp * (abs(s) ** 2 - lp_p)
        lp_i += k_lp * (abs(s.real) - lp_i)
        lp_q += k_lp * (abs(s.imag) - lp_q)

    o_, df_code = None, 0.0  # stage 0: the running NH offset and frequency estimates
    for m in range(n_ms):
        rate = chip_rate_hz + code_rate_aid * (f + df_code)
        res = correlate(m, (code, rate, phase, f))
        e, p, l_ = res[:3]
        T_m = res[3] if len(res) > 3 else T  # (this block's duration)
        out["E"][m], out["P"][m], out["L"][m] = e, p, l_
        dopp[m], codes_[m], phases[m] = f, code, phase
        if nh_off is not None:  # the known secondary code wiped off
            s = nh_c[(m - nh_off) % bit_period]
            e, p, l_ = s * e, s * p, s * l_
        dll_step = 0.0
        if m < n0:
            # stage 0: the carrier NCO held at the acquisition's Doppler (so that every
            # window sees the same residual frequency); the NH phase and the frequency
            # searched jointly on the prompts so far, noncoherently, every bit period from
            # the third on. The running estimate aids the code NCO (B3I: 1 chip/s of code
            # drift per 124 Hz of carrier error) and turns the DLL's early and late of each
            # window into coherent sums (NH and frequency wiped: 13 dB at 30 dB-Hz, against
            # 0 dB for the 1 ms envelopes used until then)
            if nh_c is None:  # short bits: the squared prompts' spectrum (data wiped)
                dll_step = cfg.dll_bw_hz * 4.0 * T * _envelope_dll(e, l_, d)
                if (m + 1) % 20 == 0 and m + 1 >= 60:
                    df_code = squared_search([out[k][:m + 1] for k in "EPL"], T)
            elif o_ is None:
                dll_step = cfg.dll_bw_hz * 4.0 * T * _envelope_dll(e, l_, d)
            elif (m + 1 - o_) % bit_period == 0:
                w = nh_c * np.exp(-2j * math.pi * df_code * T * np.arange(bit_period))
                dll_step = cfg.dll_bw_hz * 4.0 * bit_period * T * _envelope_dll(
                    np.dot(out["E"][m + 1 - bit_period:m + 1], w),
                    np.dot(out["L"][m + 1 - bit_period:m + 1], w), d)
            if nh_c is not None and (m + 1) % bit_period == 0 and m + 1 >= 3 * bit_period:
                o_, df_code, _ = nh_search([out[k][:m + 1] for k in "EPL"], secondary, T)
            if m == n0 - 1:  # stage 0's end: its frequency into the carrier NCO
                if nh_c is None:  # the bit edges, on the prompts with that frequency wiped
                    w = np.exp(-2j * math.pi * df_code * T * np.arange(n0))
                    edge = bit_sync_power(out["P"][:n0] * w, bit_period)
                else:
                    nh_off = o_
                filt.x = f = f + df_code
                df_code = 0.0
        elif m < q:
            # stage 1: FLL on the products of consecutive sums of tc blocks
            if m in step_at:  # a new step: longer sums
                tc, upd, fold = step_at[m]
                s1, n1, n_blk, n_pairs, prev = 0j, 0, 0, 0, None
                zr = zi = zz = 0.0
            s1 += p
            n1 += 1
            n_blk += 1
            if n1 == tc:
                if prev is not None:
                    z = prev.conjugate() * s1
                    if fold and z.real < 0:
                        z = -z
                    zr += z.real
                    zi += z.imag
                    zz += z.real**2 + z.imag**2
                    n_pairs += 1
                prev, s1, n1 = s1, 0j, 0
            if n_blk == upd or m + 1 in step_at or m == q - 1:
                z2 = zr * zr + zi * zi
                if n_pairs >= 2 and z2 > 0:
                    # Kalman gain: the measurement's variance from the products' scatter
                    # (noise power of their sum over twice its power, rad^2, over (2 pi tc
                    # T)^2), the process noise from the design Doppler rate; kept between
                    # the first-order loop gains 4 B_L T_u of the narrow and wide bandwidths
                    Tu = n_blk * T
                    var_th = min(max(zz - z2 / n_pairs, 0.0) / (2 * z2), math.pi**2 / 3)
                    var_m = var_th / (2 * math.pi * tc * T) ** 2
                    var_f += (cfg.doppler_rate_hz_s * Tu) ** 2
                    gain = min(4 * cfg.fll_bw_hz * Tu, max(4 * cfg.fll_narrow_bw_hz * Tu,
                                                           var_f / (var_f + var_m)))
                    filt.x += gain * math.atan2(zi, zr) / (2 * math.pi * tc * T)
                    f = filt.x
                    var_f = (1 - gain) ** 2 * var_f + gain**2 * var_m
                zr = zi = zz = 0.0
                n_blk = n_pairs = 0
            dll_step = cfg.dll_bw_hz * 4.0 * T * _envelope_dll(e, l_, d)
            if m == q - 1:
                prev = None
        elif coh0 < 0:
            # stage 2: FLL-assisted PLL on sums of n2 blocks
            if edge is not None and (m - edge) % n2 == 0:  # a bit starts: a new sum
                sE = sP = sL = 0j
                k2 = 0
            sE += e
            sP += p
            sL += l_
            k2 += 1
            if k2 == n2:
                Tc = n2 * T
                ferr = 0.0
                if prev is not None:  # folded: insensitive to sign flips, +-1/(4 Tc)
                    z = prev.conjugate() * sP
                    ferr = math.atan2(z.imag, abs(z.real)) / (2 * math.pi * Tc)
                prev = sP
                f = filt.update(Tc, _costas(sP), ferr,
                                cfg.pll_narrow_bw_hz + (cfg.pll_bw_hz - cfg.pll_narrow_bw_hz)
                                * narrowing(m),
                                cfg.fll_narrow_assist_bw_hz + (
                                    cfg.fll_assist_bw_hz - cfg.fll_narrow_assist_bw_hz)
                                * narrowing(m),
                                order=3 if lock_ms > 0 else cfg.pull_in_order)
                dll_step = cfg.dll_bw_hz * 4.0 * Tc * _envelope_dll(sE, sL, d)
                lock_update(sP, Tc)
                sE = sP = sL = 0j
                k2 = 0
            pli[m] = lp_d / lp_p if lp_p > 0 else 0.0
            locked[m] = lp_i > cfg.lock_ratio * lp_q
            if locked[m]:
                if lock_ms == 0:
                    lock0 = m
                lock_ms += 1
            else:
                lock_ms = 0
            if lock_ms >= cfg.bit_sync_ms and (n3 > 1 or offset is None):
                # bit (or secondary-code) sync on the phase-locked segment, then whole-bit
                # integration from the next bit edge
                m0 = m + 1 - cfg.bit_sync_ms
                seg = out["P"][m0:m + 1]
                o = nh_sync(seg, secondary) if nh_c is not None else bit_sync(seg, bit_period)
                offset = (m0 + o) % bit_period
                if nh_c is not None:  # wiped from the next block (confirmed or corrected
                    nh_off = offset  # on the locked segment when stage 0 found it)
                if sync0 is None:
                    sync0 = m0
                if n3 > 1:  # (one-block bits: no stage 3, stage 2 goes on)
                    coh0 = m + 1 + ((offset - m - 1) % bit_period)
                    unlock_ms = 0
                    f = filt.x  # see the waiting branch below
        elif m >= coh0:
            # stage 3: coherent sums over n3 blocks aligned with the bits, the secondary
            # code wiped off
            k = (m - coh0) % n3  # (the secondary code is wiped above)
            if k == 0:
                sE = sP = sL = 0j
            sE += e
            sP += p
            sL += l_
            if k == n3 // 2 - 1:
                sH = sP
            if k == n3 - 1:
                Tc = n3 * T
                ferr = 0.0
                if n3 >= 2:  # the two halves lie in the same bit: atan2, +-1/(n3 T)
                    z = sH.conjugate() * (sP - sH)
                    ferr = math.atan2(z.imag, z.real) / (2 * math.pi * (n3 // 2) * T)
                bw = cfg.pll_narrow_bw_hz + (cfg.pll_bw_hz - cfg.pll_narrow_bw_hz) * \
                    narrowing(m)
                f = filt.update(Tc, _costas(sP), ferr, min(bw, cfg.max_bt / Tc),
                                cfg.fll_narrow_assist_bw_hz + (
                                    cfg.fll_assist_bw_hz - cfg.fll_narrow_assist_bw_hz)
                                * narrowing(m))
                dll_step = cfg.dll_narrow_bw_hz * 4.0 * Tc * _envelope_dll(sE, sL, d)
                lock_update(sP, Tc)
            pli[m] = lp_d / lp_p if lp_p > 0 else 0.0
            locked[m] = lp_i > cfg.lock_ratio * lp_q
            unlock_ms = 0 if locked[m] else unlock_ms + 1
            if unlock_ms >= cfg.lock_loss_ms and k == n3 - 1:
                # lock lost: back to stage 2 (wide, second order) from the next block
                coh0, lock_ms, k2, prev = -1, 0, 0, None
                sE = sP = sL = 0j
        else:
            # synchronised, waiting for the first bit edge: the carrier loop coasts on its
            # frequency and rate, without the last stage-2 update's proportional term (made
            # for one stage-2 interval, it would turn the phase too far if held for longer)
            filt.x += filt.w * T
            f = filt.x
            pli[m] = lp_d / lp_p if lp_p > 0 else 0.0
            locked[m] = locked[m - 1]
        # advance to the next block: carrier-aided code NCO, plus the DLL's correction
        phase = (phase + dopp[m] * T_m) % 1.0
        code = code + rate * T_m + dll_step
        code -= code_length * math.floor(code / code_length)

    P = out["P"]
    # bits from the first phase-locked bit-sync segment on; when the loop never
    # synchronised (short or weak), after the pull-in with a sync on the rest
    start_min = min(n0 + q, n_ms) if sync0 is None else sync0
    if offset is None and nh_off is not None:
        offset = nh_off
    if offset is None:
        seg = P[start_min:]
        o = nh_sync(seg, secondary) if nh_c is not None else bit_sync(seg, bit_period)
        offset = (start_min + o) % bit_period
    E, L_ = out["E"], out["L"]
    if nh_c is not None:  # the secondary code wiped off the three correlators alike
        nh_w = nh_c[(np.arange(n_ms) - offset) % bit_period]
        P, E, L_ = P * nh_w, E * nh_w, L_ * nh_w
    start = start_min + ((offset - start_min) % bit_period)
    nb = max(0, (n_ms - start) // bit_period)
    sums = P[start:start + nb * bit_period].reshape(nb, bit_period).sum(axis=1)
    bits = np.sign(sums.real)
    # C/N0 over windows of whole bits from the start of whole-bit integration (or, when it
    # was not reached, from the first bit edge after the bit-sync segment or, without one,
    # once a PLL would have settled, about 4 / B_L after the pull-in)
    win = max(1, cfg.cn0_window_ms // bit_period) * bit_period
    if coh0 >= 0:
        first = coh0
    elif sync0 is not None:
        first = start + cfg.bit_sync_ms // bit_period * bit_period
    else:
        first = start + int(math.ceil(4.0 / cfg.pll_bw_hz / T / bit_period)) * bit_period
    end = start + nb * bit_period
    cn0 = np.array([cn0_quadrature(P[s:s + win], T, M=bit_period)
                    for s in range(first, end - win + 1, win)])
    return TrackResult(P, E, L_, dopp, codes_, phases, int(offset), bits, cn0,
                       bits_first_ms=int(start), pli=pli, locked=locked,
                       coherent_start_ms=int(coh0), coherent_ms=n3 if coh0 >= 0 else n2)


def smoothed_carrier(doppler_hz, T_s, start, window_s=2.0, order=3):
    """The rotation (n_ms,) complex that turns a track's prompts into those of an open-loop
    replica whose carrier phase is the PLL's, smoothed. T_s: the blocks' duration (s), one
    number or each block's (blocks cut at the code epochs differ by a sample).

    The replica's carrier phase at block m's middle is the NCO's integral of
    ``doppler_hz`` (the tracker integrates frequency only: no phase jumps). From block
    ``start`` on it is smoothed by a Savitzky-Golay filter (``window_s``, polynomial
    ``order``; a low-pass near (order + 1) / (3 window_s) Hz, 0.7 Hz by default) and the
    rotation is exp(-2 pi i (smoothed - tracked)); before ``start`` it is 1. A prompt times
    the rotation is the correlation against the smoothed replica, to within the phase
    difference's change inside one block. Why: near a crossing the forward-scatter
    signature's Fresnel chirp passes through 0 Hz, inside a PLL's bandwidth, and the PLL
    follows part of its phase; the smoothed replica follows the direct path only (for a
    clock whose phase wanders faster than the window, shorten it)."""
    from scipy.signal import savgol_filter

    f = np.asarray(doppler_hz, float)
    T = np.broadcast_to(np.asarray(T_s, float), f.shape)  # (each block's own duration: blocks
    phi = np.concatenate([[0.0], np.cumsum(f[:-1] * T[:-1])]) + 0.5 * f * T  # cut at epochs)
    T_s = float(np.mean(T)) if T.size else float(np.asarray(T_s).mean())
    rot = np.ones(f.size, complex)
    seg = phi[start:]
    w = int(round(window_s / T_s)) | 1  # odd
    if seg.size <= order + 1 or window_s <= 0:
        return rot
    w = min(w, seg.size - (1 - seg.size % 2))  # odd and within the segment
    if w <= order:
        return rot
    smooth = savgol_filter(seg, w, order, mode="interp")
    rot[start:] = np.exp(-2j * np.pi * (smooth - seg))
    return rot
