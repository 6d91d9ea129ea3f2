"""Studies built on the closed loop: robustness campaigns (and, after the restructure, tuning,
experiments and accuracy)."""
