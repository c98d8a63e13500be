"""Fused IF synthesis and correlation (first version): one satellite seen by one receiver,
a direct path plus a scattered path plus noise, correlated early/prompt/late against a
replica, one code period (block) at a time, without ever holding the samples.

Model of sample n of block m (t = n / fs from the block start), complex baseband:

    s[n] = b_m [ c(tau_d(t)) e^{j theta_d(t)} + a_m c(tau_s(t)) e^{j theta_s(t)} ] + w[n]

    tau_d(t) = code0_d + rate_d t (chips), theta_d(t) = 2 pi (ph0_d + f_d t + fdot_d t^2 / 2)
    tau_s, theta_s: the same with the scattered path's excess delay and Doppler offset
    w: complex noise of variance fs / (C/N0) per sample (unit direct amplitude)

and the outputs E, P, L = (1/N) sum_n s[n] c(tau_r(t) + {+d, 0, -d}) e^{-j theta_r(t)}.
Block parameters are float64 arrays over blocks (the trajectory reduced to one row per
code period); phases are re-anchored at each block start in float64.

Noise is counter-based: a 64-bit block key (SplitMix64 of the 32-bit seed and channel and the
absolute block index) starts a Weyl sequence of counters, key + (k + 1) gamma for sample k,
and each counter's SplitMix64 hash gives four 16-bit uniforms; each component is the sum of two,
scaled to the variance. No two blocks' counters meet (a test checks a minute of two
channels exactly), and the noise is the same for any thread count or chunking.
``correlate_numpy`` is the plain-numpy twin of ``correlate``; tests hold them together.
``block0`` is the absolute index of the first block passed, so that the noise of a block
does not depend on how a recording is cut into calls.
Techniques from ../shared/PERFORMANCE.md and beyond it:
- residual phasors (the signal's phase less the replica's; the noise not rotated: the same
  distribution for white circular noise);
- float32 inside sub-blocks of SUB samples, every phase re-anchored in float64 at each
  sub-block's start: eight samples per 256-bit vector;
- one sincos a sample: a polynomial of the half angle, squared (no quadrant logic); the
  scattered path is the direct phasor times a rotation table built once per block;
- one 64-bit hash a sample for the noise (four 16-bit uniforms);
- a code table four periods long, indexed without modulo.
The float32 work costs about 2e-7 of the unit correlation peak against the float64 twins,
except where a sample falls just below a chip edge, within about a float32 step of
the sub-block's code offset (3.8e-6 chip at 4 samples a chip, 1.5e-5 at 2, 1.2e-4 at 0.2): the
kernel takes the later chip for it. At a whole number of samples a chip with a static code
phase every edge sample of a block flips together (P 1.00 against 0.75 at 1e-6 chip;
docs/signals.md).
"""

from __future__ import annotations

import math

import numpy as np

from .kernels import HAVE_NUMBA

#: samples per sub-block: the compiled kernels re-anchor every phase in float64 at each
#: sub-block's start and work in float32 inside it. A code phase's float32 offset then
#: spans at most SUB * chips-per-sample (256 chips at 2 samples a chip), so it is exact
#: to 2^-24 * 256 = 1.5e-5 chip (a sample within about that below an edge takes the
#: later chip); a carrier phase to 1e-6 cycle.
SUB = 512

#: sin(pi r) = r * sum_k S_k r^(2k) and cos(pi r) = sum_k C_k r^(2k) on |r| <= 1/2,
#: least-squares fits at 4001 Chebyshev nodes (max errors 3.4e-9 and 4.7e-8); the kernels
#: take the double angle, so sin and cos of 2 pi r are within 5e-7 (tests/test_synth.py).
SINCOS_SIN_COEFS = (3.14159258, -5.16770687, 2.55003118, -0.59804409, 0.07721817)
SINCOS_COS_COEFS = (0.99999995, -4.93479283, 4.05841131, -1.33187624, 0.21968885)

BLOCK_FIELDS = ("code0_d", "rate_d", "ph0_d", "f_d", "fdot_d", "bit", "amp_s_re", "amp_s_im",
                "code0_s", "rate_s", "ph0_s", "f_s", "code0_r", "rate_r", "ph0_r", "f_r")


GAMMA64 = 0x9E3779B97F4A7C15  # the golden-ratio Weyl increment of SplitMix64


MIN_CN0_DBHZ = -100.0  # (far below any signal; at -750 the float32 noise scale overflowed)


def _noise_sigma(name, fs_hz, cn0_dbhz):
    """The noise's 1-sigma per complex sample for a unit direct amplitude, sqrt(fs / 10^(cn0 /
    10)) (0 without cn0_dbhz, or at +inf: no noise); NaN and -inf are refused (a NaN sigma
    fails the kernels' `sigma > 0` and gave noise-free samples)."""
    if cn0_dbhz is None:
        return 0.0
    if not (math.isfinite(cn0_dbhz) or cn0_dbhz == math.inf) or cn0_dbhz < MIN_CN0_DBHZ:
        raise ValueError(f"{name}: cn0_dbhz {cn0_dbhz!r}: expected a C/N0 in dB-Hz (a number "
                         f"from {MIN_CN0_DBHZ:g}, or +inf for no noise)")
    return math.sqrt(fs_hz / 10 ** (cn0_dbhz / 10))


def _check_key(name, seed, channel, block0=0):
    """The noise key's seed and channel are 32-bit: refuse others (they were taken modulo
    2^32, so that seed 0 and 2^32 gave the same noise); block0, the first block's index, in
    [0, 2^63) (-1 had wrapped to a uint64 key in the kernel and overflowed in the twin)."""
    for what, v in (("seed", seed), ("channel", channel)):
        if int(v) != v or not 0 <= int(v) < 2 ** 32:
            raise ValueError(f"{name}: {what} {v!r}: expected an integer in [0, 2^32) (hash a "
                             "wider seed first, as fsrsim.simulate.sample_noise_seed does)")
    if int(block0) != block0 or not 0 <= int(block0) < 2 ** 63:
        raise ValueError(f"{name}: block0 {block0!r}: expected an integer in [0, 2^63)")


def mix64_numpy(z):
    """SplitMix64's finaliser (Steele, Lea & Flood 2014), uint64 -> uint64, vectorised."""
    z = np.asarray(z, np.uint64).copy()
    with np.errstate(over="ignore"):
        z ^= z >> np.uint64(30)
        z *= np.uint64(0xBF58476D1CE4E5B9)
        z ^= z >> np.uint64(27)
        z *= np.uint64(0x94D049BB133111EB)
        z ^= z >> np.uint64(31)
    return z


def _block_key_numpy(seed, channel, block):
    """The 64-bit noise key of one block: SplitMix64 of (seed, channel, absolute block)."""
    g = np.uint64(GAMMA64)
    with np.errstate(over="ignore"):
        k = mix64_numpy(np.uint64(seed) + g)
        k = mix64_numpy(k ^ (np.uint64(channel) + g + g))
        return mix64_numpy(k ^ (np.asarray(block, np.uint64) * g))


def _noise_numpy(seed, channel, block, n, sigma):
    """Complex noise of one block: sample k is SplitMix64 of the 64-bit counter key + (k + 1)
    gamma (a Weyl sequence from the block's key: no two blocks' counters meet, unlike
    32-bit counters, which a minute of 20.46 Msps would fill), its 64 bits split into four
    16-bit uniforms; per component the sum of two (variance sigma^2 / 2)."""
    key = _block_key_numpy(seed, channel, block)
    with np.errstate(over="ignore"):
        z = mix64_numpy(key + (np.arange(1, n + 1, dtype=np.uint64) * np.uint64(GAMMA64)))
    u = [((z >> np.uint64(16 * i)) & np.uint64(0xFFFF)).astype(np.float64) / 65536.0
         + 0.5 / 65536.0 for i in range(4)]
    s = sigma * math.sqrt(3.0)  # Var(u1 + u2 - 1) = 1/6; times 6 * sigma^2 / 2 -> sigma^2/2
    return s * (u[0] + u[1] - 1.0) + 1j * s * (u[2] + u[3] - 1.0)


def correlate_numpy(code, fs_hz, n_per_block, blocks, spacing_chips=0.5, cn0_dbhz=None,
                    seed=0, channel=0, block0=0):
    """The twin: E, P, L (n_blocks, 3) complex128 with whole-array numpy per block.

    code: bipolar float (L,); blocks: (n_blocks, 16) float64 in BLOCK_FIELDS order.
    """
    L = code.size
    t = np.arange(n_per_block) / fs_hz
    sigma = _noise_sigma("correlate_numpy", fs_hz, cn0_dbhz)
    _check_key("correlate_numpy", seed, channel)
    out = np.empty((blocks.shape[0], 3), np.complex128)
    for m, p in enumerate(blocks):
        (c0d, rd, p0d, fd, fdd, bit, ar, ai, c0s, rs, p0s, fs_, c0r, rr, p0r, fr) = p

        def c(tau):
            return code[np.floor(tau).astype(np.int64) % L]

        # residual phasors: the signal's phase less the replica's (the replica's carrier
        # wipe-off folded in); white circular noise is added after it, which has the same
        # distribution as rotating it (PERFORMANCE.md section 2)
        dth_d = 2 * np.pi * (p0d - p0r + (fd - fr) * t + 0.5 * fdd * t * t)
        dth_s = 2 * np.pi * (p0s - p0r + (fs_ - fr) * t + 0.5 * fdd * t * t)
        x = bit * (c(c0d + rd * t) * np.exp(1j * dth_d)
                   + (ar + 1j * ai) * c(c0s + rs * t) * np.exp(1j * dth_s))
        if sigma:
            x = x + _noise_numpy(seed, channel, block0 + m, n_per_block, sigma)
        tau_r = c0r + rr * t
        for j, d in enumerate((spacing_chips, 0.0, -spacing_chips)):
            out[m, j] = np.sum(x * c(tau_r + d)) / n_per_block
    return out


def synthesize_numpy(code, fs_hz, n_per_block, blocks, cn0_dbhz=None, seed=0, channel=0,
                     block0=0, period_signs=None):
    """The twin of ``synthesize``: complex baseband samples (n_blocks * n_per_block,)
    complex64 of the model above (direct + scattered path + noise; no replica)."""
    L = code.size
    t = np.arange(n_per_block) / fs_hz
    sigma = _noise_sigma("synthesize_numpy", fs_hz, cn0_dbhz)
    _check_key("synthesize_numpy", seed, channel)
    signs = _period_signs("synthesize_numpy", blocks, period_signs)
    out = np.empty(blocks.shape[0] * n_per_block, np.complex64)
    for m, p in enumerate(blocks):
        c0d, rd, p0d, fd, fdd, bit, ar, ai, c0s, rs, p0s, fs_ = p[:12]

        def c(tau):
            return code[np.floor(tau).astype(np.int64) % L]

        def sign(tau):  # the sign of the code period tau lies in (relative to c0d's)
            rel = np.floor(tau / L) - np.floor(c0d / L)
            return signs[m][np.clip(rel, -1, 1).astype(np.int64) + 1]

        th_d = 2 * np.pi * (p0d + fd * t + 0.5 * fdd * t * t)
        th_s = 2 * np.pi * (p0s + fs_ * t + 0.5 * fdd * t * t)
        td, ts = c0d + rd * t, c0s + rs * t
        x = (sign(td) * c(td) * np.exp(1j * th_d)
             + (ar + 1j * ai) * sign(ts) * c(ts) * np.exp(1j * th_s))
        if sigma:
            x = x + _noise_numpy(seed, channel, block0 + m, n_per_block, sigma)
        out[m * n_per_block:(m + 1) * n_per_block] = x
    return out


def correlate_samples_numpy(samples, fs_hz, code, replica, spacing_chips=0.5):
    """The twin of ``correlate_samples``: E, P, L of one block of recorded samples.

    samples: complex (n,); replica: (code phase at the block's first sample in chips, chip
    rate in chips/s, carrier phase in cycles, carrier frequency in Hz)."""
    c0, rate, ph0, f = replica
    L = code.size
    t = np.arange(samples.size) / fs_hz
    x = samples * np.exp(-2j * np.pi * (ph0 + f * t))
    tau = c0 + rate * t
    return np.array([np.sum(x * code[np.floor(tau + d).astype(np.int64) % L])
                     for d in (spacing_chips, 0.0, -spacing_chips)]) / samples.size


if HAVE_NUMBA:
    import numba

    @numba.njit(cache=True, inline="always")
    def _mix64(z):
        """SplitMix64's finaliser on uint64 (wrapping multiplies), as mix64_numpy."""
        z = z ^ (z >> np.uint64(30))
        z = z * np.uint64(0xBF58476D1CE4E5B9)
        z = z ^ (z >> np.uint64(27))
        z = z * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))

    # fastmath: lets LLVM reassociate the sums of the inner loops, without which nothing
    # vectorises (measured: ~25 Msps without, several times that with)
    _fast = dict(cache=True, error_model="numpy", fastmath=True)
    _par = dict(_fast, parallel=True)
    _f32 = np.float32
    _PS = SINCOS_SIN_COEFS
    _PC = SINCOS_COS_COEFS

    @numba.njit(cache=True, inline="always", fastmath=True)
    def _sincos2pi_f32(x):
        """sin and cos of 2 pi x (x float32 cycles): r = x - round(x) in [-0.5, 0.5],
        sin(pi r) and cos(pi r) by the minimax-fitted polynomials SINCOS_*_COEFS, then
        the double angle (no quadrant selection). Error below 5e-7 (a test)."""
        r = x - _f32(np.floor(x + _f32(0.5)))
        u = r * r
        s = r * (_f32(_PS[0]) + u * (_f32(_PS[1]) + u * (_f32(_PS[2]) + u * (
            _f32(_PS[3]) + u * _f32(_PS[4])))))
        c = _f32(_PC[0]) + u * (_f32(_PC[1]) + u * (_f32(_PC[2]) + u * (
            _f32(_PC[3]) + u * _f32(_PC[4]))))
        return _f32(2.0) * s * c, c * c - s * s

    @numba.njit(**_fast)
    def _sincos_array(x, s, c):
        for k in range(x.size):
            s[k], c[k] = _sincos2pi_f32(x[k])

    @numba.njit(cache=True, inline="always", fastmath=True)
    def _noise64(x, s3):
        """Counter-based complex noise of one sample: SplitMix64 of its 64-bit counter x (the
        block's key plus (k + 1) gamma), the four 16-bit quarters as uniforms; per
        component the sum of two, each uniform centred in its cell."""
        z = _mix64(x)
        inv16 = _f32(1.0 / 65536.0)
        m16 = np.uint64(0xFFFF)
        u0 = _f32(np.uint32(z & m16))
        u1 = _f32(np.uint32((z >> np.uint64(16)) & m16))
        u2 = _f32(np.uint32((z >> np.uint64(32)) & m16))
        u3 = _f32(np.uint32(z >> np.uint64(48)))
        return (s3 * ((u0 + u1) * inv16 - _f32(1.0) + inv16),
                s3 * ((u2 + u3) * inv16 - _f32(1.0) + inv16))

    @numba.njit(cache=True, inline="always")
    def _block_key(seed, channel, block):
        """The 64-bit noise key of one block, as _block_key_numpy."""
        g = np.uint64(GAMMA64)
        k = _mix64(np.uint64(seed) + g)
        k = _mix64(k ^ (np.uint64(channel) + g + g))
        return _mix64(k ^ (np.uint64(block) * g))

    @numba.njit(cache=True, inline="always", fastmath=True)
    def _rotation(dls, rot_re, rot_im):
        """rot[j] = exp(2 pi i dls j), j < SUB: the scattered path's phasor relative to the
        direct one over a sub-block (their phases differ by a linear term: the Doppler
        rate is common); the argument reduced in float64, the sincos in float32."""
        for j in range(rot_re.size):
            a = dls * j
            rot_im[j], rot_re[j] = _sincos2pi_f32(_f32(a - math.floor(a)))

    @numba.njit(cache=True, inline="always")
    def _anchor(tau, off):
        """Integer and float32 fractional part of a float64 code phase (plus ``off``)."""
        b = math.floor(tau)
        return np.int32(b) - np.int32(off), _f32(tau - b) + _f32(off)

    @numba.njit(**_par)
    def _correlate_kernel(code3, L, fs_hz, n, blocks, spacing, sigma, seed, channel, block0,
                          out):
        """code3: the code four times over in float32 (index floor(tau) + L < 3 L + 2, no
        modulo; c0 folded into [0, L), and one block spans at most one period plus a
        chip). Blocks run in parallel (open-loop replica); the counter-based noise makes
        the result the same for any number of threads.

        Each block is cut into sub-blocks of SUB samples. At a sub-block's start every
        phase is re-anchored in float64 (code phases split into an integer and a float32
        fraction, carrier phases wrapped to one cycle); inside it everything is float32,
        eight samples per 256-bit vector. The scattered path's phasor is the direct one
        times a per-block rotation table and a per-sub-block anchor, which saves one
        sincos a sample. Sums are float32 within a sub-block and float64 across."""
        inv_n = 1.0 / n
        s3 = _f32(sigma * math.sqrt(3.0))
        dt = 1.0 / fs_hz
        sp = _f32(spacing)
        for m in numba.prange(blocks.shape[0]):
            c0d, rd, p0d, fd, fdd = blocks[m, 0], blocks[m, 1], blocks[m, 2], blocks[m, 3], \
                blocks[m, 4]
            bit, ar, ai = blocks[m, 5], blocks[m, 6], blocks[m, 7]
            c0s, rs, p0s, fs_ = blocks[m, 8], blocks[m, 9], blocks[m, 10], blocks[m, 11]
            c0r, rr, p0r, fr = blocks[m, 12], blocks[m, 13], blocks[m, 14], blocks[m, 15]
            # code phases at the block start folded into [0, L) (the same chips)
            c0d -= L * math.floor(c0d / L)
            c0s -= L * math.floor(c0s / L)
            c0r -= L * math.floor(c0r / L)
            dp_d, df_d = p0d - p0r, fd - fr  # residual phasor: the signal's less the replica's
            dls = (fs_ - fd) * dt
            rot_re = np.empty(SUB, np.float32)
            rot_im = np.empty(SUB, np.float32)
            _rotation(dls, rot_re, rot_im)
            kb = _block_key(seed, channel, block0 + m)
            gam = np.uint64(GAMMA64)
            bd = _f32(bit)
            rdd, rss, rrr = _f32(rd * dt), _f32(rs * dt), _f32(rr * dt)
            bq = _f32(0.5 * fdd * dt * dt)
            E_re = E_im = P_re = P_im = L_re = L_im = 0.0
            for j0 in range(0, n, SUB):
                jn = min(SUB, n - j0)
                t0 = j0 * dt
                ph = dp_d + df_d * t0 + 0.5 * fdd * t0 * t0
                ph32 = _f32(ph - math.floor(ph))
                ad = _f32((df_d + fdd * t0) * dt)
                da = (p0s - p0d) + dls * j0
                da = 2.0 * math.pi * (da - math.floor(da))
                ca, sa = math.cos(da), math.sin(da)
                w0r = _f32(bit * (ar * ca - ai * sa))
                w0i = _f32(bit * (ar * sa + ai * ca))
                id0, fd0 = _anchor(c0d + rd * t0 + L, 0.0)
                is0, fs0 = _anchor(c0s + rs * t0 + L, 0.0)
                ir0, fr0 = _anchor(c0r + rr * t0 + L, 2.0)  # +2: E/L indices stay >= 0
                x0 = kb + np.uint64(j0 + 1) * gam  # sample j0's counter
                e_re = e_im = p_re = p_im = l_re = l_im = _f32(0.0)
                for j in range(jn):
                    jf = _f32(j)
                    sd, cd_ = _sincos2pi_f32(ph32 + jf * (ad + bq * jf))
                    chd = code3[id0 + np.int32(fd0 + rdd * jf)]
                    chs = code3[is0 + np.int32(fs0 + rss * jf)]
                    wr = w0r * rot_re[j] - w0i * rot_im[j]
                    wi = w0r * rot_im[j] + w0i * rot_re[j]
                    ur = bd * chd + chs * wr
                    ui = chs * wi
                    xr = ur * cd_ - ui * sd
                    xi = ur * sd + ui * cd_
                    if sigma > 0.0:
                        nr, ni = _noise64(x0 + np.uint64(j) * gam, s3)
                        xr += nr
                        xi += ni
                    tau = fr0 + rrr * jf
                    ce = code3[ir0 + np.int32(tau + sp)]
                    cp = code3[ir0 + np.int32(tau)]
                    cl = code3[ir0 + np.int32(tau - sp)]
                    e_re += xr * ce
                    e_im += xi * ce
                    p_re += xr * cp
                    p_im += xi * cp
                    l_re += xr * cl
                    l_im += xi * cl
                E_re += e_re
                E_im += e_im
                P_re += p_re
                P_im += p_im
                L_re += l_re
                L_im += l_im
            out[m, 0] = complex(E_re * inv_n, E_im * inv_n)
            out[m, 1] = complex(P_re * inv_n, P_im * inv_n)
            out[m, 2] = complex(L_re * inv_n, L_im * inv_n)

    @numba.njit(**_par)
    def _synth_kernel(code3, L, fs_hz, n, blocks, signs, sigma, seed, channel, block0, amp,
                      accumulate, out):
        """The samples of _correlate_kernel's signal (absolute phases, no replica), with the
        same sub-blocks, anchors and rotation table; the signal times amp (the noise not),
        added to out when accumulate, else written. signs (n_blocks, 3): the sign of the
        code period before, of and after the direct path's at the block's start; each
        path's sample takes that of the period its code phase is in (the code table's
        index: [L, 2 L) the start's period, from 2 L the next)."""
        s3 = _f32(sigma * math.sqrt(3.0))
        dt = 1.0 / fs_hz
        L2 = np.int32(2 * L)
        for m in numba.prange(blocks.shape[0]):
            c0d, rd, p0d, fd, fdd = blocks[m, 0], blocks[m, 1], blocks[m, 2], blocks[m, 3], \
                blocks[m, 4]
            ar, ai = blocks[m, 6], blocks[m, 7]
            c0s, rs, p0s, fs_ = blocks[m, 8], blocks[m, 9], blocks[m, 10], blocks[m, 11]
            ks = math.floor(c0s / L) - math.floor(c0d / L)  # the scattered path's period
            sd0, sd1 = _f32(signs[m, 1]), _f32(signs[m, 2])
            if ks < 0:
                ss0, ss1 = _f32(signs[m, 0]), _f32(signs[m, 1])
            else:
                ss0, ss1 = _f32(signs[m, 1]), _f32(signs[m, 2])
            c0d -= L * math.floor(c0d / L)
            c0s -= L * math.floor(c0s / L)
            dls = (fs_ - fd) * dt
            rot_re = np.empty(SUB, np.float32)
            rot_im = np.empty(SUB, np.float32)
            _rotation(dls, rot_re, rot_im)
            buf_re = np.empty(SUB, np.float32)  # a sub-block's samples: stores to split
            buf_im = np.empty(SUB, np.float32)  # float32 arrays vectorise, complex ones not
            kb = _block_key(seed, channel, block0 + m)
            gam = np.uint64(GAMMA64)
            bd = _f32(amp)
            rdd, rss = _f32(rd * dt), _f32(rs * dt)
            bq = _f32(0.5 * fdd * dt * dt)
            for j0 in range(0, n, SUB):
                jn = min(SUB, n - j0)
                t0 = j0 * dt
                ph = p0d + fd * t0 + 0.5 * fdd * t0 * t0
                ph32 = _f32(ph - math.floor(ph))
                ad = _f32((fd + fdd * t0) * dt)
                da = (p0s - p0d) + dls * j0
                da = 2.0 * math.pi * (da - math.floor(da))
                ca, sa = math.cos(da), math.sin(da)
                w0r = _f32(amp * (ar * ca - ai * sa))
                w0i = _f32(amp * (ar * sa + ai * ca))
                id0, fd0 = _anchor(c0d + rd * t0 + L, 0.0)
                is0, fs0 = _anchor(c0s + rs * t0 + L, 0.0)
                x0 = kb + np.uint64(j0 + 1) * gam  # sample j0's counter
                base = m * n + j0
                for j in range(jn):
                    jf = _f32(j)
                    sd, cd_ = _sincos2pi_f32(ph32 + jf * (ad + bq * jf))
                    i_d = id0 + np.int32(fd0 + rdd * jf)
                    i_s = is0 + np.int32(fs0 + rss * jf)
                    chd = code3[i_d] * (sd0 if i_d < L2 else sd1)
                    chs = code3[i_s] * (ss0 if i_s < L2 else ss1)
                    wr = w0r * rot_re[j] - w0i * rot_im[j]
                    wi = w0r * rot_im[j] + w0i * rot_re[j]
                    ur = bd * chd + chs * wr
                    ui = chs * wi
                    xr = ur * cd_ - ui * sd
                    xi = ur * sd + ui * cd_
                    if sigma > 0.0:
                        nr, ni = _noise64(x0 + np.uint64(j) * gam, s3)
                        xr += nr
                        xi += ni
                    buf_re[j] = xr
                    buf_im[j] = xi
                if accumulate:
                    for j in range(jn):
                        out[base + j] += complex(buf_re[j], buf_im[j])
                else:
                    for j in range(jn):
                        out[base + j] = complex(buf_re[j], buf_im[j])

    @numba.njit(**_fast)
    def _corr_samples_kernel(x, fs_hz, code3, L, c0, rate, ph0, f, spacing, out):
        """E, P, L of recorded samples: float64 anchors every SUB samples, float32 inside."""
        c0 -= L * math.floor(c0 / L)
        dt = 1.0 / fs_hz
        sp = _f32(spacing)
        rrr = _f32(rate * dt)
        E_re = E_im = P_re = P_im = L_re = L_im = 0.0
        n = x.size
        for j0 in range(0, n, SUB):
            jn = min(SUB, n - j0)
            t0 = j0 * dt
            ph = ph0 + f * t0
            ph32 = _f32(ph - math.floor(ph))
            ad = _f32(f * dt)
            ir0, fr0 = _anchor(c0 + rate * t0 + L, 2.0)
            e_re = e_im = p_re = p_im = l_re = l_im = _f32(0.0)
            for j in range(jn):
                jf = _f32(j)
                sn, cs = _sincos2pi_f32(ph32 + ad * jf)
                v = x[j0 + j]
                xr = v.real * cs + v.imag * sn
                xi = v.imag * cs - v.real * sn
                tau = fr0 + rrr * jf
                ce = code3[ir0 + np.int32(tau + sp)]
                cp = code3[ir0 + np.int32(tau)]
                cl = code3[ir0 + np.int32(tau - sp)]
                e_re += xr * ce
                e_im += xi * ce
                p_re += xr * cp
                p_im += xi * cp
                l_re += xr * cl
                l_im += xi * cl
            E_re += e_re
            E_im += e_im
            P_re += p_re
            P_im += p_im
            L_re += l_re
            L_im += l_im
        out[0] = complex(E_re / n, E_im / n)
        out[1] = complex(P_re / n, P_im / n)
        out[2] = complex(L_re / n, L_im / n)


def sincos2pi_numpy(x):
    """The twin of ``sincos2pi``: the same polynomials in numpy (float32)."""
    x = np.asarray(x, np.float32)
    r = x - np.floor(x + np.float32(0.5))
    u = r * r
    s = r * np.polyval(np.asarray(SINCOS_SIN_COEFS[::-1], np.float32), u)
    c = np.polyval(np.asarray(SINCOS_COS_COEFS[::-1], np.float32), u)
    return np.float32(2.0) * s * c, c * c - s * s


def sincos2pi(x):
    """sin(2 pi x), cos(2 pi x) in float32 by the kernels' polynomial (x in cycles)."""
    if not HAVE_NUMBA:
        return sincos2pi_numpy(x)
    x = np.ascontiguousarray(x, np.float32).ravel()
    s, c = np.empty_like(x), np.empty_like(x)
    _sincos_array(x, s, c)
    return s, c


def _period_signs(name, blocks, period_signs):
    """(n_blocks, 3) float64: the data-bit and secondary-code sign of the code period
    before, of, and after the one the direct path is in at each block's start (default:
    the block's ``bit`` for all three, one sign a block)."""
    b = np.asarray(blocks, np.float64)
    if period_signs is None:
        return np.ascontiguousarray(np.repeat(b[:, 5:6], 3, axis=1))
    ps = np.ascontiguousarray(period_signs, np.float64)
    if ps.shape != (b.shape[0], 3) or not np.all(np.isfinite(ps)):
        raise ValueError(f"{name}: period_signs must be finite ({b.shape[0]}, 3), found "
                         f"{ps.shape}")
    return ps


def _check_blocks(name, code, fs_hz, n_per_block, blocks, rate_cols):
    """The kernels index their code table without bounds checks: refuse what would leave
    it (non-finite parameters, a code rate <= 0, a block longer than a period plus a chip)."""
    c = np.asarray(code)
    if c.ndim != 1 or c.size == 0 or not np.all(np.abs(c) == 1):
        hint = (" (0/1 logic chips: use codes.bipolar, not codes.chips)"
                if c.size and np.all((c == 0) | (c == 1)) else "")
        raise ValueError(f"{name}: code must be a 1-D array of +-1 chips{hint}, found "
                         f"shape {c.shape}" + (f", values {np.unique(c)[:4].tolist()}"
                                               if c.size else ""))
    b = np.asarray(blocks, np.float64)
    if int(n_per_block) != n_per_block or n_per_block < 1:
        raise ValueError(f"{name}: n_per_block {n_per_block!r}: expected a whole number of "
                         "samples, at least 1")
    if b.ndim != 2 or b.shape[1] != 16:
        raise ValueError(f"{name}: blocks must be (n_blocks, 16), found {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"{name}: non-finite block parameters (rows "
                         f"{np.flatnonzero(~np.isfinite(b).all(axis=1))[:5].tolist()})")
    rates = b[:, rate_cols]
    if b.shape[0] and (rates.min() <= 0 or
                       n_per_block * rates.max() / fs_hz > np.asarray(code).size + 1):
        raise ValueError(f"{name}: code rates must be > 0 and a block of {n_per_block} "
                         f"samples at most one code period plus a chip; found rates "
                         f"{rates.min():g}..{rates.max():g} chips/s at {fs_hz:g} Hz")
    return b


def code_table(code):
    """The compiled kernels' code table: the bipolar code four times over, float32."""
    return np.ascontiguousarray(np.tile(np.asarray(code, np.float32), 4))


def correlate(code, fs_hz, n_per_block, blocks, spacing_chips=0.5, cn0_dbhz=None, seed=0,
              channel=0, block0=0):
    """E, P, L per block (compiled; the numpy twin without numba). See the module docstring."""
    sigma = _noise_sigma("correlate", fs_hz, cn0_dbhz)
    _check_key("correlate", seed, channel, block0)
    if not 0.0 <= spacing_chips <= 1.5:
        raise ValueError(f"correlate: spacing_chips {spacing_chips} outside [0, 1.5]")
    blocks = _check_blocks("correlate", code, fs_hz, n_per_block, blocks, [1, 9, 13])
    if not HAVE_NUMBA:  # (the same checks first: one rule for both paths)
        return correlate_numpy(code, fs_hz, n_per_block, blocks, spacing_chips, cn0_dbhz,
                               seed, channel, block0)
    out = np.empty((blocks.shape[0], 3), np.complex128)
    code = np.asarray(code)
    _correlate_kernel(code_table(code), float(code.size), float(fs_hz),
                      int(n_per_block),
                      np.ascontiguousarray(blocks, np.float64), float(spacing_chips), sigma,
                      int(seed), int(channel), int(block0), out)
    return out


def static_blocks(n_blocks, code_length, chip_rate_hz, fs_hz, code0_chips=0.0, doppler_hz=0.0,
                  phase0_cycles=0.0, bits=None, scatter_amp=0.0, scatter_delay_chips=0.0,
                  scatter_doppler_hz=0.0, replica_code_error_chips=0.0,
                  replica_doppler_error_hz=0.0):
    """Block parameters of a constant-Doppler signal and a replica with constant errors
    (code Doppler neglected). For tests and benchmarks; fs * code period must be whole."""
    T = code_length / chip_rate_hz
    m = np.arange(n_blocks)
    b = np.ones(n_blocks) if bits is None else np.asarray(bits, float)
    rate = chip_rate_hz  # code Doppler neglected in this helper
    blocks = np.zeros((n_blocks, 16))
    blocks[:, 0] = code0_chips  # one block is one code period: the same phase each block
    blocks[:, 1] = rate
    blocks[:, 2] = (phase0_cycles + doppler_hz * T * m) % 1.0
    blocks[:, 3] = doppler_hz
    blocks[:, 5] = b
    blocks[:, 6] = np.real(scatter_amp)
    blocks[:, 7] = np.imag(scatter_amp)
    blocks[:, 8] = code0_chips - scatter_delay_chips
    blocks[:, 9] = rate
    blocks[:, 10] = (phase0_cycles + (doppler_hz + scatter_doppler_hz) * T * m) % 1.0
    blocks[:, 11] = doppler_hz + scatter_doppler_hz
    blocks[:, 12] = code0_chips + replica_code_error_chips
    blocks[:, 13] = rate
    blocks[:, 14] = (phase0_cycles + (doppler_hz + replica_doppler_error_hz) * T * m) % 1.0
    blocks[:, 15] = doppler_hz + replica_doppler_error_hz
    return blocks


def synthesize(code, fs_hz, n_per_block, blocks, cn0_dbhz=None, seed=0, channel=0, block0=0,
               amplitude=1.0, out=None, period_signs=None):
    """Complex baseband samples (n_blocks * n_per_block,) complex64 of the direct and the
    scattered path plus noise (compiled; the numpy twin without numba). Call it block range
    by block range (``block0`` the first block's absolute index) to stream a long file.

    amplitude scales the signal (not the noise, whose variance fs / 10^(cn0/10) is that of a
    unit direct amplitude); out (complex64, contiguous, the right size): the samples are
    added to it and it is returned (several satellites into one receiver's samples).
    period_signs (n_blocks, 3): the data-bit and secondary-code sign of the code period
    before, of and after the one the direct path is in at each block's start; each path's
    samples then change sign where its own code phase crosses an epoch, as a satellite's
    do (``fsr record``). Default: the block's ``bit`` over the whole block."""
    sigma = _noise_sigma("synthesize", fs_hz, cn0_dbhz)
    _check_key("synthesize", seed, channel, block0)
    code = np.asarray(code)
    blocks = _check_blocks("synthesize", code, fs_hz, n_per_block, blocks, [1, 9])
    signs = _period_signs("synthesize", blocks, period_signs)
    if not (np.isrealobj(amplitude) and np.isfinite(amplitude)):
        raise ValueError(f"synthesize: amplitude {amplitude!r}: expected a finite real scale "
                         "(a complex path gain goes in the blocks' scattered amplitude)")
    if period_signs is not None and np.any((blocks[:, 8] > blocks[:, 0] + 1e-9)
                                           & ((blocks[:, 6] != 0) | (blocks[:, 7] != 0))):
        # (the kernel takes the scattered path's epoch signs as a delayed path's: one ahead
        # of the direct path across an epoch had the wrong period's sign)
        raise ValueError("synthesize: with period_signs the scattered path must not lead the "
                         "direct one (blocks[:, 8] <= blocks[:, 0]): a forward-scattered path "
                         "is delayed")
    n_out = blocks.shape[0] * int(n_per_block)
    if out is not None and (out.dtype != np.complex64 or out.shape != (n_out,)
                            or not out.flags.c_contiguous):
        raise ValueError(f"synthesize: out must be a contiguous complex64 ({n_out},) array")
    if not HAVE_NUMBA:
        x = synthesize_numpy(code, fs_hz, n_per_block, blocks, None, seed, channel, block0,
                             period_signs)
        x *= np.complex64(amplitude)
        if cn0_dbhz is not None:  # the noise alone (the signal scaled without it)
            n = int(n_per_block)
            for m in range(blocks.shape[0]):
                x[m * n:(m + 1) * n] += _noise_numpy(seed, channel, block0 + m, n,
                                                     sigma).astype(np.complex64)
        if out is None:
            return x
        out += x
        return out
    acc = out is not None
    if out is None:
        out = np.empty(n_out, np.complex64)
    _synth_kernel(code_table(code), float(code.size), float(fs_hz),
                  int(n_per_block), np.ascontiguousarray(blocks, np.float64), signs, sigma,
                  int(seed), int(channel), int(block0),
                  float(amplitude), acc, out)
    return out


def correlate_samples(samples, fs_hz, code, replica, spacing_chips=0.5, code3=None):
    """E, P, L (3,) complex of one block of recorded samples against a replica (compiled;
    the numpy twin without numba). code3: ``code_table(code)``, to reuse across calls. The block
    must not span more than one code period plus a chip."""
    code = np.asarray(code)
    if not (np.all(np.isfinite(replica)) and replica[1] > 0):
        raise ValueError(f"correlate_samples: replica {tuple(replica)}: expected finite "
                         "values and a code rate > 0")
    if np.size(samples) * replica[1] / fs_hz > code.size + 1:
        raise ValueError("correlate_samples: a block longer than one code period")
    if not 0.0 <= spacing_chips <= 1.5:
        raise ValueError(f"correlate_samples: spacing_chips {spacing_chips} outside [0, 1.5]")
    if not HAVE_NUMBA:  # (the same checks first: one rule for both paths)
        return correlate_samples_numpy(samples, fs_hz, code, replica, spacing_chips)
    c3 = code_table(code) if code3 is None else code3
    if c3.dtype != np.float32 or c3.shape != (4 * code.size,) or not c3.flags.c_contiguous:
        raise ValueError("correlate_samples: code3 must be synth.code_table(code)")
    out = np.empty(3, np.complex128)
    c0, rate, ph0, f = (float(v) for v in replica)
    _corr_samples_kernel(np.ascontiguousarray(samples, np.complex64), float(fs_hz), c3,
                         float(code.size), c0, rate, ph0, f, float(spacing_chips), out)
    return out
