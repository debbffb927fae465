"""lmswarm: cooperative emitter localization by a patrolling swarm over a lossy network."""

__version__ = "0.1.0"
