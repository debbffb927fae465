"""Angle helpers."""

from __future__ import annotations

import numpy as np


def wrap(a: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    return np.pi - (np.pi - a) % (2.0 * np.pi)
