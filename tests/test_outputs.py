"""What --json prints: one object of a documented kind and version, valid against `geomav schema`."""

import json

import jsonschema
import pytest
from conftest import RECORDINGS, cli, geomav

GOLDEN = RECORDINGS / "golden-v3.mcap"


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("outputs")
    swarm = geomav("swarm", "--n", "3", "--k", "2", "--deadline", "0.5", "--out", tmp / "run.mcap", "--json")
    sweep = geomav("sweep", "--algorithms", "2", "--loss", "0,0.5", "--runs", "1", "--n", "4", "--k", "2",
                   "--deadline", "0.5", "-o", tmp / "sweep", "--json")
    done = {"run": swarm.stdout, "sweep": sweep.stdout}
    for kind, args in (("info", ["info", GOLDEN]), ("audit", ["audit", GOLDEN]), ("check", ["check", GOLDEN]),
                       ("whatif", ["whatif", GOLDEN, "--loss", "0.3"]),
                       ("play", ["play", GOLDEN, "--rate", "100", "--listen", "tcp/127.0.0.1:0"]),
                       ("watch", ["watch", "--connect", "tcp/127.0.0.1:1", "--wait", "1", "--live-port", "0"]),
                       ("montecarlo", ["montecarlo", "--iterations", "2", "--n", "5", "--jobs", "1",
                                       "-o", tmp / "mc.png"]),
                       ("figure7-authors", ["montecarlo", "--figure", "7", "--p-draw", "authors", "--n", "5",
                                            "--repetitions", "3", "--iterations", "4", "--emulated", "1", "--jobs", "1",
                                            "-o", tmp / "a7.png"]),
                       ("model", ["model", "--n", "5", "--p", "0.1,0.2,0.3"]), ("error", ["info", "/nonexistent"]),
                       ("channel", ["channel", "--n", "5", "--bursts", "2"]),
                       ("figure3", ["model", "--figure", "3", "--reading", "paper"]),
                       ("report", ["report", GOLDEN, "-o", tmp / "run.html"]),
                       ("filter", ["filter", GOLDEN, "-o", tmp / "cut.mcap", "--steps", "2"])):
        done[kind] = geomav(*args, "--json").stdout
    return tmp, {kind: json.loads(text) for kind, text in done.items()}


@pytest.mark.parametrize("kind", ["run", "info", "audit", "check", "whatif", "play", "watch", "sweep", "montecarlo",
                                  "figure7-authors", "model", "error", "figure3", "channel", "report", "filter"])
@pytest.mark.swarm
def test_every_json_output_has_a_kind_a_version_and_validates_against_its_schema(outputs, capsys, kind):
    document = outputs[1][kind]
    code, text, _ = cli(capsys, "schema", kind)
    schema = json.loads(text)
    assert code == 0 and schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    validator = jsonschema.Draft202012Validator(schema)
    validator.validate(document)
    assert document["kind"] == kind and document["version"] == 1
    with pytest.raises(jsonschema.ValidationError):  # the schema holds: another kind does not pass
        validator.validate({**document, "kind": "something else"})


@pytest.mark.swarm
def test_what_the_json_outputs_say(outputs):
    tmp, out = outputs
    assert out["run"]["n"] == 3 and out["run"]["failure"] is None
    assert [(c["algorithm"], c["loss"], c["runs"]) for c in out["sweep"]["cells"]] == [(2, 0.0, 1), (2, 0.5, 1)]
    assert out["sweep"]["failed"] == [] and all((tmp / "sweep" / f).exists() for f in ("sweep.csv", "sweep.png"))
    assert out["info"]["run"] == "golden-v3" and out["audit"]["ok"] and out["audit"]["decisions"] == 8
    assert out["play"]["republished"] == 31 and out["play"]["failure"] is None
    assert out["watch"]["failure"].startswith("no Zenoh router answered") and out["watch"]["samples"] == 0
    assert sum(p["missions"] for p in out["montecarlo"]["points"]) == 8  # 4 algorithms x 2 iterations
    assert json.loads((tmp / "mc.json").read_text()) == out["montecarlo"]  # the file holds the same report
    assert out["model"]["p"] == [0.1, 0.2, 0.3] and out["model"]["paper"] is None
    assert out["report"]["page"] == "run" and out["report"]["summary"]["decisions"] == 8
    assert out["report"]["bytes"] == (tmp / "run.html").stat().st_size
    assert out["filter"]["of"] == out["info"]["messages"] > out["filter"]["records"] > 0
    assert out["error"] == {"kind": "error", "version": 1, "exit_code": 2,
                            "error": "cannot read /nonexistent: No such file or directory"}


@pytest.mark.fast
def test_schema_of_an_unknown_kind_is_an_input_error(capsys):
    code, _, err = cli(capsys, "schema", "nonsense")
    assert code == 2 and "no --json kind 'nonsense'" in err
