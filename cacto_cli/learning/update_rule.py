"""The CACTO-SL network update (SPEC §5), written once: critic, actor, target critic.

:func:`update_rule` is a function of tensors and :class:`UpdateSettings`; what differs between the
eager and the compiled update is passed in: the transition (x, a) -> (f(x, a), l(x, a)) through
which the actor's loss is differentiated, and how a gradient becomes a parameter step.
:func:`update_step` is the eager update (CasADi dynamics linearized around the action, the
optimizers' own fused Adam); :mod:`cacto_cli.learning.compiled_update` compiles the same rule with
the dynamics as torch ops and Adam written out on the optimizers' state.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.targets import critic_loss, soft_update
from cacto_cli.problem import OptimalControlProblem
from cacto_cli.settings import TrainingSettings

# (x, a) -> (x_next in x's dtype, running cost: B values of any float dtype), differentiable w.r.t. a.
Transition = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
# (parameters, gradients) -> None: one optimizer step, in place.
ParameterStep = Callable[[Sequence[torch.Tensor], Sequence[torch.Tensor]], None]


@dataclass(frozen=True)
class UpdateSettings:
    """The settings the update reads: Sobolev weight, target rate, actor L1/L2 regularization."""

    k_s: float
    tau: float
    reg_l1: float = 0.0
    reg_l2: float = 0.0

    @classmethod
    def of(cls, training: TrainingSettings) -> UpdateSettings:
        """The update settings of a run's ``training`` section."""
        return cls(float(training.k_s), float(training.tau), float(training.reg_l1), float(training.reg_l2))


@dataclass
class UpdateStats:
    """Losses of one update."""

    value_loss: float
    gradient_loss: float
    actor_loss: float


@dataclass(frozen=True)
class Networks:
    """The three networks one update changes."""

    actor: Actor
    critic: Critic
    target_critic: Critic


def q_values(
    actor: Actor, critic: Critic, transition: Transition, dt: float, states: torch.Tensor
) -> torch.Tensor:
    """Q(x̃, π(x̃)) = l(x, a) + V(f(x, a), t + dt) for a batch, differentiable w.r.t. the actor."""
    n = critic.n_state
    actions = actor(states)
    x_next, cost = transition(states[:, :n], actions)
    t_next = states[:, n:] + dt
    return cost.reshape(-1).to(states.dtype) + critic(torch.cat([x_next, t_next], dim=1))


def actor_loss(q: torch.Tensor, non_terminal: torch.Tensor) -> torch.Tensor:
    """Mean Q over the non-terminal nodes (``non_terminal``: 1 or 0 per node, in Q's dtype)."""
    return (q * non_terminal).sum() / non_terminal.sum().clamp(min=1.0)


def actor_regularization(actor: Actor, l1: float, l2: float) -> torch.Tensor:
    """L1 and L2 penalties on every weight and bias of the actor: l1·Σ|θ| + l2·Σθ²."""
    total = torch.zeros((), device=next(actor.parameters()).device)
    for parameter in actor.parameters():
        total = total + l1 * parameter.abs().sum() + l2 * (parameter * parameter).sum()
    return total


def regularized_gradients(
    parameters: Sequence[torch.Tensor], gradients: Sequence[torch.Tensor], l1: float, l2: float
) -> list[torch.Tensor]:
    """The gradients plus ∂/∂θ of :func:`actor_regularization`: l1·sign θ + 2·l2·θ.

    The closed form saves building and differentiating the penalty graph over every parameter.
    """
    if not (l1 or l2):
        return list(gradients)
    return [g + l1 * torch.sign(p) + (2.0 * l2) * p for p, g in zip(parameters, gradients, strict=True)]


def update_rule(
    batch: dict[str, torch.Tensor],
    weights: torch.Tensor | None,
    networks: Networks,
    transition: Transition,
    dt: float,
    settings: UpdateSettings,
    step_critic: ParameterStep,
    step_actor: ParameterStep,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One CACTO-SL update; returns (value loss, gradient loss, actor loss) as one tensor and the
    TD errors.

    Critic: the TD(L) target of the target critic plus ``k_s`` × the Sobolev term. Actor: minimize Q
    through the transition, with the L1/L2 gradient. Target critic: soft update with rate ``tau``.
    """
    actor, critic = networks.actor, networks.critic
    critic_parameters = list(critic.parameters())
    actor_parameters = list(actor.parameters())
    loss = critic_loss(critic, networks.target_critic, batch, settings.k_s, weights)
    critic_gradients = torch.autograd.grad(loss.total, critic_parameters)
    with torch.no_grad():
        step_critic(critic_parameters, critic_gradients)

    # Terminal nodes have no action to improve.
    non_terminal = (~batch["terminal"]).to(batch["state"].dtype)
    q_loss = actor_loss(q_values(actor, critic, transition, dt, batch["state"]), non_terminal)
    # Gradients only w.r.t. the actor's weights: the critic's parameter gradients are never needed.
    actor_gradients = torch.autograd.grad(q_loss, actor_parameters)
    with torch.no_grad():
        regularized = regularized_gradients(
            actor_parameters, actor_gradients, settings.reg_l1, settings.reg_l2
        )
        step_actor(actor_parameters, regularized)
        soft_update(networks.target_critic, critic, settings.tau)
    losses = torch.stack([loss.value_loss, loss.gradient_loss, q_loss]).detach()
    return losses, loss.td_errors


# -- the eager update ----------------------------------------------------------------------------
def linearized_transition(problem: OptimalControlProblem) -> Transition:
    """f and l as CasADi functions evaluated in numpy, entering the graph as their first-order
    expansion around the current action (the same value and the same gradient w.r.t. the action)."""

    def transition(x: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        fixed = actions.detach()
        x_np = x.detach().double().cpu().numpy()
        x_next, cost, jac_u, cost_u = problem.actor_batch(x_np, fixed.double().cpu().numpy())
        dtype, device = actions.dtype, actions.device
        delta = actions - fixed
        x_next_t = torch.as_tensor(x_next, dtype=dtype, device=device) + torch.einsum(
            "bnm,bm->bn", torch.as_tensor(jac_u, dtype=dtype, device=device), delta
        )
        cost_u_t = torch.as_tensor(cost_u, dtype=dtype, device=device)
        cost_t = torch.as_tensor(cost, dtype=dtype, device=device) + (cost_u_t * delta).sum(dim=1)
        return x_next_t, cost_t

    return transition


def actor_q_values(
    actor: Actor, critic: Critic, problem: OptimalControlProblem, states: torch.Tensor
) -> torch.Tensor:
    """Q(x̃, π(x̃)) of the eager update, through :func:`linearized_transition`."""
    return q_values(actor, critic, linearized_transition(problem), problem.system.dt, states)


def optimizer_step(optimizer: torch.optim.Optimizer) -> ParameterStep:
    """A parameter step taken by ``optimizer`` (its parameters in the order of its one group)."""

    def step(parameters: Sequence[torch.Tensor], gradients: Sequence[torch.Tensor]) -> None:
        for parameter, gradient in zip(parameters, gradients, strict=True):
            parameter.grad = gradient
        optimizer.step()

    return step


def update_step(
    batch: dict[str, torch.Tensor],
    weights: torch.Tensor | None,
    networks: Networks,
    actor_optimizer: torch.optim.Optimizer,
    critic_optimizer: torch.optim.Optimizer,
    problem: OptimalControlProblem,
    settings: UpdateSettings,
) -> tuple[UpdateStats, torch.Tensor]:
    """One eager update (:func:`update_rule` with the CasADi dynamics and the optimizers' steps)."""
    losses, td_errors = update_rule(
        batch,
        weights,
        networks,
        linearized_transition(problem),
        problem.system.dt,
        settings,
        optimizer_step(critic_optimizer),
        optimizer_step(actor_optimizer),
    )
    return UpdateStats(*losses.tolist()), td_errors
