"""Test-suite settings: Hypothesis writes nothing into the checkout; the compiled kernels are
in numba's disk cache before the first test; the processes the tests start take Ctrl-C as at a
terminal.

No example database (``database=None``: every run draws the examples of its own seed), and
Hypothesis's other caches (e.g. the constants it collects from the source) go to a temporary
folder removed when the session ends, so no ``.hypothesis/`` folder appears.
"""

from __future__ import annotations

import signal
import tempfile

from hypothesis import settings
from hypothesis.configuration import set_hypothesis_home_dir

settings.register_profile("lmswarm", database=None)
settings.load_profile("lmswarm")
_HOME = tempfile.TemporaryDirectory(prefix="lmswarm-hypothesis-")
set_hypothesis_home_dir(_HOME.name)


def pytest_sessionstart(session) -> None:
    """Compile the kernels once (or load them from the cache) before any test starts a swarm:
    in a fresh clone every agent process would otherwise compile them at once, on the run's
    deadlines, and miss plans."""
    from lmswarm.cli.app import warm_kernels
    from lmswarm.config import Scenario

    warm_kernels(Scenario())
    # A suite started as a background job (`pytest &`) has SIGINT ignored, which its children
    # inherit through exec, and Python keeps an ignored SIGINT ignored: the tests that press
    # Ctrl-C on a child would see it ignored. A handled signal is reset to the default on exec.
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_unconfigure(config) -> None:
    _HOME.cleanup()
