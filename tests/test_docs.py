"""The documentation's runnable examples run, and say what their text says."""

import contextlib
import io
import re
from pathlib import Path

DOCS = Path(__file__).resolve().parent.parent / "docs"


def _example(doc, name):
    text = (DOCS / doc).read_text()
    m = re.search(rf"<!-- example: {name} -->\s*```python\n(.*?)```", text, re.S)
    assert m, f"{doc}: no example '{name}'"
    return m.group(1)


def test_detection_api_example_runs_and_finds_the_crossing():
    """docs/detection.md's API example, as written: detected, within 4 of its sigmas of
    the true 5 s; its sigma 1.2 to 1.7 x the printed bound, which has t0 alone unknown
    (the detector fits the along-track acceleration too, about 1.5 x: "Along-track
    acceleration"; measured 1.48); the chirp rate within 2 % of v^2 / (lambda d)."""
    out = io.StringIO()
    ns = {}
    with contextlib.redirect_stdout(out):
        exec(compile(_example("detection.md", "detection-api"), "detection.md", "exec"), ns)
    det, bound = ns["det"], ns["bound"]
    assert out.getvalue().startswith("detected True: t0 ")
    assert det.detected and abs(det.time_s - 5.0) < 4 * det.sigma_s
    assert 1.2 < det.sigma_s / bound < 1.7, (det.sigma_s, bound)
    assert abs(det.chirp_rate_hzps / (200.0**2 / (0.1903 * 7000.0)) - 1) < 0.02
    assert ns["signs"].shape == ns["prompt"].shape
