"""Choosing routes: mutual information (eqs. 9, 15), the receding horizon over 3^T plans, the
detection search, coordination (eqs. 10-14), the coverage GA and the method registry."""
