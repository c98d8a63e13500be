"""Warnings on a recording or a stations file that look wrong (found by a review of the
real-recording path, session 19): each names what looks wrong, on stderr, and the command
still runs (exit 0); a recording read with its own format gives none."""

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline import cli
from pipeline.recordings import sample_warnings

ROOT = Path(__file__).resolve().parents[1]
REC = ROOT.parent / "shared" / "data" / "recordings"
GSOC = REC / "GSoC_CTTC_capture_2012_07_26_4Msps_4ms.dat"
needs_rec = pytest.mark.skipif(not GSOC.is_file(), reason="../shared recordings absent")


def _noise(n=40000, seed=3, scale=20.0):
    rng = np.random.default_rng(seed)
    return scale * (rng.standard_normal(n) + 1j * rng.standard_normal(n))


def test_sample_warnings_name_each_sign_of_a_wrong_format():
    """Zero-mean noise of equal I and Q power: no warning. A DC level of 0.5 sigma in I, the
    bytes of int16 values read as int8 (I the low bytes, Q the high ones: 28 dB apart on
    the review's file), Q zero throughout, and offset-binary uint8 read as int8 (its
    values wrapped away from 0) are each named."""
    x = _noise()
    assert sample_warnings(x, "int8") == []
    assert sample_warnings(np.rint(x), "int16") == []
    (w,) = sample_warnings(x + 10.0, "int8", "f.dat")
    assert w.startswith("f.dat: a DC level in I") and " 0.5" in w and "x its spread" in w
    v = np.empty(2 * x.size, "<i2")  # an int16 I/Q file's values
    v[0::2], v[1::2] = np.rint(x.real * 40), np.rint(x.imag * 40)
    as_int8 = v.view(np.int8).astype(np.float32)  # (its bytes read as int8 I/Q)
    (w,) = sample_warnings(as_int8[0::2] + 1j * as_int8[1::2], "int8")
    assert "I and Q powers" in w and "int16 file read as int8" in w
    assert "Q is zero throughout" in sample_warnings(x.real + 0j, "gr_complex")[0]
    # offset-binary uint8 (127.5 + noise) read as int8: values wrap to the limits
    u = [np.clip(np.rint(c + 127.5), 0, 255).astype(np.uint8).view(np.int8)
         .astype(np.float32) for c in (x.real, x.imag)]
    ws = sample_warnings(u[0] + 1j * u[1], "int8")
    assert any("offset-binary data read as int8" in w for w in ws), ws


@needs_rec
def test_acquire_warns_of_a_wrong_format_and_of_nothing_found(tmp_path, capsys):
    """The GSoC capture (gr_complex) read as it is: no warning. Its samples rewritten as
    int16 and read as int8 (the review's case: 3 "satellites" at 0 Hz, exit 0): the I/Q
    warning; noise alone: "no satellite above the threshold", naming --format,
    --sample-rate-hz and --signal, as `fsr ingest` says it."""
    rc = cli.main(["acquire", str(GSOC), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6",
                   "--json"])
    cap = capsys.readouterr()
    assert rc == 0 and "warning" not in cap.err and json.loads(cap.out)["satellites"]
    assert json.loads(cap.out)["doppler_step_hz"] == 500.0  # (its grid, now said)
    x = np.fromfile(GSOC, np.complex64)
    iq = np.empty(2 * x.size, "<i2")
    iq[0::2], iq[1::2] = np.rint(x.real), np.rint(x.imag)  # (its values are +-833 at most)
    bad = tmp_path / "int16.dat"
    iq.tofile(bad)
    rc = cli.main(["acquire", str(bad), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6",
                   "--format", "int8"])
    err = capsys.readouterr().err
    assert rc == 0 and "I and Q powers" in err and "is --format (int8)" in err, err
    noise = tmp_path / "noise.dat"
    _noise(16000).astype(np.complex64).tofile(noise)
    rc = cli.main(["acquire", str(noise), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6"])
    err = capsys.readouterr().err
    assert rc == 0 and "no satellite above the acquisition threshold" in err
    assert all(w in err for w in ("--format", "--sample-rate-hz", "--signal")), err


def test_stations_file_positions_that_cannot_be_a_satellites_are_warned(tmp_path):
    """ECEF in km (a review: a satellite 6343 km below the ground, silently) and a
    satellite below the first receiver's horizon are warned of; a GNSS satellite's range
    (20 200 km, overhead) is not."""
    from pipeline.ingest import read_stations, station_warnings

    st = tmp_path / "st.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n\n'
                  '[[transmitter]]\nid = "G01"\npos_m = [1e6, 2e6, 2.02e7]\n\n'
                  '[[transmitter]]\nid = "G02"\npos_m = [1e3, 2e3, 2.02e4]\n\n'
                  '[[transmitter]]\nid = "G03"\npos_m = [2e7, 0.0, -5e6]\n')
    rx, tx = read_stations(st, 1, "gps-l1ca")
    ws = station_warnings(st, rx, tx)
    assert len(ws) == 2, ws
    assert "G02 is 20.32 km from R" in ws[0] and "in m?" in ws[0]
    assert "G03 is below R's horizon (elevation -14.0 deg)" in ws[1]


def test_stations_file_messages_name_its_own_keys(tmp_path):
    """An unknown receiver key lists pos_sigma_m among the known ones (it had been left
    out, though documented and accepted), and an ECEF satellite without an origin points
    to a receiver's lla, not to a [scenario] table the stations file refuses."""
    from pipeline.config import ConfigError
    from pipeline.ingest import read_stations

    st = tmp_path / "st.toml"
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\npos_sigma = 0.1\n')
    with pytest.raises(ConfigError, match=r"unknown key 'pos_sigma' \(known: .*pos_sigma_m"):
        read_stations(st, 1, "gps-l1ca")
    st.write_text('[[receiver]]\nid = "R"\npos_m = [0.0, 0.0, 0.0]\n\n'
                  '[[transmitter]]\nid = "G01"\necef_m = [1e7, 2e7, 1e7]\n')
    with pytest.raises(ConfigError, match="needs the ENU origin: a receiver given by 'lla'") \
            as e:
        read_stations(st, 1, "gps-l1ca")
    assert "[scenario]" not in str(e.value)


@needs_rec
def test_ingest_warns_of_a_listed_satellite_it_did_not_acquire(tmp_path, capsys):
    """G05, listed in the stations file, is not in the GSoC capture: ingest says so (it had
    been dropped without a word); the satellites it acquired are written as before."""
    st = tmp_path / "st.toml"
    st.write_text('[[receiver]]\nid = "CTTC"\npos_m = [0.0, 0.0, 0.0]\n\n'
                  '[[transmitter]]\nid = "G29"\npos_m = [1e6, 2e6, 2.0e7]\n\n'
                  '[[transmitter]]\nid = "G05"\npos_m = [-1e6, 2e6, 2.0e7]\n')
    rc = cli.main(["ingest", str(GSOC), "--signal", "gps-l1ca", "--sample-rate-hz", "4e6",
                   "--stations", str(st), "-o", str(tmp_path / "c.h5"), "--json"])
    cap = capsys.readouterr()
    assert rc == 0 and "G29" in json.loads(cap.out)["satellites"]
    assert "G05 listed but acquired in no recording" in cap.err, cap.err
