"""The framework-owned ``task:`` section: continuous dynamics discretized by the task's integrator,
the layout before the section (configurations and run directories made by the code before it), and
a first-contract plugin that still returns a whole System.

``tests/data/run_v1`` is a run directory made by the code before the task section (a 40-update run
of ``plugins/single_integrator_1d.yaml`` with ``--set system.horizon=30`` and the tiny settings of
``V1_RUN_SETTINGS``, then ``grid-eval --region line --mesh 2.5 --warm-start both``).
"""

from __future__ import annotations

import itertools
import json
import shutil
import sys
from pathlib import Path

import casadi as ca
import h5py
import numpy as np
import pytest
import scipy.linalg
from fake_plugins import write_distribution
from typer.testing import CliRunner

from cacto_cli import plugins
from cacto_cli.app import app
from cacto_cli.building import system_from_plugin
from cacto_cli.config import load_config, read_yaml
from cacto_cli.contracts import Dynamics, SystemPlugin
from cacto_cli.evaluation.cache import GridCache, cache_key
from cacto_cli.evaluation.grid import GridSpec
from cacto_cli.learning.checkpoint import load_checkpoint
from cacto_cli.migrate.absent_keys import changed_defaults
from cacto_cli.run_dir import RunDir, run_config_hash

REPO = Path(__file__).resolve().parents[1]
PLUGINS = REPO / "plugins"
RUN_V1 = REPO / "tests" / "data" / "run_v1"
V1_RUN_SETTINGS = [
    "training.e_update=3",
    "training.updates_per_iteration=[20]",
    "training.max_updates=40",
    "training.checkpoint_every=20",
    "training.batch_size=16",
    "training.buffer_size=2048",
    "training.compile=false",
    "executor.workers=1",
    "networks.critic_hidden=[16,16]",
    "networks.actor_hidden=[16,16]",
    "to.max_iter=200",
]

# --- continuous dynamics and the integrators -------------------------------------------------------

# A damped oscillator with a force: ẋ = A x + B u, x = [q, q̇] (second order).
A = np.array([[0.0, 1.0], [-4.0, -0.3]])
B = np.array([[0.0], [1.0]])


def oscillator_plugin() -> SystemPlugin:
    def build(options):
        x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
        continuous = ca.Function("f", [x, u], [ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)])
        return Dynamics(("q", "v"), ("force",), continuous=continuous, second_order=True)

    task = {"dt": 0.1, "horizon": 20, "sampling_low": [-1.0, -1.0], "sampling_high": [1.0, 1.0]}
    return SystemPlugin(
        "oscillator", "a linear test system", {}, build, task_defaults={**task, "control_max": [1.0]}
    )


def exact_step(x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """The exact discretization with the control held over the step: exp of the augmented matrix."""
    augmented = np.zeros((3, 3))
    augmented[:2, :2], augmented[:2, 2:] = A, B
    transition = scipy.linalg.expm(augmented * dt)
    return transition[:2, :2] @ x + transition[:2, 2:] @ u


@pytest.mark.parametrize(("integrator", "order"), [("euler", 1), ("semi_implicit_euler", 1), ("rk4", 4)])
def test_the_integrators_converge_to_the_exact_discretization_at_their_order(integrator, order) -> None:
    plugin = oscillator_plugin()
    x0, u0, dt = np.array([0.7, -0.4]), np.array([0.5]), 0.1
    expected = exact_step(x0, u0, dt)
    errors = []
    for substeps in (4, 8, 16):
        system = system_from_plugin(plugin, task={"integrator": integrator, "substeps": substeps})
        assert system.dt == dt and system.horizon == 20
        errors.append(float(np.max(np.abs(np.asarray(system.dynamics(x0, u0)).ravel() - expected))))
    # Halving the step divides a method of order p's error over the same interval by 2^p.
    for coarse, fine in itertools.pairwise(errors):
        assert coarse / fine == pytest.approx(2.0**order, rel=0.15), errors
    assert errors[-1] < (1e-9 if order == 4 else 1e-2)


def test_semi_implicit_euler_is_refused_for_a_first_order_system() -> None:
    def build(options):
        x, u = ca.SX.sym("x", 1), ca.SX.sym("u", 1)
        return Dynamics(("x",), ("u",), continuous=ca.Function("f", [x, u], [-x + u]))

    task = {"dt": 0.1, "horizon": 5, "sampling_low": [-1.0], "sampling_high": [1.0], "control_max": [1.0]}
    plugin = SystemPlugin("decay", "ẋ = −x + u", {}, build, task_defaults=task)
    assert system_from_plugin(plugin).dynamics(1.0, 0.0) == pytest.approx(np.exp(-0.1), abs=1e-7)  # rk4
    with pytest.raises(Exception, match=r"task\.integrator: semi_implicit_euler needs second-order"):
        system_from_plugin(plugin, task={"integrator": "semi_implicit_euler"})


def test_the_task_horizon_on_the_command_line_changes_the_solve() -> None:
    config = str(PLUGINS / "quickstart.yaml")
    outputs = {}
    for horizon in (12, 25):
        result = CliRunner().invoke(
            app, ["solve", config, "--x0", "2,0,0,0", "--json", "--set", f"task.horizon={horizon}"]
        )
        assert result.exit_code == 0, result.output
        outputs[horizon] = json.loads(result.stdout)
    assert outputs[12]["horizon"] == 12 and outputs[25]["horizon"] == 25
    assert len(outputs[12]["states"]) == 13 and len(outputs[25]["states"]) == 26
    assert len(outputs[12]["controls"]) == 12 and outputs[12]["total_cost"] != outputs[25]["total_cost"]


# --- the layout before the task section ------------------------------------------------------------

OLD_DOUBLE_INTEGRATOR = """
system:
  name: double_integrator
  dt: 0.05
  horizon: 200
  sampling_low: [-15.0, -15.0, -6.0, -6.0]
  sampling_high: [15.0, 15.0, 6.0, 6.0]
  control_max: [2.0, 2.0]
"""


def test_an_old_config_and_its_new_twin_are_one_run(tmp_path: Path, capsys) -> None:
    shipped = (PLUGINS / "double_integrator.yaml").read_text()
    tail = shipped[shipped.index("cost:") :]
    old = tmp_path / "old.yaml"
    old.write_text(OLD_DOUBLE_INTEGRATOR + tail)
    capsys.readouterr()
    before = load_config(old)
    notice = capsys.readouterr().err.strip()
    assert notice == (
        f"notice: {old}: system.dt, system.horizon, system.sampling_low, system.sampling_high, "
        "system.control_max are task keys now (read as such; move under task:)"
    )
    new = load_config(PLUGINS / "double_integrator.yaml")
    assert capsys.readouterr().err == ""  # the shipped configs use the task section
    assert before.data == new.data and run_config_hash(before.data) == run_config_hash(new.data)
    assert before.data["system"] == {"name": "double_integrator", "urdf": ""}
    # --set system.KEY on a new-layout file is read as task.KEY.
    overridden = load_config(PLUGINS / "double_integrator.yaml", ["system.horizon=50"])
    assert overridden.system.horizon == 50 and overridden.data["task"]["horizon"] == 50
    assert "read as task.horizon" in capsys.readouterr().err


def test_a_study_treats_an_old_run_and_its_new_config_as_one(tmp_path: Path) -> None:
    """plan_run compares the configuration hash of a run made before (resumable keys left out)
    with that of the new layout's configuration."""
    run = RunDir.open(copy_run(tmp_path))
    wanted = load_config(PLUGINS / "single_integrator_1d.yaml", ["task.horizon=30", *V1_RUN_SETTINGS])
    wanted_data = {**wanted.data, "training": {**wanted.data["training"], "seed": 3}}
    assert run.config_hash == run_config_hash(wanted_data)
    # Keys added since with a default that is not what the old run did: it reads them as it ran
    # (they are resumable, so the hashes above agree anyway).
    for (section, key), baseline in changed_defaults().items():
        assert run.resolved[section][key] == baseline
        wanted_data[section] = {**wanted_data[section], key: baseline}
    for section in ("system", "task", "cost", "to", "training", "networks", "evaluation"):
        assert run.resolved[section] == wanted_data[section], section


def copy_run(tmp_path: Path) -> Path:
    target = tmp_path / "run"
    shutil.copytree(RUN_V1, target)
    return target


def test_a_run_made_before_the_task_section_opens_with_its_checkpoint_and_cache(tmp_path: Path) -> None:
    run = RunDir.open(copy_run(tmp_path))
    assert run.layout.system is not None and run.layout.system["horizon"] == 30
    assert run.settings.task.horizon == 30 and run.settings.system.options == {"mesh": 0.25}
    (_, path), *_ = run.checkpoints()
    checkpoint = run.load_checkpoint(path)  # its hash is the one the old layout gave
    assert checkpoint.config_hash != run.config_hash and run.accepts_hash(checkpoint.config_hash)
    loaded = run.loaded
    assert loaded.system.horizon == 30 and loaded.system.dt == 0.05
    # The evaluation cache that the old code wrote is found under the same keys.
    cache = GridCache(run.cache_dir, loaded)
    grid = GridSpec("line", mesh=2.5)
    policy = run.load_policy(path)
    assert cache.read(cache_key(loaded, grid, "naive"), "naive") is not None
    assert cache.read(cache_key(loaded, grid, "policy", policy.digest), policy.name) is not None


def test_a_run_made_before_the_task_section_is_evaluated_exported_and_resumed(tmp_path: Path) -> None:
    folder = copy_run(tmp_path)
    runner = CliRunner()
    for command in (
        [
            "grid-eval",
            str(folder),
            "--region",
            "line",
            "--mesh",
            "2.5",
            "--warm-start",
            "both",
            "--workers",
            "1",
        ],
        ["evaluate", str(folder), "--workers", "1"],
        ["export", str(folder), "--format", "casadi"],
        ["train", "--resume", str(folder), "--set", "training.max_updates=60"],
    ):
        result = runner.invoke(app, command)
        assert result.exit_code == 0, (command, result.output)
        assert "Traceback" not in result.output
    stored = read_yaml(folder / "config.yaml")
    assert "task" not in stored and stored["system"]["horizon"] == 30  # the run keeps its layout
    run = RunDir.open(folder)
    assert [updates for updates, _ in run.checkpoints()] == [40, 60]
    for _, path in run.checkpoints():
        run.load_checkpoint(path)
    assert load_checkpoint(run.checkpoints()[-1][1]).config_hash == run.config_hash


def datasets(path: Path) -> dict[str, np.ndarray]:
    found: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as handle:
        handle.visititems(
            lambda name, item: found.setdefault(name, item[()]) if isinstance(item, h5py.Dataset) else None
        )
    return found


def test_training_reproduces_the_run_the_code_before_the_task_section_made(tmp_path: Path) -> None:
    """The same configuration and seed, now with a task: section, store the same buffer and weights
    as tests/data/run_v1 (bit for bit on the machine that made it; to rounding elsewhere)."""
    folder = tmp_path / "again"
    overrides = ["task.horizon=30", *V1_RUN_SETTINGS]
    command = ["train", str(PLUGINS / "single_integrator_1d.yaml"), "--run-dir", str(folder), "--seed", "3"]
    result = CliRunner().invoke(app, [*command, *(a for o in overrides for a in ("--set", o))])
    assert result.exit_code == 0, result.output
    for name in ("buffer.h5", "checkpoints/0000040.h5"):
        ours, theirs = datasets(folder / name), datasets(RUN_V1 / name)
        assert set(ours) == set(theirs), name
        for key, value in theirs.items():
            if value.dtype.kind == "f":
                np.testing.assert_allclose(ours[key], value, rtol=1e-6, atol=1e-9, err_msg=f"{name}:{key}")
            else:
                np.testing.assert_array_equal(ours[key], value, err_msg=f"{name}:{key}")


# --- a plugin of the first contract ----------------------------------------------------------------

FIRST_CONTRACT_PLUGIN = """
import casadi as ca
import numpy as np
from cacto_cli import hookimpl
from cacto_cli.contracts import System, SystemPlugin


def build(options):
    dt = options["dt"]
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 2)
    return System(
        name="old_point", state_names=("x", "y"), control_names=("vx", "vy"), dt=dt,
        horizon=options["horizon"],
        dynamics=ca.Function("f", [x, u], [x + dt * u]), end_effector=ca.Function("p", [x], [x]),
        sampling_low=np.array([-5.0, -5.0]), sampling_high=np.array([5.0, 5.0]), state_scale=np.ones(2) * 5,
        control_max=np.ones(2),
    )


@hookimpl
def cacto_register_systems():
    return [SystemPlugin("old_point", "a contract-v1 system", {"dt": 0.1, "horizon": 8}, build)]
"""


@pytest.fixture()
def first_contract_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.delenv("CACTO_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    write_distribution(
        tmp_path, FIRST_CONTRACT_PLUGIN, dist="v1_point_dist", module="v1_point", entry_name="v1"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    plugins.clear_registry_cache()
    yield
    plugins.clear_registry_cache()
    sys.modules.pop("v1_point", None)


def test_a_first_contract_plugin_still_works_with_a_notice(tmp_path: Path, first_contract_plugin) -> None:
    config = tmp_path / "old_point.yaml"
    config.write_text(
        "system:\n  name: old_point\n  dt: 0.2\ncost:\n  name: reach_avoid\n  goal: [1.0, 1.0]\n"
    )
    result = CliRunner().invoke(app, ["solve", str(config), "--x0", "2,0", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["horizon"] == 8
    notices = [line for line in result.stderr.splitlines() if line.startswith("notice:")]
    assert len(notices) == 1 and "system 'old_point' returns a whole System (plugin contract v1" in notices[0]
    loaded = load_config(config)
    assert loaded.system.dt == 0.2 and loaded.data["system"]["dt"] == 0.2  # its own option, not moved
    config.write_text(config.read_text() + "task:\n  horizon: 20\n")
    refused = CliRunner().invoke(app, ["solve", str(config), "--x0", "2,0"])
    assert refused.exit_code == 2
    assert "task.horizon: system 'old_point' follows plugin contract v1" in refused.stderr


def test_the_docs_task_table_is_the_task_keys() -> None:
    from docs_site import DOCS, expanded

    from cacto_cli.task import task_markdown_table

    assert "<!-- cacto:task-table -->" in (DOCS / "configuration.md").read_text()
    assert task_markdown_table() in expanded("configuration.md")


def test_a_worker_builds_the_problem_of_a_parent_from_before_the_task_section() -> None:
    """A study started before the task section spawns workers of this code: their ProblemSpec has no
    task and the task keys among the system options, as that code sent them."""
    from cacto_cli.settings import PluginSettings, ProblemSpec
    from cacto_cli.to.worker import ProblemWorker as _Worker

    loaded = load_config(PLUGINS / "quickstart.yaml")
    legacy_options = {"urdf": "", "dt": 0.05, "horizon": 60, "control_max": [2.0, 2.0]}
    legacy_options |= {"sampling_low": [-15.0, -15.0, -6.0, -6.0], "sampling_high": [15.0, 15.0, 6.0, 6.0]}
    old = ProblemSpec(PluginSettings("double_integrator", legacy_options), loaded.settings.cost)
    old.__dict__.pop("task")  # what unpickling a spec of that code gives
    system = _Worker(old).problem.system
    assert (system.dt, system.horizon) == (0.05, 60) and system.control_max.tolist() == [2.0, 2.0]
    x, u = np.array([1.0, 2.0, 0.5, -0.3]), np.array([0.7, -1.1])
    assert np.array_equal(np.asarray(system.dynamics(x, u)), np.asarray(loaded.system.dynamics(x, u)))
