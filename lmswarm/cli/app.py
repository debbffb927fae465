"""Command line: ``lmswarm simulate | montecarlo | swarm | world | agent | watch``.

Commands are thin: parse, build a scenario, call one function of the core, print.
User mistakes (bad options, bad scenario files) end in one line on stderr and exit code 2.
"""

from __future__ import annotations

import os

# One BLAS thread per process: runs are parallelized by process, and the matrices are small.
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from lmswarm.cli.flags import add_arguments as add_scenario_flags  # noqa: E402
from lmswarm.cli.flags import argv as scenario_argv  # noqa: E402
from lmswarm.cli.flags import scenario_from_args as build_scenario  # noqa: E402
from lmswarm.config import METHODS, ConfigError, Scenario, load_scenario  # noqa: E402

LEASE_DEFAULT_S, LEASE_MIN_S, LEASE_MAX_S = 1.0, 0.1, 600.0  # --lease, seconds


def _scenario_args(p: argparse.ArgumentParser) -> None:
    add_scenario_flags(p)
    p.add_argument("--out", metavar="DIR", help="write results into DIR")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def _fmt_comms(d: dict) -> str | None:
    """Link counters and what each agent missed, or None when nothing was counted."""
    links = d.get("links")
    if not links:
        return None
    keys = (
        "sent",
        "delivered",
        "lost",
        "duplicated",
        "corrupted",
        "queue_dropped",
        "late",
        "out_of_range",
    )
    parts = [f"{k.replace('_', '-')} {links[k]}" for k in keys if k in links]
    out = ["links: " + ", ".join(parts)]
    for label, key in (
        ("missed plans", "missed_plans"),
        ("missed measurements", "missed_measurements"),
        ("recovered from windows", "recovered"),
        ("rejected packets", "rejected"),
    ):
        v = d.get(key) if key in d else d.get(key + "_per_run")
        if v is not None and any(v):
            vals = " ".join(f"{x:g}" for x in v)
            suffix = " (mean per run)" if key not in d else ""
            out.append(f"{label} per agent{suffix}: {vals}")
    return "\n".join(out)


def _num(x, spec: str) -> str:
    """``x`` formatted by ``spec``, or ``n/a`` where it is missing or not finite (a printed
    line holds no NaN: e.g. the efficiency of a run whose bound is not finite)."""
    return format(x, spec) if x is not None and math.isfinite(x) else "n/a"


def _fmt_summary(d: dict) -> str:
    return (
        f"final RMSE {_num(d['rmse'], '.2f')} units   entropy {_num(d['entropy'], '.3f')} nat   "
        f"sqrt(CRB) {_num(d['crb_sqrt'], '.2f')}   efficiency {_num(d['efficiency'], '.2f')}   "
        f"decision {d['decision_ms_median']:.1f} ms (median)   wall {d['wall_s']:.1f} s"
    )


def _interrupted(saved: str) -> int:
    """The one line of a resumable command stopped by Ctrl-C or SIGTERM: what is saved."""
    print(f"\ninterrupted: {saved}; run the same command again to resume", file=sys.stderr)
    return 130


def _print_run(s: dict) -> None:
    """One run's summary line, its link counters, and its warnings (on stderr)."""
    print(_fmt_summary(s))
    comms = _fmt_comms(s)
    if comms:
        print(comms)
    for w in s.get("warnings", ()):  # a filter contradicted by its data (issue 12)
        print(w, file=sys.stderr)


def cmd_simulate(a: argparse.Namespace) -> int:
    from lmswarm.cli.recordings import SimulateOutputs
    from lmswarm.experiments.tasks import Progress
    from lmswarm.planning import methods
    from lmswarm.sim.simulator import simulate

    sc = build_scenario(a)
    extra = SimulateOutputs(a)  # --mcap, --animate: checked before the run
    p = sc.planner
    label = p.method + (f"/{p.coordination}" if methods.get(p.method).coordinated else "")
    n = sc.scenario.agents
    print(
        f"lmswarm simulate: {n} agents, {sc.scenario.n_steps} steps, {label}, "
        f"{sc.filter.particles} particles, T={p.horizon}, K={sc.quantizer.bits} bits, "
        f"seed {a.seed}"
    )
    bar = Progress(sc.scenario.n_steps + 1, label="ticks", quiet=a.quiet)
    res = simulate(sc, a.seed, progress=lambda k, K: bar.update(), observe=extra.observe)
    s = res.summary()
    _print_run(s)
    for w in extra.write(res):
        print("wrote " + w)
    if a.out:
        print("wrote " + ", ".join(_write_run(res, sc, Path(a.out), a.plot)))
    elif a.plot:
        print("note: --plot needs --out DIR to write the figure", file=sys.stderr)
    return 0


def cmd_montecarlo(a: argparse.Namespace) -> int:
    from lmswarm.experiments.montecarlo import run_montecarlo
    from lmswarm.planning import methods

    sc = build_scenario(a)
    if a.runs < 1:
        raise ConfigError("--runs must be >= 1")
    if a.jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    out = Path(a.out or "results/montecarlo")
    p = sc.planner
    print(
        f"lmswarm montecarlo: {a.runs} runs, {p.method}, {sc.filter.particles} particles, "
        f"{a.jobs} jobs, seed {a.seed} -> {out}"
    )
    t0 = time.monotonic()
    try:
        s = run_montecarlo(sc, a.runs, a.seed, a.jobs, out, quiet=a.quiet)
    except KeyboardInterrupt:
        return _interrupted(f"finished runs are saved in {out / 'runs'}")
    print()
    print(
        f"{'':24s}{'entropy mean':>14s}{'entropy sd':>12s}{'RMSE mean':>12s}{'RMSE sd':>10s}"
        f"{'sqrt(CRB)':>11s}{'efficiency':>12s}"
    )
    print(
        f"{'lmswarm ' + p.method:24s}{s['entropy_mean']:14.4f}{s['entropy_sd']:12.4f}"
        f"{s['rmse_mean']:12.2f}{s['rmse_sd']:10.2f}{s['crb_sqrt_mean']:11.2f}"
        f"{s['efficiency']:12.2f}"
    )
    if (paper := methods.get(p.method).paper) is not None:  # the paper's Table 2 row
        e, es, r, rs = paper
        print(f"{'paper ' + p.method:24s}{e:14.4f}{es:12.4f}{r:12.2f}{rs:10.2f}")
    comms = _fmt_comms(s)
    if comms:
        print(comms)
    new = s["runs"] - s["resumed"]
    print(
        f"{new} runs in {time.monotonic() - t0:.0f} s ({s['resumed']} resumed); decision "
        f"{s['decision_ms_median']:.1f} ms median; wrote {out}/summary.json, runs.csv, "
        "curves.npz, fig3.png"
    )
    from lmswarm.experiments import parquet

    if parquet.available():  # the [data] extra: the same runs as Parquet tables
        print("wrote " + ", ".join(str(p) for p in parquet.export_montecarlo(out)))
    return 0


def _zenoh_args(p: argparse.ArgumentParser, keyed: bool = False) -> None:
    """Zenoh options; ``keyed`` adds those of a swarm member (world, agent)."""
    p.add_argument("--swarm", default="default", help="swarm name in the key space")
    p.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh endpoint to connect to (repeatable)",
    )
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config to start from")
    if keyed:
        p.add_argument(
            "--connect-timeout",
            type=float,
            default=10.0,
            metavar="S",
            help="give up when the world is not reachable after S seconds (default 10)",
        )
        _key_args(p)


def _key_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--hardened",
        action="store_true",
        help="mutual TLS with one certificate per member and Zenoh access control per "
        "member (tls/ endpoints; lmswarm swarm makes the run's certificates)",
    )
    p.add_argument(
        "--tls-dir",
        metavar="DIR",
        help="with --hardened: the folder of the run's CA (ca.pem) and this member's "
        "certificate and key (python -m agents.certs DIR N makes one)",
    )
    p.add_argument(
        "--key-file",
        metavar="FILE",
        help="the swarm key (mode 600, at least 16 bytes), the same for the world and every "
        "agent; lmswarm swarm makes a fresh one per run without it",
    )
    p.add_argument(
        "--insecure",
        action="store_true",
        help="no authentication: anyone who reaches the Zenoh network can forge any message",
    )


def _check_runtime_args(a: argparse.Namespace) -> None:
    """Swarm names, periods and waits: one line (exit 2) for a bad one (seeds: flags)."""
    import math

    from agents.protocol import check_swarm

    try:
        check_swarm(a.swarm)
    except ValueError as e:
        raise ConfigError(f"--swarm: {e}") from None
    for name, lo, strict in (
        ("period", 0.0, True),
        ("wait", 0.0, False),
        ("tick_timeout", 0.0, True),
        ("connect_timeout", 0.0, True),
    ):
        v = getattr(a, name, None)
        if v is None:
            continue
        if not math.isfinite(v) or v < lo or (strict and v == lo):
            flag = "--" + name.replace("_", "-")
            raise ConfigError(f"{flag} must be a finite number {'>' if strict else '>='} {lo:g}")
    lease = getattr(a, "lease", None)
    if lease is not None and not (math.isfinite(lease) and LEASE_MIN_S <= lease <= LEASE_MAX_S):
        raise ConfigError(
            f"--lease must be a number of seconds in [{LEASE_MIN_S:g}, {LEASE_MAX_S:g}]"
        )


def _check_key_args(a: argparse.Namespace) -> None:
    """The rules of the key flags (``_key_args``), for every command that takes them."""
    if a.insecure and a.key_file:
        raise ConfigError("--insecure and --key-file exclude each other")
    if a.insecure and a.hardened:
        raise ConfigError("--hardened needs a swarm key (it cannot go with --insecure)")


def _harden(a: argparse.Namespace, conf, role: str, n: int, plane: str = "shared") -> None:
    """Mutual TLS and access control on ``conf`` with --hardened (the key rules are checked
    by :func:`_run_key` before); ``plane``: the access rules of which (agents.zconf.acl)."""
    if not a.hardened:
        if a.tls_dir:
            raise ConfigError("--tls-dir goes with --hardened")
        return
    from agents.certs import CertError
    from agents.zconf import bad_endpoints, harden

    if not a.tls_dir:
        raise ConfigError("--hardened needs --tls-dir DIR (the run's certificates)")
    bad = bad_endpoints([*a.listen, *a.connect])
    if bad:
        raise ConfigError(f"--hardened needs tls/ endpoints, not {', '.join(bad)}")
    try:
        harden(conf, role, n, a.swarm, a.tls_dir, plane)
    except CertError as e:
        raise ConfigError(str(e)) from None


def _run_key(a: argparse.Namespace, sc: Scenario) -> bytes | None:
    """The swarm key: --key-file, else the launcher's, else the scenario's comms.key;
    None with --insecure; a ConfigError if there is none."""
    from agents import keys

    _check_key_args(a)
    if a.insecure:
        return None
    try:
        if a.key_file:
            return keys.read_key_file(a.key_file)
        key = keys.from_env()
    except keys.KeyError_ as e:
        raise ConfigError(str(e)) from None
    if key is None:
        key = sc.comms.key_bytes
    if key is None:
        raise ConfigError(
            "no swarm key: give --key-file FILE (the same for the world and every agent) or "
            "--insecure"
        )
    return key


def _first(e: BaseException) -> str:
    """The message of a Zenoh error without its Rust source location."""
    return str(e).split(" at /")[0].strip()


def _lease_ms(a: argparse.Namespace) -> int:
    """The control plane's Zenoh lease (``--lease``, checked by _check_runtime_args), ms."""
    return round(1000 * getattr(a, "lease", 1.0))


def _zconf(a: argparse.Namespace, autoconnect: bool = False):
    from agents.zconf import make_config

    try:
        return make_config(
            a.listen, a.connect, a.zenoh_config, lease_ms=_lease_ms(a), autoconnect=autoconnect
        )
    except Exception as e:  # zenoh reports bad endpoints or files as plain exceptions
        raise ConfigError(f"zenoh configuration: {_first(e)}") from None


def _graceful_sigterm() -> None:
    import signal

    def stop(_signum, _frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})  # a launcher's child: blocked


def _write_run(res, sc: Scenario, out: Path, plot: bool, extra: dict | None = None) -> list[str]:
    from lmswarm.experiments.tasks import write_json
    from lmswarm.sim.record import summary_json

    out.mkdir(parents=True, exist_ok=True)
    res.save(out / "result.npz")
    write_json(out / "summary.json", summary_json(res, extra))
    written = ["result.npz", "summary.json", *_write_scenario(sc, out)]
    if plot:
        from lmswarm.viz.plots import fig2

        fig2(res, out / "fig2.png")
        written.append("fig2.png")
    return [str(out / w) for w in written]


def _write_scenario(sc: Scenario, out: Path) -> list[str]:
    """The run's scenario beside its result (``scenario.toml``, the scenario file format,
    ``lmswarm export`` reads it), with a netem file's link model copied beside it
    (``netem.toml``); ``comms.key`` stays out (a secret)."""
    from lmswarm.config import NETEM_PRESETS
    from netem import load_netem

    netem = sc.comms.netem
    written = ["scenario.toml"]
    if netem not in NETEM_PRESETS:
        (out / "netem.toml").write_text(load_netem(netem).to_toml())
        netem = "netem.toml"
        written.append(netem)
    (out / "scenario.toml").write_text(sc.to_toml(netem=netem, key=False))
    return written


def cmd_world(a: argparse.Namespace) -> int:
    from agents import stop
    from agents.keys import CHILD
    from agents.world_proc import SessionError, format_run_counters, run_world
    from lmswarm.cli.recordings import world_sink
    from lmswarm.experiments.tasks import Progress

    stop.install()
    _check_runtime_args(a)
    sc = build_scenario(a)
    key = _run_key(a, sc)
    conf = _zconf(a)
    n = sc.scenario.agents
    _harden(a, conf, "world", n)
    bar = Progress(sc.scenario.n_steps + 1, label="ticks", quiet=a.quiet)
    tick_log = open(a.tick_log, "a", buffering=1) if a.tick_log else None  # noqa: SIM115

    def progress(k: int, _K: int) -> None:
        bar.update()
        if tick_log is not None:  # the tick that ends now, then the next one starts
            tick_log.write(f"{k + 1}\n")

    try:
        res, sink = run_world(
            conf,
            sc,
            a.seed,
            n,
            a.swarm,
            key,
            wire=_world_wire(a),
            pace=a.pace,
            period=a.period,
            wait_s=a.wait,
            tick_timeout=a.tick_timeout,
            lease_s=a.lease,
            progress=progress,
            sink_of=lambda w: world_sink(a.mcap, sc, w.world, n),  # --mcap: live, or None
        )
    except SessionError as e:
        print(f"lmswarm world: cannot open the Zenoh session: {e}", file=sys.stderr)
        return 2
    finally:
        if tick_log is not None:
            tick_log.close()
    sink and sink.close(res)
    s = res.summary()
    code = {"completed": 0, "aborted": 1, "interrupted": 130}[res.status]
    _say_status(res.status, res.reason, bool(os.environ.get(CHILD)))
    if a.out:
        written = _write_run(res, sc, Path(a.out), a.plot and res.status == "completed")
    if res.status == "interrupted":
        return code
    if res.status == "completed":
        _print_run(s)
        more = format_run_counters(s)
        if more:
            print(more)
        lost = s.get("lost_agents")
        if lost:
            print("lost agents: " + ", ".join(f"{i} at tick {v['tick']}" for i, v in lost.items()))
        if "finished_agents" in s:
            print(f"metrics over the agents that finished: {s['finished_agents']}")
        elif a.pace == "barrier" and n >= 2 and sc.scenario.n_steps >= 2:
            from agents.timeline import format_path, run_path

            print(format_path(run_path(res)))
    if a.out:
        print("wrote " + ", ".join(written))
    return code


def _say_status(status: str, reason: str, child: bool) -> None:
    """The world's line on stderr for a run that did not simply complete (an interrupted
    launcher's child is quiet: the launcher says it)."""
    if status == "aborted" or (status == "interrupted" and not child):
        print(f"lmswarm world: run {status}: {reason}", file=sys.stderr)
    elif status == "completed" and reason:  # completed without some finishers
        print(f"lmswarm world: run completed, but {reason}", file=sys.stderr)


def cmd_agent(a: argparse.Namespace) -> int:
    from agents import stop
    from agents.agent_proc import main as agent_main
    from agents.zconf import is_multicast
    from netem import load_netem

    stop.install()
    _check_runtime_args(a)
    sc = build_scenario(a)
    if not 0 <= a.id < sc.scenario.agents:
        raise ConfigError(f"--id must be in 0..{sc.scenario.agents - 1}")
    key = _run_key(a, sc)
    conf = _zconf(a)
    split = bool(a.radio_listen or a.radio_connect)  # the control plane's rules only
    _harden(a, conf, f"agent{a.id}", sc.scenario.agents, "control" if split else "shared")
    radio_conf, wire = _radio(a, f"agent{a.id}", sc.scenario.agents, key)
    return agent_main(
        sc,
        a.seed,
        a.id,
        sc.scenario.agents,
        a.swarm,
        conf,
        load_netem(sc.comms.netem),
        key,
        a.connect_timeout,
        a.connect,
        radio_conf,
        wire,
        any(is_multicast(e) for e in [*a.radio_listen, *a.radio_connect]),
        a.lease,
    )


def _world_wire(a: argparse.Namespace):
    from agents.wire import WireCounter, port_of

    def ports(eps: list[str]) -> set[int]:
        return {p for e in eps if e.startswith("tcp/") and (p := port_of(e)) is not None}

    return WireCounter({"control": (ports(a.listen), ports(a.connect))})


def _radio(a: argparse.Namespace, role: str, n: int, key: bytes | None):
    """The radio plane's Zenoh config (None: it shares the control plane's session) and the
    per-plane wire counter (:mod:`agents.wire`). With --hardened the radio plane is hardened
    too: mutual TLS on ``tls/`` endpoints, or user/password from the swarm key on unicast
    ``udp/`` ones, with the radio plane's access rules (:mod:`agents.zconf`)."""
    from agents.wire import WireCounter, port_of
    from agents.zconf import RADIO_LEASE_MS, harden, harden_udp_radio, make_config, radio_kind

    def ports(eps: list[str]) -> set[int]:
        return {p for e in eps if e.startswith(("tcp/", "tls/")) and (p := port_of(e)) is not None}

    control = (ports(a.listen), ports(a.connect))
    if not (a.radio_listen or a.radio_connect):
        return None, WireCounter({"shared": control})
    kind = None
    if a.hardened:
        try:
            kind = radio_kind([*a.radio_listen, *a.radio_connect])
        except ValueError as e:
            raise ConfigError(str(e)) from None
    try:
        lease = max(RADIO_LEASE_MS, _lease_ms(a))  # never shorter than the control plane's
        conf = make_config(a.radio_listen, a.radio_connect, lease_ms=lease, autoconnect=False)
    except Exception as e:  # zenoh reports bad endpoints as plain exceptions
        raise ConfigError(f"radio plane: {_first(e)}") from None
    if kind == "tls":
        harden(conf, role, n, a.swarm, a.tls_dir, plane="radio")
    elif kind == "udp" and key is not None:  # --hardened has a key (_check_key_args)
        harden_udp_radio(conf, role, n, a.swarm, key)
    radio = (ports(a.radio_listen), ports(a.radio_connect))
    planes = {"control": control, "radio": radio} if any(radio) else {"control": control}
    return conf, WireCounter(planes)  # a UDP radio plane has no kernel counters


def warm_kernels(sc: Scenario) -> None:
    """Compile the compiled kernels, or load them from numba's disk cache, once in this
    process (lmswarm._jit): on a fresh install the first swarm would otherwise compile them in
    every child at once (about 6 s of CPU each), on the run's deadlines. A no-op on the
    pure-numpy path."""
    from lmswarm import _jit

    if not _jit.enabled():
        return
    from lmswarm.model.fusion_kernel import warm
    from lmswarm.model.seeker import SeekerModel
    from lmswarm.planning.information import warm_kernels as warm_planner

    model = SeekerModel(sc.seeker, sc.quantizer, sc.prior)
    warm_planner(model)
    warm(model)
    if sc.planner.method == "coverage":
        from lmswarm.planning.coverage_kernel import warm as warm_coverage

        warm_coverage()


def cmd_swarm(a: argparse.Namespace) -> int:
    from agents import keys
    from agents.launcher import run_swarm

    _check_runtime_args(a)
    sc = build_scenario(a)  # validate everything here, before any process starts
    passthrough = scenario_argv(a)
    _check_key_args(a)
    if a.hardened and a.radio == "multicast":
        raise ConfigError(
            "--hardened cannot go with --radio multicast (Zenoh's multicast transport "
            "authenticates no peer): use --radio tcp or udp"
        )
    try:
        key = (
            None
            if a.insecure
            else (keys.read_key_file(a.key_file) if a.key_file else keys.generate())
        )
    except keys.KeyError_ as e:
        raise ConfigError(str(e)) from None
    out = Path(a.out or "results/swarm")
    if a.mcap:
        from lmswarm.cli.recordings import need

        need("foxglove", "viz")
    from lmswarm.cli.recordings import live_address

    view = live_address(a.foxglove) if a.foxglove else None  # checked here: one line, exit 2
    warm_kernels(sc)
    p = sc.planner
    auth = "unauthenticated (--insecure)" if key is None else "authenticated"
    print(
        f"lmswarm swarm: {sc.scenario.agents} agent processes + world over Zenoh on "
        f"127.0.0.1, {p.method}, {a.pace} pacing, netem {sc.comms.netem}, seed {a.seed}, "
        f"swarm {a.swarm}, {auth}",
        flush=True,
    )
    return run_swarm(
        passthrough,
        sc.scenario.agents,
        a.swarm,
        out,
        a.pace,
        a.period,
        a.plot,
        a.quiet,
        a.wait,
        key,
        a.tick_timeout,
        a.hardened,
        a.tls_dir,
        a.key_file,
        str(Path(a.mcap).resolve()) if a.mcap else None,
        a.radio,
        view,
        _view_scenario(sc) if view else "",
        a.lease,
    )


def _view_scenario(sc: Scenario) -> str:
    """The run's scenario for the live view's watch (its key stays out: the launcher hands
    the run's key to its children; a netem file by its absolute path)."""
    from lmswarm.config import NETEM_PRESETS

    netem = sc.comms.netem
    netem = netem if netem in NETEM_PRESETS else str(Path(netem).resolve())
    return sc.to_toml(netem=netem, key=False)


def cmd_watch(a: argparse.Namespace) -> int:
    from agents.watch import watch
    from lmswarm.wire.codec import Codec

    sc = load_scenario(a.scenario)  # the codec (quantizer levels) of the run
    if a.agents is not None and not 1 <= a.agents <= 256:
        raise ConfigError("--agents must be in 1..256")
    key = _run_key(a, sc)
    conf = _zconf(a, autoconnect=True)  # it connects to the world and finds the agents
    _harden(a, conf, "watch", a.agents or sc.scenario.agents)
    _graceful_sigterm()
    from lmswarm.cli.recordings import live_view

    live = live_view(a, sc, key)  # --foxglove: the same run live over the Foxglove WebSocket
    return watch(conf, a.swarm, Codec(sc.quantizer.levels), a.once, a.timeout, key=key, live=live)


def cmd_table2(a: argparse.Namespace) -> int:
    from lmswarm.experiments.table2 import format_table, run_table2
    from lmswarm.planning.methods import names

    sc = build_scenario(a)
    if a.runs < 1 or a.jobs < 1:
        raise ConfigError("--runs and --jobs must be >= 1")
    methods = tuple(a.methods.split(",")) if a.methods else names()
    if a.method and a.method not in methods:  # --method adds one, e.g. policy:pkg.module:fn
        methods += (a.method,)
    bad = [m for m in methods if m not in METHODS]  # METHODS also loads policy:pkg.module:fn
    if bad:
        raise ConfigError(f"--methods: unknown {', '.join(bad)}; valid: {', '.join(names())}")
    out = Path(a.out or "results/table2")
    print(
        f"lmswarm table2: {a.runs} runs x {len(methods)} methods, {a.jobs} jobs, seed "
        f"{a.seed} -> {out}"
    )
    try:
        summaries = run_table2(sc, a.runs, a.seed, a.jobs, out, methods, quiet=a.quiet)
    except KeyboardInterrupt:
        return _interrupted(f"finished runs are saved under {out}")
    print()
    print(format_table(summaries))
    print(f"wrote {out}/table2.csv, fig2.png, fig3.png")
    return 0


def cmd_study_run(a: argparse.Namespace) -> int:
    from lmswarm.experiments.study import Study, report_rows, run_study

    study = Study.from_toml(a.file)
    if a.jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    out = Path(a.out or f"results/study-{study.name}")
    cells = study.cells()
    where = f"Dask cluster {a.dask}" if a.dask else f"{a.jobs} jobs"
    print(
        f"lmswarm study: {study.name}: {len(cells)} cells x {study.replicates} replicates, "
        f"{where} -> {out}"
    )
    try:
        n = run_study(study, out, a.jobs, progress=not a.quiet, dask=a.dask)
    except KeyboardInterrupt:
        return _interrupted(f"finished replicates are in {out}/study.sqlite")
    report_rows(out)
    print(f"{n} replicates run; wrote {out}/study.sqlite and {out}/report.md")
    return 0


def cmd_study_report(a: argparse.Namespace) -> int:
    from lmswarm.experiments.store import DB_NAME
    from lmswarm.experiments.study import report_rows

    out = Path(a.dir)
    if not (out / DB_NAME).exists():
        raise ConfigError(f"{out} holds no study ({DB_NAME} is missing)")
    report_rows(out)
    print((out / "report.md").read_text())
    return 0


def cmd_study_export(a: argparse.Namespace) -> int:
    from lmswarm.experiments.parquet import export_study

    print("wrote " + ", ".join(str(p) for p in export_study(a.dir, a.out)))
    return 0


def make_parser() -> argparse.ArgumentParser:
    from lmswarm.cli import recordings

    ap = argparse.ArgumentParser(
        prog="lmswarm",
        description="Cooperative emitter localization by a patrolling swarm: simulator and "
        "Zenoh runtime.",
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("simulate", help="one seeded run of a scenario")
    _scenario_args(p)
    p.add_argument("--plot", action="store_true", help="write fig2.png (routes, particles)")
    recordings.add_simulate_args(p)
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("export", help="a saved run or study in open formats (MCAP, Parquet)")
    esub = p.add_subparsers(dest="export_command", required=True, metavar="FORMAT")
    q = esub.add_parser("mcap", help="a run folder's result.npz as an MCAP recording")
    q.add_argument("dir", help="the run's folder (simulate --out, swarm --out)")
    add_scenario_flags(q)  # the run's scenario: its digest must match result.npz's
    q.add_argument("--out", metavar="FILE", help="the recording (default DIR/run.mcap)")
    q.set_defaults(func=recordings.cmd_export_mcap)
    p = sub.add_parser("montecarlo", help="many seeded runs, resumable; Table 2 row")
    _scenario_args(p)
    p.add_argument("--runs", type=int, default=100, help="number of runs (default 100)")
    p.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes (default: all cores)",
    )
    p.set_defaults(func=cmd_montecarlo)
    p = sub.add_parser("study", help="communication-degradation studies (TOML), resumable")
    ssub = p.add_subparsers(dest="study_command", required=True, metavar="ACTION")
    q = ssub.add_parser("run", help="run (or resume) every replicate of a study file")
    q.add_argument("file", help="study TOML file, e.g. studies/loss.toml")
    q.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes")
    q.add_argument("--out", metavar="DIR", help="output folder (default results/study-NAME)")
    q.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run replicates on the Dask cluster with this scheduler (e.g. tcp://host:8786) "
        'instead of local processes; needs pip install "lmswarm[dask]"',
    )
    q.add_argument("--quiet", action="store_true", help="no progress output")
    q.set_defaults(func=cmd_study_run)
    q = ssub.add_parser("report", help="tables per factor from a study folder (report.md)")
    q.add_argument("dir", help="the study's output folder")
    q.set_defaults(func=cmd_study_report)
    q = ssub.add_parser("export", help="a study folder's store as Parquet (replicates, curves)")
    q.add_argument("dir", help="the study's output folder")
    q.add_argument("--out", metavar="DIR", help="where to write (default: the study folder)")
    q.set_defaults(func=cmd_study_export)
    p = sub.add_parser("table2", help="every method on the same seeds: Table 2, Fig. 2, 3")
    _scenario_args(p)
    p.add_argument("--runs", type=int, default=100, help="runs per method (default 100)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes")
    p.add_argument(
        "--methods",
        help="comma-separated subset of the methods --method takes, or policy:pkg.module:fn "
        "(default: all)",
    )
    p.set_defaults(func=cmd_table2)
    for name, func, helptext in (
        ("swarm", cmd_swarm, "the world and N agent processes over Zenoh on loopback"),
        ("world", cmd_world, "the world process alone (for runs across machines)"),
        ("agent", cmd_agent, "one agent process alone (for runs across machines)"),
    ):
        p = sub.add_parser(name, help=helptext)
        _scenario_args(p)
        p.add_argument(
            "--lease",
            type=float,
            default=LEASE_DEFAULT_S,
            metavar="S",
            help="the control plane's Zenoh lease: a peer silent for S seconds is gone (default "
            "1; raise it on a slow or lossy link, e.g. 5 on a shared 20 kbit/s link: "
            "docs/radio.md)",
        )
        if name != "agent":
            p.add_argument(
                "--pace",
                choices=("barrier", "realtime"),
                default="barrier",
                help="barrier: a tick ends when every live agent reported; realtime: fixed period",
            )
            p.add_argument("--period", type=float, default=1.0, help="realtime tick period, s")
            p.add_argument(
                "--wait", type=float, default=30.0, help="seconds to wait for the agents to appear"
            )
            p.add_argument(
                "--tick-timeout",
                type=float,
                metavar="S",
                help="barrier: go on without the agents that did not report a tick after S "
                "seconds (default: 10 median tick durations, at least 2 s; 30 s for tick 0)",
            )
            p.add_argument("--plot", action="store_true", help="write fig2.png")
            p.add_argument(
                "--mcap", metavar="FILE", help="record the run live as MCAP (the world writes it)"
            )
            if name == "world":
                p.add_argument(
                    "--tick-log",
                    metavar="FILE",
                    help="append each tick's number to FILE as it starts (for testbeds that "
                    "act at a given tick)",
                )
        if name == "agent":
            p.add_argument("--id", type=int, required=True, help="agent id, 0..N-1")
            p.add_argument(
                "--radio-listen",
                action="append",
                default=[],
                metavar="ENDPOINT",
                help="the radio plane (Psi packets and their catch-up) on a Zenoh session of "
                "its own, listening here: tcp/, udp/ or a udp/ multicast group "
                "(udp/224.0.0.224:7450#iface=eth1), with --hardened tls/ or unicast udp/; "
                "repeatable (default: the radio plane shares the control plane's session and "
                "endpoints)",
            )
            p.add_argument(
                "--radio-connect",
                action="append",
                default=[],
                metavar="ENDPOINT",
                help="radio plane endpoint to connect to (repeatable)",
            )
        if name == "swarm":
            p.add_argument("--swarm", default=f"run{os.getpid()}", help="swarm name")
            p.add_argument(
                "--radio",
                choices=("shared", "tcp", "udp", "multicast"),
                default="shared",
                help="the radio plane: on the control plane's session (shared, the default) "
                "or a session of its own over TCP (TLS with --hardened), UDP unicast or a UDP "
                "multicast group on lo",
            )
            _key_args(p)
            p.add_argument(
                "--foxglove",
                metavar="[HOST:]PORT",
                help="serve the run live to Foxglove (a watch child; host 127.0.0.1 unless "
                "given, port 0 picks a free one)",
            )
        else:
            _zenoh_args(p, keyed=True)
        p.set_defaults(func=func)
    p = sub.add_parser("watch", help="show a running swarm live (read-only Zenoh observer)")
    _zenoh_args(p)
    p.add_argument("--scenario", metavar="FILE", help="the run's TOML scenario, for its codec")
    p.add_argument(
        "--agents",
        type=int,
        metavar="N",
        help="the swarm's size, for --hardened's access rules (default: the scenario's)",
    )
    _key_args(p)
    p.add_argument("--once", action="store_true", help="print one block after the first tick")
    p.add_argument(
        "--timeout",
        type=float,
        metavar="S",
        help="exit (code 1) after S seconds without any message (default: wait forever)",
    )
    p.add_argument(
        "--foxglove",
        metavar="[HOST:]PORT",
        help="also serve the run live to Foxglove over its WebSocket protocol (host "
        "127.0.0.1 unless given; port 0 picks a free one)",
    )
    p.set_defaults(func=cmd_watch)
    return ap


def _kernels_checked() -> None:
    """A bad ``LMSWARM_KERNELS`` (or ``numba`` without numba) is a user mistake: one line."""
    from lmswarm import _jit

    try:
        _jit.enabled()
    except RuntimeError as e:
        raise ConfigError(str(e)) from None


def main(argv: list[str] | None = None) -> int:
    ap = make_parser()
    a = ap.parse_args(argv)
    try:
        _kernels_checked()
        return a.func(a)
    except ConfigError as e:
        print(f"lmswarm: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nlmswarm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (`lmswarm ... | head`): stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
