"""Per-call CPU cost of the filter's glue: each compiled call against the calls it replaced.

On this tree, in one process, interleaved, on a paper replicate's own inputs (seed 0: the
clouds, batches and histories its filters saw, recorded as ``bench_fusion.py`` records
them, and the planner's ``in_range`` calls):

* ``fuse_batch`` against ``batch_prob`` + update's numpy steps after it (``lw + 1.0 ll_new``,
  ``ess_of``, ``ll + ll_new``, the floored count and the candidates' test);
* ``mh_sweep`` against ``_in_support`` + ``mh_scores`` + the accepted moves' assignments;
* ``_inverse_cdf`` compiled against numpy's cumsum / searchsorted / minimum;
* ``normalize``'s one-row path against the broadcast form;
* ``in_range`` with the inline hypot against the C library's call.

Prints one JSON line per pair: microseconds per call (median of ``--reps`` passes over
every recorded call), the ratio, the calls recorded (the replicate's and its 2-step
warm-up's) and what the difference saves over them, and the 1-minute load::

    python benchmarks/bench_fusion_calls.py --reps 7
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _record(seed: int):
    """The fusion calls and the planner's in_range calls of one replicate."""
    import bench_fusion

    from lmswarm.model import fusion_kernel as fk

    got: dict[str, list] = {"fuse": [], "sweep": [], "cdf": [], "near": []}
    saved = (fk.fuse_batch, fk.mh_sweep, fk.ancestors, fk.in_range)

    def fuse(model, X, poses, outcomes, floor, W, lw, ll, rp):
        got["fuse"].append((model, X.copy(), poses.copy(), outcomes.copy(), floor, W.copy()))
        got["fuse"][-1] += (lw.copy(), ll.copy(), rp)
        return saved[0](model, X, poses, outcomes, floor, W, lw, ll, rp)

    def sweep(model, U, Up, Xp, ll, ll_new, log_u, phi, box, batch, hist, floor):
        args = (U.copy(), Up, Xp, ll.copy(), ll_new.copy(), log_u, phi, box, batch, hist)
        got["sweep"].append((model, *args, floor))
        return saved[1](model, U, Up, Xp, ll, ll_new, log_u, phi, box, batch, hist, floor)

    def cdf(u, W):
        got["cdf"].append((u.copy(), W.copy()))
        return saved[2](u, W)

    def near(model, X, poses):
        got["near"].append((model, np.array(X), np.array(poses)))
        return saved[3](model, X, poses)

    fk.fuse_batch, fk.mh_sweep, fk.ancestors, fk.in_range = fuse, sweep, cdf, near
    try:
        bench_fusion.record(seed)
    finally:
        fk.fuse_batch, fk.mh_sweep, fk.ancestors, fk.in_range = saved
    return got


def _old_fuse(model, X, poses, outcomes, floor, W, lw, ll, rp):
    from lmswarm.estimation.resampling import ess_of
    from lmswarm.model.fusion_kernel import batch_prob

    _, floored, ll_new, pred = batch_prob(model, X, poses, outcomes, floor, W)
    n = int(floored.sum())
    bad = floored | (pred < rp)
    bad.any()
    lw1 = lw + 1.0 * ll_new
    return ess_of(lw1), lw1, ll + ll_new, n


def _old_sweep(model, U, Up, Xp, ll, ll_new, log_u, phi, box, batch, hist, floor):
    from lmswarm.model.fusion_kernel import mh_scores

    a, la0, la1 = box
    ok = (np.abs(Up[:, 0]) <= a) & (np.abs(Up[:, 1]) <= a) & (Up[:, 2] >= la0) & (Up[:, 2] <= la1)
    llp, llnp, acc = mh_scores(model, Xp, ok, batch, hist, floor, log_u + ll, phi, ll_new)
    U[acc], ll[acc], ll_new[acc] = Up[acc], llp[acc], llnp[acc]
    return float(acc.mean())


def _old_cdf(u, W):
    cdf = np.cumsum(W)
    cdf[-1] = 1.0
    return np.minimum(np.searchsorted(cdf, u, side="right"), W.size - 1)


def _old_normalize(lw):
    w = np.exp(lw - np.maximum.reduce(lw, axis=-1, keepdims=True))
    return w / np.add.reduce(w, axis=-1, keepdims=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--reps", type=int, default=7)
    a = ap.parse_args()
    from lmswarm.estimation import resampling
    from lmswarm.model import fusion_kernel as fk

    got = _record(a.seed)

    def sweeps(f):
        for model, U, Up, Xp, ll, ll_new, *rest in got["sweep"]:
            f(model, U.copy(), Up, Xp, ll.copy(), ll_new.copy(), *rest)

    def near(inline):
        fk._hypot_ok[0] = inline
        for model, X, poses in got["near"]:
            fk.in_range(model, X, poses)

    lws = [c[6] for c in got["fuse"]]
    pairs = {
        "fuse_batch": (
            lambda: [_old_fuse(*c) for c in got["fuse"]],
            lambda: [fk.fuse_batch(*c) for c in got["fuse"]],
            len(got["fuse"]),
        ),
        "mh_sweep": (lambda: sweeps(_old_sweep), lambda: sweeps(fk.mh_sweep), len(got["sweep"])),
        "_inverse_cdf": (
            lambda: [_old_cdf(u, W) for u, W in got["cdf"]],
            lambda: [resampling._inverse_cdf(u, W) for u, W in got["cdf"]],
            len(got["cdf"]),
        ),
        "normalize": (
            lambda: [_old_normalize(lw) for lw in lws],
            lambda: [resampling.normalize(lw) for lw in lws],
            len(lws),
        ),
        "in_range": (lambda: near(False), lambda: near(True), len(got["near"])),
    }
    fk.hypot_is_the_c_librarys()
    inline = fk._hypot_ok[0]
    for name, (old, new, n) in pairs.items():
        t: dict[str, list[float]] = {"old": [], "new": []}
        old(), new()
        for _ in range(a.reps):
            for key, f in (("old", old), ("new", new)):
                c0 = time.thread_time()
                f()
                t[key].append((time.thread_time() - c0) / max(n, 1) * 1e6)
        o, w = statistics.median(t["old"]), statistics.median(t["new"])
        row = {"call": name, "calls": n, "old_us": round(o, 2), "new_us": round(w, 2)}
        row |= {"ratio": round(w / o, 3), "saved_ms_replicate": round((o - w) * n / 1e3, 2)}
        print(json.dumps(row | {"load1": round(os.getloadavg()[0], 2)}), flush=True)
    fk._hypot_ok[0] = inline


if __name__ == "__main__":
    main()
