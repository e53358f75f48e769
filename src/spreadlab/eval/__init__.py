"""Evaluation: the metrics every algorithm is scored by (``metrics``)."""
