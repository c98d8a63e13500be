"""`fsr ingest`: recordings (one per receiver) -> a correlations file (DESIGN.md section 5).

Per recording: acquisition of every PRN of the signal, then tracking of each one found
(``fsrsim.tracking``; each channel's recording cut into blocks of one code period from its
acquired code epoch, `_EpochBlocks`, the replica correlated against the samples by
``fsrsim.synth.correlate_samples``). The prompt of each (satellite, receiver) pair is
normalised to a direct amplitude of 1 (its rms less the noise power the C/N0 gives,
`direct_amplitude`); C/N0 from the tracking's estimator (`tracking.cn0_quadrature`, on the
prompt with BeiDou's NH20 wiped off) when it has a whole window (`LoopConfig.cn0_window_ms`, 1 s)
after pull-in, bit sync and PLL settling (about 1.6 s of recording), else from the coarse
acquisition metric (metric - 1 = C/N0 T for one coherent code period; biased low by up to
about 2 dB by the grid's Doppler and code-phase quantisation).

The file's intervals start where every channel's track has settled: 100 ms after its
whole-bit coherent stage began, with the phase-lock detector holding (the pull-in before it
is a transient that a detector would take for a signature); t_s stays in seconds from the
recordings' first sample. Only the channels that settled within 1 s of the first one set
the start; a channel that settles later, or never, is written as not valid. When no
channel settles at all (a record under about 1 s, or no track reaching whole bits), every
interval of every tracked channel is kept, the pull-in's transient included.

Stations (TOML): ``[[receiver]]`` tables, one per recording in the order given, with ``id``
and ``pos_m``; optional ``[[transmitter]]`` tables with ``id`` (e.g. ``G29``, ``C32``) and
``pos_m`` for satellites whose positions are known (others are written as NaN).
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path

import numpy as np

from fsrsim import codes, signals, synth, tracking
from fsrsim.acquisition import acquire, search

from . import config as cfgmod
from . import h5io
from .recordings import open_samples, sample_warnings

PREFIX = {"gps-l1ca": "G", "bds-b1i": "C", "bds-b3i": "C"}


def sat_ids(signal):
    """The ids of every satellite of a signal (`sat_id`)."""
    return {sat_id(signal, p) for p in signals.get(signal).prns}


def sat_id(signal, prn):
    """The transmitter id ingest gives a satellite (G05, C30): stations.toml's ids."""
    return f"{PREFIX[signal]}{int(prn):02d}"


SAT_RANGE_M = (1.5e7, 5e7)  # a GNSS satellite's range from a receiver on the ground (MEO
# about 2e7 to 2.6e7 m, GEO and IGSO about 3.6e7 to 4.1e7)


def station_warnings(path, rx, tx_known):
    """Satellites of a stations file whose position cannot be a GNSS satellite's seen from
    the first receiver: a range outside SAT_RANGE_M (ECEF given in km, a review: "inside
    the Earth", silently) or below its horizon (swapped latitude and longitude)."""
    if not rx:
        return []
    o = np.asarray(rx[0]["pos_m"], float)
    out = []
    for tid, (pos, _, _) in tx_known.items():
        d = np.asarray(pos, float) - o
        r = float(np.linalg.norm(d))
        if not np.isfinite(r):
            continue
        if not SAT_RANGE_M[0] <= r <= SAT_RANGE_M[1]:
            out.append(f"{path}: {tid} is {r / 1e3:.4g} km from {rx[0]['id']}, no GNSS "
                       f"satellite's range ({SAT_RANGE_M[0] / 1e3:g} to "
                       f"{SAT_RANGE_M[1] / 1e3:g} km): are its coordinates in m?")
        elif d[2] < 0:
            out.append(f"{path}: {tid} is below {rx[0]['id']}'s horizon (elevation "
                       f"{np.degrees(np.arcsin(d[2] / r)):.1f} deg): not in view; are the "
                       "receivers' lla (latitude, longitude) in that order?")
    return out


def read_stations(path, n_files, signal=None):
    """(receivers, {satellite id: (pos_m, vel_mps)}) of a stations file. signal: the ids
    must be its satellites' (`sat_id`: G05, C30)."""
    path = Path(path)
    if path.is_dir():
        raise cfgmod.ConfigError(f"{path}: is a folder, not a stations file")
    try:
        raw = tomllib.loads(path.read_text())
    except OSError as exc:
        raise cfgmod.ConfigError(f"{path}: cannot read the stations file ({exc.strerror})") \
            from None
    except UnicodeDecodeError:
        raise cfgmod.ConfigError(f"{path}: is not a text (TOML) stations file") from None
    except tomllib.TOMLDecodeError as exc:
        raise cfgmod.ConfigError(f"{path}: malformed TOML: {exc}") from None
    for t in raw:
        if t not in ("receiver", "transmitter"):
            raise cfgmod.ConfigError(f"{path}: unknown table [{t}] (known: receiver, "
                                     "transmitter)")
    for i, t in enumerate(raw.get("transmitter", [])):
        unused = [k for k in ("prn", "cn0_dbhz") if isinstance(t, dict) and k in t]
        if unused:  # a scenario's keys, which a recording's satellites do not take
            raise cfgmod.ConfigError(f"{path}: [transmitter {i}] key '{unused[0]}': not used "
                                     "by ingest (a satellite is named by its id, its C/N0 "
                                     "measured)")
    rx_sig, raw = cfgmod.pop_station_sigmas(str(path), raw, "receiver")
    tx_sig, raw = cfgmod.pop_station_sigmas(str(path), raw, "transmitter")
    # (a stations file has no [scenario] table; its pos_sigma_m were taken out above)
    kw = dict(origin_hint="a receiver given by 'lla' (the first one's is the origin)",
              also_known=(cfgmod.STATION_SIGMA.name,))
    rx = cfgmod.station_tables(str(path), raw, "receiver", required=False, **kw)
    tx = cfgmod.station_tables(str(path), raw, "transmitter", required=False, **kw)
    for tables, sig in ((rx, rx_sig), (tx, tx_sig)):
        for it, sg in zip(tables, sig):
            it["pos_sigma_m"] = sg
    if len(rx) != n_files:
        raise cfgmod.ConfigError(f"{path}: {len(rx)} [[receiver]] tables for {n_files} "
                                 "recordings (one per recording, in the same order)")
    if signal is not None:  # (another constellation's satellites are left alone: a shared
        ids = sat_ids(signal)  # stations file)
        for i, t in enumerate(tx):
            if t["id"] != t["id"].strip():  # ("C19 " had matched nothing: its satellite's
                # position NaN without a word)
                raise cfgmod.ConfigError(f"{path}: [transmitter {i}] id {t['id']!r} has "
                                         "leading or trailing spaces")
            if re.fullmatch(PREFIX[signal] + r"\d+", t["id"], re.IGNORECASE) and \
                    t["id"] not in ids:  # (G1, G38, c30; GAL11 is another system's)
                raise cfgmod.ConfigError(
                    f"{path}: [transmitter {i}] id {t['id']!r} names no {signal} satellite "
                    f"(ids as ingest gives them: {sat_id(signal, 1)} .. "
                    f"{sat_id(signal, signals.get(signal).prns[-1])})")
    return rx, {t["id"]: (t["pos_m"], t["vel_mps"], t["pos_sigma_m"]) for t in tx}


SETTLE_MS = 100
LATE_S = 1.0


def _settled(r, n_t):
    """The first block of a settled track: SETTLE_MS after the last stage (whole-bit
    coherent integration) began, from which the phase-lock detector holds for 2 SETTLE_MS
    blocks. None: never (before it, the loop's pull-in and bandwidth changes leave phase
    excursions of 0.2 rad lasting 100 ms, which a detector takes for a signature)."""
    if r.coherent_start_ms < 0:
        return None
    lk = np.asarray(r.locked[:n_t], bool)
    w = 2 * SETTLE_MS
    i0 = r.coherent_start_ms + SETTLE_MS
    if lk.size < i0 + w:
        return None
    run = np.convolve(lk[i0:].astype(int), np.ones(w, int), "valid")
    i = np.flatnonzero(run == w)
    return int(i0 + i[0]) if i.size else None


LOCK_WAIT_S = 1.5  # a channel tracked this long without settling (`_settled`) is left out


ACQUISITION_PERIODS = 10


def ingest(files, signal, fs_hz, fmt, stations, doppler_max_hz=10e3, p_fa=1e-3,
           carrier_smoothing_s=2.0, prns=None, swap_iq=False,
           acquisition_periods=ACQUISITION_PERIODS):
    """The correlations of recordings `files` (one per receiver of `stations`): per file,
    acquisition of `prns` (None: all of the signal's) on its first `acquisition_periods`
    code periods (non-coherently; 10 find GPS C/A from about 38 dB-Hz, docs/signals.md),
    then tracking of every satellite found; returns the correlations dict of `write`."""
    sig = signals.get(signal)
    rx, tx_known = read_stations(stations, len(files), signal)
    n_per = int(round(fs_hz * sig.code_period_s))
    per_rx = []
    warnings = station_warnings(stations, rx, tx_known)
    for f in files:
        x = open_samples(f, fmt, swap_iq=swap_iq)  # memory-mapped: converted as tracked
        n_blocks = x.size // n_per
        if n_blocks < 1:
            raise cfgmod.ConfigError(f"{f}: {x.size} samples, less than one code period "
                                     f"({n_per} samples)")
        head = x[: n_per * min(n_blocks, int(acquisition_periods))]
        warnings.extend(sample_warnings(head, fmt, str(f)))
        found, _ = acquire(head, fs_hz, signal, prns, doppler_max_hz=doppler_max_hz,
                           p_fa=p_fa)
        chans = {}
        for a0 in found:
            # refine the Doppler to 50 Hz before tracking: the 500 Hz grid leaves up to
            # 250 Hz, the edge of the 1 ms FLL's range
            # (its grid holds the coarse cell itself, so its peak is never the weaker; the
            # metrics of the two grids do not compare: a strong signal's own side lobes
            # raise the narrow grid's mean, and comparing them threw the refinement away
            # from about 60 dB-Hz, 180 Hz off on the bundled synthetic file)
            a = search(head, fs_hz, signal, a0.prn, doppler_max_hz=300.0,
                       doppler_step_hz=50.0, doppler_center_hz=a0.doppler_hz, p_fa=p_fa)
            code = codes.bipolar(signal, a.prn).astype(np.float64)
            # blocks from the acquired code epoch on, each cut at the next epoch of the
            # tracked replica (a sample more or less than fs Tc), so that a block holds one
            # code period and one data-bit and secondary-code chip, as a receiver's
            # integrations do (cut from sample 0, a block whose epoch lay at a fraction e
            # summed 1 - e of one chip's sign and e of the next's: up to 7 dB lost on
            # BeiDou's NH20); the epochs walk through a fixed grid at fractional rates
            k0 = int(math.ceil(a.code_phase_fine_samples - 1e-9))
            n_ch = int((x.size - k0) / (fs_hz * sig.code_period_s * (1 + 1e-4)))
            if n_ch < 1:
                warnings.append(f"{f}: {sat_id(signal, a.prn)} acquired, but the recording "
                                "holds no whole code period after its code epoch: left out")
                continue
            blk = _EpochBlocks(x, fs_hz, code, sig.code_length, k0, n_ch)
            cfg = tracking.LoopConfig(pull_in_ms=min(200, n_ch))
            # the replica's code phase at sample k0 (>= 0), from the acquisition's code
            # phase between the samples (`acquisition.fine_code_phase`: 0.06 to 0.1 sample
            # rms at 45 dB-Hz, where the whole-sample cell was 0.3 off; the DLL pulled that
            # in over about 100 ms). At a whole number of samples a chip the epoch lies
            # anywhere in the sample before the cell and the estimate is its middle: the
            # replica's chip edges fall between the samples (on them, a code Doppler of
            # either sign moved every other sample into the wrong chip: |P| 0.5 until the
            # DLL had moved it, 80 ms at 2 samples a chip)
            c0 = (k0 - a.code_phase_fine_samples) * sig.chip_rate_hz / fs_hz
            geo = signal.startswith("bds-") and a0.prn in signals.BDS_GEO_PRNS
            r = tracking.track(blk, n_ch, sig.code_period_s, sig.code_length,
                               sig.chip_rate_hz, sig.carrier_hz, a.doppler_hz, c0, cfg,
                               bit_period=2 if geo else 20, block_s=n_per / fs_hz,
                               secondary=sig.secondary_code(a0.prn))
            if n_ch * sig.code_period_s >= LOCK_WAIT_S and _settled(r, n_ch) is None:
                # acquired, never settled into a held phase lock: a false acquisition, or
                # a spectrally inverted recording (acquired at the mirrored Doppler, the
                # code loop's carrier aid then drifts the wrong way); until session 14 it
                # was written as a valid channel when no other channel settled (C/N0 -3.8
                # and 4.9 dB-Hz on inverted B3I files)
                warnings.append(
                    f"{f}: {sat_id(signal, a.prn)} acquired (Doppler {a.doppler_hz:g} Hz) but "
                    f"never phase-locked in {n_ch * sig.code_period_s:.1f} s: left out (a "
                    "false acquisition, or a spectrally inverted recording: --swap-iq)")
                continue
            nwpr = r.cn0_dbhz[np.isfinite(r.cn0_dbhz)]
            cn0 = (float(np.mean(nwpr)) if nwpr.size else  # the coarse grid's metric
                   10 * np.log10(max(a0.metric - 1.0, 1e-3) / sig.code_period_s))
            chans[sat_id(signal, a.prn)] = (r, cn0, blk.centres_s(), blk.n / fs_hz,
                                            bool(nwpr.size))
        per_rx.append((chans, min([n_blocks] + [ch[0].prompt.size for ch in chans.values()])))
    tx_id = sorted({k for chans, _ in per_rx for k in chans})
    ours = sat_ids(signal)
    lost = sorted(t for t in tx_known if t in ours and t not in tx_id)
    if lost:  # (a listed satellite had vanished without a word)
        warnings.append(f"{stations}: {', '.join(lost)} listed but acquired in no recording "
                        "(not in view, below the threshold, or not in the searched PRNs)")
    n_t = min(n for _, n in per_rx)
    # the intervals start where the channels have settled: before it the prompt is the
    # pull-in's transient, which a detector would take for a signature
    settled = {(k, t): _settled(r, n_t) for k, (chans, _) in enumerate(per_rx)
               for t, (r, *_) in chans.items()}
    firsts = [i for i in settled.values() if i is not None]
    # the channels that settled within LATE_S of the first one set the start; a later one
    # (a weak or spurious channel) would cut the record for all, so it is marked not valid
    late_blocks = int(round(LATE_S * fs_hz / n_per))
    start = max(i for i in firsts if i <= min(firsts) + late_blocks) if firsts else 0
    # kept: settled by the start; if no track settled (a record under about 1 s), all of it,
    # transient included, as tracked
    keep = {key: not firsts or (i is not None and i <= start) for key, i in settled.items()}
    prompt = np.zeros((len(tx_id), len(rx), n_t - start), np.complex64)
    early = np.zeros_like(prompt)
    late = np.zeros_like(prompt)
    valid = np.zeros((len(tx_id), len(rx)), bool)
    cn0 = np.full((len(tx_id), len(rx)), np.nan, np.float32)
    t_pair = np.full((len(tx_id), len(rx), n_t - start), np.nan)
    for k, (chans, _) in enumerate(per_rx):
        for n, tid in enumerate(tx_id):
            if tid not in chans or not keep[(k, tid)]:
                continue
            r, c, centres, durations, tracked_cn0 = chans[tid]
            t_pair[n, k] = centres[start:n_t]
            rot = (tracking.smoothed_carrier(r.doppler_hz[:n_t], durations[:n_t], start,
                                             carrier_smoothing_s)[start:]
                   if carrier_smoothing_s > 0 else 1.0)
            scale = direct_amplitude(r.prompt[start:n_t], c if tracked_cn0 else None,
                                     n_per / fs_hz)
            prompt[n, k] = r.prompt[start:n_t] * rot / scale
            early[n, k] = r.early[start:n_t] * rot / scale
            late[n, k] = r.late[start:n_t] * rot / scale
            valid[n, k] = True
            cn0[n, k] = c
    none = ((np.nan,) * 3, (np.nan,) * 3, 0.0)  # a satellite the stations file does not give
    tx_pos = np.array([tx_known.get(t, none)[0] for t in tx_id], float).reshape(-1, 3)
    tx_vel = np.array([tx_known.get(t, none)[1] for t in tx_id], float).reshape(-1, 3)
    tx_sig = np.array([tx_known.get(t, none)[2] for t in tx_id], float)
    # the common axis: uniform, fitted to the mean of the channels' own interval centres
    # (which stand apart by their code epochs, up to a code period); each pair's are
    # /correlations/t_pair_s, on which the detector times its crossing
    t_s = (h5io.pair_line(np.mean(t_pair[valid], axis=0)) if valid.any()
           else (np.arange(start, n_t) + 0.5) * sig.code_period_s)
    t_pair[~valid] = t_s
    return dict(tx_id=tx_id, rx_id=[r["id"] for r in rx],
                rx_pos_m=np.array([r["pos_m"] for r in rx], float), tx_pos_m=tx_pos,
                tx_vel_mps=tx_vel, rx_pos_sigma_m=np.array([r["pos_sigma_m"] for r in rx], float),
                tx_pos_sigma_m=tx_sig, t_pair_s=t_pair,
                t_s=t_s, prompt=prompt, early=early, late=late,
                valid=valid, cn0_dbhz=cn0, t_int_s=n_per / fs_hz,
                wavelength_m=sig.wavelength_m, signal=signal, bit_period_s=np.array(
                    [sig.bit_period_s(int(t[1:])) for t in tx_id]),
                normalization="direct_unit (rms |prompt| less the noise, from the C/N0)",
                source="recording:" + ",".join(Path(f).name for f in files),
                # how the recordings were read (/provenance; the command line alone had
                # said it, a review)
                recording_attrs=dict(sample_rate_hz=float(fs_hz), sample_format=str(fmt),
                                     swap_iq=bool(swap_iq),
                                     recording_bytes=np.array([Path(f).stat().st_size
                                                               for f in files], np.int64)),
                warnings=warnings)


def direct_amplitude(prompt, cn0_dbhz, t_s):
    """The direct path's amplitude in a channel's prompts: E|P|^2 = A^2 + sigma^2 with
    A^2 / sigma^2 = C/N0 T, so A = rms|P| sqrt(C/N0 T / (1 + C/N0 T)). The mean |P|, used
    until session 15, holds the noise's Rician excess: the written direct amplitude was
    0.780, 0.940, 0.976 and 0.992 at 30, 36, 40 and 45 dB-Hz instead of 1. cn0_dbhz None
    (no tracked C/N0: a record too short for a window; the acquisition's is biased low by up
    to 2 dB, which wrote 1.045 at 33 dB-Hz): the prompts' own second and fourth moments,
    A^2 = sqrt(2 m2^2 - m4) (M2M4, constant amplitude in complex Gaussian noise)."""
    p2 = np.abs(np.asarray(prompt)) ** 2
    m2 = float(np.mean(p2))
    rms = math.sqrt(m2)
    if cn0_dbhz is None:
        a4 = 2.0 * m2 * m2 - float(np.mean(p2 * p2))
        return math.sqrt(math.sqrt(a4)) if a4 > 0 else rms
    ct = 10.0 ** (float(cn0_dbhz) / 10.0) * float(t_s)
    if not (np.isfinite(ct) and ct > 0):
        return rms
    return rms * math.sqrt(ct / (1.0 + ct))


class _EpochBlocks:
    """`tracking.track`'s correlate for one channel of a recording: block m starts where
    block m - 1 ended (block 0 at sample k0, the first sample at or after the acquired code
    epoch) and holds the samples before the replica's next code epoch (from the replica's
    code phase at its start, near 0 or L once aligned), so that every sample is correlated
    in the code period, and the bit and secondary chip, it was sent in (to the sample the
    epoch was nearest, before session 15: with the replica started between the samples a
    block took up to half a sample of the next period). Records each block's first sample
    and length."""

    def __init__(self, x, fs_hz, code, code_length, k0, n_blocks):
        self.x, self.fs, self.code, self.L = x, float(fs_hz), code, float(code_length)
        self.code3 = synth.code_table(code)
        self.next = int(k0)
        self.start = np.zeros(n_blocks, np.int64)
        self.n = np.zeros(n_blocks, np.int64)

    def __call__(self, m, rep):
        code, rate = rep[0], rep[1]
        c = code - self.L if code > 0.5 * self.L else code  # (-L/2, L/2]: at the epoch
        n = max(1, int(math.ceil((self.L - c) * self.fs / rate - 1e-6)))
        k = self.next
        seg = np.asarray(self.x[k:k + n])
        if seg.size < n:  # (the record's end: a block tracking's margin left short)
            seg = np.concatenate([seg, np.zeros(n - seg.size, seg.dtype)])
        e, p, l_ = synth.correlate_samples(seg, self.fs, self.code, rep, code3=self.code3)
        self.start[m], self.n[m] = k, n
        self.next = k + n
        return e, p, l_, n / self.fs

    def centres_s(self):
        """Each block's centre, the mean time of its samples (s from the first sample; the
        first sample after each epoch to the last before the next: within half a sample of
        the midpoint between the epochs)."""
        return (self.start + 0.5 * (self.n - 1)) / self.fs


def write(path, c, overwrite=False):
    h5io.write_correlations(path, c, overwrite=overwrite, stage="ingest")
