import contextlib
import fcntl
import importlib
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from geomav.worldgen import default_indicators, generate

RECORDINGS = Path(__file__).parent.parent / "recordings"

# -- tiers -----------------------------------------------------------------------------------------
# Every case has exactly one (registered in pyproject.toml), so that `pytest -m fast` is the quick loop
# and a case added later has to choose. Only swarm and netns cases may fly agent processes.
TIERS = ("fast", "swarm", "netns", "packaging", "ns3", "browser")
FLYING = {"swarm", "netns"}
FLYING_VERBS = {"swarm": "flies agent processes", "agent": "runs an agent process", "sweep": "flies swarms",
                "router": "opens a Zenoh router"}
_running: list[pytest.Item] = []  # the case being run; a stack, as pytester runs sessions inside a case


def tiers_of(item: pytest.Item) -> set[str]:
    return {mark.name for mark in item.iter_markers() if mark.name in TIERS}


@pytest.hookimpl(tryfirst=True)  # before -m deselects: `pytest -m fast` refuses an untiered case too
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    wrong = [f"{item.nodeid}: {', '.join(sorted(tiers)) or 'none'}" for item in items
             if len(tiers := tiers_of(item)) != 1]
    if wrong:
        raise pytest.UsageError(f"every test needs exactly one tier marker of {', '.join(TIERS)} (pytestmark for a "
                                f"module, a mark per case where a module mixes them); these have none or several:\n  "
                                + "\n  ".join(wrong))


def refuse_to_fly(what: str) -> None:
    """Fail the running case unless its tier flies, so that `pytest -m fast` never flies a swarm."""
    item = _running[-1] if _running else None
    tiers = set() if item is None else tiers_of(item)
    if not tiers & FLYING:
        marked = ", ".join(sorted(tiers)) or "with no tier"
        where = "outside a test" if item is None else f"in {item.nodeid}, marked {marked}"
        pytest.fail(f"{what} {where}: only a case marked swarm or netns may (see the markers in pyproject.toml)",
                    pytrace=False)


def _ground(patch: pytest.MonkeyPatch) -> None:
    """run_swarm refuses, wherever it was imported from (the API, the CLI, the sweep's process path),
    and so does an agent's flight in this process (the agent verb, in process)."""
    for name in ("geomav.runtime.swarm", "geomav.studies.sweep", "geomav.runtime.process"):
        with contextlib.suppress(ImportError):  # a tree mid-edit: what does not import flies nothing
            importlib.import_module(name)
    if "geomav.runtime.swarm" in sys.modules:
        flying = sys.modules["geomav.runtime.swarm"].run_swarm

        def grounded(*args: object, **kwargs: object) -> None:
            refuse_to_fly("run_swarm flies agent processes")

        for name, module in list(sys.modules.items()):
            if name.split(".")[0] == "geomav" and getattr(module, "run_swarm", None) is flying:
                patch.setattr(module, "run_swarm", grounded)
    if "geomav.runtime.process" in sys.modules:
        patch.setattr(sys.modules["geomav.runtime.process"], "run",
                      lambda *args, **kwargs: refuse_to_fly("an agent's flight (geomav.runtime.process.run)"))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item):
    """Around the whole case, fixtures of every scope included (a module fixture that flies is set up
    inside its first user's protocol, before any function fixture): an autouse fixture would be too late."""
    _running.append(item)
    patch = pytest.MonkeyPatch()
    try:
        if not tiers_of(item) & FLYING:
            _ground(patch)
        with _sharing_the_host(item):
            return (yield)
    finally:
        patch.undo()
        _running.pop()


# -- sharing the host ------------------------------------------------------------------------------
# pytest-xdist runs two cases at once (`-n 2` in pyproject.toml): most swarms mostly wait, on their
# deadlines and flights. A case marked `alone` (it asserts that the host kept up, or loads the host
# itself) has the host to itself: every case holds a shared lock on one file, an `alone` case an
# exclusive one; each passes a turnstile first, which an `alone` case holds while it waits for the
# others to end, so that no case starts meanwhile.
HOST_WAIT_S = 1800  # the longest a case waits for its turn (a stuck case fails; none waits forever)


@contextlib.contextmanager
def _sharing_the_host(item: pytest.Item):
    factory = getattr(item.config, "_tmp_path_factory", None)
    if not hasattr(item.config, "workerinput") or factory is None:  # one case at a time: nothing to share
        yield
        return
    folder = factory.getbasetemp().parent  # the run's, shared by its workers
    alone = item.get_closest_marker("alone") is not None
    with open(folder / "host.turnstile", "a") as turnstile, open(folder / "host.lock", "a") as host:
        _lock(turnstile, fcntl.LOCK_EX, item)
        try:
            _lock(host, fcntl.LOCK_EX if alone else fcntl.LOCK_SH, item)
        finally:
            fcntl.flock(turnstile, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(host, fcntl.LOCK_UN)


def _lock(file, how: int, item: pytest.Item) -> None:
    end = time.monotonic() + HOST_WAIT_S
    while True:
        try:
            fcntl.flock(file, how | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() > end:
                pytest.fail(f"{item.nodeid} waited {HOST_WAIT_S} s for its turn on the host", pytrace=False)
            time.sleep(0.05)


# -- helpers ---------------------------------------------------------------------------------------
def ring(centre, radius, angles_deg):
    return [(centre[0] + radius * math.cos(math.radians(a)), centre[1] + radius * math.sin(math.radians(a)))
            for a in angles_deg]


def command(*args: object) -> list[str]:
    """The command line of `geomav args` in a process of its own; a verb that flies only in a case that may."""
    verb = str(args[0]) if args else ""
    if verb in FLYING_VERBS:
        refuse_to_fly(f"`geomav {verb}` {FLYING_VERBS[verb]}")
    return [sys.executable, "-m", "geomav.cli", *map(str, args)]


def geomav(*args, timeout=120, **kwargs):
    """The command line in its own process, as a user runs it."""
    return subprocess.run(command(*args), capture_output=True, text=True, timeout=timeout, **kwargs)


def as_from_a_terminal() -> None:
    """A child's preexec_fn: Ctrl-C reaches it as it does from a terminal, even when the suite itself
    runs with SIGINT ignored (a background job of a non-interactive shell), which it would inherit."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def faithfully(fly: Callable[[tuple[str, ...]], subprocess.CompletedProcess]) -> subprocess.CompletedProcess:
    """A swarm whose decisions the host did not change: fly(()) (a `swarm --json`), and if its
    verdict says the host degraded it, fly(("--dilation", D)) once more at the dilation D it names,
    as a user would (two cases run at once, and a busy host can starve an agent process for
    seconds: it skips a step, and the run is no longer the model's alone)."""
    result = fly(())
    fidelity = json.loads(result.stdout).get("fidelity") if result.returncode == 0 else None
    if fidelity is not None and fidelity["verdict"] == "degraded":
        result = fly(("--dilation", str(fidelity["dilation_needed"])))
    return result


def swarm(tmp_path: Path, name: str, *args: str):
    """A swarm flown by the command line as run `name` (faithfully): its --json result and its
    recording read back."""
    from geomav.analysis.history import load

    out = tmp_path / f"{name}.mcap"
    result = faithfully(lambda more: geomav("swarm", "--out", out, "--json", "--run", name, *args, *more))
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout), load(out)


def cli(capsys, *args) -> tuple[int, str, str]:
    """The command line in this process (no process needed): exit code, stdout, stderr."""
    from geomav.cli import main

    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def decided(part: Path) -> int:
    """The decisions an agent's part holds so far: 0 until it is there and readable (an agent opens
    its part, then writes its first bytes; a poll can come in between)."""
    from geomav.analysis.history import load
    from geomav.bus.io.recording import RecordingError

    try:
        return len(load(part).decisions)
    except RecordingError:
        return 0


def wait_for(condition, timeout: float, what: str, interval: float = 0.1):
    """Poll until condition() is true; fail naming what was waited for when the timeout passes."""
    end = time.monotonic() + timeout
    while not (value := condition()):
        if time.monotonic() > end:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)
    return value


def busy_neighbours(window_s: float = 1.0, share: float = 0.2) -> list[str]:
    """Processes outside this test that used more than share of a core over window_s: what to name when a
    run that should have had the host to itself was not faithful (another job on a shared machine)."""
    def ticks() -> dict[int, tuple[str, int]]:
        seen = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            with contextlib.suppress(OSError, ValueError, IndexError):
                text = stat.read_text()
                name, fields = text[text.index("(") + 1:text.rindex(")")], text[text.rindex(")") + 2:].split()
                seen[int(stat.parent.name)] = (name, int(fields[11]) + int(fields[12]))
        return seen
    before = ticks()
    time.sleep(window_s)
    after, hz, mine = ticks(), os.sysconf("SC_CLK_TCK"), os.getpid()
    return [f"{name} (pid {pid}, {100 * (used - before[pid][1]) / hz / window_s:.0f} % of a core)"
            for pid, (name, used) in after.items()
            if pid != mine and pid in before and (used - before[pid][1]) / hz / window_s > share]


def agents_of(work: Path) -> list[int]:
    """The pids of the agent processes flying the mission in the parts folder work."""
    found = subprocess.run(["pgrep", "-f", "--", f"geomav.cli agent --mission {work}/"], capture_output=True,
                           text=True).stdout.split()
    return [int(p) for p in found]


@pytest.fixture
def world():
    return generate(seed=7, n=10, k=4, indicators=default_indicators(5), layout="coherent")


@pytest.fixture
def two_hosts():
    """Two network namespaces, each with its own address on a veth pair between them: two hosts."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("two hosts as network namespaces need root and iproute2")
    names, links = [f"gmhost{os.getpid()}{x}" for x in "ab"], [f"gmv{os.getpid()}{x}" for x in "ab"]
    addresses = ["10.214.0.1", "10.214.0.2"]

    def ip(*args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)

    try:
        for name in names:
            ip("netns", "add", name)
        ip("link", "add", links[0], "type", "veth", "peer", "name", links[1])
        for name, link, address in zip(names, links, addresses, strict=True):
            ip("link", "set", link, "netns", name)
            ip("-n", name, "addr", "add", f"{address}/24", "dev", link)
            ip("-n", name, "link", "set", link, "up")
            ip("-n", name, "link", "set", "lo", "up")
        yield list(zip(names, addresses, strict=True))
    finally:
        for name in names:  # the veth pair goes with them
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


def tamper(src: Path, dst: Path, change, topic: str = "/geomav/decision", kind: type | None = None) -> bool:
    """A copy of a recording with the first record of topic (a Decision unless kind says) that
    change() alters (returning the record altered, or None) altered."""
    import msgspec

    from geomav.bus.io import recording
    from geomav.bus.records import Decision

    contents = recording.read(src)
    rec = recording.Recorder(dst, chunked=True)
    rec.metadata(recording.RUN_METADATA, contents.metadata[recording.RUN_METADATA])
    rec.attach(recording.WORLD_ATTACHMENT, contents.attachments[recording.WORLD_ATTACHMENT], 0)
    changed = False
    for r in contents.records:
        data = r.data
        if r.topic == topic and not changed:
            altered = change(msgspec.json.decode(data, type=kind or Decision))
            if altered is not None:
                data, changed = msgspec.json.encode(altered), True
        rec.write_raw(rec.channel(r.topic, r.schema, r.schema_data), data, r.log_time)
    rec.close()
    return changed
