"""A 3-D animation as one self-contained HTML file: meshcat's viewer (its JavaScript, shipped in the
meshcat PyPI package, inlined), the robot's links as cylinders between its drawn frames and its
frames as spheres, moved by a small player (play/pause, time slider) from transforms computed here.

Nothing is fetched when the page opens: it works offline and can be sent as one file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cacto_cli.errors import UserInputError
from cacto_cli.files import atomic_write_text
from cacto_cli.visuals.drawing import PointTrack

LINK_RADIUS_FRACTION = 0.012  # of the scene's size
COLOURS = (0x1F77B4, 0xFF7F0E, 0x2CA02C, 0xD62728, 0x9467BD, 0x8C564B)
MESHCAT_EXTRA = 'pip install meshcat (the visuals extra: pip install "cacto[visuals]")'


def meshcat_script() -> str:
    """meshcat's viewer bundle (``viewer/dist/main.min.js`` of the installed package)."""
    try:
        import meshcat
    except ImportError as exc:
        raise UserInputError(f"the 3-D animation needs meshcat: {MESHCAT_EXTRA}") from exc
    bundle = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    if not bundle.is_file():
        raise UserInputError(f"{bundle}: meshcat's viewer bundle is missing; reinstall meshcat")
    # "</script" inside the inlined code would end the element early.
    return bundle.read_text(encoding="utf-8").replace("</script", "<\\/script")


def segment_matrix(a: np.ndarray, b: np.ndarray) -> list[float]:
    """The column-major 4×4 transform taking three.js's unit cylinder (height 1 along y, centred)
    onto the segment a–b; a zero-length segment is scaled to nothing."""
    d = np.asarray(b, dtype=float) - np.asarray(a, dtype=float)
    length = float(np.linalg.norm(d))
    matrix = np.eye(4)
    matrix[:3, 3] = (np.asarray(a) + np.asarray(b)) / 2
    if not math.isfinite(length) or length < 1e-12:
        matrix[:3, :3] = 0.0
        return [float(v) for v in matrix.T.ravel()]
    y = d / length
    rotation = _rotation_from_y(y)
    matrix[:3, :3] = rotation @ np.diag([1.0, length, 1.0])
    return [float(v) for v in matrix.T.ravel()]


def _rotation_from_y(target: np.ndarray) -> np.ndarray:
    """A rotation taking (0, 1, 0) to the unit vector ``target`` (Rodrigues' formula)."""
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(y, target)
    sine, cosine = float(np.linalg.norm(axis)), float(np.dot(y, target))
    if sine < 1e-12:
        return np.eye(3) if cosine > 0 else np.diag([1.0, -1.0, -1.0])
    k = axis / sine
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sine * cross + (1 - cosine) * cross @ cross


def translation_matrix(p: np.ndarray) -> list[float]:
    """Column-major 4×4 translation to p (NaN: the origin, hidden by a zero scale)."""
    matrix = np.eye(4)
    if np.all(np.isfinite(p)):
        matrix[:3, 3] = p
    else:
        matrix[:3, :3] = 0.0
    return [float(v) for v in matrix.T.ravel()]


def _objects(name: str, tr: PointTrack, colour: int, radius: float) -> tuple[list[dict], dict[str, list]]:
    """meshcat set_object commands of one trajectory and each object's transform per step."""
    import meshcat.commands as mc
    import meshcat.geometry as mg
    import meshcat.path as mp

    material = mg.MeshLambertMaterial(color=colour)
    commands, frames = [], {}
    for k, (a, b) in enumerate(tr.links):
        path = ("cacto", name, f"link{k}_{a}_{b}")
        commands.append(mc.SetObject(mg.Cylinder(1.0, radius), material, mp.Path(path)).lower())
        frames["/" + "/".join(path)] = [
            segment_matrix(tr.positions[a][s], tr.positions[b][s]) for s in range(tr.steps)
        ]
    for point in tr.names:
        path = ("cacto", name, f"frame_{point}")
        commands.append(mc.SetObject(mg.Sphere(1.6 * radius), material, mp.Path(path)).lower())
        frames["/" + "/".join(path)] = [translation_matrix(tr.positions[point][s]) for s in range(tr.steps)]
    return commands, frames


def page(trajectories: Mapping[str, PointTrack], dt: float, title: str) -> str:
    """The HTML document (see the module docstring)."""
    lows, highs = zip(*(tr.bounds() for tr in trajectories.values()), strict=True)
    size = float(np.max(np.max(highs, axis=0) - np.min(lows, axis=0))) or 1.0
    radius = LINK_RADIUS_FRACTION * size
    commands: list[dict[str, Any]] = []
    frames: dict[str, list] = {}
    for i, (name, tr) in enumerate(trajectories.items()):
        safe = "".join(c if c.isalnum() else "_" for c in name)
        objects, moves = _objects(safe, tr, COLOURS[i % len(COLOURS)], radius)
        commands += objects
        frames.update(moves)
    steps = max(tr.steps for tr in trajectories.values())
    # The camera a little above and beside the scene, at a distance of twice its size (meshcat's
    # camera frame is y-up: three.js's convention).
    centre = (np.min(lows, axis=0) + np.max(highs, axis=0)) / 2
    eye = [float(centre[0] + 1.6 * size), float(centre[2] + 1.0 * size), float(-centre[1] + 1.6 * size)]
    camera = {"type": "set_property", "path": "/Cameras/default/rotated/<object>", "property": "position"}
    commands.append({**camera, "value": eye})
    data = {
        "title": title,
        "dt": dt,
        "steps": steps,
        "trajectories": {name: list(tr.names) for name, tr in trajectories.items()},
        "commands": commands,
        "frames": frames,
    }
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return TEMPLATE.format(title=_escape(title), meshcat=meshcat_script(), payload=payload)


def write_html(path: Path, trajectories: Mapping[str, PointTrack], dt: float, title: str) -> Path:
    """Write the self-contained 3-D animation of the trajectories (replaced whole)."""
    if not trajectories:
        raise UserInputError("nothing to animate: no trajectory")
    atomic_write_text(path, page(trajectories, dt, title))
    return path


def _escape(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


TEMPLATE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; font-family: sans-serif; }}
#meshcat-pane {{ width: 100vw; height: calc(100vh - 44px); overflow: hidden; }}
#cacto-controls {{ height: 44px; display: flex; align-items: center; gap: 12px; padding: 0 12px; }}
#cacto-slider {{ flex: 1; }}
</style>
</head>
<body>
<div id="cacto-controls">
<button id="cacto-play" type="button">pause</button>
<input id="cacto-slider" type="range" min="0" value="0" step="1">
<span id="cacto-time">t = 0.00 s</span>
<span>{title}</span>
</div>
<div id="meshcat-pane"></div>
<script>
{meshcat}
</script>
<script type="application/json" id="cacto-data">{payload}</script>
<script>
(function () {{
  var data = JSON.parse(document.getElementById("cacto-data").textContent);
  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  data.commands.forEach(function (command) {{ viewer.handle_command(command); }});
  var slider = document.getElementById("cacto-slider");
  var label = document.getElementById("cacto-time");
  var button = document.getElementById("cacto-play");
  slider.max = data.steps - 1;
  var step = 0, playing = true;
  function show(k) {{
    step = k;
    Object.keys(data.frames).forEach(function (path) {{
      var moves = data.frames[path];
      var matrix = new Float32Array(moves[Math.min(k, moves.length - 1)]);
      viewer.handle_command({{type: "set_transform", path: path, matrix: matrix}});
    }});
    slider.value = k;
    label.textContent = "t = " + (k * data.dt).toFixed(2) + " s";
    document.body.setAttribute("data-cacto-step", String(k));
  }}
  slider.addEventListener("input", function () {{ show(parseInt(slider.value, 10)); }});
  button.addEventListener("click", function () {{
    playing = !playing;
    button.textContent = playing ? "pause" : "play";
  }});
  var interval = Math.max(16, 1000 * data.dt);
  setInterval(function () {{ if (playing) {{ show((step + 1) % data.steps); }} }}, interval);
  show(0);
  document.body.setAttribute("data-cacto-ready", "1");
}})();
</script>
</body>
</html>
"""
