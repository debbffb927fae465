"""The swarm under random faults: does every run end, write its results, and leave nothing?

N runs (default 20) of the 4-agent swarm (world and agents started by hand as ``lmswarm
swarm`` wires them, authenticated with one key file for all runs), each with one fault drawn
from a seeded generator, injected once the run ticks:

    stall   SIGSTOP a random agent for U(0.5, 5) s, then SIGCONT
    kill    SIGKILL a random agent
    junk    random bytes, truncated and forged messages on one random key (tick, report,
            seeker, psi, alive) for the rest of the run, from a foreign session
    flood   a 2 s burst of about 20k forged/junk packets per second on one agent's psi key
    replay  everything captured during the previous run (same key, same swarm name) put again

Prints one JSON line per run {"bench": "chaos_run", "run", "fault", "detail", "world_rc",
"status", "results_written", "hang", "crash", "orphans", "wall_s", "rmse", ...} and a summary
line {"bench": "chaos", "runs": N, "completed": C, "results_written": W, "hangs": H,
"crashes": X, "orphans": O}; the goal is C = W = N and H = X = O = 0. A crash is a traceback
on any process's stderr, a world exit code other than 0, or an agent (not the one killed) that
exited with a code other than 0 or 1 (1: it gave up with one line, e.g. the world ended the run
while it was stopped; counted in "agents_gave_up"). Orphans are run processes still alive 15 s
after the world.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from agents import protocol as P
from agents.commands import agent_cmd, loopback, world_cmd
from agents.keys import write_key_file
from agents.launcher import process_alive
from agents.zconf import make_config
from lmswarm.wire.codec import Codec
from lmswarm.wire.packets import Psi

N_AGENTS = 4
FAULTS = ("stall", "kill", "junk", "flood", "replay")
KEYS = ("tick", "report", "seeker", "psi", "alive")
READ = P.Sealer(None)


class Run:
    def __init__(self, tmp: Path, r: int, kf: Path, steps: int, particles: int):
        self.dir = tmp / f"run{r}"
        self.dir.mkdir()
        self.wiring = loopback(N_AGENTS)
        self.swarm = "chaos"  # one name for every run: a replay is from the same swarm
        args = ["--agents", str(N_AGENTS), "--steps", str(steps), "--particles", str(particles)]
        args += ["--seed", str(r)]
        self.files = []
        self.out = self.dir / "out"

        def spawn(argv: list[str], name: str) -> subprocess.Popen:
            f = (self.dir / f"{name}.err").open("w")
            self.files.append(f)
            return subprocess.Popen(
                argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=f
            )

        self.world = spawn(
            world_cmd(self.wiring, self.swarm, args, out=self.out, quiet=True, key_file=kf),
            "world",
        )
        self.k = -1
        self.cond = threading.Condition()
        self.captured: list[tuple[str, bytes]] = []
        self.s = zenoh.open(make_config(connect=[self.wiring.world]))
        self.subs = [self.s.declare_subscriber(P.key(self.swarm, "**"), self._on_any)]
        self.agents = [
            spawn(agent_cmd(self.wiring, i, self.swarm, args, key_file=kf), f"agent{i}")
            for i in range(N_AGENTS)
        ]

    def _on_any(self, sample: zenoh.Sample) -> None:
        ke, data = str(sample.key_expr), sample.payload.to_bytes()
        if len(self.captured) < 20000:
            self.captured.append((ke, data))
        if ke.endswith("/tick"):
            with contextlib.suppress(P.MessageError):
                k = READ.read(data, (P.Tick,)).k
                with self.cond:
                    self.k = max(self.k, k)
                    self.cond.notify_all()

    def wait_tick(self, k: int, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: self.k >= k, timeout)

    def running(self) -> bool:
        return self.world.poll() is None

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.s.close()
        for f in self.files:
            f.close()


def _junk(run: Run, rng: np.random.Generator, key: str, seconds: float) -> str:
    sw = run.swarm
    wrong = P.Sealer(b"not the swarm key, long enough....")
    codec = Codec(16, b"not the swarm key")
    token = None
    if key == "alive":
        token = run.s.liveliness().declare_token(P.key(sw, "alive", "agent", "99"))
    end = time.monotonic() + seconds
    n = 0
    while time.monotonic() < end and run.running():
        j = int(rng.integers(0, N_AGENTS + 1))
        junk = rng.bytes(int(rng.integers(0, 100)))
        if key == "tick":
            ke = P.key(sw, "tick")
            forged = wrong.seal(ke, P.Tick(run.k + 1, (0,), (), True, b"x" * P.NONCE_LEN))
        elif key == "report":
            ke = P.key(sw, "report", j)
            forged = wrong.seal(ke, P.Hello(j % N_AGENTS, 3))
        elif key == "psi":
            ke = P.key(sw, "psi", j)
            forged = codec.encode(Psi(j % N_AGENTS, max(run.k, 0), 1, (0.0, 0.0, 0.0, 1.0), (0,)))
        elif key == "seeker":
            ke = P.key(sw, "seeker", j)
            for payload in (junk, wrong.seal(ke, P.Measure(max(run.k, 0), (0.0, 0.0, 0.0)))):
                run.s.get(ke, lambda _r: None, payload=payload, timeout=0.5)
            n += 2
            time.sleep(0.01)
            continue
        else:  # alive: the token, plus junk puts on the liveliness keys
            ke, forged = P.key(sw, "alive", "agent", j), junk + b"\x91"
        for data in (junk, forged[: int(rng.integers(1, len(forged) + 1))], forged):
            run.s.put(ke, data)
        n += 3
        time.sleep(0.01)
    if token is not None:
        token.undeclare()
    return f"{n} messages on {key}"


def _flood(run: Run, rng: np.random.Generator) -> str:
    j = int(rng.integers(0, N_AGENTS))
    pub = run.s.declare_publisher(
        P.key(run.swarm, "psi", j), congestion_control=zenoh.CongestionControl.DROP
    )
    forged = Codec(16, b"not the key").encode(Psi(j, 1, 5, (1.0, 2.0, 0.0, 9.0), (0,)))
    t0, sent = time.monotonic(), 0
    while (dt := time.monotonic() - t0) < 2.0 and run.running():
        while sent < 20000 * dt:
            pub.put(forged)
            pub.put(b"\x99junk")
            sent += 2
        time.sleep(0.001)
    pub.undeclare()
    return f"{sent} packets on psi/{j}"


def one_run(
    tmp: Path,
    r: int,
    fault: str,
    kf: Path,
    steps: int,
    particles: int,
    previous: list[tuple[str, bytes]],
    timeout: float,
) -> tuple[dict, list[tuple[str, bytes]]]:
    rng = np.random.default_rng([r, FAULTS.index(fault)])
    t0 = time.monotonic()
    run = Run(tmp, r, kf, steps, particles)
    killed: int | None = None
    detail = ""
    try:
        if not run.wait_tick(int(rng.integers(2, max(steps // 3, 3))), timeout):
            detail = "the swarm never ticked"
        elif fault == "stall":
            i, s = int(rng.integers(0, N_AGENTS)), float(rng.uniform(0.5, 5.0))
            run.agents[i].send_signal(signal.SIGSTOP)
            time.sleep(s)
            run.agents[i].send_signal(signal.SIGCONT)
            detail = f"agent {i} stopped {s:.1f} s"
        elif fault == "kill":
            killed = int(rng.integers(0, N_AGENTS))
            run.agents[killed].send_signal(signal.SIGKILL)
            detail = f"agent {killed} killed"
        elif fault == "junk":
            detail = _junk(run, rng, KEYS[int(rng.integers(0, len(KEYS)))], 3.0)
        elif fault == "flood":
            detail = _flood(run, rng)
        else:
            n = 0
            while run.running() and previous:
                for ke, data in previous:
                    run.s.put(ke, data)
                n += len(previous)
                time.sleep(0.05)
            detail = f"{n} messages of the previous run" if previous else "nothing to replay"
        try:
            wrc = run.world.wait(timeout=timeout)
            hang = False
        except subprocess.TimeoutExpired:
            hang = True
            run.world.kill()
            wrc = run.world.wait()
        end = time.monotonic() + 15.0
        arcs = []
        for p in run.agents:
            try:
                arcs.append(p.wait(timeout=max(end - time.monotonic(), 0.01)))
            except subprocess.TimeoutExpired:
                arcs.append(None)
        pids = [p.pid for p in (run.world, *run.agents)]
        orphans = sum(process_alive(pid) for pid in pids)
    finally:
        for p in (run.world, *run.agents):
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait()
        run.close()
    errs = {f.stem: f.read_text() for f in run.dir.glob("*.err")}
    # exit code 1 is an agent's clean give-up with one line (the world left while it was
    # stopped); a traceback, another code, a signal it was not sent or no exit is a crash
    bad_agent = any(rc not in (0, 1) for i, rc in enumerate(arcs) if i != killed)
    crash = any("Traceback" in e for e in errs.values()) or wrc != 0 or bad_agent
    written = (run.out / "summary.json").exists() and (run.out / "result.npz").exists()
    s = json.loads((run.out / "summary.json").read_text()) if written else {}
    row = {
        "bench": "chaos_run",
        "run": r,
        "fault": fault,
        "detail": detail,
        "world_rc": wrc,
        "agent_rcs": arcs,
        "agents_gave_up": sum(rc == 1 for rc in arcs),
        "status": s.get("status"),
        "results_written": written,
        "hang": hang,
        "crash": crash,
        "orphans": orphans,
        "wall_s": round(time.monotonic() - t0, 2),
        "rmse": s.get("rmse"),
        "lost": sorted(s.get("lost_agents", {})),
        "rejoined": sorted(s.get("rejoined_agents", {})),
        "refused": {
            name: sum(v for v in s.get(name, []) if v)
            for name in ("rejected", "foreign", "replayed", "future", "stale", "dropped_tick")
        },
        "world_dropped": s.get("world_dropped"),
    }
    if crash:
        row["stderr"] = {k: v[-400:] for k, v in errs.items() if v.strip()}
    return row, run.captured


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--particles", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0, help="seed of the fault draws")
    ap.add_argument("--timeout", type=float, default=120.0, help="a world running longer hangs")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    faults = [FAULTS[r % len(FAULTS)] for r in range(a.runs)]  # every fault, shuffled
    rng.shuffle(faults)
    rows = []
    previous: list[tuple[str, bytes]] = []
    with tempfile.TemporaryDirectory(prefix="bench_chaos_") as tmp:
        kf = Path(tmp) / "swarm.key"
        write_key_file(kf)
        for r, fault in enumerate(faults):
            row, previous = one_run(
                Path(tmp), r, fault, kf, a.steps, a.particles, previous, a.timeout
            )
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(
        json.dumps(
            {
                "bench": "chaos",
                "runs": len(rows),
                "completed": sum(r["status"] == "completed" and r["world_rc"] == 0 for r in rows),
                "results_written": sum(r["results_written"] for r in rows),
                "hangs": sum(r["hang"] for r in rows),
                "crashes": sum(r["crash"] for r in rows),
                "orphans": sum(r["orphans"] for r in rows),
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
