"""The Python package against the command line on the same points, and its contract (errors, GIL, Ctrl-C,
float64, stubs). Needs the `pointclean` binary: $POINTCLEAN_BIN, else target/debug or target/release."""

import ast
import inspect
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import pointclean

REPO = Path(__file__).resolve().parents[3]
SAMPLE = REPO / "tests" / "data" / "sample_scan.laz"


def binary() -> str:
    env = os.environ.get("POINTCLEAN_BIN")
    if env:
        return env
    for profile in ("debug", "release"):
        p = REPO / "target" / profile / "pointclean"
        if p.exists():
            return str(p)
    pytest.fail("no pointclean binary: build it (cargo build -p pointclean-cli) or set POINTCLEAN_BIN")


def cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([binary(), *args], capture_output=True, text=True)


def write_ply(path: Path, xyz: np.ndarray) -> None:
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\n"
    header += "property double x\nproperty double y\nproperty double z\nend_header\n"
    path.write_bytes(header.encode() + np.ascontiguousarray(xyz, dtype="<f8").tobytes())


def read_ply(path: Path) -> np.ndarray:
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    names, types = [], []
    kinds = {"double": "<f8", "float": "<f4", "uchar": "u1", "uint8": "u1", "int": "<i4", "uint": "<u4"}
    for line in data[:end].decode().splitlines():
        if line.startswith("property"):
            _, ty, name = line.split()
            names.append(name)
            types.append(kinds[ty])
    return np.frombuffer(data[end:], dtype=np.dtype(list(zip(names, types))))


def noisy_sphere(n: int, seed: int, origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v += rng.normal(scale=0.01, size=(n, 3))
    out = rng.random(n) < 0.02
    v[out] *= 1.3 + rng.random((out.sum(), 1))
    return v + np.asarray(origin)


def test_clean_las_is_the_command_line_on_the_same_tile(tmp_path):
    laspy = pytest.importorskip("laspy")
    ours = pointclean.clean_las(laspy.read(SAMPLE))
    ours.write(tmp_path / "py.laz")
    assert cli("clean", str(SAMPLE), "-o", str(tmp_path / "cli.laz")).returncode == 0
    a, b = laspy.read(tmp_path / "py.laz").points.array, laspy.read(tmp_path / "cli.laz").points.array
    for name in a.dtype.names:
        assert np.array_equal(a[name], b[name]), name
    assert (laspy.read(tmp_path / "cli.laz").classification == 7).sum() >= 8


def test_arrays_are_the_command_line_on_the_same_points(tmp_path):
    xyz = noisy_sphere(6000, 1)
    write_ply(tmp_path / "in.ply", xyz)
    r = cli("clean", str(tmp_path / "in.ply"), "-o", str(tmp_path / "out.ply"), "--outliers", "classify")
    assert r.returncode == 0, r.stderr
    out = read_ply(tmp_path / "out.ply")
    res = pointclean.clean(xyz)
    assert res.xyz.dtype == np.float64 and res.xyz.shape == xyz.shape
    assert np.array_equal(np.column_stack([out["x"], out["y"], out["z"]]), res.xyz)
    assert np.array_equal(out["classification"] == 7, res.outlier)
    assert res.outlier.sum() > 50 and (res.passes > 0).sum() > 100
    assert res.report["points_in"] == 6000 and res.report["outliers"] == res.outlier.sum()


def test_clean_file_writes_what_the_binary_writes(tmp_path):
    report = pointclean.clean_file(SAMPLE, tmp_path / "py.laz", threads=1)
    assert cli("clean", str(SAMPLE), "-o", str(tmp_path / "cli.laz"), "--threads", "2").returncode == 0
    assert (tmp_path / "py.laz").read_bytes() == (tmp_path / "cli.laz").read_bytes()
    assert report["points_in"] == report["points_out"] == 3619 and report["outliers"] == 8


def test_coordinates_stay_float64_and_remove_mode_drops_rows():
    xyz = noisy_sphere(5000, 2, origin=(512_345.678901, 5_123_456.789012, 250.0))
    res = pointclean.clean(xyz, outliers="remove", denoise=False)
    assert res.kept is not None and res.xyz.shape == (res.kept.size, 3)
    assert res.outlier.shape == (5000,) and res.kept.size == 5000 - res.outlier.sum()
    # Not denoised: every kept point comes back bit for bit (float32 would move UTM northings by ~0.5 m).
    assert np.array_equal(res.xyz, xyz[res.kept])
    assert not np.array_equal(xyz.astype(np.float32).astype(np.float64), xyz)
    assert res.report["removed"] == res.outlier.sum()


def test_bad_input_raises_with_the_command_lines_message(tmp_path):
    with pytest.raises(ValueError, match=r"shape \(N, 3\)"):
        pointclean.clean(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="one per point"):
        pointclean.clean(np.zeros((10, 3)), classification=np.zeros(9, np.uint8))
    with pytest.raises(ValueError, match="outliers="):
        pointclean.clean(np.zeros((10, 3)), outliers="drop")
    missing = tmp_path / "missing.laz"
    with pytest.raises(OSError) as e:
        pointclean.clean_file(missing, tmp_path / "o.laz")
    line = cli("clean", str(missing), "-o", str(tmp_path / "o.laz")).stderr.strip()
    assert line == "pointclean: " + str(e.value)
    bad = tmp_path / "bad.las"
    bad.write_bytes(b"LASF" + b"\0" * 300)
    with pytest.raises(ValueError) as e:
        pointclean.clean_file(bad, tmp_path / "o.laz")
    assert cli("clean", str(bad), "-o", str(tmp_path / "o.laz")).stderr.strip() == "pointclean: " + str(e.value)
    assert not (tmp_path / "o.laz").exists()


def test_the_gil_is_released_while_it_works():
    xyz = noisy_sphere(12_000, 3)
    done = threading.Event()
    counted = [0]

    def count():
        while not done.is_set():
            counted[0] += 1

    t = threading.Thread(target=count)
    t.start()
    start = time.perf_counter()
    pointclean.clean(xyz, threads=1)
    elapsed = time.perf_counter() - start
    done.set()
    t.join()
    assert elapsed > 0.5, "the run is too short to tell"
    assert counted[0] > 100_000, counted[0]


def test_ctrl_c_stops_a_run_and_leaves_no_scratch(tmp_path):
    script = f"""
import os, signal, subprocess, time, numpy as np, pointclean
# Python leaves SIGINT ignored where it started ignored (a background job of a non-interactive shell): a terminal's
# Ctrl-C is what the test plays, so take it as a terminal would.
signal.signal(signal.SIGINT, signal.default_int_handler)
rng = np.random.default_rng(0)
xyz = rng.normal(size=(150_000, 3)); xyz /= np.linalg.norm(xyz, axis=1, keepdims=True)
xyz += rng.normal(scale=0.01, size=xyz.shape)
# Another process sends the signal, as a terminal would (a Python timer thread needs the GIL to send it).
subprocess.Popen(["sh", "-c", f"sleep 1.5; kill -INT {{os.getpid()}}"])
t = time.perf_counter()
try:
    pointclean.clean(xyz, threads=1)
    print("finished")
except KeyboardInterrupt:
    print("interrupted", time.perf_counter() - t)
"""
    env = dict(os.environ, TMPDIR=str(tmp_path))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300)
    assert r.stdout.startswith("interrupted"), r.stdout + r.stderr
    # The run takes ~2 min; it stops at its next piece of work (the whole-cloud noise check checks at its end).
    assert float(r.stdout.split()[1]) < 20
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("pointclean-")]


def test_the_pdal_stage_cleans_the_arrays_it_is_handed():
    laspy = pytest.importorskip("laspy")
    from pointclean import pdal_stage

    las = laspy.read(SAMPLE)
    ins = {
        "X": np.asarray(las.x), "Y": np.asarray(las.y), "Z": np.asarray(las.z),
        "Classification": np.asarray(las.classification), "ReturnNumber": np.asarray(las.return_number),
        "NumberOfReturns": np.asarray(las.number_of_returns), "Intensity": np.asarray(las.intensity),
    }
    outs = {}
    assert pdal_stage.clean_stage(ins, outs)
    assert (outs["Classification"] == 7).sum() == 8 and outs["Classification"].dtype == ins["Classification"].dtype
    assert not np.array_equal(outs["Z"], ins["Z"]) and np.array_equal(outs["X"], ins["X"])
    pdal_stage.pdalargs = {"outliers": "remove"}
    outs = {}
    pdal_stage.clean_stage(ins, outs)
    del pdal_stage.pdalargs
    assert len(outs["Intensity"]) == len(outs["X"]) == len(ins["X"]) - 8


def test_the_stubs_name_every_option():
    stub = ast.parse((Path(pointclean.__file__).parent / "__init__.pyi").read_text())
    funcs = {f.name: f for f in stub.body if isinstance(f, ast.FunctionDef)}
    for name in ("clean", "clean_file"):
        f = funcs[name]
        stubbed = [a.arg for a in f.args.args + f.args.kwonlyargs]
        assert stubbed == list(inspect.signature(getattr(pointclean, name)).parameters), name
        assert getattr(pointclean, name).__doc__
