"""Shared, tested parts of every algorithm: networks, returns, normalisation."""
