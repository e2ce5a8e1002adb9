"""The one migration boundary: what earlier versions of cacto wrote, converted to today's shapes on load.

Everything that knows an earlier shape lives here, and the rest of ``cacto_cli`` sees only the
current ones (``tests/test_migrate.py`` greps for the names):

- :mod:`.task_keys`: configurations with the task keys (dt, horizon, box, limits …) in ``system:``,
  written before the ``task:`` section, and TO jobs of processes of that code;
- :mod:`.layout`: the layout of a run directory (``layout.json``'s ``layout_version``; absent: a run
  made before it, of layout 0 without a ``task:`` section or layout 1 with one), how it is stored
  back, and the configuration hashes its checkpoints may carry;
- :mod:`.hashes`: the configuration hashes that earlier releases computed;
- :mod:`.cache_keys`: the evaluation-cache keys of runs made before the ``task:`` section;
- :mod:`.contract_v1`: system plugins of the first plugin contract (``build`` returns a whole System).
"""
