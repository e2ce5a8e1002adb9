"""Compiled NLP functions (``to.codegen``), cached on disk by the content of their C source.

CasADi's JIT generates C for the solver's NLP functions (objective, constraints and their
derivatives, the Hessian of the Lagrangian) and compiles it with the system compiler through a
command we name: a small script, written into the cache directory, that keys each compilation by a
hash of the compiler, its flags and the C source. The source depends on nothing but the problem's
shape (system and cost with their options, horizon, dt, integrator, solver), so a second build of
the same shape in any process, run or evaluation reuses the object file. A new object is compiled
to a temporary name and renamed into place, so concurrent builds of one key are safe.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

# Changing this text changes the script's hash and so every key: a new compiler driver never
# reuses objects of an old one.
_DRIVER = '''"""cacto's caching compiler driver (generated; see cacto_cli/to/codegen.py)."""
import hashlib, os, shutil, subprocess, sys, tempfile
compiler, args = sys.argv[1], sys.argv[2:]
if "-c" not in args or "-o" not in args:
    sys.exit(subprocess.call([compiler, *args]))
flags = list(args)
at = flags.index("-o")
output = flags[at + 1]
del flags[at : at + 2]
at = flags.index("-c")
source = flags[at + 1]
del flags[at : at + 2]
digest = hashlib.sha256()
for part in (compiler, *flags):
    digest.update(part.encode() + b"\\0")
with open(source, "rb") as handle:
    digest.update(handle.read())
cache = os.path.dirname(os.path.abspath(__file__))
cached = os.path.join(cache, digest.hexdigest() + ".o")
if not os.path.exists(cached):
    fd, temporary = tempfile.mkstemp(suffix=".o", dir=cache)
    os.close(fd)
    code = subprocess.call([compiler, *flags, "-c", source, "-o", temporary])
    if code != 0:
        os.unlink(temporary)
        sys.exit(code)
    os.replace(temporary, cached)
shutil.copyfile(cached, output)
'''
_DRIVER_NAME = "cacto_cc.py"
# -O1: most of -O2's speed of these straight-line functions at a fraction of its compile time.
FLAGS = ("-O1",)


def default_cache_dir() -> Path:
    """$XDG_CACHE_HOME/cacto, or ~/.cache/cacto."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cacto"


def codegen_dir(cache_dir: str) -> Path:
    """Where compiled NLP functions live: ``to.cache_dir`` (empty: the XDG default) / to-codegen."""
    root = Path(cache_dir).expanduser() if cache_dir else default_cache_dir()
    return root / "to-codegen"


def find_compiler() -> str | None:
    """The C compiler ($CC, else cc or gcc), or None when there is none."""
    for name in (os.environ.get("CC", ""), "cc", "gcc"):
        if name and (found := shutil.which(name)):
            return found
    return None


def _driver(directory: Path) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / _DRIVER_NAME
    if not path.exists() or path.read_text() != _DRIVER:
        fd, temporary = tempfile.mkstemp(suffix=".py", dir=directory)
        with os.fdopen(fd, "w") as handle:
            handle.write(_DRIVER)
        os.replace(temporary, path)
    return path


def jit_options(directory: Path, compiler: str) -> dict[str, Any]:
    """Function options that compile it (and, as ``der_options``, its derivatives) through the
    caching driver, in the process's scratch directory (:func:`in_scratch_directory`)."""
    command = f"{sys.executable} {_driver(directory)} {compiler}"
    scratch = _scratch()
    return {
        "jit": True,
        "compiler": "shell",
        # Each function gets a file of its own (a unique suffix); the name is not in the C source,
        # so the cache key (the source's hash) is the same in every build of a shape.
        "jit_name": "cacto_stage",
        "jit_temp_suffix": True,
        "jit_cleanup": False,  # the scratch directory goes as a whole, at exit
        "jit_options": {
            "compiler": command,
            "flags": list(FLAGS),
            "directory": scratch + os.sep,
            "cleanup": False,
        },
    }


_SCRATCH: dict[int, str] = {}  # by process id: a forked child makes its own


def _scratch() -> str:
    """One private working directory per process for the C sources CasADi writes, removed at exit."""
    pid = os.getpid()
    if pid not in _SCRATCH or not os.path.isdir(_SCRATCH[pid]):
        _SCRATCH[pid] = tempfile.mkdtemp(prefix="cacto-jit-")
        atexit.register(shutil.rmtree, _SCRATCH[pid], True)
    return _SCRATCH[pid]


@contextlib.contextmanager
def in_scratch_directory() -> Iterator[str]:
    """Run the block in the scratch directory: CasADi writes a compiled function's C source into the
    current directory (under a unique name)."""
    previous = os.getcwd()
    scratch = _scratch()
    os.chdir(scratch)
    try:
        yield scratch
    finally:
        os.chdir(previous)
