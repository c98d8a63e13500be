"""The detector's test's detection probability, predicted from the noiseless signal
(`fsrsim.detection.detection_probability`), against the pd measured by the slow efficiency
test (the Results table of docs/detection.md: 100 trials a point, 10 s at 1 kHz, 200 m/s,
the crossing drawn in 5 +- 0.5 s). The prediction is averaged over 64 crossing times
spread evenly over that interval.

    python benchmarks/pd_table.py [--points 64]

Prints one row a point (measured, predicted, z in binomial standard errors of 100 trials)
and the rms z over the rows predicted between 0.02 and 0.98."""

import argparse
import re
from pathlib import Path

import numpy as np

from fsrsim import detection as D
from fsrsim import signals

TABLE = Path(__file__).resolve().parent.parent / "docs" / "detection.md"
ROW = re.compile(r"\| (L1|B3I) \| (A320|plate 40x5) \| (\d+) km \| (\d+) \| ([0-9.]+) \|")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=64, help="crossing times averaged over")
    args = ap.parse_args()
    t_int = 1e-3
    t = np.arange(10000) * t_int
    lam = {"L1": signals.get("gps-l1ca").wavelength_m,
           "B3I": signals.get("bds-b3i").wavelength_m}
    rects = {"A320": D.A320_RECTS, "plate 40x5": D.PLATE_40X5_RECTS}
    t0s = 4.5 + (np.arange(args.points) + 0.5) / args.points
    zs = []
    print("| signal | target | d | C/N0 | pd measured | pd predicted | z |")
    print("|---|---|---|---|---|---|---|")
    text = TABLE.read_text()
    results = text[text.index("\n## Results\n"):]
    results = results[:results.index("\n## ", 1)]  # (that section's table only)
    for line in results.splitlines():
        m = ROW.match(line)
        if not m:
            continue
        sig, tgt, d_km, cn0, pd_m = m[1], m[2], float(m[3]), float(m[4]), float(m[5])
        p = float(np.mean([D.detection_probability(
            t, 1 + D.planform_field(t, t0, rects[tgt], lam[sig], d_km * 1e3, 200.0), t_int,
            cn0) for t0 in t0s]))
        z = (pd_m - p) / np.sqrt(max(p * (1 - p), 1e-4) / 100)
        if 0.02 < p < 0.98:
            zs.append(z)
        print(f"| {sig} | {tgt} | {d_km:.0f} km | {cn0:.0f} | {pd_m:.2f} | {p:.2f} | {z:+.1f} |",
              flush=True)
    zs = np.array(zs)
    print(f"\n{zs.size} rows predicted in (0.02, 0.98): rms z {np.sqrt(np.mean(zs ** 2)):.2f}, "
          f"largest |z| {np.max(np.abs(zs)):.2f}")


if __name__ == "__main__":
    main()
