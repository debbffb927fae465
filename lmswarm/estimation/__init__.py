"""Beliefs over the emitter: resampling, the particle filter (eqs. 17-19) and its re-seed, the
IEKF baseline, the reference bounds and the metrics."""
