"""Zenoh agent and world processes (issue 4)."""
