"""The whole network update as one ``torch.compile`` graph (``training.compile``).

The compiled function is :func:`cacto_cli.learning.update_rule.update_rule`, the rule the eager
update runs, with two parts of its own: the actor's loss goes through the plugin's dynamics and cost
translated to torch ops (``casadi_torch``, :func:`translated_transition`), and both Adam steps are
written out (:func:`_adam_step`) so that they land in the graph. The networks' own ``forward``
methods are traced, so the graph follows whatever they compute.

Both Adam steps read and write the optimizers' own state tensors (``exp_avg``, ``exp_avg_sq``,
``step``) with the optimizers' hyperparameters (the learning rates read at each call, as tensors, so
a schedule needs no new graph), so checkpoints, resumes and a switch between the
compiled and the eager path all see the same optimizer state. Inductor generates C++ for the graph;
its artifacts are cached on disk (:func:`compile_cache_dir`), so a later process with the same
networks and settings loads them in seconds instead of compiling for about a minute.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from cacto_cli.casadi_torch import TorchFunction
from cacto_cli.errors import UserInputError
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.learning.targets import RECORD_FIELDS
from cacto_cli.learning.update_rule import Networks, Transition, UpdateSettings, update_rule

__all__ = [
    "CompilationFailed",
    "CompiledUpdate",
    "compile_cache_dir",
    "compile_decision",
    "find_cpp_compiler",
    "initialize_adam_state",
    "translated_transition",
]

CACHE_ENV = "TORCHINDUCTOR_CACHE_DIR"
COMPILE_OPTIONS: dict[str, str | int | bool | Callable[..., Any]] = {"cpp_wrapper": True}


class CompilationFailed(Exception):
    """torch.compile could not build the update; nothing was changed (the message says why)."""


def compile_cache_dir() -> Path:
    """Where inductor keeps compiled artifacts: ``$TORCHINDUCTOR_CACHE_DIR`` if set, otherwise
    ``$XDG_CACHE_HOME/cacto/torch-compile`` (``~/.cache/cacto/torch-compile``), which this sets.

    Called before inductor is imported (inductor fixes its directory on import).
    """
    if not os.environ.get(CACHE_ENV):
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        os.environ[CACHE_ENV] = str(base / "cacto" / "torch-compile")
    return Path(os.environ[CACHE_ENV])


@functools.cache
def find_cpp_compiler() -> tuple[str | None, str]:
    """(the C++ compiler inductor would use, a one-line description) or (None, why not).

    The compiler counts as working when it builds a small shared library, which is what inductor
    asks of it.
    """
    compile_cache_dir()
    try:
        from torch._inductor import cpp_builder

        compiler = cpp_builder.get_cpp_compiler()
    except Exception as exc:  # inductor raises its own error types when no compiler is found
        found = os.environ.get("CXX") or shutil.which("g++") or shutil.which("clang++")
        if not found:
            return None, f"no C++ compiler found ({type(exc).__name__})"
        compiler = found
    with tempfile.TemporaryDirectory(prefix="cacto-cxx-") as directory:
        source = Path(directory) / "probe.cpp"
        source.write_text('extern "C" int cacto_probe(int x) { return x + 1; }\n')
        try:
            result = subprocess.run(
                [compiler, "-shared", "-fPIC", "-O1", str(source), "-o", str(Path(directory) / "probe.so")],
                capture_output=True,
                text=True,
                timeout=60,
            )
        except (OSError, subprocess.TimeoutExpired) as exc:
            return None, f"{compiler} does not run ({exc})"
    if result.returncode != 0:
        first = (result.stderr.strip().splitlines() or ["no message"])[0]
        return None, f"{compiler} cannot build a shared library ({first})"
    return compiler, f"C++ compiler {compiler}"


def compile_decision(setting: str, device: torch.device) -> tuple[bool, str]:
    """``training.compile`` (auto | true | false) on a device -> (compile the update?, a line saying so).

    ``auto`` compiles on the CPU when a working C++ compiler is found; ``true`` without one is bad
    input; ``false`` is the eager update (the line is then empty).
    """
    if setting == "false":
        return False, ""
    compiler, description = find_cpp_compiler() if device.type == "cpu" else (None, "")
    if setting == "true":
        if device.type == "cpu" and compiler is None:
            raise UserInputError(
                f"training.compile: true needs a working C++ compiler for torch.compile: {description}; "
                "set training.compile: false"
            )
        return True, f"training.compile: true, the network update is compiled ({description or device.type})"
    if device.type != "cpu":
        return False, f"training.compile: auto, off on {device.type} (set true to compile there)"
    if compiler is None:
        return False, f"training.compile: auto, off: {description}; the eager update runs"
    return True, f"training.compile: auto, on: {description} found, the network update is compiled"


def translated_transition(dynamics: TorchFunction, running_cost: TorchFunction) -> Transition:
    """(x, a) -> (f(x, a), l(x, a)) with f and l as torch ops, differentiable w.r.t. a.

    f and l run in float64, like their CasADi originals; f(x, a) comes back in x's dtype (l as it is:
    :func:`~cacto_cli.learning.update_rule.q_values` converts it).
    """

    def transition(x: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x64 = x.double()
        a64 = actions.double()
        (x_next,) = dynamics(x64, a64)
        (cost,) = running_cost(x64, a64)
        return x_next.reshape(x.shape[0], x.shape[1]).to(x.dtype), cost

    return transition


def initialize_adam_state(optimizer: torch.optim.Optimizer) -> None:
    """Create the Adam state of every parameter that has none yet, as ``Adam.step`` would on its
    first call (zero moments, ``step`` a 0-d float32 tensor on the parameter's device)."""
    for group in optimizer.param_groups:
        for parameter in group["params"]:
            state = optimizer.state[parameter]
            if len(state) == 0:
                state["step"] = torch.zeros((), dtype=torch.float32, device=parameter.device)
                state["exp_avg"] = torch.zeros_like(parameter, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(parameter, memory_format=torch.preserve_format)


def _adam_settings(optimizer: torch.optim.Optimizer) -> tuple[float, float, float]:
    """(β1, β2, ε) of an optimizer's one parameter group; its learning rate is read at each call."""
    if len(optimizer.param_groups) != 1:
        raise ValueError("the compiled update expects one parameter group per optimizer")
    group = optimizer.param_groups[0]
    unsupported = [key for key in ("amsgrad", "maximize") if group.get(key)] + (
        ["weight_decay"] if group.get("weight_decay") else []
    )
    if unsupported:
        raise ValueError(f"the compiled update has no Adam variant with {', '.join(unsupported)}")
    beta1, beta2 = group["betas"]
    return float(beta1), float(beta2), float(group["eps"])


def _adam_step(
    parameters: Sequence[torch.Tensor],
    gradients: Sequence[torch.Tensor],
    state: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
    lr: torch.Tensor,
    settings: tuple[float, float, float],
) -> None:
    """torch.optim.Adam's update (no weight decay, no AMSGrad), in place on parameters and state;
    ``lr`` is a 0-d float64 tensor, so a new learning rate does not recompile the graph."""
    beta1, beta2, eps = settings
    for parameter, gradient, (step, exp_avg, exp_avg_sq) in zip(parameters, gradients, state, strict=True):
        step.add_(1.0)
        count = step.double()
        bias_correction1 = 1.0 - torch.pow(beta1, count)
        bias_correction2_sqrt = torch.sqrt(1.0 - torch.pow(beta2, count))
        exp_avg.lerp_(gradient, 1.0 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(gradient, gradient, value=1.0 - beta2)
        denominator = (exp_avg_sq.sqrt() / bias_correction2_sqrt.to(parameter.dtype)).add_(eps)
        step_size = (lr / bias_correction1).to(parameter.dtype)
        parameter.sub_(step_size * (exp_avg / denominator))


class CompiledUpdate:
    """The network update of one run as a compiled function: ``update(batch, weights)``.

    Returns the same (value loss, gradient loss, actor loss) and TD errors as the eager update.
    ``notice`` receives one line when compilation starts and one when it is done.
    """

    def __init__(
        self,
        actor: Actor,
        critic: Critic,
        target_critic: Critic,
        actor_optimizer: torch.optim.Optimizer,
        critic_optimizer: torch.optim.Optimizer,
        dynamics: TorchFunction,
        running_cost: TorchFunction,
        dt: float,
        settings: UpdateSettings,
        *,
        notice: Callable[[str], None] | None = None,
    ) -> None:
        self.networks = Networks(actor, critic, target_critic)
        self.actor_optimizer, self.critic_optimizer = actor_optimizer, critic_optimizer
        self.transition = translated_transition(dynamics, running_cost)
        self.dt = float(dt)
        self.settings = settings
        self.actor_adam = _adam_settings(actor_optimizer)
        self.critic_adam = _adam_settings(critic_optimizer)
        self.notice = notice or (lambda _line: None)
        self.compiled = False
        self.compile_seconds = 0.0  # the first call's time, until take_compile_seconds() reads it
        self.cache_dir = compile_cache_dir()
        # trace_autograd_ops lets dynamo trace torch.autograd.grad, so both gradients (the Sobolev
        # double backward included) and both optimizer steps land in one graph; fullgraph=True
        # turns any graph break into an error (CompilationFailed) instead of a silently slower run.
        # A fresh set of networks is a fresh graph; dropping dynamo's frames of earlier ones (other
        # runs in this process) keeps its per-function recompilation limit out of the way.
        torch._dynamo.reset()
        self._function = torch._dynamo.config.patch(trace_autograd_ops=True)(
            torch.compile(self._update, fullgraph=True, dynamic=False, options=COMPILE_OPTIONS)
        )

    def _state(
        self, optimizer: torch.optim.Optimizer
    ) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
        initialize_adam_state(optimizer)
        return [
            (s["step"], s["exp_avg"], s["exp_avg_sq"])
            for s in (optimizer.state[p] for p in optimizer.param_groups[0]["params"])
        ]

    def __call__(
        self, batch: dict[str, torch.Tensor], weights: torch.Tensor | None
    ) -> tuple[tuple[float, float, float], torch.Tensor]:
        """One update; returns (value loss, gradient loss, actor loss) and the TD errors."""
        critic_state = self._state(self.critic_optimizer)
        actor_state = self._state(self.actor_optimizer)
        # The batch enters as a tuple in a fixed order, so one graph (and one cache entry) serves
        # any dict order.
        fields = tuple(batch[name] for name in RECORD_FIELDS)
        # The optimizers' learning rates enter as a tensor (values, unlike Python floats, are not
        # guarded), so a learning-rate schedule runs on the one graph.
        learning_rates = torch.tensor(
            [self.critic_optimizer.param_groups[0]["lr"], self.actor_optimizer.param_groups[0]["lr"]],
            dtype=torch.float64,
            device=critic_state[0][0].device,
        )
        started = time.perf_counter()
        if not self.compiled:
            self.notice(
                f"compiling the network update (torch.compile; about a minute the first time, "
                f"seconds once cached in {self.cache_dir}) ..."
            )
        if self.compiled:
            losses, td_errors = self._function(fields, weights, critic_state, actor_state, learning_rates)
        else:
            # Tracing and code generation finish before the graph runs, so a failure here has
            # not touched the networks or the optimizers yet.
            try:
                losses, td_errors = self._function(fields, weights, critic_state, actor_state, learning_rates)
            except Exception as exc:  # dynamo, inductor and the C++ compiler raise many types
                first_line = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                raise CompilationFailed(f"{type(exc).__name__}: {first_line[:300]}") from exc
            self.compiled = True
            self.compile_seconds = time.perf_counter() - started
            self.notice(f"network update compiled in {self.compile_seconds:.1f} s")
        value_loss, gradient_loss, actor_loss = losses.tolist()
        return (value_loss, gradient_loss, actor_loss), td_errors

    def take_compile_seconds(self) -> float:
        """Seconds spent compiling since the last call (the first update's time; then 0)."""
        seconds, self.compile_seconds = self.compile_seconds, 0.0
        return seconds

    def _update(
        self,
        fields: tuple[torch.Tensor, ...],
        weights: torch.Tensor | None,
        critic_state: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
        actor_state: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]],
        learning_rates: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The traced function: :func:`update_rule` with the written-out Adam steps."""

        def step_critic(parameters: Sequence[torch.Tensor], gradients: Sequence[torch.Tensor]) -> None:
            _adam_step(parameters, gradients, critic_state, learning_rates[0], self.critic_adam)

        def step_actor(parameters: Sequence[torch.Tensor], gradients: Sequence[torch.Tensor]) -> None:
            _adam_step(parameters, gradients, actor_state, learning_rates[1], self.actor_adam)

        batch = dict(zip(RECORD_FIELDS, fields, strict=True))
        return update_rule(
            batch, weights, self.networks, self.transition, self.dt, self.settings, step_critic, step_actor
        )
