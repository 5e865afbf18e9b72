"""Reports and records as JSON: numpy values written as plain numbers and lists."""

import numpy as np


def jsonable(x: object) -> object:
    """json.dump's default= for numpy values: arrays as (nested) lists, numpy scalars as Python numbers, anything
    else as its str()."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)
