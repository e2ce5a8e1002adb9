"""System plugins of the first plugin contract: ``build`` returns a whole System (its own dt, horizon …)."""

from __future__ import annotations

from collections.abc import Callable

from cacto_cli.composing import build_region
from cacto_cli.contract_checks import check_declared_names, validate_system
from cacto_cli.contracts import PluginContractError, System, SystemPlugin
from cacto_cli.errors import ConfigError
from cacto_cli.progress import log_line
from cacto_cli.task import MAX_HORIZON, TaskSettings

# The systems a notice was printed for in this process (once each).
_NOTIFIED: set[str] = set()


def adopt_whole_system(
    name: str,
    owner: str,
    built: System,
    plugin: SystemPlugin,
    task: TaskSettings,
    source: str,
    notices: bool,
    refused: Callable[[Exception], ConfigError],
) -> System:
    """The System a first-contract plugin built, checked; the task section may add regions only."""
    if notices and name not in _NOTIFIED:
        _NOTIFIED.add(name)
        log_line(
            f"notice: {owner}: system {name!r} returns a whole System (plugin contract v1, deprecated); "
            "its task comes from its own options: have build return cacto_cli.contracts.Dynamics"
        )
    given = [k for k, v in task.to_dict().items() if k != "regions" and v is not None]
    if given:
        raise ConfigError(
            source,
            f"task.{given[0]}",
            f"system {name!r} follows plugin contract v1 and sets its own time step, horizon and "
            "limits (its system: options); the task: section applies to contract-v2 systems (give "
            f"these under system:, or install a version of {owner} made for contract v2)",
        )
    try:
        system = validate_system(built)
        check_declared_names(plugin, system)
    except PluginContractError as exc:
        raise refused(exc) from None
    if system.horizon > MAX_HORIZON:
        key = "system.horizon" if "horizon" in plugin.defaults() else "system"
        message = f"a horizon of {system.horizon} steps is more than the {MAX_HORIZON} cacto supports"
        raise ConfigError(source, key, message)
    if task.regions:
        regions = dict(system.regions)
        for region, raw in task.regions.items():
            regions[str(region)] = build_region(
                source, str(region), raw, system.state_names, system.dt, system.horizon, "task.regions"
            )
        system = System(**{**system.__dict__, "regions": regions})
    return system
