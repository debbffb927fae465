"""The scenario flags of the command line, in one table.

Each :class:`Flag` row names an option, the scenario value it sets (``section.key`` of
:class:`~lmswarm.config.Scenario`, or none for ``--scenario`` and ``--seed``) and how it parses.
The table drives all three uses of a flag, so a new scenario flag is one new row:

* :func:`add_arguments` puts every row on an ``argparse`` parser (choices and the default shown
  in the help come from :mod:`lmswarm.config`, not copies);
* :func:`scenario_from_args` builds the :class:`Scenario` a command runs (file, then flags);
* :func:`argv` gives the flags that were set as a command line for child processes (the swarm
  launcher starts the world and the agents with it), so a child builds the same scenario.
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from lmswarm.config import (
    COORDINATION,
    METHODS,
    NETEM_PRESETS,
    REFERENCES,
    SEARCHES,
    ConfigError,
    Scenario,
    load_scenario,
)
from netem import load_netem


@dataclass(frozen=True, slots=True)
class Flag:
    """One command-line option of a scenario: ``--particles N`` sets ``filter.particles``."""

    flag: str  # "--particles"
    target: tuple[str, str] | None  # (section, key) it overrides; None: not a scenario value
    help: str
    type: Callable[[str], Any] = str
    metavar: str | None = None
    choices: Sequence[str] | None = None  # a registry's live names (lmswarm.config)
    default: Any = None  # when not given; None: the scenario's value stands

    @property
    def dest(self) -> str:
        """The attribute of the parsed namespace (``--fov`` -> ``fov``)."""
        return self.flag.removeprefix("--").replace("-", "_")

    def default_text(self) -> str:
        """``(default: ...)`` of the paper scenario's value, for the help."""
        if self.target is None:
            return ""
        section, key = self.target
        return f" (default: {getattr(getattr(_paper(), section), key)})"


@functools.cache
def _paper() -> Scenario:
    """The paper scenario, built once for every flag's help (each command has every flag)."""
    return Scenario()


def _method(name: str) -> str:
    """``--method``: a policy that cannot be loaded is an argparse error saying why."""
    try:
        name in METHODS  # noqa: B015  # registers a policy:pkg.module:fn (lmswarm.config)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return name


FLAGS: tuple[Flag, ...] = (
    Flag("--scenario", None, "TOML scenario (default: the paper's)", metavar="FILE"),
    Flag("--seed", None, "root seed, an integer >= 0 (default 0)", int, default=0),
    # METHOD, not {random,...}: a usage line (any bad flag) then lists no names, and so reads
    # no entry points (importlib.metadata: 40 ms); the help lists them all
    Flag(
        "--method",
        ("planner", "method"),
        "planning method: %(choices)s; or policy:pkg.module:fn (a policy, docs/envs.md)",
        _method,
        metavar="METHOD",
        choices=METHODS,
    ),
    Flag(
        "--coordination",
        ("planner", "coordination"),
        "coordination mode of the proposed method",
        choices=COORDINATION,
    ),
    Flag(
        "--neighbours",
        ("planner", "neighbours"),
        "jacobi/colored: interact with the m nearest agents only (0: every agent in range)",
        int,
        "M",
    ),
    Flag("--particles", ("filter", "particles"), "particles per agent", int, "N"),
    Flag("--agents", ("scenario", "agents"), "number of agents", int, "N"),
    Flag("--steps", ("scenario", "n_steps"), "number of steps", int, "K"),
    Flag("--horizon", ("planner", "horizon"), "planning horizon", int, "T"),
    Flag(
        "--tail",
        ("planner", "tail"),
        "poses of straight flight scored after each plan's T (0: the paper's planner)",
        int,
        "M",
    ),
    Flag("--fov", ("seeker", "fov_deg"), "seeker half field of view, degrees", float, "DEG"),
    Flag("--bits", ("quantizer", "bits"), "quantizer bits per component", int, "K"),
    Flag(
        "--netem",
        ("comms", "netem"),
        f"link model: a preset ({', '.join(NETEM_PRESETS)}) or a TOML file",
        metavar="PRESET|FILE",
    ),
    Flag(
        "--window",
        ("comms", "window"),
        "redundancy window: earlier measurements repeated in each packet",
        int,
        "M",
    ),
    Flag(
        "--search",
        ("planner", "search"),
        "planning when no plan carries information",
        choices=SEARCHES,
    ),
    Flag(
        "--reference",
        ("filter", "reference"),
        "exact grid posterior on each run's data (costs about a run)",
        choices=REFERENCES,
    ),
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Every flag of :data:`FLAGS` on ``p`` (a flag not given parses as its ``default``)."""
    for f in FLAGS:
        p.add_argument(
            f.flag,
            type=f.type,
            metavar=f.metavar,
            choices=f.choices,
            default=f.default,
            help=f.help + f.default_text(),
        )


def overrides(a: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The scenario values the flags set, as :meth:`Scenario.replace` takes them."""
    over: dict[str, dict[str, Any]] = {}
    for f in FLAGS:
        value = getattr(a, f.dest)
        if f.target is not None and value is not None:
            section, key = f.target
            over.setdefault(section, {})[key] = value
    return over


def scenario_from_args(a: argparse.Namespace) -> Scenario:
    """The scenario file (or the paper's) with the flags applied, checked in full: a bad seed,
    value, preset or netem file is a :class:`ConfigError` here, before anything runs."""
    if a.seed < 0:  # SeedSequence takes entropy >= 0
        raise ConfigError(f"--seed must be an integer >= 0, not {a.seed}")
    sc = load_scenario(a.scenario)
    over = overrides(a)
    sc = sc.replace(**over) if over else sc
    load_netem(sc.comms.netem)  # a bad preset or file fails here, in one line
    return sc


def argv(a: argparse.Namespace) -> list[str]:
    """The flags of :data:`FLAGS` that are set in ``a``, as a command line (``--seed`` always):
    a child process parsing it builds the same scenario (floats print round-trip exact)."""
    out: list[str] = []
    for f in FLAGS:
        value = getattr(a, f.dest)
        if value is not None:
            out += [f.flag, str(value)]
    return out
