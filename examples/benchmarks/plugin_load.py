"""What loading the plugins costs a process: `cacto systems`, and a built-in config loaded.

Each measurement is a fresh interpreter (``python -m cacto_cli systems`` and ``load_config`` of
``plugins/quickstart.yaml``), so imports count in full. Give one or more source trees (``--tree``,
default this one) to compare, e.g. the tree before and after a change: the runs are interleaved
(A, B, A, B, …) so that a shared machine's load affects both alike. Printed per tree: the median
and the spread of the wall-clock seconds, and whether the process imported adam-robotics.

    python examples/benchmarks/plugin_load.py --repeat 5
    python examples/benchmarks/plugin_load.py --tree /tmp/before --tree . --repeat 7
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

LOAD_CONFIG = (
    "import sys; from cacto_cli.config import load_config; "
    "load_config('plugins/quickstart.yaml'); print('adam' in sys.modules)"
)
SYSTEMS = (
    "import runpy, sys; sys.argv = ['cacto', 'systems']; runpy.run_module('cacto_cli', run_name='__main__')"
)


def timed(tree: Path, code: str) -> tuple[float, str]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True)
    elapsed = time.perf_counter() - start
    if out.returncode != 0:
        raise SystemExit(f"{tree}: failed: {out.stderr.strip().splitlines()[-1:]}")
    return elapsed, out.stdout.strip().splitlines()[-1] if out.stdout.strip() else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", action="append", type=Path, help="source tree (repeatable)")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    trees = [t.resolve() for t in (args.tree or [REPO])]
    times: dict[tuple[Path, str], list[float]] = {(t, k): [] for t in trees for k in ("systems", "config")}
    adam: dict[Path, str] = {}
    for _ in range(args.repeat):
        for tree in trees:
            times[(tree, "systems")].append(timed(tree, SYSTEMS)[0])
            elapsed, imported = timed(tree, LOAD_CONFIG)
            times[(tree, "config")].append(elapsed)
            adam[tree] = imported
    print(f"{'tree':40s} {'cacto systems (s)':>22s} {'load quickstart.yaml (s)':>26s}  adam imported")
    for tree in trees:
        cells = []
        for kind in ("systems", "config"):
            values = times[(tree, kind)]
            cells.append(f"{statistics.median(values):.2f} [{min(values):.2f}, {max(values):.2f}]")
        print(f"{str(tree)[-40:]:40s} {cells[0]:>22s} {cells[1]:>26s}  {adam[tree]}")


if __name__ == "__main__":
    main()
