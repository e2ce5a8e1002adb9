"""Which warm starts TO may start from: a diverged policy rollout is not one of them.

An early actor can drive a rollout far outside anything the system was trained on (measured on a
third-party arm: states ~5e7 and controls ~5e4 against limits of 40 and 20). Such a warm start is
not a better guess than the naive one, and fatrop started from it did not return at all. The rule:
a rollout has diverged when any value is not finite, when a state leaves the sampling box widened
``limit`` times about its centre (angle states excepted: a car that loops legitimately carries its
heading far past ±π), or when a control exceeds ``limit`` times ``control_max``.
"""

from __future__ import annotations

import numpy as np

from cacto_cli.contracts import System


def warm_start_divergence(
    system: System, states: np.ndarray, controls: np.ndarray, limit: float
) -> str | None:
    """Why the warm start (states (H+1, n), controls (H, m)) has diverged, or None when it may be used."""
    for label, array in (("states", states), ("controls", controls)):
        bad = ~np.isfinite(array)
        if bad.any():
            node = int(np.argwhere(bad)[0][0])
            return f"warm-start {label} are not finite (NaN or inf, first at node {node})"
    low = np.asarray(system.sampling_low, dtype=float)
    high = np.asarray(system.sampling_high, dtype=float)
    centre, half = (high + low) / 2, (high - low) / 2
    reach = np.abs(states - centre) - limit * np.maximum(half, 1e-12)
    reach[:, list(system.angle_indices)] = -np.inf
    if (reach > 0).any():
        node, component = (int(v) for v in np.argwhere(reach > 0)[0])
        name = system.state_names[component]
        return (
            f"warm-start state {name} = {states[node, component]:.3g} at node {node} is beyond "
            f"{limit:g}× the sampling box"
        )
    u_max = np.asarray(system.control_max, dtype=float)
    over = np.abs(controls) > limit * u_max
    if over.any():
        node, component = (int(v) for v in np.argwhere(over)[0])
        name = system.control_names[component]
        return (
            f"warm-start control {name} = {controls[node, component]:.3g} at node {node} is beyond "
            f"{limit:g}× control_max"
        )
    return None
