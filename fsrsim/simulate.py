"""Correlator outputs of every (satellite, receiver) pair of a scene, at two fidelities with
the same output (DESIGN.md section 2).

Both give, per pair and per coherent interval m of length T_int (centre t_m), the prompt
normalised so that the direct amplitude is 1, with the data bits in it and the secondary
(NH) code wiped off, as a tracking receiver that holds the direct signal outputs it:

    C_m = b_m [1 + S_m] + w_m,   w ~ CN(0, 1 / (C/N0 T_int))

- ``correlator``: S_m = S(t_m) sinc(f_s T_int) R(tau_s) from the formula: S the shadow field
  at the interval's centre (``fsrsim.scene``), f_s the scattered path's Doppler relative to
  the direct one (its phase turns within the interval: the sinc is the interval's mean of
  that rotation), and R(tau_s) the correlation of the *sampled* spreading code with itself
  delayed by the scattered path's excess delay tau_s, at the code phase the direct signal
  has at the interval's samples (``sampled_code_correlation``; counting the samples that a
  chip edge passes, exactly what the sample-level correlator computes).
- ``sample``: the signal core's fused IF synthesiser and E/P/L correlator
  (``fsrsim.synth.correlate``) over the complex baseband samples of the direct path (code
  with its code Doppler, carrier, data bits, NH code) plus the scattered path (amplitude
  S at each code period's centre, its own excess code delay and Doppler) plus white noise at
  the satellite's C/N0, one code period per block, never holding the samples; the replica
  follows the direct path exactly (ideal tracking); early and late at +-half a chip.

Random streams are keyed by names, not positions (DESIGN.md section 6): a satellite's data
bits by (seed, crc32(tx id)); a pair's correlator-level noise by (seed, crc32(tx id),
crc32(rx id)); a pair's sample-level noise by the counter-based generator with channel
crc32("tx/rx"). Adding a receiver changes no other pair's output.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import zlib
from dataclasses import dataclass

import numpy as np

from . import codes, scene as scenemod, signals, synth

FIDELITIES = ("correlator", "sample")
SPACING_CHIPS = 0.5


def stable_key(name: str) -> int:
    return zlib.crc32(name.encode("utf-8")) & 0xFFFFFFFF


@dataclass(frozen=True)
class SimSpec:
    """What to simulate. cn0_dbhz and prn per transmitter (n_tx,)."""

    signal: str
    cn0_dbhz: tuple
    prn: tuple
    t_int_s: float
    duration_s: float
    seed: int
    fidelity: str = "correlator"
    sample_rate_hz: float = 4.092e6
    truth_field: bool = False


def interval_centres(spec: SimSpec):
    """t_s (n_t,): the centres of the whole coherent intervals in [0, duration] (s)."""
    n_t = int(math.floor(spec.duration_s / spec.t_int_s + 1e-9))
    return (np.arange(n_t) + 0.5) * spec.t_int_s


MAX_SAMPLE_RATE_HZ = 1e9
MIN_CLEARANCE_M = 10.0  # the target's reference point from any receiver, over the record


def check_clearance(sc, duration_s, n_grid=20001):
    """Refuse (SceneError) a target whose reference point comes within MIN_CLEARANCE_M of
    a receiver or a transmitter during [0, duration_s]: the shadow's screen at the antenna
    is outside the model (at 1 mm the field's quadrature had run for good, beyond
    SIGTERM's reach)."""
    t = np.linspace(0.0, float(duration_s), int(n_grid))
    P, V = sc.trajectory(t)
    # the stations: the receivers (fixed) and the transmitters (moving; one at the target
    # had been simulated with a division's warning, exit 0)
    tx0 = np.asarray(sc.tx_pos_m, float)
    txv = np.broadcast_to(np.asarray(sc.tx_vel_mps, float), tx0.shape)
    stations = [(f"receiver {k}", R, np.zeros(3))
                for k, R in enumerate(np.asarray(sc.rx_pos_m, float))]
    stations += [(f"transmitter {n}", T, U) for n, (T, U) in enumerate(zip(tx0, txv))]
    for name, R, U in stations:
        vmax = float(np.max(np.linalg.norm(V - U, axis=1)))
        step = vmax * t[1] if t.size > 1 else 0.0
        d = np.linalg.norm(P - R - U * t[:, None], axis=1)
        i = int(np.argmin(d))
        if d[i] - step < MIN_CLEARANCE_M:  # (a grid step's slack; refined below)
            lo, hi = t[max(i - 1, 0)], t[min(i + 1, t.size - 1)]
            tt = np.linspace(lo, hi, 2001)
            dd = np.linalg.norm(sc.trajectory(tt)[0] - R - U * tt[:, None], axis=1)
            if dd.min() < MIN_CLEARANCE_M:
                raise scenemod.SceneError(
                    f"the target passes {dd.min():.3g} m from {name} at t = "
                    f"{tt[np.argmin(dd)]:.4g} s: closer than {MIN_CLEARANCE_M:g} m, where the "
                    "forward-scatter model does not hold")


def check_spec(spec: SimSpec):
    """Raise ValueError naming what is wrong with the simulation settings."""
    sig = signals.get(spec.signal)
    if spec.fidelity not in FIDELITIES:
        raise ValueError(f"fidelity {spec.fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    if not (spec.duration_s > 0 and math.isfinite(spec.duration_s)):
        raise ValueError(f"duration_s {spec.duration_s!r}: expected a positive duration")
    if not (isinstance(spec.t_int_s, numbers.Real) and math.isfinite(spec.t_int_s)
            and spec.t_int_s > 0):
        raise ValueError(f"t_int_s {spec.t_int_s!r}: expected a positive, finite coherent "
                         "integration time (s)")
    for c in spec.cn0_dbhz:
        # (+inf: no noise, as the sample-level synthesiser takes it; NaN had given prompts
        # that were all NaN, -inf a division by zero's noise)
        if not (isinstance(c, numbers.Real) and not math.isnan(c)
                and c >= synth.MIN_CN0_DBHZ):
            raise ValueError(f"cn0_dbhz {c!r}: expected a number of dB-Hz of at least "
                             f"{synth.MIN_CN0_DBHZ:g} (+inf: no noise)")
    if spec.duration_s / spec.t_int_s > 1e9:
        raise ValueError(f"duration_s {spec.duration_s!r}: more than 1e9 intervals of "
                         f"{spec.t_int_s!r} s")
    Tc = sig.code_period_s
    K = spec.t_int_s / Tc
    if abs(K - round(K)) > 1e-9 * K or round(K) < 1:
        raise ValueError(f"t_int_s {spec.t_int_s!r}: expected a whole number of code periods "
                         f"({Tc * 1e3:g} ms) for {spec.signal}")
    for p in spec.prn:
        if p not in sig.prns:
            raise ValueError(f"prn {p}: not a {spec.signal} PRN ({sig.prns[0]}-{sig.prns[-1]})")
        bp = sig.bit_period_s(p)
        r = bp / spec.t_int_s
        if abs(r - round(r)) > 1e-9 * r or round(r) < 1:
            raise ValueError(f"t_int_s {spec.t_int_s!r}: must divide the {bp * 1e3:g} ms data "
                             f"bit of {spec.signal} PRN {p} (the data bits stay in the prompt)")
    if not (math.isfinite(spec.sample_rate_hz) and round(spec.sample_rate_hz * Tc) >= 1):
        # (at correlator fidelity too: the direct path's sampled-code correlation)
        raise ValueError(f"sample_rate_hz {spec.sample_rate_hz:g}: expected at least one "
                         f"sample per {Tc * 1e3:g} ms code period")
    if spec.sample_rate_hz > MAX_SAMPLE_RATE_HZ:  # (1e12 had run on, a code period of 1e9)
        raise ValueError(f"sample_rate_hz {spec.sample_rate_hz:g}: above "
                         f"{MAX_SAMPLE_RATE_HZ:g} (no GNSS front end samples faster)")
    if spec.fidelity == "sample":
        n = spec.sample_rate_hz * Tc
        if spec.sample_rate_hz < sig.chip_rate_hz:
            raise ValueError(f"sample_rate_hz {spec.sample_rate_hz:g}: below the chip rate "
                             f"{sig.chip_rate_hz:g} of {spec.signal}")
        if abs(n - round(n)) > 1e-6:
            raise ValueError(f"sample_rate_hz {spec.sample_rate_hz:g}: expected a whole number "
                             f"of samples per {Tc * 1e3:g} ms code period")
    if interval_centres(spec).size < 1:
        raise ValueError(f"duration_s {spec.duration_s!r}: shorter than one interval")


def data_bits(spec: SimSpec, tx_id, n, n_blocks):
    """+-1 (n_blocks,) data-bit sign of each code period of satellite n, and the bits."""
    sig = signals.get(spec.signal)
    per = int(round(sig.bit_period_s(spec.prn[n]) / sig.code_period_s))
    n_bits = -(-n_blocks // per)
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed,
                                                        spawn_key=(stable_key(tx_id), 0xB17)))
    bits = np.where(rng.random(n_bits) < 0.5, -1, 1).astype(np.int8)
    return np.repeat(bits, per)[:n_blocks].astype(float), bits


BIT_ORIGIN = -4096  # the first bit of `transmit_period_signs`' stream (8 s before t = 0 at
# 2 ms bits: any satellite's delay)


def transmit_period_signs(spec: SimSpec, tx_id, n, j):
    """The data-bit times secondary-code sign (+-1, float) of satellite n's code periods
    numbered j (any int array; period 0 is transmitted from t = 0, negative ones before):
    bit floor(j / per) of the satellite's stream (per code periods a bit, the bit edges on
    multiples of per), the secondary code's chip j mod its length (aligned with the bits)."""
    sig = signals.get(spec.signal)
    per = int(round(sig.bit_period_s(spec.prn[n]) / sig.code_period_s))
    j = np.asarray(j, np.int64)
    b = np.floor_divide(j, per)
    if b.size and int(b.min()) < BIT_ORIGIN:
        raise ValueError(f"transmit_period_signs: code period {int(j.min())} is before the "
                         f"bits' origin ({BIT_ORIGIN} bits of {per} periods)")
    # the stream from a fixed origin, so that every receiver (each asking from its own
    # delay) gets the same bit for the same period (from the smallest bit asked for, two
    # receivers' delays straddling a bit edge had disagreed on 60 of 199 periods)
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed,
                                                        spawn_key=(stable_key(tx_id), 0xB17)))
    bits = np.where(rng.random(int(b.max()) - BIT_ORIGIN + 1 if b.size else 0) < 0.5, -1.0,
                    1.0)
    out = bits[b - BIT_ORIGIN] if b.size else np.zeros(j.shape)
    sec = np.asarray(sig.secondary_code(spec.prn[n]), float)
    if sec.size:
        out = out * (1.0 - 2.0 * sec[np.mod(j, sec.size)])
    return out


def code_autocorrelation(chips_pm):
    """Periodic autocorrelation rho(s) = (1/L) sum_j c_j c_{j+s} (L,) of a +-1 code."""
    c = np.asarray(chips_pm, float)
    f = np.fft.fft(c)
    return np.real(np.fft.ifft(f * np.conj(f))) / c.size


def sampled_code_correlation(rho, n_samples, code0_chips, tau_chips, drift_chips=0.0):
    """Correlation of the sampled code with itself delayed by tau chips, per block:
    (1/N) sum_n c(floor(x_n)) c(floor(x_n - tau)), x_n = code0 + n (L + D) / N, over one code
    period of N samples (the replica on the direct path's code, the scattered path tau later;
    D the code Doppler's slip over the block).

    rho: (L,) ``code_autocorrelation``; code0_chips, tau_chips, drift_chips (n,), tau >= 0.

    With tau = k + f (k whole), the delayed chip is k chips back, or k + 1 where the sample
    lies within f of the start of its chip. When N is a multiple of L (fs a multiple of the
    chip rate, q = N / L samples per chip) every chip is sampled at the same q phases
    y_i = frac(code0) + i / q, slid by D along the block, so the sum is
        (1/q) sum_i [rho(-k) + (rho(-k-1) - rho(-k)) h_i],
    h_i the fraction of [y_i, y_i + D] whose fractional part is below f: a staircase in
    code0 (why the ideal triangle is wrong by up to 10 % for C/A at 4 samples per chip and
    45 % for B3I at 2, PERFORMANCE.md section 2), exact for D = 0. Otherwise (a slip, or fs
    not a multiple of the chip rate) the samples one chip further back are particular chips
    rather than a spread over the code, and the formula takes the period's mean product for
    theirs; for an incommensurate fs the phases are dense and h_i -> f (the continuous-time
    form). Error: a sum of n_hit terms of +-2 or 0 over N, about 2 sqrt(n_hit) / N, n_hit the
    samples one chip further back (tests/test_scene.py holds it)."""
    rho = np.asarray(rho, float)
    L = rho.size
    c0 = np.atleast_1d(np.asarray(code0_chips, float))
    tau = np.broadcast_to(np.asarray(tau_chips, float), c0.shape)
    D = np.broadcast_to(np.asarray(drift_chips, float), c0.shape)
    if np.any(tau < 0):
        raise ValueError("sampled_code_correlation: tau must be >= 0 (a delayed path)")
    k = np.floor(tau).astype(np.int64)
    f = tau - k
    r0, r1 = rho[(-k) % L], rho[(-k - 1) % L]
    if n_samples % L:
        return r0 + (r1 - r0) * f
    q = n_samples // L
    y0 = np.mod(c0, 1.0)[:, None] + (np.arange(q) / q)[None, :]
    y1 = y0 + D[:, None]
    ff = f[:, None]

    def G(z):  # measure of {u in [0, z]: frac(u) < f}
        return np.floor(z) * ff + np.minimum(z - np.floor(z), ff)

    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.where(D[:, None] != 0, (G(y1) - G(y0)) / (y1 - y0),
                     (y0 - np.floor(y0) < ff).astype(float))
    return r0 + (r1 - r0) * np.mean(h, axis=1)


def _direct_terms(sc, n, k, t):
    T = sc.tx_pos_m[n] + sc.tx_vel_mps[n] * t[:, None]
    d = T - sc.rx_pos_m[k]
    rng = np.linalg.norm(d, axis=1)
    rate = np.einsum("ij,j->i", d, sc.tx_vel_mps[n]) / rng
    return rng, rate


def correlator_signal(sc: scenemod.Scene, spec: SimSpec, progress=None):
    """The noiseless part of the correlator fidelity: per pair and interval the mean over
    its code periods of S sinc(f_s Tc) R(tau_s) (``Sm``), and the interval mean of S
    (``field``), both (n_tx, n_rx, n_t) complex128, with t_s (n_t,). The same for every
    noise realisation (a Monte Carlo computes it once)."""
    check_spec(spec)
    sig = signals.get(spec.signal)
    Tc = sig.code_period_s
    K = int(round(spec.t_int_s / Tc))
    t_s = interval_centres(spec)
    n_t = t_s.size
    n_tx, n_rx = sc.tx_pos_m.shape[0], sc.rx_pos_m.shape[0]
    n_per = int(round(spec.sample_rate_hz * Tc))
    Sm = np.empty((n_tx, n_rx, n_t), np.complex128)
    field = np.empty_like(Sm)
    for n in range(n_tx):
        rho = code_autocorrelation(codes.bipolar(spec.signal, spec.prn[n]).astype(float))
        for k in range(n_rx):
            Sm[n, k], field[n, k] = pair_signal(sc, spec, n, k, t_s, rho, n_per, K)
            if progress is not None:
                progress(1)
    return dict(t_s=t_s, Sm=Sm, field=field)


def _secondary_signs(sig, prn, n_blocks):
    """The secondary code's sign (+-1) of each of n_blocks code periods from the first
    (ones without a secondary code)."""
    sec = np.asarray(sig.secondary_code(prn), float)
    if not sec.size:
        return np.ones(n_blocks)
    return 1.0 - 2.0 * sec[np.arange(n_blocks) % sec.size]


def code_period_terms(sc, sig, n, k, t_blk, t_code_blk=None):
    """Per code period (centres t_blk (n_b,)) of pair (n, k): the shadow field S at the
    centre and its baseline terms g (``fsrsim.scene.shadow_field``); at the period's start
    the direct path's range (m) and range rate (m/s) and its code phase (chips), taken at
    the periods centred at t_code_blk instead where given (`pair_signal`'s code_t_s); the
    scattered path's excess delay tau (chips, >= 0)."""
    S, g = scenemod.shadow_field(sc, n, k, t_blk)
    t0 = (t_blk if t_code_blk is None else t_code_blk) - 0.5 * sig.code_period_s
    rng_d, rate_d, code0 = _direct_code_phase(sc, sig, n, k, t0)
    tau = np.clip(g["excess_path_m"] / signals.C_MPS * sig.chip_rate_hz, 0.0, None)
    return S, g, rng_d, rate_d, code0, tau


def _direct_code_phase(sc, sig, n, k, t0):
    """The direct path's range (m), range rate (m/s) and code phase (chips since period 0
    left the satellite at t = 0, not wrapped) at receiver times t0 (n_b,)."""
    rng_d, rate_d = _direct_terms(sc, n, k, t0)
    return rng_d, rate_d, sig.chip_rate_hz * (t0 - rng_d / signals.C_MPS)


def direct_acquisition_truth(sc, sig, n, k, fs_hz):
    """Pair (n, k)'s direct path at the receiver's t = 0 as an acquisition sees it: range
    (m), Doppler (Hz) and code phase (samples from t = 0 to the first code epoch, the
    sample at which a code period starts: `acquisition.search`'s code_phase_fine_samples),
    from the exact range and its rate at t = 0 (the code rate held over that code period:
    its change below 1e-6 sample)."""
    rng_d, rate_d, code0 = _direct_code_phase(sc, sig, n, k, np.zeros(1))
    chips = float(np.mod(-code0[0], sig.code_length))  # (until the period's end)
    chip_rate = sig.chip_rate_hz * (1.0 - float(rate_d[0]) / signals.C_MPS)
    return dict(range_m=float(rng_d[0]), doppler_hz=float(-rate_d[0] / sig.wavelength_m),
                code_phase_samples=chips / chip_rate * fs_hz)


def pair_blocks(sc, sig, n, k, t_blk, sign):
    """The fused kernels' block parameters (n_b, 16) of pair (n, k) for code periods
    centred at t_blk (n_b,), with the data-bit (and secondary-code) sign of each (n_b,):
    the direct path's code phase, code rate, carrier phase and Doppler at the period's
    start from the exact range; the scattered path with amplitude S at the period's
    centre, its excess code delay and its Doppler; the replica on the direct path.
    Also returns S (n_b,) complex."""
    Tc = sig.code_period_s
    S, g, rng_d, rate_d, code0, tau = code_period_terms(sc, sig, n, k, t_blk)
    blocks = np.zeros((t_blk.size, 16))
    rate = sig.chip_rate_hz * (1.0 - rate_d / signals.C_MPS)
    ph0 = np.mod(-rng_d / sig.wavelength_m, 1.0)
    fd = -rate_d / sig.wavelength_m
    fsc = g["doppler_hz"]
    amp = S * np.exp(-1j * np.pi * fsc * Tc)  # S at the block's centre
    blocks[:, 0] = np.mod(code0, sig.code_length)
    blocks[:, 1] = rate
    blocks[:, 2] = ph0
    blocks[:, 3] = fd
    blocks[:, 5] = sign
    blocks[:, 6] = amp.real
    blocks[:, 7] = amp.imag
    blocks[:, 8] = blocks[:, 0] - tau
    blocks[:, 9] = rate
    blocks[:, 10] = ph0
    blocks[:, 11] = fd + fsc
    blocks[:, 12] = blocks[:, 0]
    blocks[:, 13] = rate
    blocks[:, 14] = ph0
    blocks[:, 15] = fd
    return blocks, S


def recording_layout(spec: SimSpec):
    """(n_per, n_blocks, amplitudes) of the raw recording of `receiver_samples`: samples a
    code period, the whole code periods in the duration, and each satellite's amplitude
    sqrt((C/N0)_n / fs) against the unit noise variance per complex sample."""
    sig = signals.get(spec.signal)
    fs = spec.sample_rate_hz
    n_per = int(round(fs * sig.code_period_s))
    n_blocks = int(math.floor(spec.duration_s / sig.code_period_s + 1e-9))
    return n_per, n_blocks, [math.sqrt(10 ** (c / 10) / fs) for c in spec.cn0_dbhz]


def receiver_samples(sc, spec: SimSpec, tx_id, rx_id, k, chunk_blocks=100):
    """The IF recording of receiver k, as a generator of complex64 chunks of
    ``chunk_blocks`` code periods (never the whole recording): every satellite's direct
    path (code, code Doppler, carrier, data bits, NH code) and scattered path, as in the
    sample fidelity, each with amplitude sqrt((C/N0)_n / fs), plus one white noise of
    unit variance per complex sample (N0 = 1 / fs), so each satellite has its C/N0. The
    receiver's clock is the scenario's time: sample 0 is t = 0. The noise stream is keyed
    by the receiver's id; the bits by the satellites' (as ``simulate``)."""
    check_spec(dataclasses.replace(spec, fidelity="sample"))
    sig = signals.get(spec.signal)
    Tc = sig.code_period_s
    fs = spec.sample_rate_hz
    n_per, n_blocks, amps = recording_layout(spec)
    seed32 = sample_noise_seed(spec.seed)
    sats = []
    t_blk = (np.arange(n_blocks) + 0.5) * Tc
    for n in range(len(tx_id)):  # the block parameters (128 B a code period) at once
        blocks, _ = pair_blocks(sc, sig, n, k, t_blk, np.ones(n_blocks))
        # the bits and the secondary code ride on the satellite's code periods: each path's
        # samples change sign at its own code epoch, inside the receiver's blocks
        code0 = _direct_code_phase(sc, sig, n, k, t_blk - 0.5 * Tc)[2]
        j = np.floor(code0 / sig.code_length).astype(np.int64)
        signs = transmit_period_signs(spec, tx_id[n], n, j[:, None] + np.arange(-1, 2))
        blocks[:, 5] = signs[:, 1]
        sats.append((codes.bipolar(spec.signal, spec.prn[n]).astype(float), blocks,
                     amps[n], signs))
    noise_db = 10 * math.log10(fs)  # the C/N0 at which unit amplitude has unit noise
    rx_key = stable_key(f"rx:{rx_id[k]}")
    for b0 in range(0, n_blocks, chunk_blocks):
        b1 = min(n_blocks, b0 + chunk_blocks)
        x = None
        for i, (chips_pm, blocks, amp, signs) in enumerate(sats):  # the noise with the first
            x = synth.synthesize(chips_pm, fs, n_per, blocks[b0:b1],
                                 noise_db if i == 0 else None, seed=seed32,
                                 channel=rx_key, block0=b0, amplitude=amp, out=x,
                                 period_signs=signs[b0:b1])
        yield x


def pair_signal(sc, spec, n, k, t_s, rho=None, n_per=None, K=None, code_t_s=None):
    """Sm and the interval mean of S (both (n_t,) complex) of pair (n, k) for intervals
    centred at t_s (any times: the bound's model shifts them), as ``correlator_signal``.

    code_t_s (n_t,): the times at which the direct path's code phase is taken for the
    sampled code's correlation R (default t_s). A model shifted in time for the crossing
    time's bound keeps them fixed: R is a staircase in the code phase, and shifting it too
    would add the staircase's steps to the signature's derivative."""
    sig = signals.get(spec.signal)
    Tc = sig.code_period_s
    K = int(round(spec.t_int_s / Tc)) if K is None else K
    n_per = int(round(spec.sample_rate_hz * Tc)) if n_per is None else n_per
    if rho is None:
        rho = code_autocorrelation(codes.bipolar(spec.signal, spec.prn[n]).astype(float))
    t_c = np.asarray(t_s, float)
    offs = (np.arange(K) + 0.5 - 0.5 * K)[None, :] * Tc
    t_blk = (t_c[:, None] + offs).ravel()
    t_code = None if code_t_s is None else (np.asarray(code_t_s, float)[:, None]
                                            + offs).ravel()
    S, g, _, rate_d, code0, tau = code_period_terms(sc, sig, n, k, t_blk, t_code)
    drift = -sig.chip_rate_hz * rate_d / signals.C_MPS * Tc
    R = sampled_code_correlation(rho, n_per, code0, tau, drift)
    per = S * np.sinc(g["doppler_hz"] * Tc) * R
    return per.reshape(-1, K).mean(axis=1), S.reshape(-1, K).mean(axis=1)


def correlator_realisation(Sm, spec: SimSpec, tx_id, rx_id, seed=None):
    """Prompt (n_tx, n_rx, n_t) complex64 = bits (1 + Sm) + noise, and the bits per
    transmitter, for the streams of ``seed`` (default spec.seed), keyed by the ids."""
    seed = spec.seed if seed is None else seed
    sig = signals.get(spec.signal)
    K = int(round(spec.t_int_s / sig.code_period_s))
    n_tx, n_rx, n_t = Sm.shape
    prompt = np.empty(Sm.shape, np.complex64)
    bits_all = []
    for n in range(n_tx):
        s2 = dataclasses.replace(spec, seed=seed)
        b_blk, bits = data_bits(s2, tx_id[n], n, n_t * K)
        bits_all.append(bits)
        b = b_blk[::K]
        sigma = math.sqrt(0.5 * 10 ** (-spec.cn0_dbhz[n] / 10) / spec.t_int_s)
        for k in range(n_rx):
            rng = np.random.default_rng(np.random.SeedSequence(
                seed, spawn_key=(stable_key(tx_id[n]), stable_key(rx_id[k]))))
            z = rng.standard_normal((n_t, 2))  # (re, im) per interval: a prefix of a
            w = sigma * (z[:, 0] + 1j * z[:, 1])  # longer run is the same noise
            prompt[n, k] = b * (1.0 + Sm[n, k]) + w
    return prompt, bits_all


def sample_noise_seed(seed: int) -> int:
    """The counter-based generator's 32-bit seed from any root seed (all its bits)."""
    return int(np.random.SeedSequence(seed, spawn_key=(0x5A3,)).generate_state(1)[0])


def channel_key(tx: str, rx: str) -> int:
    """The sample-level noise channel of a pair: crc32 of an unambiguous encoding."""
    return stable_key(f"{len(tx)}:{tx}|{len(rx)}:{rx}")


def simulate(sc: scenemod.Scene, spec: SimSpec, tx_id, rx_id, progress=None):
    """Correlations of every pair (see the module docstring).

    Returns a dict: t_s (n_t,) interval centres (s); prompt (n_tx, n_rx, n_t) complex64;
    early, late (same; sample fidelity only, else None); field (n_tx, n_rx, n_t) complex64,
    the interval mean of S, when ``spec.truth_field`` (else None); bits: list per
    transmitter of the data bits (+-1 int8); bit_period_s (n_tx,); crossings
    (``fsrsim.scene.Crossings`` over [0, duration]); cn0_dbhz (n_tx, n_rx)."""
    check_spec(spec)
    n_tx, n_rx = len(tx_id), len(rx_id)
    for name, got, want in (("tx_id", n_tx, np.shape(sc.tx_pos_m)[0]),
                            ("rx_id", n_rx, np.shape(sc.rx_pos_m)[0]),
                            ("spec.cn0_dbhz", len(spec.cn0_dbhz), np.shape(sc.tx_pos_m)[0]),
                            ("spec.prn", len(spec.prn), np.shape(sc.tx_pos_m)[0])):
        if got != want:  # (three C/N0s for two satellites had been taken, (3, 3) out)
            raise ValueError(f"{name}: {got} entries for the scene's {want} "
                             f"{'receivers' if name == 'rx_id' else 'transmitters'}")
    check_clearance(sc, spec.duration_s)
    sig = signals.get(spec.signal)
    Tc = sig.code_period_s
    K = int(round(spec.t_int_s / Tc))
    t_s = interval_centres(spec)
    n_t = t_s.size
    n_blocks = n_t * K
    cross = scenemod.crossings(sc, 0.0, spec.duration_s)
    bp = np.array([sig.bit_period_s(p) for p in spec.prn])
    cn0_arr = np.repeat(np.asarray(spec.cn0_dbhz, float)[:, None], n_rx, axis=1)
    if spec.fidelity == "correlator":
        cs = correlator_signal(sc, spec, progress)
        prompt, bits_all = correlator_realisation(cs["Sm"], spec, tx_id, rx_id)
        field = cs["field"].astype(np.complex64) if spec.truth_field else None
        return dict(t_s=cs["t_s"], prompt=prompt, early=None, late=None, field=field,
                    bits=bits_all, bit_period_s=bp, crossings=cross, cn0_dbhz=cn0_arr)
    t_blk = (np.arange(n_blocks) + 0.5) * Tc  # code-period centres
    prompt = np.empty((n_tx, n_rx, n_t), np.complex64)
    early = np.empty_like(prompt)
    late = np.empty_like(prompt)
    field = np.empty_like(prompt) if spec.truth_field else None
    bits_all = []
    fs = spec.sample_rate_hz
    n_per = int(round(fs * Tc))
    seed32 = sample_noise_seed(spec.seed)
    for n in range(n_tx):
        b_blk, bits = data_bits(spec, tx_id[n], n, n_blocks)
        bits_all.append(bits)
        chips_pm = codes.bipolar(spec.signal, spec.prn[n]).astype(float)
        nh = _secondary_signs(sig, spec.prn[n], n_blocks)
        cn0 = spec.cn0_dbhz[n]
        for k in range(n_rx):
            blocks, S = pair_blocks(sc, sig, n, k, t_blk, b_blk * nh)
            epl = synth.correlate(chips_pm, fs, n_per, blocks, SPACING_CHIPS, cn0,
                                  seed=seed32, channel=channel_key(tx_id[n], rx_id[k]))
            epl *= nh[:, None]  # the receiver wipes the known secondary code
            epl = epl.reshape(n_t, K, 3).mean(axis=1)
            early[n, k], prompt[n, k], late[n, k] = epl[:, 0], epl[:, 1], epl[:, 2]
            if field is not None:
                field[n, k] = S.reshape(n_t, K).mean(axis=1)
            if progress is not None:
                progress(1)
    return dict(t_s=t_s, prompt=prompt, early=early, late=late, field=field, bits=bits_all,
                bit_period_s=bp, crossings=cross, cn0_dbhz=cn0_arr)


FIT_HALF_WINDOW_S = 2.0  # the detector's fit window: t0 +- min(2 s, 0.45 / (dt mu))


def bound_window(t_s, t0_s, chirp_rate_hzps, half_s=FIT_HALF_WINDOW_S):
    """The window (t1, t2) over which the detector fits a crossing at t0_s, and over which
    its bound is stated: t0 +- W, W = min(half_s, 0.45 / (dt mu)) (mu the chirp rate, dt the
    interval spacing), cut to the record."""
    t = np.asarray(t_s, float)
    dt = float(t[1] - t[0])
    mu = float(chirp_rate_hzps)
    W = min(half_s, 0.45 / (dt * mu)) if mu > 0 else half_s
    return (max(t[0], t0_s - W), min(t[-1], t0_s + W))


def pair_time_crlb(sc, spec, n, k, t0_s, chirp_rate_hzps, cn0_dbhz, t_s=None,
                   constant_speed=False, amplitude_only=False):
    """The crossing-time Cramer-Rao bound (1 sigma, s) of pair (n, k) of scene sc, as
    ``fsr crlb`` states it: the exact correlator-level signal (`pair_signal`) shifted in
    time by re-evaluating the scene, over the detector's fit window (`bound_window`), with
    the direct path's degree-2 polynomial and, unless constant_speed, the along-track
    acceleration (the target's state at the crossing kept) as nuisances. cn0_dbhz: float or
    array (the bound scales as 10^(-cn0/20)). t_s: interval centres (default the spec's).
    Returns (bound_s, window)."""
    from .detection import crossing_time_crlb

    t = interval_centres(spec) if t_s is None else np.asarray(t_s, float)
    t0 = float(t0_s)
    win = bound_window(t, t0, chirp_rate_hzps)
    P0, V0 = sc.trajectory(np.array([t0]))
    P0, V0 = P0[0], V0[0]
    vhat = V0 / np.linalg.norm(V0)
    a_true = np.asarray(sc.target_acc_mps2, float)

    def exact_model(tt, tc, da=0.0):  # the signature shifted, the code phases kept
        moved = sc
        if da != 0.0:
            a = a_true + da * vhat
            moved = dataclasses.replace(sc, target_pos_m=P0 - V0 * t0 + 0.5 * a * t0**2,
                                        target_vel_mps=V0 - a * t0, target_acc_mps2=a)
        return pair_signal(moved, spec, n, k, tt - (tc - t0), code_t_s=tt)[0]

    nuis = () if constant_speed else (0.0,)
    bound = crossing_time_crlb(exact_model, t, cn0_dbhz, spec.t_int_s, t0_s=t0,
                               amplitude_only=amplitude_only, window_s=win, direct_degree=2,
                               nuisance=nuis, nuisance_steps=[0.05] if nuis else None)
    return bound, win


def pair_detection_probability(sc, spec, n, k, cn0_dbhz, p_fa=1e-3, amplitude_only=False,
                               t_s=None, alignments=1, window_s=None):
    """The probability that the detector's test (`fsrsim.detection.detection_probability`)
    detects pair (n, k) of scene sc at cn0_dbhz (float or array), on the exact
    correlator-level signal (`pair_signal`, the data bits wiped).

    The test's windows are fixed in the record, so the probability depends on where the
    crossing falls among them: from 0.07 (the shadow split over two windows) to 0.93
    (centred in one) for the 40 x 5 m plate at 7 km, 40 dB-Hz (docs/detection.md). alignments
    1: the crossing where the scene puts it (what `fsr crlb`'s trials see); N > 1: the mean
    over N shifts of the signature across one window, by whole intervals (the crossing's
    place in the record being arbitrary, as in a network's design). t_s: uniform interval
    centres (default the spec's). window_s: the detector's (default
    `fsrsim.detection.WINDOW_S`)."""
    from .detection import WINDOW_S, detection_probability

    window_s = WINDOW_S if window_s is None else float(window_s)
    t = interval_centres(spec) if t_s is None else np.asarray(t_s, float)
    if int(alignments) != alignments or alignments < 1:
        raise ValueError(f"alignments must be a whole number >= 1, got {alignments!r}")
    dt = float(t[1] - t[0])
    n_w = int(round(window_s / dt))
    shifts = [0] if alignments == 1 else \
        sorted({int(round(j * n_w / alignments)) - n_w // 2 for j in range(int(alignments))})
    pad = max(abs(m) for m in shifts)
    # the signal once, on the record widened by the largest shift; each shift a slice of it
    t_ext = t[0] + np.arange(-pad, t.size + pad) * dt if pad else t
    s_ext = pair_signal(sc, spec, n, k, t_ext)[0]
    pd = [detection_probability(t, 1.0 + s_ext[pad - m:pad - m + t.size], spec.t_int_s,
                                cn0_dbhz, p_fa=p_fa, amplitude_only=amplitude_only,
                                window_s=window_s)
          for m in shifts]
    return np.mean(pd, axis=0) if np.ndim(cn0_dbhz) else float(np.mean(pd))
