"""Hook specifications of the ``cacto`` plugin system (pluggy project name ``"cacto"``).

A plugin is a module registered through the entry-point group ``cacto``::

    [project.entry-points.cacto]
    my_plugin = "my_package.plugin"

and implements one or more of the hooks below, decorated with ``cacto_cli.hookimpl``.
The built-in systems and costs in ``plugins/`` (package ``cacto_plugins``) use exactly this path.
"""

from __future__ import annotations

import pluggy

from cacto_cli.contracts import CostPlugin, SystemPlugin

hookspec = pluggy.HookspecMarker("cacto")


@hookspec
def cacto_register_systems() -> list[SystemPlugin]:
    """Return the systems this plugin provides, as :class:`cacto_cli.contracts.SystemPlugin`.

    Each system is built from its options (the ``system:`` section of a config, minus ``name``) and
    must return a :class:`cacto_cli.contracts.System`. It is built with its default options and
    checked when the plugin is loaded; a system that fails the checks is refused with its name.
    """
    raise NotImplementedError  # a specification: plugins implement it


@hookspec
def cacto_register_costs() -> list[CostPlugin]:
    """Return the costs this plugin provides, as :class:`cacto_cli.contracts.CostPlugin`.

    Each cost is built for a system from its options (the ``cost:`` section of a config, minus
    ``name``) and must return a :class:`cacto_cli.contracts.Cost` with running and terminal costs.
    """
    raise NotImplementedError  # a specification: plugins implement it
