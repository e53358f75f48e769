"""spreadlab: cooperative multi-agent RL on coverage and task allocation (simple_spread)."""

__version__ = "0.1.0"
