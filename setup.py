"""The wheel holds every package under the source folders, and every file in them.

pyproject.toml maps the folders onto import names ([tool.setuptools.package-dir]: agents/ is geomav,
geomav_bus/ is geomav.bus, worldgen/ is geomav.worldgen). Its `packages.find` cannot find packages
under a folder whose name is not the import name, so they are found here: a new subpackage, or a data
file such as py.typed, goes into the wheel without anyone listing it. Everything else is in pyproject.toml.
"""

import tomllib
from pathlib import Path

from setuptools import find_namespace_packages, setup

ROOT = Path(__file__).parent
FOLDERS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]


def packages(name: str, folder: str) -> list[str]:
    return [name, *(f"{name}.{sub}" for sub in find_namespace_packages(ROOT / folder, exclude=["*__pycache__*"]))]


setup(packages=sorted(package for name, folder in FOLDERS.items() for package in packages(name, folder)))
