"""Checks of the arguments of the public Python API, in Python terms (pure Python + numpy).

Each raises :class:`~thicklayer.errors.InputError` naming the parameter and
what it accepts; the command line says the same as its options.
"""

from __future__ import annotations

import math
import numbers
import os

import numpy as np

from ..errors import InputError
from .types import Cloud


def as_cloud(cloud, units: str = "mm", axis="z", name: str = "cloud") -> Cloud:
    """A :class:`~thicklayer.core.types.Cloud` from a Cloud, a path to a scan file or an (n, 3) array.

    Parameters
    ----------
    cloud : Cloud, str, os.PathLike or (n, 3) array_like of float
        A Cloud is taken as it is; a path is read with
        :func:`~thicklayer.core.io.read_cloud`; an array (points in
        ``units``, one row per point) is wrapped with
        :func:`~thicklayer.core.io.cloud_from_array`.
    units, axis
        Of a path or an array (see :func:`~thicklayer.core.io.read_cloud`).
    name : str
        The parameter, for the message.

    Raises
    ------
    InputError
        Anything else (None, a number, a dict), or what the reader refuses.
    """
    if isinstance(cloud, Cloud):
        return cloud
    from .io import cloud_from_array, read_cloud

    if isinstance(cloud, (str, os.PathLike)):
        return read_cloud(cloud, units=units, axis=axis)
    accepted = "a thicklayer Cloud, an (n, 3) array of points (mm) or the path of a scan file"
    if cloud is None or isinstance(cloud, (bytes, dict, set, numbers.Number)):
        raise InputError(f"{name} must be {accepted}, got {_what(cloud)}")
    try:
        arr = np.asarray(cloud, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be {accepted}, got {_what(cloud)}",
                         hint="numbers only, one row of x, y, z per point") from None
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must be {accepted}, got an array of shape {arr.shape}",
                         hint="one row of x, y, z per point")
    return cloud_from_array(arr, units=units, axis=axis)


def _what(value) -> str:
    return "None" if value is None else f"a {type(value).__name__} ({value!r:.60})"


def real_number(value, name: str, unit: str = "mm") -> float:
    """``value`` as a finite float, or an :class:`InputError` naming ``name`` (bools and strings refused)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InputError(f"{name} must be a number of {unit}, got {value!r}" if unit else
                         f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be a finite number{' of ' + unit if unit else ''}, got {v}")
    return v


def whole_number(value, name: str, low: int = 1) -> int:
    """``value`` as an int >= ``low`` (an integral float is accepted; a bool is not), else InputError."""
    if isinstance(value, (bool, np.bool_)):
        raise InputError(f"{name} must be a whole number >= {low}, got {value!r}")
    whole = isinstance(value, numbers.Integral) or (
        isinstance(value, numbers.Real) and math.isfinite(float(value)) and float(value).is_integer())
    if not whole or int(value) < low:
        raise InputError(f"{name} must be a whole number >= {low}, got {value!r}", hint=f"give a whole number, e.g. {name}=10")
    return int(value)


def check_z_values(z_values, name: str = "z_values") -> np.ndarray:
    """Explicit plane heights as a (n,) float64 array of finite numbers (n >= 1), mm, else InputError."""
    if isinstance(z_values, (str, bytes)):
        raise InputError(f"{name} must be numbers (mm), got {z_values!r}")
    try:
        z = np.asarray(z_values, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be numbers (mm), got {z_values!r}",
                         hint="give a list or array of plane heights in mm") from None
    if z.dtype == bool or np.asarray(z_values).dtype == bool:
        raise InputError(f"{name} must be numbers (mm), got booleans")
    if z.ndim > 1:
        raise InputError(f"{name} must be a flat list of heights (mm), got an array of shape {z.shape}")
    z = np.atleast_1d(z)
    if len(z) == 0:
        raise InputError(f"{name} is empty: give at least one plane height (mm)")
    bad = ~np.isfinite(z)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{name}[{i}] is {z[i]}: every plane height must be a finite number of mm")
    return z
