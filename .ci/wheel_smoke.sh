#!/usr/bin/env bash
# The wheel as a user gets it: installed (not editable) into a fresh venv and used from an empty
# directory outside the repository, with a shipped config obtained through `cacto configs copy`.
# Usage: .ci/wheel_smoke.sh [DIST_DIR] (default dist/, where `python -m build` writes).
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
dist="$(cd "${1:-$repo/dist}" && pwd)"
wheels=("$dist"/cacto-*.whl)
[ "${#wheels[@]}" -eq 1 ] && [ -f "${wheels[0]}" ] || {
    echo "wheel_smoke: expected exactly one cacto wheel in $dist, found: ${wheels[*]}" >&2
    exit 1
}
wheel="${wheels[0]}"

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
case "$work/" in "$repo"/*) echo "wheel_smoke: $work is inside the repository" >&2; exit 1 ;; esac
# Nothing of the checkout may be importable: no PYTHONPATH, and commands run from an empty folder.
unset PYTHONPATH

# The dependencies (torch, casadi, ...) come from the system's site-packages, so nothing is
# downloaded; cacto itself only from the wheel (the venv's site-packages come first on sys.path,
# ahead of any editable install of the checkout).
python -m venv --system-site-packages "$work/venv"
venv_python="$work/venv/bin/python"
"$venv_python" -m pip install --quiet --no-deps --no-index "$wheel"
# The wheel's requirements are met (by the system's packages); what pip check says of other
# packages of the machine is not ours to fail on.
problems="$("$venv_python" -m pip check 2>&1)" || true
if grep -qi "^cacto " <<<"$problems"; then
    echo "wheel_smoke: pip check: $problems" >&2
    exit 1
fi
export PATH="$work/venv/bin:$PATH"
mkdir "$work/user"
cd "$work/user"

site="$("$venv_python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
for package in cacto_cli cacto_plugins; do
    where="$("$venv_python" -c "import $package; print($package.__file__)")"
    case "$where" in
        "$site"/*) echo "$package from the wheel: $where" ;;
        *) echo "wheel_smoke: $package is imported from $where, not from the wheel in $site" >&2; exit 1 ;;
    esac
done
[ "$(command -v cacto)" = "$work/venv/bin/cacto" ] || { echo "wheel_smoke: cacto is $(command -v cacto)" >&2; exit 1; }

version="$("$venv_python" -c 'import cacto_cli; print(cacto_cli.__version__)')"
[ "$(cacto --version)" = "cacto $version" ] || { echo "wheel_smoke: cacto --version: $(cacto --version)" >&2; exit 1; }

# Every command's and sub-command's --help, from the app itself (none can be forgotten).
commands="$("$venv_python" - <<'EOF'
import typer

from cacto_cli.app import app


def walk(command, path):
    print(" ".join(path))
    # A group (Typer's own copy of Click's) has sub-commands.
    for name, sub in sorted(getattr(command, "commands", {}).items()):
        walk(sub, [*path, name])


walk(typer.main.get_command(app), [])
EOF
)"
count=0
while IFS= read -r command; do
    # shellcheck disable=SC2086  # the words of the command path
    cacto $command --help >/dev/null || { echo "wheel_smoke: cacto $command --help failed" >&2; exit 1; }
    count=$((count + 1))
done <<<"$commands"
echo "--help of $count commands: ok"
[ "$count" -ge 12 ] || { echo "wheel_smoke: only $count commands found" >&2; exit 1; }

cacto systems
cacto configs
# A config named as in a checkout, absent here: the packaged file is read (with a notice).
cacto config show plugins/dubins.yaml --json >/dev/null
cacto configs copy quickstart
cmp plugins/quickstart.yaml "$repo/plugins/quickstart.yaml"

# The quickstart shrunk to seconds (the overrides of tests/tiny_runs.py's TINY_TOY).
tiny=(
    --set task.horizon=20 --set training.e_update=6 --set "training.updates_per_iteration=[15, 25]"
    --set training.max_updates=40 --set training.batch_size=16 --set training.buffer_size=100
    --set training.td_steps=5 --set training.checkpoint_every=10
    --set "networks.critic_hidden=[16, 16]" --set "networks.actor_hidden=[16, 16]"
    --set executor.workers=1 --set training.compile=false
)
cacto train plugins/quickstart.yaml --run-dir runs/quick "${tiny[@]}"
cacto grid-eval runs/quick --region hard --mesh 5 --warm-start both
cacto export runs/quick --format torchscript
ls runs/quick/export/*/

cat >study.yaml <<'EOF'
description: two variants of the tiny quickstart (planned only)
base: plugins/quickstart.yaml
seeds: [0, 1]
set: ["task.horizon=20", "training.max_updates=40", "training.updates_per_iteration=[15, 25]"]
variants:
  - {name: SL, set: ["training.k_s=10"]}
  - {name: CACTO, set: ["training.k_s=0"]}
evaluation: {region: hard, mesh: 5}
EOF
cacto study study.yaml --dry-run
echo "wheel smoke: ok ($(basename "$wheel"))"
