"""cacto: CACTO-SL (actor-critic with trajectory optimization and Sobolev learning) as a CLI tool."""

from __future__ import annotations

__version__ = "0.1.0"

import pluggy as _pluggy

#: Decorator for plugin hook implementations (``@cacto_cli.hookimpl``).
hookimpl = _pluggy.HookimplMarker("cacto")
