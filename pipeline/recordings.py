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


def read(path, fmt: str, max_samples: int | None = None) -> np.ndarray:
    """Complex64 samples of a recording (memory-mapped, at most max_samples)."""
    if fmt not in FORMATS:
        raise ConfigError(f"--format: unknown sample format {fmt!r}; known: "
                          f"{', '.join(FORMATS)}")
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such recording")
    dtype, size = FORMATS[fmt]
    n_bytes = path.stat().st_size
    if n_bytes == 0:
        raise ConfigError(f"{path}: the recording is empty")
    if n_bytes % size:
        raise ConfigError(f"{path}: {n_bytes} bytes is not a whole number of {fmt} samples "
                          f"({size} bytes each)")
    n = n_bytes // size if max_samples is None else min(n_bytes // size, max_samples)
    raw = np.memmap(path, dtype=dtype, mode="r", shape=(2 * n,))
    x = np.asarray(raw, np.float32).reshape(n, 2)
    return (x[:, 0] + 1j * x[:, 1]).astype(np.complex64)


def write(path, blocks_iter, fmt: str, full_scale: float, overwrite=False):
    """Stream sample blocks (an iterable of complex arrays) to a recording of format fmt.

    int16 / int8 quantise with ``full_scale`` mapped to the format's largest value (values
    beyond it clip). Written to NAME.partial, renamed when complete; returns the count."""
    import os

    if fmt not in FORMATS:
        raise ConfigError(f"--format: unknown sample format {fmt!r}; known: "
                          f"{', '.join(FORMATS)}")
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
                iq = np.empty((x.size, 2), np.float32)
                iq[:, 0], iq[:, 1] = x.real, x.imag
                if fmt != "gr_complex":
                    iq = np.clip(np.rint(iq * (top / full_scale)), -top, top)
                fh.write(iq.astype(dtype).tobytes())
                n += x.size
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return n
