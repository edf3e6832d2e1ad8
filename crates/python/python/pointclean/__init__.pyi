"""Type stubs of pointclean (see the module's docstrings)."""

import os
from dataclasses import dataclass
from typing import Any, Dict, Literal, Optional, Union

import numpy as np
import numpy.typing as npt

__version__: str

OutlierMode = Literal["classify", "remove", "keep", "off"]
Airborne = Literal["auto", "on", "off"]

@dataclass
class Result:
    xyz: npt.NDArray[np.float64]
    outlier: npt.NDArray[np.bool_]
    classification: Optional[npt.NDArray[np.uint8]]
    score: npt.NDArray[np.float32]
    passes: npt.NDArray[np.float32]
    kept: Optional[npt.NDArray[np.int64]]
    report: Dict[str, Any]

def clean(
    xyz: npt.ArrayLike,
    *,
    classification: Optional[npt.ArrayLike] = None,
    return_number: Optional[npt.ArrayLike] = None,
    number_of_returns: Optional[npt.ArrayLike] = None,
    outliers: OutlierMode = "classify",
    denoise: bool = True,
    radius: Union[str, float] = "auto",
    threads: Optional[int] = None,
    seed: int = 0,
    model: Optional[Union[str, os.PathLike[str]]] = None,
    iterations: Union[str, float] = "auto",
    airborne: Airborne = "auto",
    noise_class: int = 7,
    skip_noise: bool = False,
    memory_limit: Optional[int] = None,
    metres_per_unit: Optional[float] = None,
) -> Result:
    """Clean points held in memory (float64 coordinates); one entry per point unless outliers="remove"."""

def clean_file(
    input: Union[str, os.PathLike[str]],
    output: Union[str, os.PathLike[str]],
    *,
    outliers: Optional[OutlierMode] = None,
    denoise: bool = True,
    radius: Union[str, float] = "auto",
    threads: Optional[int] = None,
    seed: int = 0,
    model: Optional[Union[str, os.PathLike[str]]] = None,
    iterations: Union[str, float] = "auto",
    airborne: Airborne = "auto",
    noise_class: int = 7,
    skip_noise: bool = False,
    memory_limit: Optional[int] = None,
    scores: bool = False,
    metres_per_unit: Optional[float] = None,
) -> Dict[str, Any]:
    """Clean a file into another, streamed in bounded memory; returns the run's report."""

def clean_las(las: Any, **options: Any) -> Any:
    """Clean a laspy.LasData into a new one with every dimension kept (needs laspy)."""
