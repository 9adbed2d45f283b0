"""One import name: installing geomav adds geomav and nothing another distribution could own."""

import ast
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


# The layers, top to bottom (docs/architecture.md): a module imports its own layer and those below.
LAYERS = ("cli", "studies", "runtime", "testing", "sim", "present", "analysis", "mission", "core", "bus.io", "bus",
          "worldgen", "shared")
SHARED = ("errors", "output", "draws", "plugins", "whole")  # shared by all
CHANNEL = ("phy", "propagation", "settings", "decoding", "reception", "mac", "wifi")
PURE_BUS = ("bus", "keys", "links", "medium", "messages", "nemesis", "records",  # geomav.bus's own modules
            "channel", *(f"channel.{m}" for m in CHANNEL))
# what the pure part may import: pure computation, no I/O (no socket, file, process, Zenoh or MCAP)
PURE_IMPORTS = {"__future__", "collections", "collections.abc", "typing", "math", "hashlib", "struct", "functools",
                "itertools", "heapq", "msgspec", "numpy", "geomav", "geomav.errors", "geomav.draws",
                *(f"geomav.bus.{m}" for m in PURE_BUS)}


def _modules() -> dict[str, Path]:
    """Every module of the package by its import name, from the three folders."""
    out = {}
    for folder, name in IMPORT_PATHS.items():
        for path in (ROOT / folder).rglob("*.py"):
            parts = [p for p in path.relative_to(ROOT / folder).with_suffix("").parts if p != "__init__"]
            out[".".join([name.replace("/", "."), *parts])] = path
    return out


def _imports(path: Path) -> set[str]:
    """The modules a file imports anywhere in it (a function's lazy imports too), with the names it
    takes from a package (from geomav.bus import keys: geomav.bus.keys)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names if node.module in ("geomav", "geomav.bus")}
    return found


def _layer(module: str) -> str | None:
    """A module's layer (None: the public API, geomav itself, which names everything lazily)."""
    rest = module.removeprefix("geomav").lstrip(".")
    first = rest.split(".")[0]
    if not rest or first == "__version__":
        return None
    if rest.startswith("bus.io"):
        return "bus.io"
    return "shared" if first in SHARED else first


@pytest.mark.fast
def test_no_import_runs_back_up():
    upward = []
    for module, path in _modules().items():
        mine = _layer(module)
        if mine is None:
            continue
        for name in _imports(path):
            theirs = _layer(name) if name.startswith("geomav.") else None
            if theirs in LAYERS and LAYERS.index(theirs) < LAYERS.index(mine):
                upward.append(f"{module} ({mine}) imports {name} ({theirs})")
    assert sorted(upward) == []


@pytest.mark.fast
def test_the_pure_part_of_the_bus_imports_no_io_and_the_core_only_the_pure_part():
    modules = _modules()
    pure = {f"geomav.bus.{m}" for m in PURE_BUS} | {"geomav.draws"}
    assert pure | {"geomav.bus"} <= modules.keys() and "geomav.bus.io.zenoh_bus" in modules
    for module in pure:
        tree = ast.parse(modules[module].read_text())
        assert _imports(modules[module]) <= PURE_IMPORTS, module
        called = {n.func.id for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
        assert not called & {"open", "Path", "exec", "eval", "__import__"}, module
    # every module the bus holds besides the pure ones is its I/O, under geomav.bus.io
    assert {m for m in modules if m.startswith("geomav.bus.") and not m.startswith("geomav.bus.io")} == pure - {
        "geomav.draws"}
    core = {m: p for m, p in modules.items() if m.startswith("geomav.core.")}
    for module, path in core.items():
        bus = {n for n in _imports(path) if n.startswith("geomav.bus.")}
        assert bus <= PURE_IMPORTS, (module, bus - PURE_IMPORTS)


@pytest.mark.fast
def test_the_core_and_the_world_need_no_bus_runtime(tmp_path):
    # layers import downwards only: the decision core, the world and the bus's pure part import no
    # I/O at all, Zenoh, MCAP, sockets or processes
    pure = ", ".join([*(f"geomav.bus.{m}" for m in PURE_BUS), "geomav.core.protocol", "geomav.core.algorithms",
                      "geomav.core.receive", "geomav.core.recovery", "geomav.core.inbox", "geomav.worldgen"])
    code = (f"import sys, {pure};"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('zenoh', 'mcap', 'socket', 'subprocess',"
            " 'asyncio') or m.startswith(('geomav.runtime', 'geomav.sim', 'geomav.analysis', 'geomav.bus.io'))))")
    result = python(code, tmp_path)
    assert result.returncode == 0 and result.stdout.strip() == "[]", result.stderr
