"""The package version (a leaf: lmswarm.config stamps it into every scenario digest)."""

__version__ = "0.1.0"
