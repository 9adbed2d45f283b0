"""The conformance kit (tests/data/conformance): every golden recording's summary, as any reader
must derive it, and the checker's invariants; read again here by geomav and, through node, by mcap's
own TypeScript reader (@mcap/core), as an outside implementation would."""

import importlib.util
import json
import shutil
import subprocess

import pytest
from conftest import RECORDINGS

from geomav.analysis.check import INVARIANTS

pytestmark = pytest.mark.fast

KIT = RECORDINGS.parent / "tests" / "data" / "conformance"
_spec = importlib.util.spec_from_file_location("summary", KIT / "summary.py")
assert _spec is not None and _spec.loader is not None
summary = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(summary)


def _expected() -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in sorted((KIT / "summaries").glob("*.json"))}


def test_the_kit_holds_every_golden_and_its_summary_is_what_the_recording_holds():
    goldens = summary.goldens()
    expected = _expected()
    assert sorted(expected) == sorted(g.stem for g in goldens) and len(goldens) >= 15
    for golden in goldens:
        assert summary.summary(golden) == expected[golden.stem], golden.name
        assert expected[golden.stem]["run"] and expected[golden.stem]["records"] > 0


def test_the_kits_schemas_are_what_this_version_writes():
    written = {p.stem: json.loads(p.read_text()) for p in (KIT / "schemas").glob("*.json")}
    assert written == summary.schemas() and {"geomav.Sent", "geomav.Received", "foxglove.LocationFix"} <= set(written)


def test_the_kits_invariants_are_the_checkers():
    assert list(json.loads((KIT / "invariants.json").read_text())) == list(INVARIANTS)


def test_mcaps_typescript_reader_derives_every_summary():
    node = shutil.which("node")
    if node is None or not (KIT / "node_modules" / "@mcap" / "core").exists():
        pytest.skip("node, or the kit's packages (npm ci --prefix tests/data/conformance), not installed")
    done = subprocess.run([node, KIT / "read.mjs", *summary.goldens()], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == _expected()
