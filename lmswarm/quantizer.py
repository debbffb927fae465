"""K-bit quantizer of seeker measurements (eqs. 20-21).

Each component gets L = 2^K levels: rss over [0, rss_max] (rss_max = mu log10(1 + range_max /
alpha_min), the top level open-ended), bearing relative to the heading over [-phi_fov, phi_fov].
A quantized measurement is one *outcome* integer: ``a * L + b`` for rss cell a and bearing
cell b, or ``NO_DET = L * L`` for no detection. The likelihood of an outcome is the
probability mass of its cell (eq. 21), computed in :mod:`lmswarm.seeker`.
"""

from __future__ import annotations

import math

import numpy as np

from lmswarm.angles import wrap
from lmswarm.config import PriorConfig, QuantizerConfig, SeekerConfig


class Quantizer:
    """Cell edges and the measurement -> outcome map."""

    def __init__(self, quantizer: QuantizerConfig, seeker: SeekerConfig, prior: PriorConfig):
        self.L = quantizer.levels
        self.NO_DET = self.L * self.L
        self.n_outcomes = self.L * self.L + 1
        self.fov = seeker.fov
        self.rss_max = seeker.mu * math.log10(1.0 + seeker.range_max / prior.alpha_min)
        e = np.linspace(0.0, self.rss_max, self.L + 1)
        e[-1] = np.inf  # the top rss level is open-ended
        self.rss_edges = e
        self.bear_edges = np.linspace(-self.fov, self.fov, self.L + 1)

    def quantize(self, detected: bool, rss: float, bear: float, phi: float) -> int:
        """Outcome of a reading (absolute bearing ``bear``) taken with heading ``phi`` (eq. 20)."""
        if not detected:
            return self.NO_DET
        L = self.L
        a = int(np.clip(np.searchsorted(self.rss_edges, rss, side="right") - 1, 0, L - 1))
        rel = float(wrap(bear - phi))
        b = int(np.clip(np.floor((rel + self.fov) / (2 * self.fov) * L), 0, L - 1))
        return a * L + b

    def cell_centre(self, o: int, phi: float) -> tuple[float, float] | None:
        """A representative (rss, absolute bearing) of outcome ``o``, for display only."""
        if o == self.NO_DET:
            return None
        a, b = divmod(int(o), self.L)
        e = self.rss_edges
        hi = e[a + 1] if a + 1 < self.L else e[a] + self.rss_max / self.L
        mid_b = 0.5 * (self.bear_edges[b] + self.bear_edges[b + 1])
        return 0.5 * (e[a] + hi), float(wrap(phi + mid_b))
