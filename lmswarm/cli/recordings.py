"""The command line of recordings and animations: ``simulate --mcap / --animate`` and
``export mcap`` (kept apart from app.py so the commands there stay a few lines)."""

from __future__ import annotations

import argparse
from pathlib import Path

from lmswarm.config import ConfigError

ANIMATION_SUFFIXES = (".gif", ".mp4")


def need(module: str, extra: str) -> None:
    """A ConfigError (one line, exit 2) naming the extra to install when ``module`` is
    missing."""
    import importlib.util

    if importlib.util.find_spec(module) is None:
        raise ConfigError(f'this needs {module}: pip install "lmswarm[{extra}]"')


def add_mcap_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mcap", metavar="FILE", help="write the run as an MCAP recording (Foxglove)")
    p.add_argument(
        "--mcap-particles",
        choices=("last", "every"),
        default="last",
        help="particle clouds in the recording: the last tick's (default) or every tick's",
    )


def add_simulate_args(p: argparse.ArgumentParser) -> None:
    add_mcap_args(p)
    p.add_argument(
        "--animate",
        metavar="FILE",
        help="write an animation of the run (.gif, or .mp4 with ffmpeg)",
    )
    p.add_argument(
        "--animate-every",
        type=int,
        default=1,
        metavar="N",
        help="one animation frame every N ticks (default 1), and the last tick",
    )


class SimulateOutputs:
    """What ``simulate`` records besides its result: checked before the run (a bad flag is
    one line, exit 2, before anything runs), observed during it, written after it."""

    def __init__(self, a: argparse.Namespace):
        self.mcap = Path(a.mcap) if a.mcap else None
        self.animate = Path(a.animate) if a.animate else None
        self.every_tick_clouds = a.mcap_particles == "every"
        self.animate_every = a.animate_every
        if self.mcap is not None:
            need("foxglove", "viz")
        if self.animate is not None:
            from lmswarm.viz.animation import check_animation_path

            if a.animate_every < 1:
                raise ConfigError("--animate-every must be >= 1")
            try:
                check_animation_path(self.animate)
            except ValueError as e:
                raise ConfigError(f"--animate: {e}") from None
        self.log = None
        if (self.mcap is not None and self.every_tick_clouds) or self.animate is not None:
            from lmswarm.viz.recording import CloudLog

            self.log = CloudLog()

    @property
    def observe(self):
        return self.log.observe if self.log is not None else None

    def write(self, res) -> list[str]:
        written = []
        clouds = self.log.clouds if self.log is not None else None
        if self.mcap is not None:
            from lmswarm.viz.recording import write_mcap

            particles = "every" if self.every_tick_clouds else "last"
            write_mcap(res, self.mcap, particles, clouds)
            written.append(f"{self.mcap} ({self.mcap.stat().st_size} bytes)")
        if self.animate is not None:
            from lmswarm.viz.animation import animate

            frames = animate(res, clouds, self.animate, self.animate_every)
            written.append(f"{self.animate} ({frames} frames)")
        return written


def cmd_export_mcap(a: argparse.Namespace) -> int:
    from lmswarm.cli.flags import FLAGS, scenario_from_args
    from lmswarm.config import Scenario
    from lmswarm.viz.recording import load_run, write_mcap

    need("foxglove", "viz")
    folder = Path(a.dir)
    if not (folder / "result.npz").exists():
        raise ConfigError(f"{folder} holds no run (result.npz is missing)")
    saved = folder / "scenario.toml"  # written beside result.npz since it exists
    flags = a.scenario is not None or any(
        getattr(a, f.dest) is not None for f in FLAGS if f.target is not None
    )
    # else the flags: a folder written before scenario.toml, or the user's choice
    use_saved = saved.exists() and not flags
    sc = Scenario.from_toml(saved) if use_saved else scenario_from_args(a)
    try:
        res = load_run(folder, sc)
    except ValueError as e:
        raise ConfigError(f"{saved if use_saved else 'the scenario flags'}: {e}") from None
    out = Path(a.out) if a.out else folder / "run.mcap"
    write_mcap(res, out)
    print(f"wrote {out} ({out.stat().st_size} bytes)")
    return 0


def world_sink(path: str | None, sc, world, n: int):
    """The world's live recording into ``path`` (agents/mcap_sink.py), after checking the
    extra; None without a path."""
    if path is None:
        return None
    need("foxglove", "viz")
    from agents.mcap_sink import McapSink

    return McapSink(path, sc, world, n)


def live_address(text: str) -> tuple[str, int]:
    """``swarm --foxglove [HOST:]PORT`` -> (host, port), checked before anything starts: a
    bad address, or one this machine cannot serve at, is one line (exit 2); port 0 becomes a
    free port (the launcher waits for the view there)."""
    import socket

    need("foxglove", "viz")
    need("websockets", "viz")
    from agents.commands import free_ports
    from agents.foxglove_live import parse_address

    try:
        host, port = parse_address(text)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    port = port or free_ports(1)[0]
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            raise ConfigError(f"--foxglove {text}: cannot serve there: {e.strerror}") from None
    return host, port


def live_view(a: argparse.Namespace, sc, key: bytes | None):
    """``watch --foxglove [HOST:]PORT``: the live Foxglove server (agents/foxglove_live.py),
    or None without the flag. A bad address, or a port in use, is one line (exit 2)."""
    if not a.foxglove:
        return None
    need("foxglove", "viz")
    need("websockets", "viz")
    import sys

    from agents.foxglove_live import FoxgloveLive, parse_address
    from lmswarm.wire.codec import Codec

    try:
        host, port = parse_address(a.foxglove)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    n = a.agents or sc.scenario.agents
    try:
        live = FoxgloveLive(host, port, sc, n, a.swarm, Codec(sc.quantizer.levels), key)
    except Exception as e:  # the SDK reports a bind failure as a plain exception
        raise ConfigError(f"--foxglove {a.foxglove}: cannot serve there: {e}") from None
    print(
        f"lmswarm watch: Foxglove live view at ws://{host}:{live.port} "
        "(Foxglove: Open connection -> Foxglove WebSocket)",
        file=sys.stderr,
        flush=True,
    )
    return live
