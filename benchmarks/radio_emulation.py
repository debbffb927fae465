"""Emulation against the real link (issue 20, item 7): the same seeds of the 4-agent paper
scenario through an emulated radio rate cap and through a real kernel ``tbf`` cap, paired.

Arms (one run per arm, rate and seed; ``--seed s`` is ``simulate(scenario, s)``):

* ``sim``: ``lmswarm simulate``'s in-process simulator with the netem cap (virtual time, 1 s
  tick); ``sim-tcp-eq`` / ``sim-udp-eq``: the same at the rate divided by the overhead factor
  of that transport (:func:`equivalent_rate`), the emulation a study should have run;
* ``emu``: ``lmswarm swarm --netem FILE`` (the processes apply the cap on loopback; the radio
  shares the control plane's session, as every published study), in a namespace of its own;
* ``tcp`` / ``udp``: the world and agents 0, 1 in one namespace, agents 2, 3 in another
  (``benchmarks/netns_radio.py``), the control plane on its own uncapped veth pair, the radio
  plane on a second pair with a kernel ``tbf`` at the rate on both ends; the radio plane over
  Zenoh TCP or UDP unicast; ``mcast``: the same over UDP multicast (one group on the radio
  pair, one datagram per packet for all receivers).

Every process run is paced in real time (``--pace realtime --period 2``) and the simulator
runs with ``timing.tick_s = 2``, so a bit/s means the same bits per tick in every arm. The
emulated cap is netem's per-sender radio: each Psi broadcast costs ``(len(psi) + 28) * 8 /
rate`` seconds of the sender's air time, queue of 4 packets (tail drop), as
``studies/bandwidth.toml``. The real cap is one tbf
per direction on the link between the sides, shared by the two agents of a side, with
``burst`` 2 KB and ``latency`` 50 ms (a queue of about 2 KB: some 4 packets per sender over
UDP); it counts every byte the transport puts on the wire (Zenoh framing, keep-alives,
declarations, TCP ACKs, IP and Ethernet headers) and carries only the copies that cross
between the sides (agents of one side reach each other over their namespace's loopback).

Usage::

    python benchmarks/radio_emulation.py run --out results/radio-emulation --jobs 6
    python benchmarks/radio_emulation.py report results/radio-emulation \\
        --to docs/studies/radio-emulation

``run`` appends one JSON line per run to ``OUT/runs.jsonl`` and skips the runs already there
(resumable); ``report`` writes ``report.md``, ``replicates.csv`` and ``rmse.png``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from netns_radio import NetnsError, Sides, namespaces_permitted, run_swarm

from agents.commands import CLI

RATES = (0.0, 250.0, 1000.0, 5000.0, 20000.0)  # 0: no cap (the reference of each arm)
SEEDS = (0, 1, 2, 3, 4)
ARMS = ("sim", "sim-tcp-eq", "sim-udp-eq", "emu", "tcp", "udp", "mcast")
#: the real arms and the radio transport each runs (netns_radio.Sides.commands)
REAL = {"tcp": "tcp", "udp": "udp", "mcast": "multicast"}
STEPS, AGENTS = 100, 4
#: the tick period, s: the world's realtime period and the simulator's timing.tick_s (2 s: on
#: the shared 2-core machine a 1 s period ran late, about 2.1 s a tick, and agents skipped ticks)
PERIOD = 2.0
STAGGER_S = 8.0  # between the starts of the first process runs (their imports load the machine)
OVERHEAD, LIMIT = 28, 4  # the emulated cap: UDP/IPv4 header bytes per packet, queue (packets)
TBF_BURST, TBF_LATENCY = "2kb", "50ms"
RADIUS = 10.0  # time to localize: the RMSE stays within this from then on
#: radio-plane bytes on the wire per agent and tick (side B's veth tx_bytes over 2 agents and
#: 101 ticks) of the uncapped real runs (rate 0) at the 2 s tick and the 10 s radio lease
#: (2026-12-21, seed 0); used until this study's own uncapped runs are in ``runs.jsonl``
#: (:func:`measured_wire`)
WIRE_PER_AGENT_TICK = {"tcp": 330.0, "udp": 219.0, "mcast": 184.0}
PSI_BYTES = 39.2  # the swarm's Psi payload per packet (authenticated; the summary's figure)


def overhead_factor(wire: float) -> float:
    """How many times more air time the real link spends on a sender's tick than the
    emulator: the real cap is shared by the 2 agents of a side, each putting ``wire`` bytes a
    tick on it; the emulator charges a sender one packet of ``PSI_BYTES + OVERHEAD`` bytes a
    tick. factor = 2 * wire / (psi + 28); the emulated rate equivalent to a real rate R is
    R / factor."""
    return 2.0 * wire / (PSI_BYTES + OVERHEAD)


def measured_wire(path: Path, transport: str) -> float:
    """Mean radio bytes on the wire per agent and tick of the uncapped ``transport`` runs in
    ``path`` (runs.jsonl), or the default above."""
    vals = []
    if path.exists():
        for line in path.read_text().splitlines():
            r = json.loads(line) if line.strip() else {}
            if r.get("arm") == transport and r.get("rate_bps") == 0 and r.get("veth"):
                vals.append(r["veth"]["radio"]["tx_bytes"] / (2 * (STEPS + 1)))
    return float(np.mean(vals)) if vals else WIRE_PER_AGENT_TICK[transport]


def netem_toml(rate: float) -> str:
    return f"rate_bps = {rate!r}\noverhead_bytes = {OVERHEAD}\nlimit = {LIMIT}\n"


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


# -- the arms ------------------------------------------------------------------------------------
def run_sim(rate: float, seed: int) -> dict:
    from lmswarm.config import Scenario
    from lmswarm.sim.simulator import simulate
    from netem.config import NetemConfig

    net = NetemConfig(rate_bps=rate, overhead_bytes=OVERHEAD, limit=LIMIT)
    c0, t0 = time.process_time(), time.monotonic()
    res = simulate(Scenario().replace(timing={"tick_s": PERIOD}), seed, netem=net)
    out = {
        "status": "completed",
        "exit": 0,
        "rmse_curve": [float(v) for v in res.rmse],
        "tick_ms": PERIOD * 1e3,  # virtual
        "wall_s": time.monotonic() - t0,
        "cpu_s": time.process_time() - c0,
        "links": {k: int(v) for k, v in res.counters.get("links", {}).items()},
        "psi_bytes": int(res.counters.get("bytes_sent", 0)),
    }
    for name in ("fused", "missed_plans", "missed_measurements"):
        v = res.counters.get(name)
        out[name] = [int(x) for x in v] if v is not None else None
    return out


def _sim_child(rate: float, seed: int) -> dict:
    """:func:`run_sim` in a child process (the driver's threads share one GIL)."""
    argv = [sys.executable, __file__, "sim", "--rate", repr(rate), "--seed", str(seed)]
    p = subprocess.run(argv, capture_output=True, text=True, check=False)
    if p.returncode:
        return {"status": "error", "reason": p.stderr.strip().splitlines()[-1:]}
    return json.loads(p.stdout)


def _npz_curve(path: Path) -> tuple[list[float], list[float]]:
    with np.load(path) as z:
        rmse = [float(v) for v in z["rmse"]] if "rmse" in z else []
        tick_t = [float(v) for v in z["tick_t"]] if "tick_t" in z else []
    return rmse, tick_t


def _from_summary(s: dict, rmse: list[float], tick_t: list[float]) -> dict:
    d = np.diff(np.asarray(tick_t, dtype=float)) * 1e3
    d = d[np.isfinite(d)]
    out = {
        "status": s.get("status", "no summary"),
        "reason": s.get("reason", ""),
        "rmse_curve": rmse,
        "tick_ms": float(np.median(d)) if d.size else None,
        "wall_s": s.get("wall_s"),
        "links": s.get("links"),
        "planes": s.get("planes"),
        "absent_agents": s.get("absent_agents"),
        "psi_bytes": (s.get("planes") or {}).get("psi_bytes"),
        "decision_ms_median": s.get("decision_ms_median"),
    }
    for name in ("fused", "missed_plans", "measured", "missed_measurements", "missed_plans_late"):
        out[name] = s.get(name)
    return out


def run_emu(rate: float, seed: int, tag: str) -> dict:
    """``lmswarm swarm`` with the netem cap, in a namespace of its own (its loopback only)."""
    ns = f"{tag}E"
    subprocess.run(["ip", "netns", "add", ns], check=True, capture_output=True)
    try:
        subprocess.run(["ip", "-n", ns, "link", "set", "lo", "up"], check=True)
        with tempfile.TemporaryDirectory(prefix="radio_emu_") as tmp:
            netem, out = Path(tmp) / "cap.toml", Path(tmp) / "out"
            netem.write_text(netem_toml(rate))
            argv = ["ip", "netns", "exec", ns, *CLI, "swarm", "--agents", str(AGENTS)]
            argv += ["--steps", str(STEPS), "--seed", str(seed), "--netem", str(netem)]
            argv += ["--pace", "realtime", "--period", str(PERIOD), "--out", str(out), "--quiet"]
            p = subprocess.run(argv, capture_output=True, text=True, timeout=600, check=False)
            summary = out / "summary.json"
            s = json.loads(summary.read_text()) if summary.exists() else {}
            npz = out / "result.npz"
            rmse, tick_t = _npz_curve(npz) if npz.exists() else ([], [])
        res = _from_summary(s, rmse, tick_t)
        res["exit"] = p.returncode
        if p.returncode and not s:
            res["reason"] = p.stderr.strip().splitlines()[-1:] or ""
        return res
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True, check=False)


def run_real(rate: float, seed: int, transport: str, tag: str) -> dict:
    args = ["--agents", str(AGENTS), "--steps", str(STEPS), "--seed", str(seed)]
    opts = ("--pace", "realtime", "--period", str(PERIOD))
    with tempfile.TemporaryDirectory(prefix="radio_real_") as tmp:
        keep = Path(tmp) / "result.npz"
        with Sides(split=True, tag=tag) as sides:
            if rate > 0:
                sides.tbf("radio", f"{rate:g}bit", TBF_LATENCY, both=True, burst=TBF_BURST)
            s = run_swarm(sides, AGENTS, args, transport, world_opts=opts, timeout=600, keep=keep)
        rmse, tick_t = _npz_curve(keep) if keep.exists() else ([], [])
    res = _from_summary(s, rmse, s.get("tick_t") or tick_t)
    res["exit"] = s.get("exit")
    res["veth"] = s.get("link")  # side B's kernel counters per plane over the run
    if s.get("status") is None:
        res["reason"] = s.get("stderr", "").strip().splitlines()[-1:] or ""
    return res


def run_one(arm: str, rate: float, seed: int, tag: str, runs: Path | None = None) -> dict:
    load0, t0 = _load(), time.time()
    if arm.startswith("sim"):
        emu_rate = rate
        if arm in ("sim-tcp-eq", "sim-udp-eq"):
            wire = measured_wire(runs or Path("-"), arm.split("-")[1])
            emu_rate = rate / overhead_factor(wire)
        res = _sim_child(emu_rate, seed)
    elif arm == "emu":
        res, emu_rate = run_emu(rate, seed, tag), rate
    elif arm in REAL:
        res, emu_rate = run_real(rate, seed, REAL[arm], tag), None
    else:
        raise ValueError(arm)
    return {
        "arm": arm,
        "rate_bps": rate,
        "emulated_rate_bps": emu_rate,
        "seed": seed,
        "load_start": load0,
        "load_end": _load(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t0)),
        **res,
    }


# -- run -----------------------------------------------------------------------------------------
def _done(path: Path) -> set[tuple[str, float, int]]:
    if not path.exists():
        return set()
    out = set()
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            if r.get("status") != "error":  # a driver's failure is run again
                out.add((r["arm"], float(r["rate_bps"]), int(r["seed"])))
    return out


def cmd_run(a: argparse.Namespace) -> None:
    a.out.mkdir(parents=True, exist_ok=True)
    path = a.out / "runs.jsonl"
    done = _done(path)
    # the process arms of one (rate, seed) start together, so they share the machine's load
    todo = [
        (arm, r, s)
        for s in a.seeds
        for r in a.rates
        for arm in a.arms
        if (arm, r, s) not in done and not arm.startswith("sim")
    ]
    sims = [(arm, r, s) for s in a.seeds for r in a.rates for arm in a.arms if arm[:3] == "sim"]
    procs = bool(todo)
    todo += [t for t in sims if t not in done]
    why = namespaces_permitted() if procs else None  # once: its probe is named by the pid
    if why:
        print(f"radio_emulation: the process arms are skipped: {why}", flush=True)
        todo = [t for t in todo if t[0].startswith("sim")]
    lock = threading.Lock()
    meta = a.out / "meta.json"
    if not meta.exists():
        meta.write_text(json.dumps({"command": " ".join(sys.argv), "load": _load()}) + "\n")

    def one(job: tuple[int, tuple[str, float, int]]) -> None:
        i, (arm, r, s) = job
        if i < a.jobs:
            time.sleep(i * STAGGER_S)
        tag = f"lme{os.getpid() % 1000}{i % 100}"
        try:
            rec = run_one(arm, r, s, tag, path)
        except (NetnsError, OSError, subprocess.SubprocessError, TimeoutError) as e:
            rec = {"arm": arm, "rate_bps": r, "seed": s, "status": "error", "reason": str(e)}
        line = json.dumps(rec)
        with lock, path.open("a") as f:
            f.write(line + "\n")
        fin = rec.get("rmse_curve") or [float("nan")]
        print(f"{arm:11s} {r:7g} seed {s}: {rec['status']} rmse {fin[-1]:.3g}", flush=True)

    with ThreadPoolExecutor(a.jobs) as ex:
        list(ex.map(one, enumerate(todo)))


# -- report --------------------------------------------------------------------------------------
def metrics(r: dict) -> dict:
    """One run's row of replicates.csv."""
    from lmswarm.experiments.stats import time_to_localize

    curve = np.asarray(r.get("rmse_curve") or [], dtype=float)
    ok = r.get("status") == "completed" and curve.size == STEPS + 1
    final = float(curve[-1]) if ok else float("nan")
    ttl = float(time_to_localize(curve, RADIUS)) if ok else float("nan")
    # peers' measurements (ticks 1..K) never fused by the end, per agent (the record's count)
    missed = r.get("missed_measurements")
    peers = AGENTS - 1
    if ok and missed and None not in missed:
        dropped = float(np.mean(missed))
        got_mean = peers * STEPS - dropped
        delivered = got_mean / (peers * STEPS)
    else:
        delivered = dropped = got_mean = float("nan")
    links = r.get("links") or {}
    planes = r.get("planes") or {}
    veth = r.get("veth") or {}
    ticks = STEPS + 1
    row = {
        "arm": r["arm"],
        "rate_bps": r["rate_bps"],
        "emulated_rate_bps": r.get("emulated_rate_bps"),
        "seed": r["seed"],
        "status": r.get("status"),
        "final_rmse": final,
        "time_to_localize": ttl,
        "peer_measurements_fused_per_agent": got_mean,
        "delivered_share": delivered,
        "dropped_per_agent": dropped,
        "late_per_agent": (links.get("late", 0) / AGENTS) if ok else float("nan"),
        "queue_dropped_per_agent": (links.get("queue_dropped", 0) / AGENTS) if ok else float("nan"),
        "missed_plans": float(np.sum(r.get("missed_plans") or [np.nan])) if ok else float("nan"),
        "tick_ms": r.get("tick_ms"),
        "psi_bytes_per_agent_tick": (r.get("psi_bytes") or 0) / (AGENTS * ticks) or float("nan"),
        "control_wire_B_per_agent_tick": (planes.get("control") or {}).get(
            "wire_bytes_per_agent_tick"
        ),
        "radio_wire_B_per_agent_tick": (planes.get("radio") or {}).get("wire_bytes_per_agent_tick"),
        "radio_veth_tx_B_per_agent_tick": (
            (veth.get("radio") or {}).get("tx_bytes", 0) / (2 * ticks) if veth else None
        ),
        "control_veth_tx_B_per_agent_tick": (
            (veth.get("control") or {}).get("tx_bytes", 0) / (2 * ticks) if veth else None
        ),
        "load_start": (r.get("load_start") or [None])[0],
        "wall_s": r.get("wall_s"),
        "reason": r.get("reason") or "",
    }
    return row


def _mean(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _median(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if v.size else float("nan")


def _f(v: float | None, nd: int = 3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{nd}g}"


def _range(v: np.ndarray) -> str:
    """The median and the range: 5 seeds are too few for a 95 % order-statistic interval."""
    v = v[np.isfinite(v)]
    if not v.size:
        return "-"
    return f"{np.median(v):.3g} ({v.min():.3g} to {v.max():.3g})"


def _iv(t: tuple[float, float, float]) -> str:
    mid, lo, hi = t
    if not np.isfinite(mid):
        return "-"
    return f"{mid:.3g} [{lo:.3g}, {hi:.3g}]"


def cmd_report(a: argparse.Namespace) -> None:
    from lmswarm.experiments.stats import mean_interval, paired

    runs = [json.loads(x) for x in (a.out / "runs.jsonl").read_text().splitlines() if x.strip()]
    # one row per (arm, rate, seed): a run done again (after a driver's error) replaces it
    last = {(r["arm"], float(r["rate_bps"]), int(r["seed"])): r for r in runs}
    runs = list(last.values())
    rows = [metrics(r) for r in runs]
    rows.sort(key=lambda d: (ARMS.index(d["arm"]), d["rate_bps"], d["seed"]))
    a.to.mkdir(parents=True, exist_ok=True)
    with (a.to / "replicates.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for d in rows:
            w.writerow({k: (round(v, 6) if isinstance(v, float) else v) for k, v in d.items()})
    by = {(d["arm"], d["rate_bps"], d["seed"]): d for d in rows}
    arms = [x for x in ARMS if any(d["arm"] == x for d in rows)]
    rates = sorted({d["rate_bps"] for d in rows})
    lines: list[str] = []

    def cells(arm: str, rate: float) -> list[dict]:
        return [d for d in rows if d["arm"] == arm and d["rate_bps"] == rate]

    def vals(cs: Iterable[dict], m: str) -> np.ndarray:
        return np.array([c[m] if c[m] is not None else np.nan for c in cs], dtype=float)

    head = "| arm | rate bit/s | emulated bit/s | completed | final RMSE median (range)"
    head += " | final RMSE mean [95 % t]"
    head += " | localized | time to localize median | peers' packets fused | late / agent"
    head += " | missed plans | tick ms | radio B / agent-tick on the wire |"
    lines += [head, "|" + "---|" * 13]
    for arm in arms:
        for r in rates:
            cs = cells(arm, r)
            if not cs:
                continue
            fin = vals(cs, "final_rmse")
            ttl = vals(cs, "time_to_localize")
            done = sum(c["status"] == "completed" for c in cs)
            loc = int(np.sum(np.isfinite(ttl)))
            ttl_never = np.where(np.isinf(ttl), STEPS + 1, ttl)  # never: K + 1
            wire = vals(cs, "radio_veth_tx_B_per_agent_tick")
            if not np.isfinite(wire).any():
                wire = vals(cs, "radio_wire_B_per_agent_tick")
            er = cs[0]["emulated_rate_bps"]
            lines.append(
                f"| {arm} | {r:g} | {'real' if er is None else _f(er) if er else 'no cap'} "
                f"| {done}/{len(cs)} "
                f"| {_range(fin)} | {_iv(mean_interval(fin))} | {loc}/{len(cs)} "
                f"| {_f(_median(ttl_never))} "
                f"| {_f(_mean(vals(cs, 'delivered_share')) * 100, 3)} % "
                f"| {_f(_mean(vals(cs, 'late_per_agent')))} "
                f"| {_f(_mean(vals(cs, 'missed_plans')))} "
                f"| {_f(_median(vals(cs, 'tick_ms')), 4)} "
                f"| {_f(_mean(wire), 4) if np.isfinite(wire).any() else '-'} |"
            )
    table = "\n".join(lines)

    pl: list[str] = []
    pl += [
        "| real arm | against | rate bit/s | pairs | final RMSE: mean diff [95 % t] "
        "| median diff (range) "
        "| peers' packets fused: mean diff (points) | time to localize: mean diff |"
    ]
    pl += ["|" + "---|" * 8]
    for real in REAL:
        for ref in ("emu", "sim", f"sim-{real}-eq"):
            for r in rates:
                keys = [s for s in SEEDS if (real, r, s) in by and (ref, r, s) in by]
                if not keys:
                    continue
                x = np.array([by[(real, r, s)]["final_rmse"] for s in keys])
                y = np.array([by[(ref, r, s)]["final_rmse"] for s in keys])
                ok = np.isfinite(x) & np.isfinite(y)
                if ok.sum() < 2:  # the real runs did not start (or one pair only)
                    continue
                p = paired(x[ok], y[ok])
                dx = np.array([by[(real, r, s)]["delivered_share"] for s in keys])[ok]
                dy = np.array([by[(ref, r, s)]["delivered_share"] for s in keys])[ok]
                tx = np.array([by[(real, r, s)]["time_to_localize"] for s in keys])[ok]
                ty = np.array([by[(ref, r, s)]["time_to_localize"] for s in keys])[ok]
                pt = paired(*(np.where(np.isfinite(t), t, STEPS + 1) for t in (tx, ty)))
                pd = paired(dx * 100, dy * 100)
                pl.append(
                    f"| {real} | {ref} | {r:g} | {int(ok.sum())} "
                    f"| {_iv((p.mean, p.lo, p.hi))} | {_range(x[ok] - y[ok])} "
                    f"| {_iv((pd.mean, pd.lo, pd.hi))} | {_iv((pt.mean, pt.lo, pt.hi))} |"
                )
    paired_table = "\n".join(pl)
    (a.to / "tables.md").write_text(table + "\n\n" + paired_table + "\n")
    _plot(rows, arms, [r for r in rates if r > 0], a.to / "rmse.png")
    print(table)
    print()
    print(paired_table)


def _plot(rows: list[dict], arms: list[str], rates: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for j, arm in enumerate(arms):
        for ax, m in zip(axes, ("final_rmse", "delivered_share"), strict=True):
            med, lo, hi = [], [], []
            for r in rates:
                v = np.array([d[m] for d in rows if d["arm"] == arm and d["rate_bps"] == r], float)
                v = v[np.isfinite(v)]
                if m == "delivered_share":
                    v = v * 100
                med.append(np.median(v) if v.size else np.nan)
                lo.append(np.min(v) if v.size else np.nan)
                hi.append(np.max(v) if v.size else np.nan)
            x = np.array(rates) * (1 + 0.04 * (j - len(arms) / 2))
            ax.errorbar(
                x,
                med,
                yerr=[np.subtract(med, lo), np.subtract(hi, med)],
                marker="o",
                capsize=3,
                label=arm,
            )
    axes[0].set_yscale("log")
    axes[0].set_ylabel("final RMSE (median, min-max over seeds)")
    axes[1].set_ylabel("peers' measurements fused, % of sent")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("radio rate cap, bit/s")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle(
        "Emulated (sim, emu) against real tbf (tcp, udp, mcast) rate caps, 4 agents"
        " (no point: no real run started)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the multicast flood (docs/radio.md, "Bytes per plane") --------------------------------------
#: one bare member of a multicast radio group: the agents' config and their two subscribers on
#: the group (written in the member's own way with ``distinct``), a 40 B best-effort put every
#: ``period``; prints how many samples it sent and received (its own included)
MEMBER = """
import sys, time, zenoh
from agents.zconf import RADIO_LEASE_MS, make_config
i, period, dur = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
distinct, swarm = sys.argv[4] == "1", "lmswarm/radio"
# the same keys, written differently per member: different resources in Zenoh's tables
pre = ([swarm, "lmswarm/radio/**", "lmswarm/**/radio", "**/lmswarm/radio"][i % 4]
       if distinct else swarm)
conf = make_config(["udp/224.0.0.224:7490#iface=eth1"], lease_ms=RADIO_LEASE_MS, autoconnect=False)
got = [0]
with zenoh.open(conf) as s:
    s.declare_subscriber(pre + "/psi/*", lambda x: got.__setitem__(0, got[0] + 1))
    s.declare_subscriber(pre + "/alive/radio/*", lambda x: None)
    pub = s.declare_publisher(f"{swarm}/psi/{i}", congestion_control=zenoh.CongestionControl.DROP,
                              express=True, reliability=zenoh.Reliability.BEST_EFFORT)
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < dur:
        pub.put(bytes(40))
        n += 1
        time.sleep(period)
print(n, got[0], flush=True)
"""


def cmd_flood(a: argparse.Namespace) -> None:
    """Four bare members (2 per side) on one multicast group across the radio veth pair, under
    a tbf cap of ``a.cap`` on both ends (none: uncapped); side B's radio veth bytes each
    second, and what each member sent and received, as one JSON line."""
    with Sides(split=True, tag=f"lmf{os.getpid() % 100000}") as sides:
        if a.cap:
            sides.tbf("radio", a.cap, TBF_LATENCY, both=True, burst=TBF_BURST)
        argv = [sys.executable, "-c", MEMBER]
        opts = [str(a.period), str(a.seconds), "1" if a.distinct else "0"]
        procs = [
            subprocess.Popen(
                sides.wrap(sides.side(i, 4), [*argv, str(i), *opts]),
                stdout=subprocess.PIPE,
                text=True,
                cwd=Path(__file__).resolve().parents[1],
            )
            for i in range(4)
        ]
        per_s, last = [], sides.counters("radio")
        try:
            while any(p.poll() is None for p in procs):
                time.sleep(1.0)
                c = sides.counters("radio")
                per_s.append(c["tx_bytes"] - last["tx_bytes"])
                last = c
            out = [p.communicate(timeout=10)[0].split() for p in procs]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    sent = sum(int(o[0]) for o in out if len(o) == 2)
    got = [int(o[1]) for o in out if len(o) == 2]
    rec = {"cap": a.cap, "distinct": a.distinct, "sent": sent, "received": got}
    rec |= {"side_B_tx_bytes_per_s": per_s, "side_B_tx_bytes": int(sum(per_s))}
    print(json.dumps(rec), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--rates", type=float, nargs="+", default=list(RATES))
    r.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    r.add_argument("--arms", nargs="+", default=list(ARMS), choices=ARMS)
    r.add_argument("--jobs", type=int, default=3)
    m = sub.add_parser("sim", help="one simulator run, as JSON on stdout")
    m.add_argument("--rate", type=float, required=True)
    m.add_argument("--seed", type=int, required=True)
    f = sub.add_parser("flood", help="four bare members of a multicast group (the flood)")
    f.add_argument("--cap", default="200kbit", help="tbf rate on the radio pair ('' for none)")
    f.add_argument("--distinct", action="store_true", help="each member's own key expressions")
    f.add_argument("--seconds", type=float, default=45.0)
    f.add_argument("--period", type=float, default=PERIOD)
    p = sub.add_parser("report")
    p.add_argument("out", type=Path)
    p.add_argument("--to", type=Path, required=True)
    a = ap.parse_args()
    if a.cmd == "run":
        with contextlib.suppress(KeyboardInterrupt):
            cmd_run(a)
    elif a.cmd == "flood":
        cmd_flood(a)
    elif a.cmd == "sim":
        print(json.dumps(run_sim(a.rate, a.seed)))
    else:
        cmd_report(a)


if __name__ == "__main__":
    main()
