"""Stored run configurations written before a setting existed: the key reads as what the run did.

A run directory's ``config.yaml`` holds every setting it was resolved with. A setting added later is
absent from it, and filling it with today's default would change what an old run computes when it
is resumed or evaluated whenever that default is not the earlier behaviour (``to.stationary_retry``:
on now, never done before; ``to.watchdog``: off now, the solvers' on before). The baseline of every
key (:data:`cacto_cli.run_hash.HASH_BASELINE`, the value it means when absent) is that behaviour.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from cacto_cli.run_hash import HASH_BASELINE
from cacto_cli.settings import SCHEMA, fields_of


def with_absent_keys(stored: Mapping[str, Any]) -> dict[str, Any]:
    """``stored`` with each framework key it lacks set to the key's baseline (sections that are not
    mappings are left for validation to report)."""
    if not isinstance(stored, Mapping):
        return stored  # resolve_settings names what is wrong
    filled = copy.deepcopy(dict(stored))
    for section, baselines in HASH_BASELINE.items():
        if section not in SCHEMA:  # task: its keys come from the system plugin (migrate/task_keys.py)
            continue
        options = filled.setdefault(section, {})
        if isinstance(options, dict):
            for key, value in baselines.items():
                options.setdefault(key, copy.deepcopy(value))
    return filled


def changed_defaults() -> dict[tuple[str, str], Any]:
    """The framework keys whose default today is not what an earlier run did, with that baseline:
    where a run made before the key existed and a new run of the same file differ."""
    changed: dict[tuple[str, str], Any] = {}
    for section, baselines in HASH_BASELINE.items():
        if section in SCHEMA:
            fields = fields_of(section)
            for key, value in baselines.items():
                if key in fields and fields[key].default != value:
                    changed[(section, key)] = value
    return changed
