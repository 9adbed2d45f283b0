"""The geomav command line: one function per subcommand, the flags they share, one-line errors (exit 2)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import msgspec

from geomav import __version__
from geomav.core.algorithms import Algorithm
from geomav.bus.keys import check_run_id
from geomav.bus.links import Faults, FaultError, Link, load_faults, parse_duration_ms
from geomav.bus.recording import RecordingError
from geomav.worldgen import LAYOUTS, World, WorldError, default_indicators, generate, load_world, save_world

EXIT_USAGE = 2
REPLAY_LISTEN = "tcp/127.0.0.1:7447"
DEFAULTS = {"n": 10, "k": 6, "m": 5, "algorithm": 2, "seed": 1}


class UsageError(Exception):
    """Bad flags or input: a one-line message and exit code 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not argparse's usage dump
        raise UsageError(f"{message} (see {self.prog} --help)")


def _ids(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def writable(path: str | Path) -> Path:
    """The path, checked to be a file that can be written (its folder made), before any work starts."""
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"cannot write {path}: it is a directory")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot write {path}: its folder cannot be made ({exc.strerror})") from None
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise UsageError(f"cannot write {path}: {exc.strerror}") from None
    if not existed:
        path.unlink()
    return path


def writable_dir(path: str | Path) -> Path:
    """The folder, made if need be and checked to take new files."""
    writable(Path(path) / ".geomav-write-check")
    return Path(path)


def _world_args(p: argparse.ArgumentParser, defaults: bool) -> None:
    d = DEFAULTS if defaults else {}
    p.add_argument("--seed", type=int, default=d.get("seed", 1), help="seed of the world (and of the run)")
    p.add_argument("--n", "--mavs", dest="n", type=int, default=d.get("n"), help="number of MAVs (>= 3)")
    p.add_argument("--k", "--waypoints", dest="k", type=int, default=d.get("k"), help="number of waypoints (>= 2)")
    p.add_argument("--m", "--indicators", dest="m", type=int, default=d.get("m"), help="number of indicators (>= 1)")
    p.add_argument("--decoys", default="coherent", help=f"decoy layout: {', '.join(LAYOUTS)}")
    p.add_argument("--p", type=float, default=None, help="homogeneous error probability of every indicator")
    p.add_argument("--q", type=float, default=None, help="reply probability of every indicator")
    p.add_argument("--sigma", type=float, default=2.0, help="GPS noise, metres (per axis)")


def _algorithm_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algorithm", type=int, default=DEFAULTS["algorithm"], choices=(1, 2, 3, 4),
                   help="1 single indicator, 2 hierarchical, 3 flat, 4 threshold")
    p.add_argument("--indicator", type=int, default=0, help="algorithm 1: the indicator used")
    p.add_argument("--threshold", "--t", dest="threshold", type=int, default=None,
                   help="algorithm 4: a MAV with more than t replies votes (default floor(m/2))")
    p.add_argument("--members", type=_ids, default=None, help="algorithm 3: the MAVs N' that share (default all)")
    p.add_argument("--subset", type=_ids, default=None, help="algorithm 3: the indicators I' used (default all)")
    p.add_argument("--deadline", type=_positive, default=3.0, help="seconds a round waits at most")
    p.add_argument("--startup-timeout", type=_positive, default=60.0, help="seconds to wait for all agents")


def _fault_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("link faults (on every link; --faults FILE for overrides, partitions, range)")
    g.add_argument("--faults", default=None, metavar="FILE", help="fault file (TOML, or JSON)")
    g.add_argument("--loss", type=float, default=None, help="mean loss rate, 0..1")
    g.add_argument("--burst", type=float, default=None, help="mean loss-burst length (> 1: Gilbert-Elliott)")
    g.add_argument("--latency", default=None, help="mean latency, e.g. 30ms")
    g.add_argument("--jitter", default=None, help="latency jitter, e.g. 10ms")
    g.add_argument("--distribution", default=None, help="latency distribution: constant, uniform, normal, pareto")
    g.add_argument("--duplicate", type=float, default=None, help="probability of a duplicate copy, 0..1")
    g.add_argument("--reorder", type=float, default=None, help="probability a message is held back (reordered)")


FAULT_FLAGS = ("faults", "loss", "burst", "latency", "jitter", "distribution", "duplicate", "reorder")


def faults_given(args: argparse.Namespace) -> bool:
    return any(getattr(args, flag) is not None for flag in FAULT_FLAGS)


def faults_from(args: argparse.Namespace, n: int) -> Faults:
    """The fault file (if any) with the flags on top, checked against a swarm of n."""
    faults = load_faults(args.faults) if args.faults else Faults()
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
    return msgspec.structs.replace(faults, link=merged).check(n)


def _zenoh_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="extra Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.2:7447")
    p.add_argument("--zenoh-config", default=None, metavar="FILE", help="a Zenoh config file, taken as it is")


def build_parser() -> Parser:
    parser = Parser(prog="geomav", description=__doc__)
    parser.add_argument("--version", action="version", version=f"geomav {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)

    w = sub.add_parser("world", help="generate a seeded world file", description="Generate a seeded world as JSON.")
    _world_args(w, defaults=True)
    w.add_argument("-o", "--out", default="world.json", help="output file")

    a = sub.add_parser("agent", help="run one MAV (normally spawned by swarm)",
                       description="Run one MAV agent process over Zenoh.")
    a.add_argument("--world", required=True, help="world file")
    a.add_argument("--id", type=int, required=True, help="this MAV's id, 0..n-1")
    a.add_argument("--run", required=True, help="run id shared by the swarm")
    a.add_argument("--seed", type=int, default=None, help="run seed (default: the world's)")
    a.add_argument("--record", default=None, help="this agent's MCAP file (default recordings/<run>.mav<id>.mcap)")
    a.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (default tcp/127.0.0.1:0)")
    _algorithm_args(a)
    _fault_args(a)
    _zenoh_args(a)

    s = sub.add_parser("swarm", help="spawn a swarm of agent processes and fly a mission",
                       description="Spawn one process per MAV, fly the mission over Zenoh, record it to MCAP.")
    _world_args(s, defaults=False)
    s.add_argument("--world", default=None, help="world file (instead of generating one)")
    _algorithm_args(s)
    _fault_args(s)
    _zenoh_args(s)
    s.add_argument("--run", default=None, help="run id (default: time, seed and algorithm)")
    s.add_argument("--out", default=None, help="recording path (default recordings/<run>.mcap)")
    s.add_argument("--timeout", type=_positive, default=None, help="overall seconds before the run is stopped")
    s.add_argument("--json", action="store_true", help="print the result as one JSON object")

    sw = sub.add_parser("sweep", help="mission success against message loss, real process swarms",
                        description="Fly real process swarms for every (algorithm, loss) cell; CSV, JSON and a plot.")
    sw.add_argument("--algorithms", type=_ids, default=(1, 2, 3, 4), help="comma-separated algorithms")
    sw.add_argument("--loss", type=_floats, default=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5), help="comma-separated loss rates")
    sw.add_argument("--runs", type=int, default=5, help="runs per cell (seeds seed..seed+runs-1)")
    _world_args(sw, defaults=False)
    sw.add_argument("--deadline", type=_positive, default=1.0, help="seconds a round waits at most")
    sw.add_argument("--jobs", type=int, default=1, help="swarms flown at once")
    sw.add_argument("-o", "--out", default="recordings/sweep", help="output folder")

    mo = sub.add_parser("model", help="the paper's error models and the exact ones",
                        description="Error probability of one step: the paper's Eq. 1-4 and the exact model of "
                                    "the implemented rules; or --figure 6.")
    mo.add_argument("--figure", type=int, choices=(6,), default=None, help="redraw the paper's Figure 6")
    mo.add_argument("-o", "--out", default="fig6.png", help="figure file (with --figure)")
    mo.add_argument("--algorithm", type=int, choices=(1, 2, 3, 4), default=2)
    mo.add_argument("--n", type=int, default=10)
    mo.add_argument("--m", type=int, default=3)
    mo.add_argument("--p", type=_floats, default=(0.2,), help="error probability, or one per indicator (comma-separated)")
    mo.add_argument("--q", type=float, default=1.0, help="reply probability")
    mo.add_argument("--t", "--threshold", dest="t", type=int, default=None, help="algorithm 4's t (default floor(m/2))")
    mo.add_argument("--json", action="store_true")

    i = sub.add_parser("info", help="summarise a recording", description="Run parameters, world, messages and "
                       "per-step outcome of a recording.")
    i.add_argument("recording")
    i.add_argument("--json", action="store_true", help="print one JSON object")

    r = sub.add_parser("replay", help="audit a recording's decisions, what-if, or republish it on the bus",
                       description="Re-run every recorded decision on the messages it used (exit 1 if any does "
                                   "not reproduce); with --algorithm/--threshold/fault flags, re-decide offline; "
                                   "with --bus, republish the recorded messages over Zenoh.")
    r.add_argument("recording")
    r.add_argument("--algorithm", type=int, choices=(1, 2, 3, 4), default=None, help="what-if: another algorithm")
    r.add_argument("--indicator", type=int, default=0, help="what-if algorithm 1: the indicator used")
    r.add_argument("--threshold", "--t", dest="threshold", type=int, default=None, help="what-if: algorithm 4's t")
    r.add_argument("--deadline", type=_positive, default=1.0, help="what-if: seconds a round lasts (logical time)")
    _fault_args(r)
    r.add_argument("--json", action="store_true", help="print one JSON object")
    b = r.add_argument_group("republishing (--bus)")
    b.add_argument("--bus", action="store_true", help="republish the recorded messages over Zenoh")
    b.add_argument("--rate", type=_positive, default=1.0, help="speed factor")
    b.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    b.add_argument("--kind", type=lambda t: set(t.split(",")), default=None, help="only these kinds (refpoint,abstain,vote)")
    b.add_argument("--key", default=None, help="only messages whose key matches this key expression")
    b.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on (default {REPLAY_LISTEN}, Zenoh's usual port)")
    b.add_argument("--wait-subscriber", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber before starting")
    _zenoh_args(b)

    pl = sub.add_parser("plot", help="draw a recording as a map", description="A map of one run.")
    pl.add_argument("recording")
    pl.add_argument("-o", "--out", default="run.png")

    mc = sub.add_parser("montecarlo", help="mission success against swarm size on the in-process engine",
                        description="Fly thousands of missions in one process (the agents' own decision code) "
                                    "and redraw the paper's Figure 7.")
    mc.add_argument("--algorithms", type=_ids, default=(1, 2, 3, 4))
    mc.add_argument("--n", type=_ids, default=tuple(range(10, 100, 10)), help="comma-separated swarm sizes")
    mc.add_argument("--iterations", type=int, default=1000)
    mc.add_argument("--m", type=int, default=3)
    mc.add_argument("--k", type=int, default=6)
    mc.add_argument("--p", type=float, default=0.4, help="homogeneous error probability")
    mc.add_argument("--q", type=float, default=1.0, help="reply probability")
    mc.add_argument("--loss", type=_floats, default=(0.0,), help="comma-separated loss rates")
    mc.add_argument("--decoys", default="coherent", help=f"decoy layout: {', '.join(LAYOUTS)}")
    mc.add_argument("--seed", type=int, default=1)
    mc.add_argument("--jobs", type=int, default=2)
    mc.add_argument("-o", "--out", default="fig7.png", help="figure file; .csv and .json beside it")
    return parser


def _probability(name: str, value: float | None) -> None:
    if value is not None and not 0.0 <= value <= 1.0:
        raise UsageError(f"--{name} must lie in [0, 1], got {value}")


def world_from(args: argparse.Namespace) -> World:
    """The world named by --world, or one generated from the flags (defaults: the embedded one)."""
    _probability("p", args.p)
    _probability("q", args.q)
    if getattr(args, "world", None):
        given = [f"--{f}" for f in ("n", "k", "m") if getattr(args, f) is not None]
        if given:
            raise UsageError(f"{', '.join(given)} cannot be combined with --world")
        return load_world(args.world)
    n, k, m = (getattr(args, f) if getattr(args, f) is not None else DEFAULTS[f] for f in ("n", "k", "m"))
    return generate(args.seed, n, k, default_indicators(m, args.p, args.q), args.decoys, args.sigma)


def algorithm_from(args: argparse.Namespace, world: World) -> Algorithm:
    threshold = world.m // 2 if args.threshold is None else args.threshold
    alg = Algorithm(args.algorithm, args.indicator, threshold, args.members, args.subset)
    try:
        return alg.check(world.n, world.m)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_world(args: argparse.Namespace) -> int:
    world = world_from(args)
    save_world(world, writable(args.out))
    print(f"wrote {args.out}: n={world.n} MAVs, k={world.k} waypoints, m={world.m} indicators, {world.layout} decoys")
    return 0


def cmd_agent(args: argparse.Namespace) -> int:
    from geomav.runtime.mav import AgentOptions, run

    world = load_world(args.world)
    record = writable(args.record or f"recordings/{args.run}.mav{args.id}.mcap")
    if not 0 <= args.id < world.n:
        raise UsageError(f"--id must be in 0..{world.n - 1}, got {args.id}")
    run_id = check_run_id(args.run)
    opts = AgentOptions(
        agent=args.id, run=run_id, seed=world.seed if args.seed is None else args.seed,
        algorithm=algorithm_from(args, world), deadline=args.deadline, startup_timeout=args.startup_timeout,
        record=str(record), faults=faults_from(args, world.n),
        listen=args.listen, connect=args.connect, zenoh_config=args.zenoh_config,
    )
    return run(world, opts)


def cmd_swarm(args: argparse.Namespace) -> int:
    from geomav.present.report import print_result
    from geomav.runtime.swarm import SwarmFailed, SwarmOptions, run_swarm

    world = world_from(args)
    alg = algorithm_from(args, world)
    faults = faults_from(args, world.n)
    if args.zenoh_config:
        from geomav.bus.topology import session_config

        session_config([], [], args.zenoh_config)  # a bad file is an input error, before anything starts
    run_id = check_run_id(args.run or f"{time.strftime('%Y%m%d-%H%M%S')}-s{args.seed}-a{alg.number}")
    out = writable(args.out or f"recordings/{run_id}.mcap")
    steps = len(world.steps)
    timeout = args.timeout or args.startup_timeout + steps * (2 * args.deadline + 5) + args.deadline + 30
    opts = SwarmOptions(
        run=run_id, seed=args.seed, algorithm=alg, faults=faults, deadline=args.deadline,
        startup_timeout=args.startup_timeout,
        timeout=timeout, out=str(out), connect=args.connect,
        zenoh_config=args.zenoh_config,
    )
    try:
        if args.json or not sys.stdout.isatty():  # a progress bar is for a person at a terminal
            result = run_swarm(world, opts)
        else:
            from rich.progress import Progress

            with Progress(transient=True) as bar:
                task = bar.add_task(f"{world.n} MAVs, algorithm {alg.number}", total=world.n * steps)
                result = run_swarm(world, opts, lambda done, total: bar.update(task, completed=done))
    except SwarmFailed as exc:
        print(f"geomav swarm: run failed: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(msgspec.to_builtins(result)))
    else:
        print_result(result)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from geomav.present.plots import sweep_figure
    from geomav.studies.sweep import sweep, write

    for loss in args.loss:
        _probability("loss", loss)
    if args.runs < 1 or args.jobs < 1:
        raise UsageError("--runs and --jobs must be at least 1")
    first = world_from(args)  # checks the world flags once, before anything starts
    try:
        algorithms = [Algorithm(number, threshold=first.m // 2).check(first.n, first.m) for number in args.algorithms]
    except ValueError as exc:
        raise UsageError(str(exc)) from None

    def world_of(seed: int) -> World:
        return world_from(argparse.Namespace(**{**vars(args), "seed": seed}))

    out = writable_dir(args.out)
    total = len(algorithms) * len(args.loss) * args.runs
    with Progress() as bar:
        task = bar.add_task(f"sweep: {total} swarms of {first.n}", total=total)
        rows = sweep(world_of, algorithms, list(args.loss), args.runs, args.seed, out, args.deadline, args.jobs,
                     lambda: bar.advance(task))
    summary = write(rows, out)
    sweep_figure(summary, out / "sweep.png", f"{first.n} MAV processes, m={first.m}, k={first.k}, "
                 f"{first.layout} decoys, {args.runs} runs per point (95 % intervals)")
    failed = [r for r in rows if r.failed]
    for c in summary:
        print(f"algorithm {c.algorithm} loss {c.loss:.2f}: success {c.success:.2f} [{c.success_low:.2f}, {c.success_high:.2f}]"
              f"  agreement {c.agreement:.2f}  sent/step {c.sent_per_step:.1f}  bytes/step {c.bytes_per_step:.0f}")
    print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.json'}, {out / 'sweep.png'}; {len(failed)} run(s) failed")
    return 1 if failed else 0


def cmd_model(args: argparse.Namespace) -> int:
    from geomav.analysis.theory import exact_error, paper_error, propose_threshold

    if args.figure == 6:
        from geomav.present.plots import figure6

        figure6(writable(args.out))
        print(f"wrote {args.out}")
        return 0
    ps = list(args.p) * args.m if len(args.p) == 1 else list(args.p)
    if len(ps) != args.m:
        raise UsageError(f"--p gives {len(ps)} probabilities for --m {args.m} indicators")
    for value in ps + [args.q]:
        _probability("p/q", value)
    if args.n < 1 or args.m < 1:
        raise UsageError("--n and --m must be at least 1")
    t = args.m // 2 if args.t is None else args.t
    homogeneous = len(set(ps)) == 1
    out = {
        "algorithm": args.algorithm, "n": args.n, "m": args.m, "p": ps[0] if homogeneous else ps, "q": args.q, "t": t,
        "paper": paper_error(args.algorithm, args.n, args.m, ps[0]) if homogeneous else None,
        "exact": exact_error(args.algorithm, args.n, ps, args.q, threshold=t),
        "proposed_t": propose_threshold(args.m, args.q),
    }
    if args.json:
        print(json.dumps(out))
    else:
        paper = "n/a (heterogeneous p)" if out["paper"] is None else f"{out['paper']:.6g}"
        print(f"algorithm {args.algorithm}, n={args.n}, m={args.m}, p={out['p']}, q={args.q}, t={t}: "
              f"step error, paper {paper}; exact (implemented rules) {out['exact']:.6g}")
    return 0


def cmd_montecarlo(args: argparse.Namespace) -> int:
    from rich.progress import Progress

    from geomav.studies.montecarlo import BLOCK, Point, Setup, run
    from geomav.present.plots import figure7

    if args.iterations < 1 or args.jobs < 1 or any(n < 3 for n in args.n):
        raise UsageError("--iterations and --jobs must be >= 1, every --n >= 3")
    for value in (args.p, args.q, *args.loss):
        _probability("p/q/loss", value)
    out = Path(args.out)
    for path in (out, out.with_suffix(".csv"), out.with_suffix(".json")):
        writable(path)
    setup = Setup(tuple(args.algorithms), tuple(args.n), tuple(args.loss), args.iterations, args.m, args.k, args.p,
                  args.q, args.decoys, None, args.seed)
    generate(args.seed, min(args.n), args.k, default_indicators(args.m, args.p, args.q), args.decoys)  # checks
    for a in args.algorithms:
        Algorithm(a).check(3, args.m)
    blocks = len(args.n) * -(-args.iterations // BLOCK)
    started = time.monotonic()
    with Progress() as bar:
        task = bar.add_task(f"{len(args.algorithms) * len(args.n) * len(args.loss) * args.iterations} missions", total=blocks)
        points = run(setup, args.jobs, lambda done: bar.update(task, completed=done))
    wall = time.monotonic() - started
    figure7(points, out, f"m={args.m}, p={args.p}, q={args.q}, k={args.k}, {args.decoys} decoys, "
                         f"{args.iterations} missions per point (95 % intervals)")
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(Point.__struct_fields__)
        writer.writerows([getattr(pt, c) for c in Point.__struct_fields__] for pt in points)
    out.with_suffix(".json").write_text(json.dumps({"setup": msgspec.to_builtins(setup), "wall_s": wall,
                                                    "points": msgspec.to_builtins(points)}, indent=1))
    missions = sum(pt.missions for pt in points)
    print(f"{missions} missions in {wall:.1f} s ({missions / wall:.0f}/s); wrote {out}, "
          f"{out.with_suffix('.csv')}, {out.with_suffix('.json')}")
    return 0


def _history(path: str):
    from geomav.analysis.history import load

    history = load(path)
    if history.warning:
        print(f"geomav: warning: {history.warning}", file=sys.stderr)
    return history


def cmd_info(args: argparse.Namespace) -> int:
    from geomav.present.report import print_info
    from geomav.analysis.results import summarize

    history = _history(args.recording)
    result = summarize(history)
    info = {**msgspec.to_builtins(result), "topics": history.topics, "params": history.params,
            "provenance": history.provenance}
    if args.json:
        print(json.dumps(info))
    else:
        print_info(result, history)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    history = _history(args.recording)
    if args.bus:
        return _replay_bus(args, history)
    if args.algorithm is not None or args.threshold is not None or faults_given(args):
        from geomav.sim.whatif import what_if as run_what_if

        recorded = msgspec.convert(history.params["algorithm_options"], Algorithm)
        number = recorded.number if args.algorithm is None else args.algorithm
        if args.threshold is not None:
            threshold = args.threshold
        else:
            threshold = recorded.threshold if number == recorded.number else history.world.m // 2
        alg = Algorithm(number, args.indicator if args.algorithm is not None else recorded.indicator, threshold,
                        recorded.members if number == 3 else None, recorded.indicators if number == 3 else None)
        try:
            alg.check(history.world.n, history.world.m)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        recorded_faults = msgspec.convert(history.params.get("faults") or {}, Faults)
        faults = faults_from(args, history.world.n) if faults_given(args) else recorded_faults
        report = run_what_if(history, alg, faults, args.deadline * 1000)
        if args.json:
            print(json.dumps(msgspec.to_builtins(report)))
        else:
            print(f"what-if: algorithm {report.algorithm}, faults {msgspec.to_builtins(faults)}")
            print(f"  ({report.source}: {report.note})")
            for s in report.steps:
                change = "" if s.correct == s.recorded_correct else f"  <- was {s.recorded_correct}"
                print(f"  step {s.step}: {s.correct}/{history.world.n} correct{change}")
            print(f"  reached: {report.reached}/{history.world.n} (recorded {report.recorded_reached}); "
                  f"mission {'success' if report.success else 'failure'}")
        return 0
    from geomav.analysis.audit import audit

    started = time.monotonic()
    report = audit(history)
    wall = time.monotonic() - started
    if args.json:
        print(json.dumps({**msgspec.to_builtins(report), "ok": report.ok, "wall_s": wall}))
    else:
        for f in report.findings:
            print(f"agent {f.agent} step {f.step}: {f.what} not reproduced: recorded {f.recorded}, recomputed {f.recomputed}")
        print(f"audit: {report.reproduced}/{report.decisions} decisions reproduced "
              f"(same inliers and tie flag, positions within {report.tolerance_m * 1000:g} mm) in {wall:.2f} s"
              + ("" if report.ok else f"; {len(report.findings)} finding(s)"))
    return 0 if report.ok else 1


def _replay_bus(args: argparse.Namespace, history) -> int:
    import threading

    import zenoh
    from rich.progress import Progress

    from geomav.runtime.play import republish, stream, wait_for_subscriber
    from geomav.bus.topology import session_config
    from geomav.bus.zenoh_bus import close_session

    messages = stream(history, args.kind, args.key)
    if not messages:
        raise UsageError("no recorded message passes the filters")
    try:
        session = zenoh.open(session_config(args.listen or [REPLAY_LISTEN], args.connect, args.zenoh_config))
    except zenoh.ZError as exc:
        print(f"geomav: error: cannot open the Zenoh session: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    stop = threading.Event()
    count = 0
    where = ", ".join(args.listen or [REPLAY_LISTEN]) + "".join(f", connected to {c}" for c in args.connect)
    print(f"geomav replay: {len(messages)} messages on {where}", file=sys.stderr)
    try:
        if args.wait_subscriber > 0 and not wait_for_subscriber(session, messages[0][1], args.wait_subscriber):
            print(f"geomav: no subscriber appeared within {args.wait_subscriber:g} s", file=sys.stderr)
            return 1
        with Progress(transient=True) as bar:
            task = bar.add_task(f"replaying {len(messages)} messages at {args.rate:g}x", total=None if args.loop else len(messages))
            count = republish(session, messages, args.rate, args.loop, stop, lambda c: bar.update(task, completed=c))
    except KeyboardInterrupt:
        stop.set()
        print("geomav: replay interrupted", file=sys.stderr)
        return 130
    finally:
        close_session(session)
    print(f"republished {count} messages")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from geomav.present.plots import run_map
    from geomav.analysis.results import summarize

    history = _history(args.recording)
    run_map(history, summarize(history), writable(args.out))
    print(f"wrote {args.out}")
    return 0


COMMANDS = {"info": cmd_info, "replay": cmd_replay, "plot": cmd_plot, "world": cmd_world, "agent": cmd_agent, "swarm": cmd_swarm, "sweep": cmd_sweep, "model": cmd_model,
            "montecarlo": cmd_montecarlo}


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except (UsageError, WorldError, RecordingError, ValueError) as exc:
        print(f"geomav: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("geomav: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
