"""Acquisition: parallel code-phase search by FFT over a Doppler grid.

For each Doppler bin the complex baseband block of one code period is wiped by the carrier
and circularly correlated with the sampled code by FFT (all code phases at once); coherent
blocks of ``n_coh`` periods are summed in amplitude, ``n_noncoh`` of them in power.

Implementation: each block is transformed once per distinct fractional part of the Doppler
bins (relative to the FFT's bin fs / block length; one for the default half-bin grid's
whole bins, one for its half bins), and a Doppler of a whole number of FFT bins more is the
same spectrum rotated (exactly: the carrier wipe-off of k bins is a DFT shift), so a grid
costs one inverse FFT per bin and block. Blocks are processed a few at a time (memory flat
in n_noncoh). Code Doppler: over a long non-coherent integration the code phase drifts by
fs * fd / f_carrier samples per second (B3I at 20.46 Msps: 16 samples/s per kHz, so 200 ms
at 1 kHz smear the peak over 3 samples); each block's powers are shifted back by the drift of
its bin's Doppler (rounded to a sample) before they are summed, so the peak stays in one
cell (``code_doppler``, default on).

Detection metric: the peak cell's power over the mean power of the whole search grid. In
noise alone every cell's power, normalised by its mean, is Gamma(n_noncoh, 1/n_noncoh)
distributed, and the grid holds ``n_cells`` nearly independent cells; the threshold is set so
that the probability that any cell of a noise-only grid crosses it is ``p_fa``:
    P(max > g) = 1 - F(g)^n_cells = p_fa.

Conventions (DESIGN.md section 7): Doppler is the carrier frequency in the complex baseband
(positive above nominal); code phase is the sample index in [0, samples per code period)
at which chip 0 starts, and ``code_phase_fine_samples`` that instant between the samples
(`fine_code_phase`, from the peak's two neighbours: 0.06 to 0.1 sample rms at 45 dB-Hz in
10 ms at 1.6 to 5 samples a chip, against 0.3 for the whole sample), which tracking starts
its replica from.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import stats

from .codes import bipolar
from .signals import get


def sampled_code(signal: str, prn: int, fs_hz: float, n: int, code_phase_chips=0.0):
    """The code sampled at fs_hz for n samples (nearest chip), float32."""
    sig = get(signal)
    c = bipolar(signal, prn)
    idx = np.floor(code_phase_chips + np.arange(n) * (sig.chip_rate_hz / fs_hz)).astype(np.int64)
    return c[idx % sig.code_length]


def threshold(p_fa: float, n_cells: int, n_noncoh: int) -> float:
    """Metric threshold for a grid false-alarm probability p_fa (see module docstring)."""
    per_cell = 1.0 - (1.0 - p_fa) ** (1.0 / n_cells)
    return float(stats.gamma.isf(per_cell, a=n_noncoh, scale=1.0 / n_noncoh))


@dataclass(frozen=True)
class Acquisition:
    prn: int
    doppler_hz: float
    code_phase_samples: int
    metric: float
    threshold: float
    detected: bool
    # the grid's next local peaks above the threshold, ((doppler_hz, code_phase_samples,
    # metric, code_phase_fine_samples), ...), at least a Doppler bin or 2 samples from each
    # other: where the cross-correlation guard looks when the best one is a stronger
    # satellite's image
    alternatives: tuple = ()
    # the code phase between the samples (`fine_code_phase`), in [-1/2, n_per - 1/2]
    code_phase_fine_samples: float = float("nan")


def search(samples, fs_hz, signal, prn, doppler_max_hz=10e3, doppler_step_hz=None, n_coh=1,
           n_noncoh=None, p_fa=1e-3, doppler_center_hz=0.0, code_doppler=True, chunk=8):
    """Search one PRN over doppler_center_hz +- doppler_max_hz. samples: complex (n,), at
    least n_coh * n_noncoh code periods. The code phase found is that of the first block
    (the code Doppler of later blocks compensated when ``code_doppler``); ``chunk``: blocks
    transformed at a time."""
    if not (0 < p_fa < 1):
        raise ValueError(f"p_fa must be between 0 and 1, found {p_fa!r}")
    if not (np.isfinite(doppler_max_hz) and 0 <= doppler_max_hz <= 1e5):
        raise ValueError(f"doppler_max_hz must be in [0, 1e5] Hz, found {doppler_max_hz!r}")
    if int(chunk) != chunk or chunk < 1:
        raise ValueError(f"chunk must be a whole number >= 1, found {chunk!r}")
    for name, v in (("n_coh", n_coh), ("n_noncoh", 1 if n_noncoh is None else n_noncoh)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a whole number >= 1, found {v!r}")
    n_coh = int(n_coh)
    n_noncoh = None if n_noncoh is None else int(n_noncoh)
    if doppler_step_hz is not None and not (np.isfinite(doppler_step_hz)
                                            and doppler_step_hz > 0):
        raise ValueError(f"doppler_step_hz must be a positive number of Hz, found "
                         f"{doppler_step_hz!r}")
    chunk = int(chunk)
    sig = get(signal)
    if not (np.isfinite(doppler_center_hz)):
        raise ValueError(f"doppler_center_hz must be a finite number of Hz, found "
                         f"{doppler_center_hz!r}")
    if not (isinstance(fs_hz, (int, float, np.integer, np.floating))
            and np.isfinite(fs_hz) and fs_hz * sig.code_period_s >= 1.0):
        raise ValueError(f"fs_hz must be a sample rate in Hz of at least one sample a code "
                         f"period ({1.0 / sig.code_period_s:g} Hz for {signal}), found "
                         f"{fs_hz!r}")
    samples = np.asarray(samples)
    if samples.ndim != 1:
        raise ValueError(f"samples must be one-dimensional, found shape {samples.shape}")
    if not np.all(np.isfinite(samples)):
        raise ValueError(f"samples hold NaN or infinite values (the first at index "
                         f"{int(np.flatnonzero(~np.isfinite(samples))[0])})")
    n_per = int(round(fs_hz * sig.code_period_s))
    blk = n_per * n_coh
    avail = samples.size // blk
    if avail < 1:
        raise ValueError(f"{signal}: {samples.size} samples hold no whole block of "
                         f"{blk} ({n_coh} code periods at {fs_hz} Hz)")
    n_noncoh = avail if n_noncoh is None else min(n_noncoh, avail)
    step = doppler_step_hz or 0.5 / (n_coh * sig.code_period_s)
    dopplers = doppler_center_hz + np.arange(-doppler_max_hz, doppler_max_hz + 0.5 * step,
                                             step)
    # the replica sampled over the whole coherent block (the same as n_coh periods tiled
    # where fs T_code is whole; elsewhere the tiled one slipped 0.4 samples a period)
    code_f = np.conj(np.fft.fft(sampled_code(signal, prn, fs_hz, blk)))
    t = np.arange(blk) / fs_hz
    # each Doppler = whole FFT bins (a rotation of the spectrum) + a fraction (a wipe-off)
    bin_hz = fs_hz / blk
    whole = np.floor(dopplers / bin_hz + 1e-9).astype(np.int64)
    frac = np.round(dopplers - whole * bin_hz, 6)
    groups = {}
    for i, r in enumerate(frac):
        groups.setdefault(float(r), []).append(i)
    wipes = {r: np.exp(-2j * np.pi * r * t) for r in groups}
    # code drift (samples) of block j at Doppler fd: fd / f_carrier * j * blk, and where
    # fs * T_code is not a whole number the blocks' own slip against the code, blk - n_coh
    # fs T_code a block (16.3676 MHz for GPS: 0.4 samples, which had smeared 100 blocks' sum
    # over 40 samples: -3.9 dB and the code phase 1.9 chips off)
    slip = blk - n_coh * fs_hz * sig.code_period_s
    slip = slip if abs(slip) > 1e-6 else 0.0
    drift = (dopplers / sig.carrier_hz * blk if code_doppler else np.zeros(dopplers.size)) \
        + slip
    power = np.zeros((dopplers.size, n_per))
    for j0 in range(0, n_noncoh, chunk):
        x = np.asarray(samples[j0 * blk: min(n_noncoh, j0 + chunk) * blk],
                       np.complex128).reshape(-1, blk)
        rows = np.arange(x.shape[0])
        for r, idx in groups.items():
            spec = np.fft.fft(x * wipes[r][None, :], axis=1)
            for i in idx:
                corr = np.fft.ifft(np.roll(spec, -whole[i], axis=1) * code_f[None, :], axis=1)
                # the n_coh periods of one coherent block fold onto one code period
                pw = np.abs(corr[:, :n_per]) ** 2
                # block j's peak moved to k0 - shift_j: rolled back to k0 (the rows of
                # one shift summed first)
                shift = np.round(drift[i] * (j0 + rows)).astype(np.int64)
                for sh in np.unique(shift):
                    part = pw[shift == sh].sum(axis=0)
                    power[i] += np.roll(part, sh) if sh else part
    metric_grid = power / np.mean(power)
    i, k = np.unravel_index(np.argmax(metric_grid), metric_grid.shape)
    g = threshold(p_fa, power.size, n_noncoh)
    m = float(metric_grid[i, k])
    q = fs_hz / sig.chip_rate_hz
    n_s = blk * n_noncoh  # samples integrated

    # where the replica's chips start within the samples: chip j's first sample s_j lies
    # c_j = s_j - j q after its edge (0 at a whole q; just under 1 just above a whole q)
    idx = np.floor(np.arange(blk) * (sig.chip_rate_hz / fs_hz))
    first = np.flatnonzero(np.diff(idx)) + 1
    lag = float(np.mean(first - idx[first] * q)) if first.size else 0.0

    def fine_at(ii, kk):
        # how far the chip edges move through the sample grid over the integration: the
        # rate's own slip (q - round(q) a chip) and the code Doppler
        walk = abs(q - round(q)) * n_s / q + abs(dopplers[ii] / sig.carrier_hz) * n_s
        # the blocks' powers were rolled back by whole samples: the sum's peak lies at the
        # first block's epoch less the mean of what the rounding left, which is added back
        # (B3I at 25 Msps, 10 blocks: the estimate had been the middle block's, -0.14
        # sample)
        j = np.arange(n_noncoh)
        left = float(np.mean(drift[ii] * j - np.round(drift[ii] * j)))
        # and within a coherent block the code Doppler moves the epoch too: the block's
        # correlation peaks at its middle's (n_coh 2 at 3 kHz: -0.29 sample without this)
        within = 0.5 * dopplers[ii] / sig.carrier_hz * blk
        x = fine_code_phase(power[ii], kk, q, walk, lag) + left + within
        # (in [-1/2, n_per - 1/2), its documented range: B3I at 25 Msps with the epoch at
        # -0.45 sample had come out 24999.551, and ingest started a code period late)
        n_per = power[ii].size
        return float((x + 0.5) % n_per - 0.5)

    alt = tuple((f, kk, mm, fine_at(ii, kk)) for ii, f, kk, mm in
                _local_peaks(metric_grid, g, i, k, dopplers)) if m > g else ()
    fine = fine_at(i, int(k))
    return Acquisition(prn, float(dopplers[i]), int(k), m, g, m > g, alt, fine)


def fine_code_phase(row, k, samples_per_chip, edge_walk_samples=None, replica_lag=None):
    """The code phase between the samples, from the peak cell k of one Doppler's row of
    powers (n_per,) and its two neighbours (circular).

    The correlation of a chip-rate code is a triangle one chip (q samples) to each side of
    the epoch; sampled at a delay delta (samples) from cell k, the amplitudes a(k - 1),
    a(k), a(k + 1) (the noise's mean power, the row's median, taken off) give
    delta = (a+ - a-) / (2 (a0 - min(a+, a-))), exact for the triangle (q > 1.5) and within
    [-1/2, 1/2]. That needs the chip edges to fall at every phase of the sample grid over
    the integration. Where they do not, at a whole number of samples a chip or within
    about 1 / n_chips of one (an unfiltered signal: edge_walk_samples, how far the edges
    move through the grid over the integration, below 1), the sampled correlation does not
    change while the epoch moves through a sample: the one whose end is where the replica's
    chips start (sample n holds the chip that started at or before it), and the estimate is
    its middle, k + replica_lag - 1/2, replica_lag the mean delay (samples) from the
    replica's chip edges to their first samples (0 at a whole q, where the cell is the epoch
    rounded up; just under 1 just above a whole q, where it is a sample less).
    edge_walk_samples None: the rate's own, infinite unless q is whole (to 1e-9)."""
    n = row.size
    noise = float(np.median(row))
    a_m, a0, a_p = (np.sqrt(max(float(row[(k + d) % n]) - noise, 0.0)) for d in (-1, 0, 1))
    q = float(samples_per_chip)
    whole = abs(q - round(q)) < 1e-9
    walk = (0.0 if whole else np.inf) if edge_walk_samples is None \
        else float(edge_walk_samples)
    if replica_lag is None:  # (a whole q: the chips start on their edges; else on average
        replica_lag = 0.0 if whole else 0.5  # half a sample after them)
    if walk < 1.0:
        return k + float(replica_lag) - 0.5
    den = 2.0 * (a0 - min(a_m, a_p))
    delta = (a_p - a_m) / den if den > 0 else 0.0
    # (the replica's chips start replica_lag after their edges: 1/2 on average where the
    # edges cover the grid, not near a whole q, where the cell is offset by the difference:
    # +0.34, -0.38, -0.29 sample at 16.3676, 4.0923, 4.0925 Msps before it was added)
    return k + float(np.clip(delta, -0.5, 0.5)) + (float(replica_lag) - 0.5)


def _local_peaks(grid, g, i0, k0, dopplers, n_max=8):
    """Up to n_max further cells above g, in decreasing metric, each at least a Doppler bin
    or 2 code samples (circular) from the best one and from each other: (Doppler index,
    Doppler, code phase, metric) each."""
    n_per = grid.shape[1]
    over = np.flatnonzero(grid.ravel() > g)
    order = over[np.argsort(-grid.ravel()[over])]
    picked, out = [(i0, k0)], []
    for c in order:
        i, k = divmod(int(c), n_per)
        if all(abs(i - a) > 1 or min((k - b) % n_per, (b - k) % n_per) > 2
               for a, b in picked):
            picked.append((i, k))
            out.append((i, float(dopplers[i]), k, float(grid[i, k])))
            if len(out) == n_max:
                break
    return tuple(out)


def _replica(signal, fs_hz, r):
    """One code period of acquisition r's replica: its code at its phase, its Doppler."""
    n = int(round(fs_hz * get(signal).code_period_s))
    t = np.arange(n) / fs_hz
    c = np.roll(sampled_code(signal, r.prn, fs_hz, n).astype(float), r.code_phase_samples)
    return c * np.exp(2j * np.pi * r.doppler_hz * t)


def _rho2(ra, rb):
    return float(np.abs(np.vdot(rb, ra) / ra.size) ** 2)


def cross_correlation(signal, fs_hz, a, b):
    """|rho|^2 of two acquisitions' replicas over one code period: the power that satellite
    a, at unit amplitude with its code phase and Doppler, puts into b's replica at b's cell,
    relative to a's own peak (Gold codes: at most (65/1023)^2 for C/A at equal Doppler)."""
    return _rho2(_replica(signal, fs_hz, a), _replica(signal, fs_hz, b))


def acquire(samples, fs_hz, signal, prns=None, xcorr_margin=2.0, **kw):
    """Search every PRN; returns the detected ones sorted by metric (and all results).

    A strong satellite's code leaks into the other PRNs' grids at the level of the codes'
    cross-correlation (C/A: -24 dB at equal Doppler, up to about -18 dB at others), which
    crosses the noise threshold from about 55 dB-Hz. So, strongest first, a detection is
    kept only if one of its grid's peaks (the best, then the next local ones) still crosses
    the threshold with ``xcorr_margin`` (3 dB) times the power that the satellites already
    kept put into that cell taken away: metric - margin sum_a |rho_a|^2 (metric_a - 1) >
    threshold (``cross_correlation``); the detection is then that peak. A real satellite
    can still be lost when it is within a few dB of the images of stronger ones in every
    cell (e.g. 16-18 dB below six satellites at 58 dB-Hz). ``xcorr_margin`` = 0 keeps
    every detection as searched."""
    sig = get(signal)
    prns = sig.prns if prns is None else list(prns)
    if not prns:
        raise ValueError("prns is empty: name the PRNs to search, or None for all of the "
                         f"signal's ({signal})")
    res = [search(samples, fs_hz, signal, p, **kw) for p in prns]
    found, kept = [], []  # the kept detections and their replicas (`cross_correlation`)
    for r in sorted((r for r in res if r.detected), key=lambda r: -r.metric):
        for f, k, m, fine in ((r.doppler_hz, r.code_phase_samples, r.metric,
                               r.code_phase_fine_samples),) + r.alternatives:
            c = dataclasses.replace(r, doppler_hz=f, code_phase_samples=k, metric=m,
                                    code_phase_fine_samples=fine)
            rc = _replica(signal, fs_hz, c)
            leak = sum(_rho2(ra, rc) * (a.metric - 1) for a, ra in zip(found, kept))
            if m - xcorr_margin * leak > r.threshold:
                found.append(c)
                kept.append(rc)
                break
    found.sort(key=lambda r: -r.metric)
    return found, res
