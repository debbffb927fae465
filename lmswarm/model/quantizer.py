"""K-bit quantizer of seeker measurements (eqs. 20-21).

Each component gets L = 2^K levels: rss over [0, rss_max] (rss_max = mu log10(1 + range_max /
alpha_min), the top level open-ended), bearing relative to the heading over [-phi_fov, phi_fov].
A quantized measurement is one *outcome* integer: ``a * L + b`` for rss cell a and bearing
cell b, or ``NO_DET = L * L`` for no detection. The likelihood of an outcome is the
probability mass of its cell (eq. 21), computed in :mod:`lmswarm.model.seeker`.

:func:`cell_rule` approximates a sum over a component's cells with a bounded number of
representative cells, so the planner's cost does not grow with L.
"""

from __future__ import annotations

import numpy as np

from lmswarm.config import PriorConfig, QuantizerConfig, SeekerConfig
from lmswarm.model.angles import wrap
from lmswarm.model.rss import mean_rss


def cell_rule(
    edges: np.ndarray, max_nodes: float, step: int = 0, open_top: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Representative cells ``lo, hi : (Q,)`` and weights ``w : (Q,)`` for sums over cells.

    For a smooth function f of a cell, sum_a f([e_a, e_{a+1})) ~= sum_q w_q f([lo_q, hi_q)).
    Up to ``max_nodes`` cells the rule is the cells themselves (w = 1, exact). Otherwise,
    over the uniform cells (all but the open-ended top one with ``open_top``, kept as is):

    * ``step = 0``: F(t) = f(cell of the same width centred at t, in cells) and
      sum_a F(a + 1/2) ~= int_0^n F dt by Gauss-Legendre with ``max_nodes`` nodes, one panel
      (for f smooth over the whole range: the bearing noise density varies over a radian);
    * ``step = g``: every g-th cell with weight g, the trapezoid rule on the cells' lattice,
      with Gregory's end correction, ``F(t0) / 2 + (g^2 - 1) / 12 * F'(t0)`` at the first node
      (``F'`` by a one-sided second-order difference; likewise at the last), the cells past
      the last node exactly: interior error exp(-2 pi^2 s^2 / (g d)^2) for f of scale s over
      cells of width d, O((g d / s)^4) at the ends (the rss cell masses, s = sigma_rss).
    """
    n = edges.size - 1
    if n <= max_nodes:
        return edges[:-1].copy(), edges[1:].copy(), np.ones(n)
    body = n - 1 if open_top else n  # uniform cells
    width = (edges[body] - edges[0]) / body
    if step == 0:
        x, w = np.polynomial.legendre.leggauss(int(max_nodes))  # finite here: n > max_nodes
        t = 0.5 * body * (x + 1.0)
        wt = 0.5 * body * w  # sums to ``body``
    else:
        g = int(step)
        k = (body - 1) // g  # nodes at cells 0, g, ..., k g, then the cells past k g
        if k < 2:
            raise ValueError("cell_rule: too few lattice nodes; lower the step")
        t = np.concatenate([np.arange(k + 1) * g, np.arange(k * g + 1, body)]) + 0.5
        wt = np.concatenate([np.full(k + 1, float(g)), np.ones(body - 1 - k * g)])
        c = (g * g - 1) / 12.0 / (2 * g)  # ((g^2 - 1)/12) times the difference's 1/(2g)
        wt[0] += 0.5 - g / 2 + c * -3
        wt[1] += c * 4
        wt[2] += c * -1
        wt[k] += 0.5 - g / 2 - c * 3
        wt[k - 1] += c * 4
        wt[k - 2] += c * -1
    centre = edges[0] + t * width
    lo, hi = centre - 0.5 * width, centre + 0.5 * width
    if open_top:
        lo, hi, wt = np.append(lo, edges[-2]), np.append(hi, edges[-1]), np.append(wt, 1.0)
    return lo, hi, wt


class Quantizer:
    """Cell edges and the measurement -> outcome map."""

    def __init__(self, quantizer: QuantizerConfig, seeker: SeekerConfig, prior: PriorConfig):
        self.L = quantizer.levels
        self.NO_DET = self.L * self.L
        self.n_outcomes = self.L * self.L + 1
        self.fov = seeker.fov
        # the mean rss next to the strongest emitter (eq. 4 at d = 0, alpha = alpha_min)
        self.rss_max = float(mean_rss(seeker.range_max, prior.alpha_min, seeker.mu))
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
