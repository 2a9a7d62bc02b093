"""Benchmarks of ctrljax against solve_ivp / python-control (issue 6): ``python -m benchmarks.run``."""
