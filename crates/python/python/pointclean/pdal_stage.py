"""A PDAL ``filters.python`` stage that cleans the arrays PDAL hands it, with no file in between.

In a PDAL pipeline (``python -c "import pointclean.pdal_stage as s; print(s.__file__)"`` gives the script path)::

    {"type": "filters.python", "script": "/path/to/pointclean/pdal_stage.py", "function": "clean_stage",
     "module": "pointclean_stage", "pdalargs": {"outliers": "classify"}}

``pdalargs`` are :func:`pointclean.clean`'s keyword options. X, Y, Z are read as float64; Classification,
ReturnNumber and NumberOfReturns where PDAL has them. X, Y, Z and Classification are written back (with
``outliers="remove"``, every dimension keeps only the points kept).
"""

from typing import Any, Dict

import numpy as np

import pointclean


def clean_stage(ins: Dict[str, np.ndarray], outs: Dict[str, np.ndarray]) -> bool:
    options: Dict[str, Any] = dict(globals().get("pdalargs", {}) or {})
    xyz = np.column_stack([ins["X"], ins["Y"], ins["Z"]]).astype(np.float64)
    has_returns = "ReturnNumber" in ins and "NumberOfReturns" in ins
    result = pointclean.clean(
        xyz,
        classification=ins.get("Classification"),
        return_number=ins["ReturnNumber"] if has_returns else None,
        number_of_returns=ins["NumberOfReturns"] if has_returns else None,
        **options,
    )
    if result.kept is not None:
        for name, values in ins.items():
            outs[name] = values[result.kept]
    outs["X"], outs["Y"], outs["Z"] = (np.ascontiguousarray(result.xyz[:, k]) for k in range(3))
    if result.classification is not None and "Classification" in ins:
        outs["Classification"] = result.classification.astype(ins["Classification"].dtype)
    return True
