"""pointclean: clean large 3D scans (outliers and noise, after PointCleanNet) from Python.

Three entry points, on the same library as the ``pointclean`` command line:

- :func:`clean` on numpy arrays (float64 coordinates, optional LAS classes and returns),
- :func:`clean_file` on files of any size (streamed, out of core; LAS/LAZ/PLY/XYZ/CSV),
- :func:`clean_las` on a ``laspy.LasData`` (needs laspy).

The work runs with the GIL released; Ctrl-C stops it. Bad input raises ``ValueError`` (``OSError`` where the
operating system refused a file) with the message the command line prints.
"""

from __future__ import annotations

import copy
import json
import os
from dataclasses import dataclass
from typing import Any, Dict, Optional, Union

import numpy as np

from . import _native

__version__: str = _native.__version__
__all__ = ["Result", "clean", "clean_file", "clean_las", "__version__"]

_MODES = ("classify", "remove", "keep", "off")


@dataclass
class Result:
    """What :func:`clean` decided, one entry per input point unless ``outliers="remove"``.

    Attributes:
        xyz: float64 ``[N, 3]`` new coordinates (an outlier keeps its own).
        outlier: bool ``[N]``: the outlier decisions (always one per input point).
        classification: uint8 ``[N]`` classes (the input's, outliers given ``noise_class`` in classify mode), or
            ``None`` where none were given and outliers are not classified.
        score: float32 ``[N]`` outlier scores (1 for a point the airborne tests flag, NaN where none ran).
        passes: float32 ``[N]`` denoising passes each point was given (0: not denoised).
        kept: int64 indices of the points kept (``outliers="remove"``: the rows of the arrays above), else ``None``.
        report: the run's report (counts, radius, seconds, points/s), as ``clean --report`` writes it.
    """

    xyz: np.ndarray
    outlier: np.ndarray
    classification: Optional[np.ndarray]
    score: np.ndarray
    passes: np.ndarray
    kept: Optional[np.ndarray]
    report: Dict[str, Any]


def _options(
    outliers: Optional[str],
    denoise: bool,
    radius: Union[str, float],
    threads: Optional[int],
    seed: int,
    model: Optional[Union[str, os.PathLike]],
    iterations: Union[str, float],
    airborne: str,
    noise_class: int,
    skip_noise: bool,
    memory_limit: Optional[int],
    scores: bool,
    metres_per_unit: Optional[float],
) -> Dict[str, Any]:
    if outliers is not None and outliers not in _MODES:
        raise ValueError(f"outliers={outliers!r}: expected one of {', '.join(_MODES)}")
    if threads is not None and (not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads={threads!r}: expected a positive number of threads")
    if not 0 <= int(noise_class) <= 255:
        raise ValueError(f"noise_class={noise_class!r}: expected a class 0-255")
    return {
        "outliers": outliers,
        "denoise": bool(denoise),
        "radius": str(radius),
        "threads": threads,
        "seed": int(seed),
        "model": None if model is None else os.fspath(model),
        "iterations": str(iterations),
        "airborne": airborne,
        "noise_class": int(noise_class),
        "skip_noise": bool(skip_noise),
        "memory_limit": memory_limit,
        "scores": bool(scores),
        "metres_per_unit": metres_per_unit,
    }


def _column(name: str, values: Any, n: int) -> Optional[np.ndarray]:
    if values is None:
        return None
    a = np.asarray(values)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected {n} values (one per point), got shape {a.shape}")
    if a.size and (a.min() < 0 or a.max() > 255):
        raise ValueError(f"{name}: values must fit uint8 (0-255)")
    return np.ascontiguousarray(a, dtype=np.uint8)


def clean(
    xyz: Any,
    *,
    classification: Any = None,
    return_number: Any = None,
    number_of_returns: Any = None,
    outliers: str = "classify",
    denoise: bool = True,
    radius: Union[str, float] = "auto",
    threads: Optional[int] = None,
    seed: int = 0,
    model: Optional[Union[str, os.PathLike]] = None,
    iterations: Union[str, float] = "auto",
    airborne: str = "auto",
    noise_class: int = 7,
    skip_noise: bool = False,
    memory_limit: Optional[int] = None,
    metres_per_unit: Optional[float] = None,
) -> Result:
    """Clean points held in memory: the run ``pointclean clean`` makes on a file holding the same points.

    Args:
        xyz: ``[N, 3]`` coordinates, taken as float64 (never rounded; give UTM coordinates as they are).
        classification: ``[N]`` ASPRS classes (uint8), as a LAS file holds them, or ``None``.
        return_number, number_of_returns: ``[N]`` each (uint8), or ``None``. With classes or returns the points
            are an airborne tile (``airborne="auto"``: classified or multi-return), cleaned by the airborne
            noise tests and the surface fit; without, an object scan seen by both networks.
        outliers: ``"classify"`` (marked, class ``noise_class``), ``"remove"`` (dropped from the arrays),
            ``"keep"`` (marked only) or ``"off"`` (no outlier stage).
        denoise: run the denoising stage.
        radius: ``"auto"`` (from the density), ``"N%"`` of the bounding-box diagonal, or a length.
        threads: worker threads (default: every core).
        seed: seed of the patch draws; the same points, model and seed give the same result.
        model: ``None`` (the embedded default) or a directory holding ``outliers.json`` / ``denoise.json``.
        iterations: ``"auto"`` (passes from the noise around each point) or a number of passes.
        airborne: ``"auto"``, ``"on"`` or ``"off"``.
        noise_class: the class outliers get in classify mode (7 low noise, 18 high noise).
        skip_noise: points already classed 7 or 18 pass through untouched.
        memory_limit: bytes for the tiles in flight (default 2 GiB).
        metres_per_unit: airborne tests' unit (default 1: coordinates in metres).

    Returns:
        A :class:`Result`.

    Raises:
        ValueError: bad input or options (the command line's message). KeyboardInterrupt: Ctrl-C.
    """
    a = np.ascontiguousarray(xyz, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"xyz: expected an array of shape (N, 3), got {np.shape(xyz)}")
    n = a.shape[0]
    c = _column("classification", classification, n)
    r = _column("return_number", return_number, n)
    k = _column("number_of_returns", number_of_returns, n)
    if (r is None) != (k is None):
        raise ValueError("return_number and number_of_returns go together")
    opts = _options(
        outliers, denoise, radius, threads, seed, model, iterations, airborne, noise_class, skip_noise,
        memory_limit, False, metres_per_unit,
    )
    out = _native.clean(a, c, r, k, opts)
    report = json.loads(out["report"])
    kept = None
    arrays = {name: out[name] for name in ("xyz", "classification", "score", "passes")}
    if outliers == "remove":
        kept = np.flatnonzero(~out["outlier"])
        arrays = {name: (v[kept] if v is not None else None) for name, v in arrays.items()}
        report["removed"] = int(n - kept.size)
        report["points_out"] = int(kept.size)
    return Result(outlier=out["outlier"], kept=kept, report=report, **arrays)


def clean_file(
    input: Union[str, os.PathLike],
    output: Union[str, os.PathLike],
    *,
    outliers: Optional[str] = None,
    denoise: bool = True,
    radius: Union[str, float] = "auto",
    threads: Optional[int] = None,
    seed: int = 0,
    model: Optional[Union[str, os.PathLike]] = None,
    iterations: Union[str, float] = "auto",
    airborne: str = "auto",
    noise_class: int = 7,
    skip_noise: bool = False,
    memory_limit: Optional[int] = None,
    scores: bool = False,
    metres_per_unit: Optional[float] = None,
) -> Dict[str, Any]:
    """Clean a file into another, streamed in bounded memory whatever its size: ``pointclean clean IN -o OUT``.

    The output's format comes from its extension; every attribute is kept; it appears only when the run
    succeeded. ``outliers=None`` classifies them in LAS/LAZ output and removes them otherwise (as the command
    line); ``scores`` writes each point's outlier score as an attribute. The other options are :func:`clean`'s.

    Returns:
        The run's report (as ``clean --report`` writes it).

    Raises:
        OSError: a file the operating system refused. ValueError: bad input or options. KeyboardInterrupt.
    """
    opts = _options(
        outliers, denoise, radius, threads, seed, model, iterations, airborne, noise_class, skip_noise,
        memory_limit, scores, metres_per_unit,
    )
    return json.loads(_native.clean_file(os.fspath(input), os.fspath(output), opts))


def clean_las(las: Any, **options: Any) -> Any:
    """Clean a ``laspy.LasData``: a new one with the same header and every dimension, its coordinates denoised
    (rounded to the file's scale, as a LAS writer does) and its outliers classified (or removed with
    ``outliers="remove"``). The options are :func:`clean`'s. Needs laspy.
    """
    try:
        import laspy
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("pointclean.clean_las needs laspy: pip install laspy") from e
    if not isinstance(las, laspy.LasData):
        raise ValueError(f"clean_las: expected a laspy.LasData, got {type(las).__name__}")
    xyz = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    result = clean(
        xyz,
        classification=np.asarray(las.classification),
        return_number=np.asarray(las.return_number),
        number_of_returns=np.asarray(las.number_of_returns),
        **options,
    )
    points = las.points.copy()
    if result.kept is not None:
        points = points[result.kept]
    out = laspy.LasData(copy.deepcopy(las.header), points=points)
    for k, name in enumerate("XYZ"):
        scale, offset = out.header.scales[k], out.header.offsets[k]
        setattr(out, name, np.round((result.xyz[:, k] - offset) / scale).astype(np.int32))
    if result.classification is not None and options.get("outliers", "classify") == "classify":
        out.classification = result.classification
    return out
