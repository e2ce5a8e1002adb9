"""Drawing hooks, `cacto animate` (GIF for planar systems, 3-D HTML for the UR5) and time plots."""

from __future__ import annotations

import dataclasses
import json
import math
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from tiny_runs import ONE_ITERATION as TINY
from typer.testing import CliRunner

from cacto_cli.app import app
from cacto_cli.commands.train import start_training
from cacto_cli.config import load_config
from cacto_cli.contract_checks import validate_drawing
from cacto_cli.contracts import Drawing, PluginContractError
from cacto_cli.learning.reporting import Reporter
from cacto_cli.visuals.drawing import END_EFFECTOR, track

iio = pytest.importorskip("imageio.v3")

PLUGINS = Path(__file__).resolve().parents[1] / "plugins"
QUIET = Reporter(quiet=True)
RUNS = {
    "di": ("quickstart.yaml", ["task.horizon=20"]),
    "car": ("dubins.yaml", ["task.horizon=16"]),
    "arm": ("manipulator_3dof.yaml", ["task.horizon=16"]),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("visual_runs")
    out = {}
    for name, (config, extra) in RUNS.items():
        start_training(PLUGINS / config, base / name, seed=0, overrides=[*TINY, *extra], reporter=QUIET)
        out[name] = base / name
    return out


def _invoke(args: list[str]) -> dict:
    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


@pytest.mark.parametrize(
    ("name", "x0"),
    [("di", ["10,0,0,0", "-10,10,0,0"]), ("car", ["10,0,3.14,0,0"]), ("arm", ["0.5,0.2,0,0,0,0"])],
)
def test_animate_writes_a_gif_whose_frames_move(
    runs: dict[str, Path], tmp_path: Path, name: str, x0: list[str]
) -> None:
    options = [part for state in x0 for part in ("--x0", state)]
    printed = _invoke(["animate", str(runs[name]), *options, "--workers", "1", "--out", str(tmp_path)])
    gif = Path(printed["files"]["gif"])
    assert gif == tmp_path / "animation.gif"
    frames = iio.imread(gif, index=None)
    steps = int(RUNS[name][1][0].split("=")[1]) + 1
    assert frames.shape[0] == printed["frames"] == steps > 10
    assert frames.shape[-1] == 3
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum() > 0  # the system moved
    assert len(printed["rollout_costs"]) == len(x0)
    from cacto_cli.visuals.animation import mp4_available

    if mp4_available():  # imageio-ffmpeg (the visuals extra): the same frames as an H.264 MP4
        video = iio.imread(Path(printed["files"]["mp4"]), index=None, plugin="FFMPEG")
        assert video.shape[0] == steps
    else:
        assert "mp4" not in printed["files"] and any("MP4" in note for note in printed["notes"])
    assert json.loads((tmp_path / "animate.json").read_text())["frames"] == steps


def test_animate_a_region_and_the_arm_as_html(runs: dict[str, Path], tmp_path: Path) -> None:
    printed = _invoke(["animate", str(runs["di"]), "--region", "hard", "--count", "3", "--workers", "1",
                       "--frames", "12", "--out", str(tmp_path / "di")])  # fmt: skip
    assert len(printed["initial_states"]) == 3 and printed["frames"] == 12
    printed = _invoke(["animate", str(runs["arm"]), "--x0", "0.5,0.2,0,0,0,0", "--format", "html",
                       "--workers", "1", "--out", str(tmp_path / "arm")])  # fmt: skip
    text = Path(printed["files"]["html"]).read_text()
    assert "/cacto/policy_0/link0_base_upper_arm" in text and "MeshCat.Viewer" in text


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--x0", "1,2"], ("--x0", "4")),
        ([], ("--x0", "--region")),
        (["--region", "nowhere"], ("--region", "nowhere")),
        (["--x0", "1,0,0,0", "--fps", "0"], ("--fps",)),
        (["--x0", "1,0,0,0", "--format", "avi"], ("--format", "avi")),
    ],
)
def test_bad_animate_options_are_one_line_and_exit_2(
    runs: dict[str, Path], args: list[str], words: tuple
) -> None:
    result = CliRunner().invoke(app, ["animate", str(runs["di"]), *args])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and all(w in result.output for w in words), result.output


def test_the_drawing_hooks_of_the_built_in_systems() -> None:
    car = load_config(PLUGINS / "dubins.yaml").system
    points = car.drawing.points(np.array([1.0, 2.0, math.pi / 2, 0.0, 0.0]))
    # Heading +y: the nose is half a body length ahead of the centre along y.
    assert points["centre"] == (1.0, 2.0)
    assert points["nose"] == pytest.approx((1.0, 2.8))
    assert points["rear_left"] == pytest.approx((0.6, 1.2))
    arm = load_config(PLUGINS / "manipulator_3dof.yaml").system
    # Stretched along +y from the base at (-7, 0): links of 10 m each.
    drawn = arm.drawing.points(np.array([math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert drawn["EE"] == pytest.approx((-7.0, 30.0, 0.0), abs=1e-9)
    assert drawn["forearm"] == pytest.approx((-7.0, 10.0, 0.0), abs=1e-9)
    assert arm.drawing.links[0] == ("base", "upper_arm")


def test_a_system_without_the_hook_is_drawn_by_its_end_effector() -> None:
    system = dataclasses.replace(load_config(PLUGINS / "quickstart.yaml").system, drawing=None)
    drawn = track(system, np.array([[1.0, 2.0, 0.0, 0.0], [3.0, -1.0, 0.0, 0.0]]))
    assert drawn.names == (END_EFFECTOR,) and drawn.trace == END_EFFECTOR
    assert drawn.positions[END_EFFECTOR].tolist() == [[1.0, 2.0, 0.0], [3.0, -1.0, 0.0]]


def test_a_bad_drawing_hook_is_a_contract_error() -> None:
    with pytest.raises(PluginContractError, match="2 or 3 finite"):
        validate_drawing(Drawing(points=lambda x: {"p": (1.0,)}), 2)
    with pytest.raises(PluginContractError, match="links"):
        validate_drawing(Drawing(points=lambda x: {"p": (1.0, 2.0)}, links=(("p", "q"),)), 2)


class _Collector(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.scripts: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list) -> None:
        self.ids.update(v for k, v in attrs if k == "id")
        if tag not in ("meta", "input"):
            self.stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        assert self.stack and self.stack.pop() == tag, tag

    def handle_data(self, data: str) -> None:
        if self.stack and self.stack[-1] == "script":
            self.scripts.append(data)


def test_the_ur5_html_is_self_contained_and_holds_its_links(tmp_path: Path) -> None:
    pytest.importorskip("meshcat")
    from cacto_cli.visuals.html3d import write_html

    try:
        system = load_config(PLUGINS / "ur5.yaml").system
    except Exception as exc:  # the robots extra missing
        pytest.skip(f"UR5 unavailable: {exc}")
    steps = np.linspace(0.0, 1.0, 30)
    states = np.zeros((30, system.n))
    states[:, 0], states[:, 1] = steps * math.pi / 2, -math.pi / 2 + steps
    drawn = track(system, states)
    path = write_html(tmp_path / "ur5.html", {"policy 0": drawn}, system.dt, "ur5 <test>")
    parser = _Collector()
    parser.feed(path.read_text())
    parser.close()
    assert parser.stack == [] and {"meshcat-pane", "cacto-data", "cacto-slider"} <= parser.ids
    data = json.loads(next(s for s in parser.scripts if s.lstrip().startswith('{"title"')))
    assert data["steps"] == 30 and data["trajectories"]["policy 0"][-1] == "tool0"
    assert "src=" not in path.read_text().split("<script")[1][:50]  # the viewer is inlined, not fetched
    tool = data["frames"]["/cacto/policy_0/frame_tool0"]
    # The tool frame's translation (column-major: entries 12-14) is forward kinematics at each step.
    for k in (0, 29):
        assert tool[k][12:15] == pytest.approx(drawn.positions["tool0"][k].tolist(), abs=1e-9)
    assert tool[0][12:15] != pytest.approx(tool[29][12:15])
    names = {c["path"] for c in data["commands"] if c["type"] == "set_object"}
    assert "/cacto/policy_0/link6_wrist_3_link_tool0" in names and len(names) == 7 + 8


def test_the_ur5_html_loads_in_a_headless_browser(tmp_path: Path) -> None:
    """Where Chromium is installed: the page runs offline, builds its WebGL canvas and plays."""
    import shutil
    import subprocess

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        pytest.skip("no headless Chromium here (apt-get install chromium)")
    pytest.importorskip("meshcat")
    from cacto_cli.visuals.html3d import write_html

    try:
        system = load_config(PLUGINS / "ur5.yaml").system
    except Exception as exc:
        pytest.skip(f"UR5 unavailable: {exc}")
    states = np.zeros((20, system.n))
    states[:, 0] = np.linspace(0.0, 1.0, 20)
    path = write_html(tmp_path / "ur5.html", {"policy 0": track(system, states)}, system.dt, "ur5")
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
    dom = subprocess.run(
        [browser, *flags, "--virtual-time-budget=2000", "--dump-dom", path.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    body = dom.split("<body", 1)[1].split(">", 1)[0]
    assert 'data-cacto-ready="1"' in body  # the script ran to its end: meshcat built the scene
    assert "<canvas" in dom
    step = int(body.split('data-cacto-step="', 1)[1].split('"', 1)[0])
    assert step > 0  # the player advanced


def test_evaluate_writes_a_time_plot_per_initial_state(runs: dict[str, Path], tmp_path: Path) -> None:
    from cacto_cli.evaluation.warm_starts import PolicyWarmStart
    from cacto_cli.problem import OptimalControlProblem
    from cacto_cli.run_dir import RunDir
    from cacto_cli.visuals.time_plots import cost_to_go

    starts = ["--x0", "10,0,0,0", "--x0", "-10,10,0,0"]
    printed = _invoke(["evaluate", str(runs["di"]), *starts, "--workers", "1", "--out", str(tmp_path)])
    for i in range(2):
        image = iio.imread(Path(printed["files"][f"time_png_{i}"]))
        assert Path(printed["files"][f"time_png_{i}"]) == tmp_path / "time" / f"x0_{i}.png"
        assert image.shape[0] > 300 and image.shape[1] > 600
    # The V panel's realized cost-to-go starts at the rollout's total cost.
    run = RunDir.open(runs["di"])
    problem = OptimalControlProblem(run.loaded.system, run.loaded.cost)
    warm = PolicyWarmStart(run.load_policy(run.select()).actor, problem, 0, run.loaded.system.horizon)
    states, controls = warm(np.array([[10.0, 0.0, 0.0, 0.0]]))
    ctg = cost_to_go(problem, states[0], controls[0])
    assert ctg[0] == pytest.approx(printed["states"][0]["rollout_cost"], rel=1e-9)
    assert ctg[-1] == pytest.approx(float(problem.terminal_costs(states[0][-1:])[0]))
    assert np.all(np.diff(ctg) <= 1e-12)  # running costs are non-negative here


def test_grid_eval_time_plots_one_per_cell(runs: dict[str, Path], tmp_path: Path) -> None:
    args = ["grid-eval", str(runs["di"]), "--region", "hard", "--mesh", "7.5", "--warm-start", "both",
            "--workers", "1", "--time-plots", "--out", str(tmp_path)]  # fmt: skip
    printed = _invoke(args)
    drawn = sorted((tmp_path / "time").glob("point_*.png"))
    assert len(drawn) == 6  # x: 0, 7.5, 15; y: -5, 2.5
    assert all(
        Path(printed["files"][f"time_png_{i}"]) == tmp_path / "time" / f"point_{i}.png" for i in range(6)
    )
    result = CliRunner().invoke(app, ["grid-eval", str(PLUGINS / "quickstart.yaml"), "--time-plots"])
    assert result.exit_code == 2 and "--time-plots" in result.output and "Traceback" not in result.output
