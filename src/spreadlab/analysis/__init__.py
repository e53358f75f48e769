"""Analysis of finished runs: read run directories, aggregate over seeds, draw, report.

Everything here reads run directories only (DESIGN.md, "The flow"), never a live trainer, so a
report can be rebuilt from disk and runs from other machines compared.
"""
