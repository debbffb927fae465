"""The in-process simulator (virtual clock) and the run record it fills."""
