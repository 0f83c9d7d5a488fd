"""Campaigns (docs/design.md §7): many runs from one spec, their table and a paper-style report.

``spec`` (CampaignSpec) → ``expand`` (resolved, keyed runs) → ``executors`` (inline, process
pool, Ray) mapping ``worker.run_task`` → ``table`` (runs.parquet) → ``report`` (HTML,
Markdown, LaTeX). The Python API is :mod:`darc_cli.campaign`: ``load``, ``run``, ``report``.
"""
