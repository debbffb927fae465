"""The sans-IO agent: a state machine driven by events (measurement in, packets in, packets out)."""
