"""Evaluation of configurations and runs (SPEC §8), in three roles that import one way only.

Data (``results``, ``model``): what an evaluation produced. Computation (``grid``, ``pool``,
``warm_starts``, ``comparison``, ``cache``, ``run_eval``, ``curves``, ``config_eval``, ``evaluate``):
solving, comparing, caching, the entry points. Reporting (``outputs``, ``figures``, ``toy_figures``,
``plotting``): the CSV/JSON files and figures of results already computed. See docs/architecture.md.
"""
