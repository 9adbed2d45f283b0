"""The flags verbs share, their converters, and the checks of what they name, all before work starts.

Every problem here is an InputError: one line, exit code 2.
"""

from __future__ import annotations

import argparse
import io
import math
import os
import stat
import statistics
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple, NoReturn

import msgspec

from geomav.bus.links import PERFECT, FaultError, Faults, Link, decode_faults, parse_duration_ms
from geomav.bus.nemesis import STRATEGIES, Action, Kind, NemesisError, parse
from geomav.core.algorithms import VOTE_POLICIES, Algorithm, algorithm
from geomav.core.recovery import NONE, Recovery, recovery
from geomav.errors import InputError, read_file
from geomav.mission import ids_of
from geomav.worldgen import CONDITIONS, LAYOUTS, World, default_indicators, generate, load_world

WORLD_DEFAULTS = {"n": 10, "k": 6, "m": 5}
TRANSPORTS = ("tcp", "udp")


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not argparse's usage dump
        raise InputError(f"{message} (see {self.prog} --help)")


def ids(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def id_ranges(text: str) -> tuple[int, ...]:
    """Ids as ranges and single ids: 0-5 or 0,2,4-6."""
    try:
        return ids_of(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ids and ranges such as 0-5,8, got {text!r}") from None


def step_range(text: str) -> tuple[int, int | None]:
    """Steps A:B (both kept), A: (to the last), :B (from the first) or A alone; (first, last or None)."""
    first, colon, last = text.partition(":")
    try:
        lo, hi = int(first) if first.strip() else 1, int(last) if last.strip() else None
    except ValueError:
        lo, hi = 0, None
    if lo < 1 or (hi is not None and hi < lo):
        raise argparse.ArgumentTypeError(f"expected steps A:B, A:, :B or A (1 <= A <= B), got {text!r}")
    return lo, (hi if colon else lo)


def seconds(text: str) -> float:
    """Seconds: finite and not negative."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {text!r}")
    return value


def floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def names(text: str) -> tuple[str, ...]:
    return tuple(dict.fromkeys(x.strip() for x in text.split(",") if x.strip()))


class Chernoff(NamedTuple):
    """--threshold chernoff:EPS: algorithm 4's t picked by Eq. 5 at EPS (theory.chernoff_threshold)."""

    eps: float


def threshold_spec(text: str) -> int | Chernoff:
    """--threshold: t, or chernoff:EPS with EPS in (0, 1)."""
    kind, _, eps = text.partition(":")
    try:
        if kind != "chernoff":
            return int(text)
        if 0 < (value := float(eps)) < 1:
            return Chernoff(value)
    except ValueError:
        pass
    raise argparse.ArgumentTypeError(f"expected a t (an integer) or chernoff:EPS with EPS in (0, 1), got {text!r}")


def threshold_of(spec: int | Chernoff | None, m: int, q: float) -> tuple[int | None, float | None]:
    """The t a --threshold names, and the eps Eq. 5 picked it at (None: a given t, or the default);
    a pick is said on stderr, as --dilation auto is."""
    if not isinstance(spec, Chernoff):
        return spec, None
    from geomav.analysis.theory import chernoff_threshold

    t = chernoff_threshold(m, q, spec.eps)
    if t is None:
        raise InputError(f"Eq. 5 bounds no t in 0..{m - 1} by eps {spec.eps:g} at m = {m}, q = {q:.4g}: "
                         "give a larger eps, or a t")
    print(f"geomav: algorithm 4's t = {t}, picked by Eq. 5 at eps {spec.eps:g} (m = {m}, q = {q:.4g})",
          file=sys.stderr)
    return t, spec.eps


def mean_q(world: World) -> float:
    """The world's mean reply probability, over its indicators and steps: Eq. 5's q."""
    return statistics.fmean(q for step in range(1, world.k) for q in world.reply_probabilities(step))


def dilation(text: str) -> float | None:
    """--dilation: auto (None), or a factor >= 1."""
    if text == "auto":
        return None
    value = positive(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected auto or a number >= 1, got {text!r}")
    return value


def add_dilation(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dilation", type=dilation, default=None, metavar="D|auto",
                   help="run the mission's clock D times slower than the wall clock (D >= 1), so that the host "
                        "keeps up with the model; auto (the default) picks D from the run's load and this host")


def positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text!r}")
    return value


def algorithm_spec(text: str) -> int | str:
    """1, 2, 3, 4, or a plug-in rule module:function."""
    if text in ("1", "2", "3", "4"):
        return int(text)
    if ":" in text:
        return text
    raise argparse.ArgumentTypeError(f"expected 1, 2, 3, 4 or module:function, got {text!r}")


def probability(name: str, value: float | None) -> None:
    if value is not None and not 0.0 <= value <= 1.0:
        raise InputError(f"--{name} must lie in [0, 1], got {value}")


def writable(path: str | Path) -> Path:
    """The path, checked to be a file that can be written (its folder made), and not where stdout
    goes (what the command prints would land in it too), before any work starts."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"cannot write {path}: it is a directory")
    if _is_stdout(path):
        raise InputError(f"cannot write {path}: this command's output is redirected to it; redirect it elsewhere")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot write {path}: its folder cannot be made ({exc.strerror})") from None
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror}") from None
    if not existed:
        path.unlink()
    return path


def _is_stdout(path: Path) -> bool:
    """Whether path is the very file stdout writes to (a shell's `> path`)."""
    try:
        out, there = os.fstat(sys.stdout.fileno()), os.stat(path)
    except (OSError, ValueError, AttributeError, io.UnsupportedOperation):  # no such file, or no real stdout
        return False
    return stat.S_ISREG(out.st_mode) and (out.st_dev, out.st_ino) == (there.st_dev, there.st_ino)


def writable_dir(path: str | Path) -> Path:
    """The folder, made if need be and checked to take new files."""
    writable(Path(path) / ".geomav-write-check")
    return Path(path)


def add_world(p: argparse.ArgumentParser, defaults: bool) -> None:
    d = WORLD_DEFAULTS if defaults else {}
    p.add_argument("--seed", type=int, default=1, help="seed of the world (and of the run)")
    p.add_argument("--n", "--mavs", dest="n", type=int, default=d.get("n"), help="number of MAVs (>= 3)")
    p.add_argument("--k", "--waypoints", dest="k", type=int, default=d.get("k"), help="number of waypoints (>= 2)")
    p.add_argument("--m", "--indicators", dest="m", type=int, default=d.get("m"), help="number of indicators (>= 1)")
    p.add_argument("--decoys", default="coherent", help=f"decoy layout: {', '.join(LAYOUTS)}")
    p.add_argument("--p", type=float, default=None, help="homogeneous error probability of every indicator")
    p.add_argument("--q", type=float, default=None, help="reply probability of every indicator")
    p.add_argument("--p-spread", type=float, default=0.0, metavar="S",
                   help="each MAV's own p of each indicator, drawn (seeded) within S of the indicator's p")
    p.add_argument("--sigma", type=float, default=2.0, help="GPS noise, metres (per axis)")
    p.add_argument("--conditions", default="steady",
                   help=f"per waypoint: steady, changing (seeded), or a list of {', '.join(CONDITIONS)}")


def add_algorithm(p: argparse.ArgumentParser, default: int | None = 2) -> None:
    p.add_argument("--algorithm", type=algorithm_spec, default=default, metavar="A",
                   help="1 single indicator, 2 hierarchical, 3 flat, 4 threshold, or a plug-in module:function")
    p.add_argument("--indicator", type=int, default=None, help="algorithm 1: the indicator used (default 0)")
    p.add_argument("--threshold", "--t", dest="threshold", type=threshold_spec, default=None, metavar="T",
                   help="algorithm 4: a MAV with more than t replies votes (default floor(m/2)); chernoff:EPS "
                        "picks the largest t Eq. 5 keeps from leaving out more than EPS of the MAVs")
    p.add_argument("--vote", choices=VOTE_POLICIES, default=None,
                   help="who votes: paper (each algorithm's text; the default), all, or none (no vote round)")
    p.add_argument("--quorum", type=fraction, default=None, metavar="F",
                   help="a decision needs more than F of the expected points or votes (default: off)")
    p.add_argument("--adapt", type=float, default=None, metavar="F",
                   help="algorithm 3: update N' and I' at every waypoint (indicators must reply to F of the MAVs)")
    p.add_argument("--no-caps", dest="caps", action="store_false",
                   help="take every point and vote a sender sends (default: no more a step than an honest MAV sends)")


def add_faults(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link faults (on every link; --faults FILE for overrides, partitions, range)")
    g.add_argument("--faults", default=None, metavar="FILE", help="fault file (TOML, or JSON)")
    g.add_argument("--loss", type=float, default=None, help="mean loss rate, 0..1")
    g.add_argument("--burst", type=float, default=None, help="mean loss-burst length (> 1: Gilbert-Elliott)")
    g.add_argument("--latency", default=None, help="mean latency, e.g. 30ms")
    g.add_argument("--jitter", default=None, help="latency jitter, e.g. 10ms")
    g.add_argument("--distribution", default=None, help="latency distribution: constant, uniform, normal, pareto")
    g.add_argument("--duplicate", type=float, default=None, help="probability of a duplicate copy, 0..1")
    g.add_argument("--reorder", type=float, default=None, help="probability a message is held back (reordered)")


def nemesis_spec(kind: Kind) -> Callable[[str], Action]:
    def convert(text: str) -> Action:
        try:
            return parse(kind, text)
        except NemesisError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    convert.__name__ = f"--{kind}"
    return convert


def add_nemesis(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("the nemesis (faults of the agents themselves; or [[nemesis]] in the fault file)",
                             "AGENTS: ids (2 or 1,4), one, minority, majority, all, or a share (30%%), drawn from "
                             "the seed; WHEN: a step (5) or seconds into the mission (2.5s)")
    flags: tuple[tuple[Kind, str, str], ...] = (
        ("kill", "AGENTS@WHEN", "SIGKILL the agents (repeatable)"),
        ("pause", "AGENTS@WHEN:SECONDS", "freeze the agents (SIGSTOP) for that long, then SIGCONT"),
        ("crash-restart", "AGENTS@WHEN", "SIGKILL the agents, then start each again in its next incarnation"),
        ("liar", "AGENTS:STRATEGY", f"Byzantine agents: {', '.join(STRATEGIES)}"),
        ("kill-router", "ROUTERS@WHEN", "SIGKILL the hub's routers (by index, 0 to --routers - 1): their clients "
                                        "carry on through the others"))
    for kind, metavar, text in flags:
        g.add_argument(f"--{kind}", dest="nemesis", action="append", type=nemesis_spec(kind), default=[],
                       metavar=metavar, help=text)


def recovery_spec(text: str) -> Recovery:
    try:
        return recovery(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def recoveries(text: str) -> tuple[Recovery, ...]:
    return tuple(recovery_spec(x) for x in text.split(",") if x.strip()) or (NONE,)


def add_recovery(p: argparse.ArgumentParser) -> None:
    p.add_argument("--recovery", type=recovery_spec, default=NONE, metavar="S",
                   help="what the MAVs do about lost messages: none, repeat:R (send each R times), "
                        "pull (ask for what is missing), zenoh (Zenoh's advanced pub/sub; transport layer only)")


def transports(text: str) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(x.strip() for x in text.split(",") if x.strip()))
    if not names or any(x not in TRANSPORTS for x in names):
        raise argparse.ArgumentTypeError(f"expected comma-separated transports ({', '.join(TRANSPORTS)}), got {text!r}")
    return names


def add_layers(p: argparse.ArgumentParser, several: bool = False) -> None:
    """--loss-layer and --transport (several: a comma-separated list of transports, for sweep)."""
    p.add_argument("--loss-layer", choices=("app", "transport"), default="app",
                   help="where the faults act: app (at the receiver, per message; the default) or transport "
                        "(per datagram or IP packet on the links below Zenoh: UDP relays, or TCP through "
                        "network namespaces, which needs root)")
    if several:
        p.add_argument("--transport", type=transports, default=("tcp",), metavar="T,...",
                       help="comma-separated Zenoh transports between agents: tcp, udp")
    else:
        p.add_argument("--transport", choices=TRANSPORTS, default="tcp", help="the Zenoh links between agents")


def add_zenoh(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="extra Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="a Zenoh config file, taken as it is")


LIVE_PORT = 8765  # the Foxglove WebSocket protocol's usual port, where the app looks first


def add_live(p: argparse.ArgumentParser) -> None:
    p.add_argument("--live-host", default=None, metavar="HOST",
                   help="address the Foxglove WebSocket server listens on (default 127.0.0.1, loopback only)")
    p.add_argument("--live-port", type=int, default=None, metavar="PORT",
                   help=f"its port (default {LIVE_PORT}; 0: any free one)")


def live_from(args: argparse.Namespace, serving: bool, flag: str) -> tuple[str, int] | None:
    """(host, port) to serve a live view on, when serving; --live-host/--live-port without it is a usage error."""
    if not serving:
        if args.live_host is not None or args.live_port is not None:
            raise InputError(f"--live-host and --live-port go with {flag}")
        return None
    port = LIVE_PORT if args.live_port is None else args.live_port
    if not 0 <= port <= 65535:
        raise InputError(f"--live-port must be in 0..65535, got {port}")
    return (args.live_host or "127.0.0.1", port)


def add_json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object (see geomav schema)")


def world_from(args: argparse.Namespace) -> World:
    """The world named by --world, or one generated from the flags (defaults: the embedded one)."""
    probability("p", args.p)
    probability("q", args.q)
    if getattr(args, "world", None):
        given = [f"--{f}" for f in ("n", "k", "m") if getattr(args, f) is not None]
        given += ["--conditions"] if args.conditions != "steady" else []
        given += ["--p-spread"] if args.p_spread else []
        if given:
            raise InputError(f"{', '.join(given)} cannot be combined with --world")
        return load_world(args.world)
    n, k, m = (getattr(args, f) if getattr(args, f) is not None else WORLD_DEFAULTS[f] for f in ("n", "k", "m"))
    return generate(args.seed, n, k, default_indicators(m, args.p, args.q), args.decoys, args.sigma,
                    conditions=args.conditions, p_spread=args.p_spread)


def algorithm_from(args: argparse.Namespace, world: World) -> Algorithm:
    """The algorithm the flags name, with algorithm 3's N' and I' if the verb has them (RunParams.check
    checks it)."""
    options = {"members": getattr(args, "members", None), "indicators": getattr(args, "subset", None)}
    t, eps = threshold_of(args.threshold, world.m, mean_q(world))
    return algorithm(args.algorithm, t, chernoff=eps, indicator=args.indicator or 0, vote=args.vote or "paper",
                     quorum=args.quorum, adapt=args.adapt, caps=getattr(args, "caps", True), **options)


def load_faults(path: str | Path) -> Faults:
    """A fault file, TOML (or JSON by its .json suffix); FaultError (one line) if it cannot be read
    or is not one."""
    return decode_faults(read_file(path, "fault file", FaultError), str(path))


def faults_from(args: argparse.Namespace, base: Faults = PERFECT) -> Faults:
    """The fault file (else base) with the flags on top (RunParams.check, or the verb, checks them)."""
    faults = load_faults(args.faults) if args.faults else base
    flags = Link(
        loss=args.loss, burst=args.burst, duplicate=args.duplicate, reorder=args.reorder,
        latency_ms=None if args.latency is None else parse_duration_ms(args.latency),
        jitter_ms=None if args.jitter is None else parse_duration_ms(args.jitter),
        distribution=args.distribution,
    )
    try:
        merged = msgspec.convert(msgspec.to_builtins(flags.over(faults.link)), Link)
    except msgspec.ValidationError as exc:
        raise FaultError(f"bad link setting: {exc}") from None
    return msgspec.structs.replace(faults, link=merged, nemesis=faults.nemesis + getattr(args, "nemesis", []))
