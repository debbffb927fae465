"""A study's report: ``report.md``, its plots and ``replicates.csv`` in the study folder.

Tables give medians with their distribution-free interval (RMSE over runs is heavy-tailed) and
means with their t interval; every cell is compared to the ``perfect`` arm (and to the study's
baseline cell) replicate by replicate, see :mod:`lmswarm.experiments.stats`.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from lmswarm.experiments import stats
from lmswarm.experiments.study import figures
from lmswarm.experiments.study.factors import FACTORS
from lmswarm.experiments.study.results import (
    METRICS,
    Results,
    compare,
    load,
    replicate_table,
    summary,
)
from lmswarm.experiments.study.run import portable, provenance
from lmswarm.experiments.study.spec import REFERENCE_DOC

#: the metrics compared to the references, in the findings and the paired tables
PAIRED = ("rmse", "t_localize", "err_auc")
#: further metrics of the paired tables, where the store has them
PAIRED_MORE = ("entropy", "plan_information")


def report_rows(out: str | Path) -> list[dict[str, Any]]:
    """Write ``out/report.md``, its plots and ``out/replicates.csv``; return the per-cell
    summaries of :func:`lmswarm.experiments.study.results.summary` (one dict per cell, store
    order)."""
    out = Path(out)
    res = load(out)
    rows = summary(res)
    with open(out / "replicates.csv", "w", newline="") as f:
        table = replicate_table(res)
        w = csv.DictWriter(f, fieldnames=["cell", "replicate", *METRICS])
        w.writeheader()
        w.writerows(table)
    pngs = figures.write_all(res, out)
    text = markdown(res, rows, provenance())
    if pngs:
        text += "\n## Plots\n\n" + "\n".join(f"![{p.stem}]({p.name})" for p in pngs) + "\n"
    (out / "report.md").write_text(text)
    return rows


# -- formatting --------------------------------------------------------------------------------
def _g(v: float) -> str:
    if math.isinf(v):
        return "never" if v > 0 else "-inf"
    return "-" if math.isnan(v) else f"{v:.3g}"


def _iv(mid: float, lo: float, hi: float) -> str:
    if math.isnan(mid):
        return "-"
    if math.isnan(lo):
        return _g(mid)
    return f"{_g(mid)} [{_g(lo)}, {_g(hi)}]"


def _med(d: dict[str, Any], m: str) -> str:
    return _iv(d[f"{m}_median"], d[f"{m}_median_lo"], d[f"{m}_median_hi"])


def _mean(d: dict[str, Any], m: str) -> str:
    return _iv(d[f"{m}_mean"], d[f"{m}_lo"], d[f"{m}_hi"])


def _pct(v: float) -> str:
    return "-" if math.isnan(v) else f"{100 * v:.1f}%"


def _table(cols: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)] + [
        "| " + " | ".join(r) + " |" for r in rows
    ]


def _sortable(v: Any) -> tuple[int, float, str]:
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (0, float(v), "")
    return (1, 0.0, str(v))


def _ordered(res: Results, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Grid cells with the first factor varying fastest, then the reference arms."""
    grid = [d for d in rows if d["reference"] is None]
    refs = [d for d in rows if d["reference"] is not None]
    key = [f for f in reversed(res.factors)]
    grid.sort(key=lambda d: tuple(_sortable(d.get(f)) for f in key))
    return grid + refs


def _labels(res: Results, d: dict[str, Any]) -> list[str]:
    """The factor columns of a row: a reference arm shows its name in the first column."""
    vals = [str(d[f]) if f in d else "" for f in res.factors]
    if d["reference"] is not None:
        vals[0] = d["reference"] + (f" ({vals[0]})" if vals[0] else "")
    return vals


# -- sections ----------------------------------------------------------------------------------
def markdown(res: Results, rows: list[dict[str, Any]], made_by: dict[str, Any]) -> str:
    """The text of ``report.md``."""
    ordered = _ordered(res, rows)
    lines = [f"# Study {res.name}", ""]
    lines += _provenance(res, made_by)
    lines += _findings(res, rows)
    lines += _localization(res, ordered)
    for ref in ("perfect", "baseline"):
        lines += _paired(res, ref)
    lines += _links(res, ordered)
    return "\n".join(lines) + "\n"


def _portable(command: str) -> str:
    """A recorded command line without machine paths (stores written before
    :func:`~lmswarm.experiments.study.run.portable` recorded them as typed)."""
    return " ".join(portable(w) for w in command.split(" "))


def _cpu_rate(res: Results) -> str:
    """The replicates' CPU time and the rate it allows: replicates per CPU-minute."""
    if not res.n_cpu or not res.cpu_s > 0:
        return "CPU time not recorded (a store written before it was)"
    part = "" if res.n_cpu == sum(c.n for c in res.cells) else f" ({res.n_cpu} replicates timed)"
    return (
        f"CPU time {res.cpu_s / 60:.1f} CPU-minutes{part}: "
        f"{res.n_cpu / (res.cpu_s / 60):.1f} replicates per CPU-minute"
    )


def _provenance(res: Results, made_by: dict[str, Any]) -> list[str]:
    meta = res.meta
    seed = meta.get("seed", "?")
    reps = meta.get("replicates") or str(max((c.n for c in res.cells), default=0))
    lines = ["## How this was made", ""]
    for s in json.loads(meta.get("sessions", "[]")):
        done = (
            f", {s['replicates_run']} replicates in {s['elapsed_s'] / 60:.1f} min"
            if "elapsed_s" in s
            else ""
        )
        lines.append(
            f"- run: `{_portable(s['command'])}` at code version `{s['code_version']}`, "
            f"started {s['started_utc']}{done}"
        )
    lines += [
        f"- report: `{made_by['command']}` at code version `{made_by['code_version']}`, "
        f"{made_by['started_utc']}",
        f"- seeds: study seed {seed}; replicate r (r = 0..{int(reps) - 1}) of every cell runs "
        f"from the streams `SeedSequence({seed}, spawn_key=(r, ...))` (common random numbers), "
        "so cells are compared replicate by replicate",
        f"- {len(res.cells)} cells x {reps} replicates of {res.n_steps} steps; simulation time "
        f"{res.wall_s / 60:.1f} min (the sum of the replicates' wall times, more than their "
        f"CPU time on a loaded machine); {_cpu_rate(res)}",
        f"- localized: the swarm RMSE stays within {res.radius:g} units of the truth from that "
        "step to the end (never: not by the last step; counted as K+1 in differences)",
        "- references: "
        + (
            ", ".join(
                REFERENCE_DOC[r]
                for r in sorted({c.reference for c in res.references if c.reference is not None})
            )
            or "none"
        ),
        "",
        "Factors:",
        "",
    ]
    lines += [f"- `{f}`: {FACTORS[f].doc}" for f in res.factors if f in FACTORS]
    lines += [
        "",
        "Intervals are 95 %: `median [lo, hi]` is the distribution-free order-statistic "
        "interval of the median, `mean [lo, hi]` the Student-t interval of the mean; paired "
        "differences are taken per replicate against the reference's same replicate. Each "
        "interval holds at 95 % on its own (no correction for the number of cells compared), "
        "and the replicates a difference would need are estimated from the observed mean and "
        "spread of the differences: a guide, not a guarantee.",
        "",
    ]
    return lines


def _doubling(res: Results, rows: list[dict[str, Any]], metric: str) -> list[str]:
    """The cells whose median ``metric`` is at least twice their ``perfect`` arm's."""
    by = {d["cell"]: d[f"{metric}_median"] for d in rows}
    hits = []
    for c in res.grid:
        ref = res.reference_for(c)
        if ref is not None and by[ref.id] > 0 and by[c.id] >= 2 * by[ref.id]:
            hits.append(f"`{c.id}` (x{by[c.id] / by[ref.id]:.2g})")
    label = METRICS[metric].label
    return [f"- median {label} at least twice `perfect`'s: {', '.join(hits) or 'none'}"]


def _findings(res: Results, rows: list[dict[str, Any]]) -> list[str]:
    lines = ["## Findings", ""]
    perfect = any(r.reference == "perfect" for r in res.references)
    other, against = (res.reference_for, "`perfect`") if perfect else (res.twin, "the baseline")
    for metric in PAIRED:
        worse: list[str] = []
        better: list[str] = []
        unresolved: list[str] = []
        same: list[str] = []
        for c in res.grid:
            ref = other(c)
            if ref is None:
                continue
            p = compare(res, c, ref, metric)
            if p.sd == 0 and p.mean == 0:
                same.append(f"`{c.id}`")
            elif p.resolved:
                (worse if p.mean > 0 else better).append(f"`{c.id}` ({p.mean:+.3g})")
            else:
                need = "never" if math.isinf(p.n_needed) else f"~{p.n_needed:.0f}"
                unresolved.append(f"`{c.id}` (needs {need})")
        label = METRICS[metric].label
        lines.append(f"- {label}, paired against {against}:")
        lines.append(f"  - worse: {', '.join(worse) or 'none'}")
        if better:
            lines.append(f"  - better: {', '.join(better)}")
        if same:
            lines.append(f"  - identical in every replicate: {', '.join(same)}")
        lines.append(
            f"  - not resolved at {max(c.n for c in res.cells)} replicates (replicates a paired t "
            f"interval would need at the observed spread): {', '.join(unresolved) or 'none'}"
        )
    lines += _doubling(res, rows, "rmse") + _doubling(res, rows, "err_auc")
    return [*lines, ""]


def _localization(res: Results, ordered: list[dict[str, Any]]) -> list[str]:
    cols = [
        *res.factors,
        "n",
        "final RMSE median",
        "final RMSE mean",
        "localized",
        "time to localize",
        *(f"RMSE@{s}" for s in stats.STEPS if s <= res.n_steps),
        "RMSE area",
    ]
    body = []
    for d in ordered:
        body.append(
            [
                *_labels(res, d),
                str(d["n"]),
                _med(d, "rmse"),
                _mean(d, "rmse"),
                f"{d['localized']}/{d['n']}",
                _med(d, "t_localize"),
                *(_g(d[f"err_{s}_median"]) for s in stats.STEPS if s <= res.n_steps),
                _g(d["err_auc_median"]),
            ]
        )
    return [
        "## Error and time to localize",
        "",
        f"Medians over replicates (RMSE@k and the area under the RMSE curve, units x steps: "
        f"medians only). Time to localize in steps, radius {res.radius:g}.",
        "",
        *_table(cols, body),
        "",
    ]


def _paired(res: Results, against: str) -> list[str]:
    if against == "baseline":
        pairs = [(c, b) for c in res.grid if (b := res.twin(c)) is not None]
        if not pairs:
            return []
        values = json.loads(res.meta.get("baseline_factors") or "{}")
        if res.meta.get("baseline"):
            title = f"## Paired differences to the baseline `{res.meta['baseline']}`"
        else:
            twin = ", ".join(f"{k} = {v}" for k, v in values.items())
            title = f"## Paired differences to the baseline (each cell's twin with {twin})"
    else:
        pairs = [(c, r) for c in res.grid if (r := res.reference_for(c)) is not None]
        pairs += [
            (a, r)
            for a in res.references
            if a.reference == "alone"
            if (r := res.reference_for(a)) is not None
        ]
        title = "## Paired differences to `perfect`"
        if not pairs:
            return []
    lines = [
        title,
        "",
        "Cell minus reference, replicate by replicate. `*`: the interval excludes 0. "
        "*n to resolve*: replicates at which a paired t interval would exclude 0 at the "
        "observed mean and spread of the differences.",
        "",
    ]
    more = [m for m in PAIRED_MORE if any(np.isfinite(c.values[m]).any() for c in res.grid)]
    for metric in (*PAIRED, *more):
        body = []
        for c, r in pairs:
            p = compare(res, c, r, metric)
            star = " *" if p.resolved else ""
            mstar = " *" if p.median_resolved else ""
            need = (
                "-" if p.resolved else ("never" if math.isinf(p.n_needed) else f"{p.n_needed:.0f}")
            )
            body.append(
                [
                    f"`{c.id}`",
                    str(p.n),
                    _iv(p.mean, p.lo, p.hi) + star,
                    _iv(p.median, p.median_lo, p.median_hi) + mstar,
                    _g(p.sd),
                    need,
                ]
            )
        lines += [
            f"### {METRICS[metric].label}",
            "",
            *_table(
                ["cell", "pairs", "mean diff", "median diff", "sd of diffs", "n to resolve"], body
            ),
            "",
        ]
    return lines


def _links(res: Results, ordered: list[dict[str, Any]]) -> list[str]:
    shares = ("delivered", "lost", "queue_dropped", "out_of_range", "late")
    cols = [
        *res.factors,
        "bytes/agent/tick",
        *(METRICS[m].label for m in shares),
        "missed plans",
        "missed measurements",
        "entropy",
        "plan information",
        "RMSE / sqrt(CRB)",
    ]
    body = []
    for d in ordered:
        body.append(
            [
                *_labels(res, d),
                _g(d["bytes_per_agent_step_mean"]),
                *(_pct(d[f"{m}_mean"]) for m in shares),
                _g(d["missed_plans_mean"]),
                _g(d["missed_measurements_mean"]),
                _mean(d, "entropy"),
                _mean(d, "plan_information"),
                _med(d, "efficiency"),
            ]
        )
    return [
        "## Communication",
        "",
        "Means over replicates: payload bytes each agent offers its radio per tick (before "
        "loss); the share of the packets offered on all links that were delivered, lost, "
        "dropped at a full radio queue, out of range, or delivered late; missed plans and "
        "measurements per agent over the run. Entropy and the information the swarm's plans "
        "added (nats, summed over the ticks; `-` in stores made before it was recorded): "
        "mean [t interval]; efficiency: median [interval].",
        "",
        *_table(cols, body),
        "",
    ]
