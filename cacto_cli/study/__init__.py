"""Studies: many training runs (variants × seeds) of one base configuration, trained, resumed,
evaluated on a region grid and summarized (``cacto study STUDY.yaml``).

:mod:`.spec` reads and checks a study file, :mod:`.runs` plans and trains the runs, :mod:`.evaluate`
evaluates a finished run (cached), :mod:`.summary` aggregates the runs (P3, the table) and
:mod:`.runner` puts the steps together in :func:`~cacto_cli.study.runner.run_study`.
"""
