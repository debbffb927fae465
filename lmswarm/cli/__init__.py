"""The ``lmswarm`` command line."""

from lmswarm.cli.app import main, make_parser

__all__ = ["main", "make_parser"]
