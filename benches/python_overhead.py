"""Overhead of the Python package against the binary on the same points: `pointclean.clean` on arrays (the
file read by laspy, timed apart), `pointclean.clean_file`, and `pointclean clean` as a process. Medians of
--repeat runs, one after another on an otherwise idle machine.

    pointclean bench throughput --sizes 1000000 --presets fast --generate-only --scans /tmp/scans
    python benches/python_overhead.py /tmp/scans/scan-1000000.las --binary target/release/pointclean --threads 2
"""

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import laspy
import numpy as np

import pointclean


def timed(f):
    t = time.perf_counter()
    out = f()
    return time.perf_counter() - t, out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("input", type=Path)
    ap.add_argument("--binary", default="pointclean")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--airborne", default="auto")
    a = ap.parse_args()
    rows = {"binary": [], "clean_file": [], "clean (arrays)": [], "laspy read": []}
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "out.las"
        for _ in range(a.repeat):
            cmd = [a.binary, "clean", str(a.input), "-o", str(out), "--threads", str(a.threads), "--airborne", a.airborne]
            rows["binary"].append(timed(lambda: subprocess.run(cmd, check=True, capture_output=True))[0])
            rows["clean_file"].append(
                timed(lambda: pointclean.clean_file(a.input, out, threads=a.threads, airborne=a.airborne))[0]
            )
            t, las = timed(lambda: laspy.read(a.input))
            rows["laspy read"].append(t)
            xyz = np.column_stack([las.x, las.y, las.z])
            kw = dict(classification=np.asarray(las.classification), return_number=np.asarray(las.return_number),
                      number_of_returns=np.asarray(las.number_of_returns))
            rows["clean (arrays)"].append(
                timed(lambda: pointclean.clean(xyz, threads=a.threads, airborne=a.airborne, **kw))[0]
            )
    n = laspy.open(a.input).header.point_count
    base = statistics.median(rows["binary"])
    print(f"| {n:,} points, {a.threads} threads, airborne {a.airborne} | median s | points/s | vs binary |")
    print("|---|---:|---:|---:|")
    for name, ts in rows.items():
        m = statistics.median(ts)
        print(f"| {name} | {m:.2f} | {n / m:,.0f} | {m / base:.3f} |")


if __name__ == "__main__":
    main()
