"""docs/cli.md names every command and every option of the parser (lmswarm/cli/app.py)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from lmswarm.cli.app import make_parser
from lmswarm.cli.flags import FLAGS

DOC = (Path(__file__).resolve().parents[1] / "docs" / "cli.md").read_text()
SCENARIO = {f.flag for f in FLAGS} | {"--out", "--quiet"}


def _sections() -> dict[str, str]:
    """The text of each ``## `lmswarm ...` `` section, by every command its heading names."""
    out: dict[str, str] = {}
    parts = re.split(r"^## ", DOC, flags=re.M)
    for part in parts[1:]:
        heading, _, body = part.partition("\n")
        for cmd in re.findall(r"`lmswarm ([a-z0-9]+)", heading):
            out[cmd] = body
        if heading.startswith("Scenario options"):
            out["scenario options"] = body
    return out


def _commands(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def test_every_option_of_every_command_is_documented():
    sections = _sections()
    for name, p in _commands(make_parser()).items():
        assert name in sections, f"docs/cli.md has no section for lmswarm {name}"
        parsers = {name: p}
        if name == "study":
            parsers = {f"study {k}": q for k, q in _commands(p).items()}
        for label, q in parsers.items():
            for action in q._actions:
                if not action.option_strings or "--help" in action.option_strings:
                    continue
                flag = max(action.option_strings, key=len)
                where = sections["scenario options"] if flag in SCENARIO else sections[name]
                assert f"`{flag}" in where, f"lmswarm {label} {flag} is not in docs/cli.md"
