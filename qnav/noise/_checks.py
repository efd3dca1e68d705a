"""Argument checks shared by the noise models: one clear error naming the setting and its valid range."""

from __future__ import annotations

import math

import numpy as np


def check_number(name: str, value, minimum: float = 0.0, maximum: float = math.inf) -> float:
    """``value`` as a float in ``[minimum, maximum]``; NaN and infinity are refused (``ValueError``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number in {_range(minimum, maximum)}, got {value!r}")
    value = float(value)
    if not math.isfinite(value) or not minimum <= value <= maximum:
        raise ValueError(f"{name} must be a finite number in {_range(minimum, maximum)}, got {value!r}")
    return value


def _range(minimum: float, maximum: float) -> str:
    return f"[{minimum:g}, {maximum:g}]" if math.isfinite(maximum) else f">= {minimum:g}"
