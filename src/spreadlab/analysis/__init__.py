"""Analysis of finished runs: read run directories, aggregate over seeds, draw, report.

Everything here reads run directories only (``spreadlab.rundir``; docs/run-directory.md), never
a live trainer, so a report can be rebuilt from disk and runs from other machines compared.
"""
