"""Raw IF recordings (DESIGN.md section 7 sample formats): read into complex64 arrays.

Formats: ``gr_complex`` (interleaved little-endian float32 I/Q, GNU Radio), ``int16`` and
``int8`` (interleaved I/Q). A file whose size is not a whole number of samples, or that is
empty, is refused (exit 2) with its size and the sample size named.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import ConfigError

FORMATS = {"gr_complex": (np.float32, 8), "int16": (np.int16, 4), "int8": (np.int8, 2)}


def check_format(fmt: str):
    """Refuse (exit 2) a sample format that is not one of FORMATS."""
    if fmt not in FORMATS:
        raise ConfigError(f"--format: unknown sample format {fmt!r}; known: "
                          f"{', '.join(FORMATS)}")


class Samples:
    """A recording, memory-mapped: ``len()`` samples, and ``x[i0:i1]`` (a slice with step 1)
    as complex64, converted only for that range, so a long recording is never held whole."""

    def __init__(self, raw, n, path=None, swap_iq=False):
        self._raw, self._n, self._path, self._swap = raw, n, path, bool(swap_iq)

    def __len__(self):
        return self._n

    @property
    def size(self):
        return self._n

    def __getitem__(self, sl):
        if not isinstance(sl, slice) or sl.step not in (None, 1):
            raise TypeError("Samples: only slices with step 1")
        i0, i1, _ = sl.indices(self._n)
        iq = np.array(self._raw[2 * i0:2 * max(i0, i1)], np.float32)  # I, Q interleaved
        if self._raw.dtype.kind == "f" and not np.all(np.isfinite(iq)):
            bad = i0 + int(np.flatnonzero(~np.isfinite(iq.reshape(-1, 2)).all(axis=1))[0])
            raise ConfigError(f"{self._path}: sample {bad} is not finite (NaN or inf); "
                              "is --format the recording's?")
        if self._swap:  # Q + jI: the spectrum inverted (a high-side mixer, swapped I/Q)
            iq = np.ascontiguousarray(iq.reshape(-1, 2)[:, ::-1]).reshape(-1)
        return iq.view(np.complex64)  # (one copy: I and Q are a complex64's two halves)


def open_samples(path, fmt: str, max_samples: int | None = None, swap_iq=False) -> Samples:
    """The recording memory-mapped (at most max_samples), after the checks of ``read``;
    swap_iq: each sample read as Q + jI (a spectrally inverted recording)."""
    check_format(fmt)
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: " + ("is a folder, not a file" if path.is_dir() else
                                         "no such recording"))
    dtype, size = FORMATS[fmt]
    n_bytes = path.stat().st_size
    if n_bytes == 0:
        raise ConfigError(f"{path}: the recording is empty")
    if n_bytes % size:
        raise ConfigError(f"{path}: {n_bytes} bytes is not a whole number of {fmt} samples "
                          f"({size} bytes each)")
    n = n_bytes // size if max_samples is None else min(n_bytes // size, max_samples)
    return Samples(np.memmap(path, dtype=dtype, mode="r", shape=(2 * n,)), n, path, swap_iq)


DC_WARN = 0.25  # |mean| of I or Q above this x its standard deviation
IQ_WARN_DB = 3.0  # I and Q powers this far apart
LIMIT_WARN = 0.05  # this share of integer components at the format's limits
NEAR_ZERO_WARN = 0.02  # under this share of I values within rms / 4 of 0 (noise: 20 %)


def sample_warnings(x, fmt: str, where="") -> list[str]:
    """Signs that a recording is read with the wrong --format (warnings, not errors: the
    acquisition's threshold assumes zero-mean noise of equal I and Q power, and a misread
    byte stream had given satellites at 0 Hz above it, a review): a DC level in I or Q,
    unequal I and Q powers or one of them zero, integer components piled at the format's
    limits, and int8 values wrapped away from 0 (offset-binary uint8 read as int8). x:
    complex samples as read (unscaled)."""
    x = np.asarray(x)
    if x.size < 2:
        return []
    out = []
    pre = f"{where}: " if where else ""
    hint = f"is --format ({fmt}) the recording's?"
    for name, c in (("I", x.real), ("Q", x.imag)):
        m, s = float(np.mean(c)), float(np.std(c))
        if s > 0 and abs(m) > DC_WARN * s:
            out.append(f"{pre}a DC level in {name} of {m:.3g}, {abs(m) / s:.2f} x its "
                       f"spread: the acquisition assumes zero-mean noise; {hint} "
                       "(offset-binary uint8 samples must be converted to int8 first)")
            break
    pi, pq = float(np.mean(x.real ** 2)), float(np.mean(x.imag ** 2))
    if min(pi, pq) > 0 and abs(10 * np.log10(pi / pq)) > IQ_WARN_DB:
        out.append(f"{pre}I and Q powers {abs(10 * np.log10(pi / pq)):.1f} dB apart: {hint} "
                   "(an int16 file read as int8 splits each value's bytes over I and Q)")
    elif min(pi, pq) == 0 < max(pi, pq):
        out.append(f"{pre}{'Q' if pq == 0 else 'I'} is zero throughout: {hint} (a real, "
                   "not I/Q, recording is not a format read here)")
    if fmt in ("int8", "int16"):
        top = float(np.iinfo(FORMATS[fmt][0]).max)
        at = np.mean((np.abs(x.real) >= top) | (np.abs(x.imag) >= top))
        if at > LIMIT_WARN:
            out.append(f"{pre}{at:.0%} of the samples at the {fmt} limits (+-{top:g}): "
                       f"clipped, or offset-binary data read as {fmt}; {hint}")
        else:
            # offset-binary (uint8 about 127.5) read as int8 wraps its values away from 0:
            # noise of many levels has about 20 % of its values within a quarter of its
            # rms of 0 (1- and 2-bit samples, of a few levels, are left alone)
            c = x.real
            rms = float(np.sqrt(np.mean(c ** 2)))
            if rms > 0 and np.unique(c[:4096]).size > 16:
                near = float(np.mean(np.abs(c) < 0.25 * rms))
                if near < NEAR_ZERO_WARN:
                    out.append(f"{pre}only {near:.1%} of the I values within a quarter of "
                               f"their rms of 0 (noise: about 20 %): offset-binary data "
                               f"read as {fmt}? {hint}")
    return out


def read(path, fmt: str, max_samples: int | None = None, swap_iq=False) -> np.ndarray:
    """Complex64 samples of a recording (at most max_samples), all in memory."""
    x = open_samples(path, fmt, max_samples, swap_iq)
    return x[:]


def write(path, blocks_iter, fmt: str, full_scale: float, overwrite=False, stats=None):
    """Stream sample blocks (an iterable of complex arrays) to a recording of format fmt.

    int16 / int8 quantise with ``full_scale`` mapped to the format's largest value (values
    beyond it clip; ``stats["clipped"]`` counts the clipped components when a dict is
    given). Written to NAME.partial, renamed when complete; returns the count."""
    import os

    check_format(fmt)
    path = Path(path)
    if path.exists() and not overwrite:
        raise ConfigError(f"{path}: exists; refusing to overwrite it without --overwrite")
    dtype, _ = FORMATS[fmt]
    top = 1.0 if fmt == "gr_complex" else float(np.iinfo(dtype).max)
    tmp = path.with_name(path.name + ".partial")
    n = 0
    try:
        with open(tmp, "wb") as fh:
            for x in blocks_iter:
                iq = np.ascontiguousarray(x, np.complex64).view(np.float32)  # I, Q, I, ...
                if fmt != "gr_complex":
                    iq = iq * np.float32(top / full_scale)  # a copy: the caller's x intact
                    if stats is not None:
                        stats["clipped"] = stats.get("clipped", 0) + int(
                            np.count_nonzero(np.abs(iq) > top + 0.5))
                    np.rint(iq, out=iq)
                    np.clip(iq, -top, top, out=iq)
                    iq = iq.astype(dtype)
                fh.write(memoryview(iq).cast("B"))
                n += x.size
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return n
