"""Exact Bayes reference on a run's data: the grid posterior over r = [x, y, alpha].

The posterior p(r | data) of the quantized seeker model (uniform prior on the area in (x, y),
log-uniform alpha, the same ``lik_floor`` as the filter) is evaluated on a grid in
(x, y, log alpha), alpha marginalized by summing over its axis. The posterior is far too
concentrated for one grid over the whole area (its sd ends near one unit in a 2000-unit
square), so the grid *zooms*: the measurements are brought in chunk by chunk in the order
they were taken, and whenever the box that holds the posterior's mass (all but ``tail`` of
it on either side of each axis, padded by ``pad`` cells) has shrunk to at most half its
width on some axis, the grid is rebuilt on that box and the measurements so far are evaluated again.
At the end the zoom is repeated until the box stops shrinking. Cells are midpoints; the
uniform prior in (x, y, log alpha) makes the grid weights proportional to the likelihood.

Given the data, the posterior mean m minimizes the posterior expected squared error, so for
*any* estimate r_hat made from the same data

    E[|r - r_hat|^2 | data] = tr(Sigma) + |r_hat - m|^2 >= tr(Sigma),

a bound that needs no regularity (it holds under ``beyond_range = "silent"``); the excess
|r_hat - m| is what an estimator loses against the optimum on that run (docs/notes/estimation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lmswarm import config
from lmswarm.config import PriorConfig
from lmswarm.estimation.resampling import normalize
from lmswarm.model.seeker import SeekerModel

REFERENCES = config.REFERENCES  # filter.reference (lmswarm.registry)


@dataclass(frozen=True, slots=True)
class GridPosterior:
    """The zoomed grid posterior: position mean ``(2,)``, covariance ``(2, 2)``, final box
    ``(3, 2)`` in (x, y, log alpha), and how many times the grid was rebuilt."""

    mean: np.ndarray
    cov: np.ndarray
    box: np.ndarray
    regrids: int

    @property
    def sd(self) -> float:
        """sqrt(tr Sigma_xy): the smallest posterior RMS error of any estimate, units."""
        return math.sqrt(max(float(np.trace(self.cov)), 0.0))


def _grid(box: np.ndarray, n_xy: int, n_alpha: int) -> np.ndarray:
    """Cell midpoints of ``box : (3, 2)`` as points ``(n_xy^2 n_alpha, 3)`` in (x, y, alpha)."""
    axes = [
        box[k, 0] + (np.arange(n) + 0.5) * (box[k, 1] - box[k, 0]) / n
        for k, n in enumerate((n_xy, n_xy, n_alpha))
    ]
    G = np.array(np.meshgrid(*axes, indexing="ij")).reshape(3, -1).T
    G[:, 2] = np.exp(G[:, 2])
    return G


def _mass_box(
    ll: np.ndarray, box: np.ndarray, n_xy: int, n_alpha: int, tail: float, pad: float
) -> np.ndarray:
    """The box holding all but ``tail`` of the mass on each side of each axis, padded."""
    shape = (n_xy, n_xy, n_alpha)
    w = normalize(ll).reshape(shape)
    out = box.copy()
    for k, n in enumerate(shape):
        c = np.cumsum(w.sum(axis=tuple(j for j in range(3) if j != k)))
        lo = int(np.searchsorted(c, tail))  # first cell past the lower tail
        hi = int(np.searchsorted(c, 1.0 - tail))  # last cell before the upper tail
        h = (box[k, 1] - box[k, 0]) / n
        out[k, 0] = max(box[k, 0], box[k, 0] + (lo - pad) * h)
        out[k, 1] = min(box[k, 1], box[k, 0] + (min(hi, n - 1) + 1 + pad) * h)
    return out


def _informative(model: SeekerModel, poses: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Mask of the poses whose likelihood can vary over ``box``.

    Under ``beyond_range = "silent"`` a pose farther than range_max from every point of the
    box has the same likelihood everywhere in it (no detection is certain there; a detection
    is floored), so it only adds a constant to the log-posterior and is skipped.
    """
    if model.cfg.beyond_range != "silent":
        return np.ones(len(poses), dtype=bool)
    dx = np.maximum(np.maximum(box[0, 0] - poses[:, 0], poses[:, 0] - box[0, 1]), 0.0)
    dy = np.maximum(np.maximum(box[1, 0] - poses[:, 1], poses[:, 1] - box[1, 1]), 0.0)
    return np.hypot(dx, dy) < model.cfg.range_max


def grid_posterior(
    model: SeekerModel,
    poses: np.ndarray,
    outcomes: np.ndarray,
    prior: PriorConfig,
    area: float,
    floor: float,
    chunk: int = 4,
    n_xy: int = 48,
    n_alpha: int = 12,
    tail: float = 1e-6,
    pad: float = 2.0,
) -> GridPosterior:
    """The posterior of ``outcomes : (M,)`` taken at ``poses : (M, 3)`` (in the order taken).

    ``chunk`` measurements are fused between zoom checks (a tick's worth of a small swarm);
    the grid has ``n_xy`` cells per position axis and ``n_alpha`` in log alpha.
    """
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    outcomes = np.asarray(outcomes, dtype=np.int64).reshape(-1)
    box = np.array(
        [[-area, area], [-area, area], [math.log(prior.alpha_min), math.log(prior.alpha_max)]]
    )
    G = _grid(box, n_xy, n_alpha)
    ll = np.zeros(len(G))
    regrids = 0

    def zoom(done: int) -> bool:
        nonlocal box, G, ll, regrids
        new = _mass_box(ll, box, n_xy, n_alpha, tail, pad)
        if not np.any(np.diff(new, axis=1)[:, 0] <= 0.5 * np.diff(box, axis=1)[:, 0]):
            return False
        box, G, regrids = new, _grid(new, n_xy, n_alpha), regrids + 1
        ll = loglik(0, done)
        return True

    def loglik(lo: int, hi: int) -> np.ndarray:
        use = _informative(model, poses[lo:hi], box)
        return model.loglik(G, poses[lo:hi][use], outcomes[lo:hi][use], floor)  # eqs. 19, 21

    for lo in range(0, len(outcomes), chunk):
        hi = min(lo + chunk, len(outcomes))
        ll = ll + loglik(lo, hi)
        zoom(hi)
    for _ in range(20):  # the last measurements may allow more zoom
        if not zoom(len(outcomes)):
            break
    w = normalize(ll)
    m = w @ G[:, :2]
    d = G[:, :2] - m
    return GridPosterior(m, (d * w[:, None]).T @ d, box, regrids)


def run_reference(
    model: SeekerModel,
    poses: np.ndarray,
    outcomes: np.ndarray,
    est: np.ndarray,
    target: np.ndarray,
    prior: PriorConfig,
    area: float,
    floor: float,
) -> dict[str, float]:
    """The run's grid reference beside its filters, for the run summary.

    ``poses : (K, n, 3)`` and ``outcomes : (K, n)`` are every agent's measurements by tick,
    ``est : (n, 2)`` the agents' final estimates. Returns ``ref_error`` |m - r| and ``ref_sd``
    sqrt(tr Sigma) of the grid posterior, and ``ref_excess``, the RMS over agents of
    |m_agent - m|, also in units of ``ref_sd`` (``ref_excess_sd``).
    """
    n = outcomes.shape[1]
    g = grid_posterior(
        model, poses.reshape(-1, 3), outcomes.reshape(-1), prior, area, floor, chunk=n
    )
    excess = float(np.sqrt(np.mean(np.sum((np.asarray(est) - g.mean) ** 2, axis=-1))))
    return {
        "ref_error": float(np.hypot(*(g.mean - np.asarray(target)[:2]))),
        "ref_sd": g.sd,
        "ref_excess": excess,
        "ref_excess_sd": excess / g.sd if g.sd > 0 else float("nan"),
    }
