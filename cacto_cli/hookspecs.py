"""Hook specifications of the ``cacto`` plugin system (pluggy project name ``"cacto"``).

A plugin is a module registered through the entry-point group ``cacto``::

    [project.entry-points.cacto]
    my_plugin = "my_package.plugin"

and implements one or more of the hooks below, decorated with ``cacto_cli.hookimpl``.
The built-in systems and costs in ``plugins/`` (package ``cacto_plugins``) use exactly this path.
"""

from __future__ import annotations

import pluggy

from cacto_cli.contracts import CostPlugin, PluginContext, SystemPlugin

hookspec = pluggy.HookspecMarker("cacto")


@hookspec
def cacto_register_systems(context: PluginContext) -> list[SystemPlugin]:
    """Return the systems this plugin provides, as :class:`cacto_cli.contracts.SystemPlugin`.

    ``context`` says which cacto and which contract version call the hook; an implementation may
    leave the argument out (pluggy passes only the arguments it names). Each system is built from
    its options (the ``system:`` section of a config, minus ``name``) when a configuration uses it,
    and checked then; a system that fails is refused with its name, nothing else is affected.
    """
    raise NotImplementedError  # a specification: plugins implement it


@hookspec
def cacto_register_costs(context: PluginContext) -> list[CostPlugin]:
    """Return the costs this plugin provides, as :class:`cacto_cli.contracts.CostPlugin`.

    Each cost is built for the system a configuration pairs it with, from its options (the
    ``cost:`` section of a config, minus ``name``), and must return a
    :class:`cacto_cli.contracts.Cost` with running and terminal costs for that system.
    """
    raise NotImplementedError  # a specification: plugins implement it
