"""One import name: installing geomav adds geomav and nothing another distribution could own."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
IMPORT_PATHS = {"agents": "geomav", "geomav_bus": "geomav/bus", "worldgen": "geomav/worldgen"}  # where each installs
FOLDERS = tuple(IMPORT_PATHS)


def python(code: str, cwd: Path, **env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=60,
                          env={"PATH": "/usr/bin:/bin", **env})


@pytest.mark.parametrize("name", FOLDERS)
@pytest.mark.fast
def test_the_folders_are_no_import_names_of_their_own(tmp_path, name):
    result = python(f"import {name}", tmp_path)
    assert result.returncode == 1 and f"No module named '{name}'" in result.stderr
    assert python("import geomav, geomav.bus.links, geomav.worldgen.model", tmp_path).returncode == 0


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A copy of the tree, so that the build leaves nothing in the checkout, with a subpackage nobody
    listed anywhere, holding a module and a data file, as a new one would."""
    source = tmp_path_factory.mktemp("source") / "geomav"
    shutil.copytree(ROOT, source,
                    ignore=shutil.ignore_patterns(".*", "build", "recordings", "*.egg-info", "__pycache__"))
    (source / "agents" / "unlisted" / "deeper").mkdir(parents=True)
    (source / "agents" / "unlisted" / "__init__.py").write_text('"""A subpackage nobody listed."""\n')
    (source / "agents" / "unlisted" / "deeper" / "table.json").write_text("{}\n")
    return source


@pytest.fixture(scope="module")
def wheel(tmp_path_factory, source) -> Path:
    pytest.importorskip("setuptools", minversion="77")
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                    str(source)], check=True, capture_output=True, timeout=300, cwd=out)
    return next(out.glob("geomav-*.whl"))


@pytest.mark.packaging
def test_the_wheel_holds_every_file_of_the_source_folders_where_it_imports_from(source, wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    files = {f"{IMPORT_PATHS[folder]}/{path.relative_to(source / folder).as_posix()}" for folder in FOLDERS
             for path in (source / folder).rglob("*") if path.is_file()}
    assert {"geomav/__init__.py", "geomav/bus/links.py", "geomav/worldgen/model.py", "geomav/cli/__main__.py"} <= files
    assert sorted(files - names) == []  # every module, however new, and every data file
    assert {"geomav/py.typed", "geomav/unlisted/__init__.py", "geomav/unlisted/deeper/table.json"} <= names


@pytest.mark.packaging
def test_a_plain_install_holds_the_geomav_package_only(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"geomav", wheel.name.split("-py3")[0] + ".dist-info"}
    for module in ("geomav/__init__.py", "geomav/core/geometry.py", "geomav/cli/__main__.py",
                   "geomav/bus/links.py", "geomav/worldgen/model.py"):
        assert module in names


@pytest.mark.packaging
def test_a_plain_install_imports_and_runs(wheel, tmp_path):
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    code = "import geomav, geomav.cli; print(geomav.__file__); geomav.cli.main(['model', '--n', '5', '--json'])"
    result = python(code, tmp_path, PYTHONPATH=str(site))
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(str(site)) and '"kind":"model"' in result.stdout
    assert python("import agents", tmp_path, PYTHONPATH=str(site)).returncode == 1


@pytest.mark.fast
def test_the_core_and_the_world_need_no_bus_runtime(tmp_path):
    # layers import downwards only: the decision core and the world import neither Zenoh nor MCAP
    code = ("import sys, geomav.core.protocol, geomav.core.algorithms, geomav.worldgen, geomav.bus.links;"
            "print(sorted(m for m in ('zenoh', 'mcap', 'geomav.runtime', 'geomav.sim', 'geomav.analysis')"
            " if m in sys.modules))")
    result = python(code, tmp_path)
    assert result.returncode == 0 and result.stdout.strip() == "[]", result.stderr
