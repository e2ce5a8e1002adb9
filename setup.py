"""Package discovery only; every other piece of metadata is in pyproject.toml.

``[tool.setuptools.packages.find]`` names a package after its folder, and the folder plugins/ is
installed as ``cacto_plugins`` (see ``package-dir`` in pyproject.toml), so the packages are found
here: every package under cacto_cli/ and plugins/, none listed by hand. plugins/urdf/ holds data
only; it is found as a namespace package so that setuptools ships it without a warning.
"""

from setuptools import find_namespace_packages, find_packages, setup

PLUGINS = find_namespace_packages("plugins", exclude=["*__pycache__*"])

setup(
    packages=[
        *find_packages(include=["cacto_cli", "cacto_cli.*"]),
        "cacto_plugins",
        *(f"cacto_plugins.{name}" for name in PLUGINS),
    ]
)
