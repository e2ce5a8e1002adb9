"""The paper's 1-D toy-problem figures of ``cacto evaluate``: the critic's V(x, 0) and ∂V/∂x against
TO from the naive and the policy warm start, and the policy π(x, 0) against TO's first controls."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cacto_cli.evaluation.plotting import pyplot, save


def _network_against_to(
    xs: np.ndarray,
    network: np.ndarray,
    naive: np.ndarray,
    policy: np.ndarray,
    labels: tuple[str, str, str],
    ylabel: str,
    zero_line: bool,
    path: str | Path,
    title: str,
) -> Path:
    """One network's curve over x with TO's values from the naive (open circles) and the policy
    warm start (dots); ``labels``: network, naive, policy."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5), dpi=110)
    if zero_line:
        ax.axhline(0.0, color="0.7", linewidth=0.8)
    ax.plot(xs, naive, "o", color="tab:orange", mfc="none", markersize=6, label=labels[1])
    ax.plot(xs, policy, ".", color="tab:green", markersize=4, label=labels[2])
    ax.plot(xs, network, "-", color="tab:blue", linewidth=1.6, label=labels[0])
    ax.set_xlabel("x")
    ax.set_ylabel(ylabel)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title, fontsize=10)
    return save(fig, path)


def plot_toy_value(
    xs: np.ndarray, critic: np.ndarray, naive: np.ndarray, policy: np.ndarray, path: str | Path, title: str
) -> Path:
    """1-D: the critic V(x, 0) against the TO cost-to-go from the naive and the policy warm start."""
    labels = ("critic V(x, t=0)", "TO, naive warm start", "TO, policy warm start")
    return _network_against_to(xs, critic, naive, policy, labels, "V", False, path, title)


def plot_toy_gradient(
    xs: np.ndarray, critic: np.ndarray, naive: np.ndarray, policy: np.ndarray, path: str | Path, title: str
) -> Path:
    """1-D: the critic's ∂V/∂x at t = 0 against the DDP V_x(0) along the TO solutions."""
    labels = ("critic ∂V/∂x (t=0)", "DDP V_x(0), naive warm start", "DDP V_x(0), policy warm start")
    return _network_against_to(xs, critic, naive, policy, labels, "V_x", True, path, title)


def plot_toy_policy(
    xs: np.ndarray,
    actor: np.ndarray,
    naive_u0: np.ndarray,
    policy_u0: np.ndarray,
    path: str | Path,
    title: str,
) -> Path:
    """1-D: the policy u = π(x, 0) with the first control of the TO solutions for reference."""
    labels = ("actor π(x, t=0)", "TO u_0, naive warm start", "TO u_0, policy warm start")
    return _network_against_to(xs, actor, naive_u0, policy_u0, labels, "u", True, path, title)
