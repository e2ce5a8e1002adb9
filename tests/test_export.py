"""``cacto export``: every format reproduces the PyTorch networks, with manifests and one-line errors."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.config import dump_config, load_resolved, read_yaml, resolve_config
from cacto_cli.export import onnx_format
from cacto_cli.export.base import ExportRequest
from cacto_cli.export.core import export_run
from cacto_cli.learning.checkpoint import checkpoint_path, load_checkpoint, save_checkpoint
from cacto_cli.learning.networks import Actor, Critic
from cacto_cli.run_dir import RunDir
from cacto_cli.storage import capture_rng_states

QUICKSTART = Path(__file__).resolve().parents[1] / "plugins" / "quickstart.yaml"
DUBINS = Path(__file__).resolve().parents[1] / "plugins" / "dubins.yaml"
TOL = 1e-5
FORMATS = ("onnx", "torchscript", "pt2", "casadi")
SUFFIX = {"onnx": ".onnx", "torchscript": ".torchscript.pt", "pt2": ".pt2", "casadi": ".casadi"}


def make_run(root: Path, kind: str, bounded_actor: bool = False, config: Path = QUICKSTART) -> Path:
    """A run directory with config.yaml and one checkpoint (random weights, 100 updates)."""
    run = root / f"run-{config.stem}-{kind}{'-tanh' if bounded_actor else ''}"
    (run / "checkpoints").mkdir(parents=True)
    resolved = resolve_config(read_yaml(config), "x")
    resolved["networks"]["critic_type"] = kind
    resolved["networks"]["actor_output"] = "tanh" if bounded_actor else "linear"
    resolved["networks"]["critic_hidden"] = [32, 32, 64, 64]
    resolved["networks"]["actor_hidden"] = [64, 64]
    dump_config(resolved, run / "config.yaml")
    system = load_resolved(resolved).system
    nets = resolved["networks"]
    horizon_time = system.horizon * system.dt
    angles = system.angle_indices if nets["embed_angles"] else ()
    torch.manual_seed(1)
    critic = Critic(
        system.n,
        system.state_scale,
        horizon_time,
        kind=kind,
        hidden=nets["critic_hidden"],
        omega0=nets["omega0"],
        angle_indices=angles,
    )
    bound = system.control_max if bounded_actor else None
    actor = Actor(
        system.n,
        system.m,
        system.state_scale,
        horizon_time,
        hidden=nets["actor_hidden"],
        output_bound=bound,
        angle_indices=angles,
    )
    if bounded_actor:
        with torch.no_grad():  # large outputs, so that the tanh saturates on part of the box
            actor.output.weight.mul_(50.0)
    save_checkpoint(
        checkpoint_path(run, 100),
        actor=actor,
        critic=critic,
        target_critic=critic,
        actor_optimizer=torch.optim.Adam(actor.parameters()),
        critic_optimizer=torch.optim.Adam(critic.parameters()),
        rng_states=capture_rng_states(np.random.default_rng(0)),
        counters={"updates": 100},
        config_hash=RunDir.open(run).config_hash,  # what evaluation and export check
        metadata={
            "system": system.name,
            "cost": resolved["cost"]["name"],
            "state_names": list(system.state_names),
            "control_names": list(system.control_names),
            "dt": system.dt,
            "horizon": system.horizon,
        },
    )
    return run


def random_states(run: Path, count: int = 1000, seed: int = 7) -> np.ndarray:
    """Raw x̃ uniform in the run's sampling box × [0, horizon·dt], float32."""
    system = load_resolved(read_yaml(run / "config.yaml")).system
    rng = np.random.default_rng(seed)
    x = rng.uniform(system.sampling_low, system.sampling_high, size=(count, system.n))
    t = rng.uniform(0.0, system.horizon * system.dt, size=(count, 1))
    return np.concatenate([x, t], 1).astype(np.float32)


def angle_states_beyond_pi(run: Path, count: int = 1000, seed: int = 8) -> np.ndarray:
    """``random_states`` with every angle state moved to π < |θ| ≤ 41π (rollouts that loop go there)."""
    states = random_states(run, count, seed).astype(np.float64)
    system = load_resolved(read_yaml(run / "config.yaml")).system
    rng = np.random.default_rng(seed + 1)
    for index in system.angle_indices:
        magnitude = rng.uniform(math.pi, 41.0 * math.pi, size=count)
        states[:, index] = rng.choice([-1.0, 1.0], size=count) * magnitude
    return states.astype(np.float32)


def reference(run: Path, what: str, states: np.ndarray) -> np.ndarray:
    checkpoint = load_checkpoint(checkpoint_path(run, 100))
    network = checkpoint.actor if what == "actor" else checkpoint.critic
    with torch.no_grad():
        return network(torch.from_numpy(states)).numpy()


def run_exported(fmt: str, path: Path, states: np.ndarray) -> np.ndarray:
    """Evaluate an exported file with its own runtime only (not cacto's evaluators)."""
    if fmt == "onnx":
        import onnxruntime

        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return session.run(None, {"x_aug": states})[0]
    if fmt == "torchscript":
        return torch.jit.load(str(path))(torch.from_numpy(states)).detach().numpy()
    if fmt == "pt2":
        return torch.export.load(str(path)).module()(torch.from_numpy(states)).detach().numpy()
    function = ca.Function.load(str(path))
    return np.asarray(function.map(states.shape[0])(states.astype(np.float64).T)).T


@pytest.fixture(scope="module")
def sine_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(tmp_path_factory.mktemp("export"), "sine")


@pytest.fixture(scope="module")
def exported(sine_run: Path) -> dict[str, list[Path]]:
    """Every format of both networks of the sine run, in the default output directory."""
    return {fmt: export_run(sine_run, "latest", fmt, "both", None) for fmt in FORMATS}


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("what", ["actor", "critic"])
def test_export_matches_network(sine_run: Path, exported: dict[str, list[Path]], fmt: str, what: str) -> None:
    path = sine_run / "export" / "0000100" / f"{what}{SUFFIX[fmt]}"
    assert path in exported[fmt] and path.with_name(path.name + ".json") in exported[fmt]
    states = random_states(sine_run)
    expected = reference(sine_run, what, states)
    got = np.asarray(run_exported(fmt, path, states), dtype=np.float64).reshape(expected.shape)
    assert np.max(np.abs(got - expected)) <= TOL
    if fmt != "casadi":
        assert run_exported(fmt, path, states[:1]).shape == expected[:1].shape  # dynamic batch axis
    manifest = json.loads(path.with_name(path.name + ".json").read_text())
    assert manifest["verification"]["max_abs_deviation"] <= TOL


def test_manifest_content(sine_run: Path, exported: dict[str, list[Path]]) -> None:
    folder = sine_run / "export" / "0000100"
    critic = json.loads((folder / "critic.onnx.json").read_text())
    assert critic["format"] == "onnx" and critic["what"] == "critic" and critic["file"] == "critic.onnx"
    assert critic["input"] == {
        "name": "x_aug",
        "shape": ["batch", 5],
        "dtype": "float32",
        "components": ["x", "y", "vx", "vy", "t"],
    }
    assert critic["output"]["name"] == "value" and critic["output"]["shape"] == ["batch"]
    assert critic["state_names"] == ["x", "y", "vx", "vy"] and critic["control_names"] == ["ax", "ay"]
    assert critic["normalization"]["state_scale"] == [15.0, 15.0, 6.0, 6.0]
    assert critic["normalization"]["horizon_time"] == pytest.approx(3.0)
    assert critic["normalization"]["angle_states"] == []  # the double integrator has none
    assert critic["normalization"]["formula"] == "[x / state_scale, 2 t / horizon_time - 1]"
    assert critic["normalization"]["features"] == ["x/scale", "y/scale", "vx/scale", "vy/scale", "t"]
    assert critic["checkpoint"]["updates"] == 100
    assert Path(critic["checkpoint"]["path"]) == checkpoint_path(sine_run, 100)
    assert critic["config_hash"] == RunDir.open(sine_run).config_hash
    assert critic["network"]["kind"] == "sine" and critic["network"]["hidden"] == [32, 32, 64, 64]
    verification = critic["verification"]
    assert verification["samples"] == 1000
    assert verification["state_low"] == [-15.0, -15.0, -6.0, -6.0]
    assert verification["time_range"] == [0.0, pytest.approx(3.0)]
    assert critic["details"]["opset"] >= 17
    actor = json.loads((folder / "actor.casadi.json").read_text())
    assert actor["input"]["shape"] == [5, 1] and actor["output"] == {
        "name": "control",
        "shape": [2, 1],
        "dtype": "float64",
        "components": ["ax", "ay"],
    }


def test_onnx_metadata_and_dynamic_batch(sine_run: Path, exported: dict[str, list[Path]]) -> None:
    import onnx

    model = onnx.load(str(sine_run / "export" / "0000100" / "actor.onnx"))
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["system"] == "double_integrator"
    assert json.loads(meta["state_names"]) == ["x", "y", "vx", "vy"]
    assert json.loads(meta["control_names"]) == ["ax", "ay"]
    assert float(meta["dt"]) == pytest.approx(0.05) and int(meta["horizon"]) == 60
    assert meta["config_hash"] == RunDir.open(sine_run).config_hash and meta["checkpoint_updates"] == "100"
    assert max(o.version for o in model.opset_import if o.domain in ("", "ai.onnx")) >= 17
    batch_dim = model.graph.input[0].type.tensor_type.shape.dim[0]
    assert batch_dim.dim_param and not batch_dim.dim_value


@pytest.mark.parametrize("run_fixture", ["sine_run", "car_run"])
def test_legacy_onnx_exporter(request: pytest.FixtureRequest, run_fixture: str, tmp_path: Path) -> None:
    run = request.getfixturevalue(run_fixture)
    checkpoint = load_checkpoint(checkpoint_path(run, 100))
    states = angle_states_beyond_pi(run, 200)  # the double integrator has no angle: its box
    path = tmp_path / "critic.onnx"
    example = torch.from_numpy(states[:8])
    export_request = ExportRequest(checkpoint.critic, "critic", example, path, {"system": "s"})
    assert onnx_format.write(export_request, exporter="torchscript")["exporter"] == "torchscript"
    got = run_exported("onnx", path, states)
    assert np.max(np.abs(got - reference(run, "critic", states))) <= TOL


def critic_jacobian_check(run: Path, path: Path, draw: Callable[..., np.ndarray] | None = None) -> None:
    """CasADi's Jacobian of the exported critic against torch.autograd, ≤ 1e-4 relative."""
    states = (draw or random_states)(run, 1000, seed=11)
    critic = load_checkpoint(checkpoint_path(run, 100)).critic
    inputs = torch.from_numpy(states).requires_grad_(True)
    (expected,) = torch.autograd.grad(critic(inputs).sum(), inputs)
    function = ca.Function.load(str(path))
    x = ca.MX.sym("x", states.shape[1])
    jacobian = ca.Function("J", [x], [ca.jacobian(function(x), x)]).map(states.shape[0])
    got = np.asarray(jacobian(states.astype(np.float64).T)).reshape(states.shape)  # 1×(n+1) blocks
    expected = expected.numpy().astype(np.float64)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4 * np.abs(expected).max())


def test_casadi_critic_jacobian_sine(sine_run: Path, exported: dict[str, list[Path]]) -> None:
    critic_jacobian_check(sine_run, sine_run / "export" / "0000100" / "critic.casadi")


# --- a system with an angle state: the heading of the car enters as (sin θ, cos θ) ---------------


@pytest.fixture(scope="module")
def car_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(tmp_path_factory.mktemp("export-car"), "sine", bounded_actor=True, config=DUBINS)


@pytest.fixture(scope="module")
def car_exported(car_run: Path) -> dict[str, list[Path]]:
    return {fmt: export_run(car_run, "latest", fmt, "both", None) for fmt in FORMATS}


def test_car_networks_embed_the_heading(car_run: Path) -> None:
    checkpoint = load_checkpoint(checkpoint_path(car_run, 100))
    for network in (checkpoint.actor, checkpoint.critic):
        assert network.normalization.angle_indices == (2,) and network.linears[0].in_features == 7


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("what", ["actor", "critic"])
def test_car_export_matches_network_beyond_pi(
    car_run: Path, car_exported: dict[str, list[Path]], fmt: str, what: str
) -> None:
    path = car_run / "export" / "0000100" / f"{what}{SUFFIX[fmt]}"
    assert path in car_exported[fmt]
    states = angle_states_beyond_pi(car_run)
    assert np.all(np.abs(states[:, 2]) > math.pi)
    expected = reference(car_run, what, states)
    got = np.asarray(run_exported(fmt, path, states), dtype=np.float64).reshape(expected.shape)
    assert np.max(np.abs(got - expected)) <= TOL
    # One turn more gives the same output from the file too (float32 rounding of θ + 2π aside).
    turned = states.copy()
    turned[:, 2] += np.float32(2.0 * math.pi)
    again = np.asarray(run_exported(fmt, path, turned), dtype=np.float64).reshape(expected.shape)
    assert np.max(np.abs(again - got)) <= 1e-3 * max(1.0, float(np.max(np.abs(expected))))


def test_car_manifest_records_the_angle_states(car_run: Path, car_exported: dict[str, list[Path]]) -> None:
    folder = car_run / "export" / "0000100"
    for name in ("critic.onnx.json", "actor.casadi.json", "actor.pt2.json"):
        manifest = json.loads((folder / name).read_text())
        assert manifest["input"]["components"] == ["x", "y", "theta", "v", "a", "t"]
        normalization = manifest["normalization"]
        assert normalization["angle_states"] == ["theta"]
        assert normalization["features"] == [
            "x/scale", "y/scale", "v/scale", "a/scale", "sin(theta)", "cos(theta)", "t",
        ]  # fmt: skip
        assert "sin(x_a)" in normalization["formula"]
        assert manifest["network"]["angle_indices"] == [2]


def test_casadi_car_critic_jacobian_beyond_pi(car_run: Path, car_exported: dict[str, list[Path]]) -> None:
    critic_jacobian_check(car_run, car_run / "export" / "0000100" / "critic.casadi", angle_states_beyond_pi)


@pytest.mark.parametrize("fmt", FORMATS)
def test_bounded_actor_exports_match_and_stay_within_bounds(tmp_path: Path, fmt: str) -> None:
    run = make_run(tmp_path, "sine", bounded_actor=True)
    written = export_run(run, 100, fmt, "actor", tmp_path / "out")
    states = random_states(run)
    got = run_exported(fmt, written[0], states)
    expected = reference(run, "actor", states)
    bound = load_resolved(read_yaml(run / "config.yaml")).system.control_max
    assert np.max(np.abs(got - expected)) <= TOL
    assert np.all(np.abs(got) <= bound + 1e-6)
    assert np.mean(np.abs(expected) > 0.99 * bound) > 0.1  # the bound is actually reached


def test_casadi_elu_critic(tmp_path: Path) -> None:
    run = make_run(tmp_path, "elu")
    written = export_run(run, 100, "casadi", "critic", tmp_path / "out")
    assert [p.name for p in written] == ["critic.casadi", "critic.casadi.json"]
    states = random_states(run)
    got = run_exported("casadi", written[0], states)[:, 0]
    assert np.max(np.abs(got - reference(run, "critic", states))) <= TOL
    critic_jacobian_check(run, written[0])


def test_exports_load_without_cacto(sine_run: Path, exported: dict[str, list[Path]]) -> None:
    folder = sine_run / "export" / "0000100"
    script = (
        "import sys, torch, casadi\n"
        f"d = {str(folder)!r}\n"
        "x = torch.zeros(3, 5)\n"
        "extra = {'cacto.json': ''}\n"
        "assert torch.jit.load(d + '/critic.torchscript.pt', _extra_files=extra)(x).shape == (3,)\n"
        "assert b'double_integrator' in extra['cacto.json']\n"
        "assert torch.export.load(d + '/actor.pt2').module()(x).shape == (3, 2)\n"
        "assert casadi.Function.load(d + '/critic.casadi').name_in() == ['x_aug']\n"
        "assert not any(m.startswith('cacto') for m in sys.modules), 'cacto was imported'\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=folder)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_cli_export_with_checkpoint_and_out(sine_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "ts"
    args = ["export", str(sine_run), "--checkpoint", "100", "--format", "torchscript", "--what", "critic"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["critic.torchscript.pt", "critic.torchscript.pt.json"]
    assert "max |Δ| vs PyTorch" in result.output


def one_line_error(args: list[str], expect: str) -> None:
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and expect in lines[0], result.stderr


def test_errors_exit_two_with_one_line(sine_run: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    (empty / "checkpoints").mkdir(parents=True)
    shutil.copy(sine_run / "config.yaml", empty / "config.yaml")
    one_line_error(["export", str(empty), "--format", "onnx"], str(empty / "checkpoints"))
    one_line_error(
        ["export", str(sine_run), "--format", "casadi", "--checkpoint", "123"],
        str(checkpoint_path(sine_run, 123)),
    )
    corrupt = tmp_path / "corrupt"
    shutil.copytree(sine_run, corrupt, ignore=shutil.ignore_patterns("export"))
    bad = checkpoint_path(corrupt, 200)
    bad.write_bytes(b"not an HDF5 file")
    one_line_error(["export", str(corrupt), "--format", "casadi"], str(bad))
    one_line_error(["export", str(sine_run), "--format", "onyx"], "--format")
    one_line_error(["export", str(sine_run), "--format", "onnx", "--what", "policy"], "--what")
