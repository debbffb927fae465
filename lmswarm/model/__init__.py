"""The world as the paper models it: dynamics (eq. 2), the seeker (eqs. 4-8), the quantizer
(eqs. 20-21), the ground truth and the run's random streams."""
