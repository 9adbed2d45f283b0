"""geomav swarm: spawn one process per MAV (or per K MAVs), fly the mission over Zenoh, record it, report."""

from __future__ import annotations

import argparse
import sys
import time
from typing import TYPE_CHECKING

import msgspec

from geomav.bus.io.topology import DEFAULT_ROUTERS
from geomav.cli.args import (
    add_algorithm,
    add_dilation,
    add_faults,
    add_json,
    add_layers,
    add_live,
    add_nemesis,
    add_recovery,
    add_world,
    add_zenoh,
    algorithm_from,
    faults_from,
    id_ranges,
    ids,
    live_from,
    positive,
    world_from,
    writable,
)
from geomav.cli.medium import add_channel, channel_from
from geomav.core.flight import SPEED_M_S, TIME_SCALE
from geomav.errors import InputError
from geomav.mission import RunParams, format_ids
from geomav.output import dumps

if TYPE_CHECKING:
    from geomav.runtime.layout import SwarmOptions
    from geomav.worldgen import World


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("swarm", help="spawn a swarm of agent processes and fly a mission",
                       description="Spawn one process per MAV, fly the mission over Zenoh, record it to MCAP.")
    add_world(p, defaults=False)
    p.add_argument("--world", default=None, help="world file (instead of generating one)")
    add_algorithm(p)
    p.add_argument("--members", type=ids, default=None, help="algorithm 3: the MAVs N' that share (default all)")
    p.add_argument("--subset", type=ids, default=None, help="algorithm 3: the indicators I' used (default all)")
    p.add_argument("--deadline", type=positive, default=3.0, help="seconds a round waits at most")
    p.add_argument("--startup-timeout", type=positive, default=60.0, help="seconds to wait for all agents")
    p.add_argument("--routers", type=int, default=None, metavar="R",
                   help="router processes of the swarm's own, every agent process a Zenoh client of them "
                        f"(default {DEFAULT_ROUTERS}); 0: every agent a router, linked in a circulant (as before "
                        "geomav 0.13, and always with --loss-layer transport)")
    p.add_argument("--survive", type=int, default=None, metavar="F",
                   help="with --routers 0: agent deaths the circulant is built to survive (default floor((n-1)/2))")
    p.add_argument("--speed", type=positive, default=SPEED_M_S, help="cruise speed of the MAVs, m/s")
    p.add_argument("--time-scale", type=positive, default=TIME_SCALE,
                   help="mission seconds of flight per wall second of the mission's clock")
    add_dilation(p)
    add_faults(p)
    add_channel(p)
    add_nemesis(p)
    add_recovery(p)
    add_layers(p)
    add_zenoh(p)
    p.add_argument("--secure", action="store_true",
                   help="agents sign what they send (Ed25519) and their Zenoh sessions authenticate, under access "
                        "control on the run's keys; unsigned, wrongly signed and outside messages are refused")
    p.add_argument("--batch", action="store_true",
                   help="each MAV sends its points of a step in one message, which the link model drops, delays or "
                        "doubles as a whole (default: one message a point)")
    p.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                   help="MAVs flown by each agent process, on its one Zenoh session (default 1: a process each)")
    p.add_argument("--ids", type=id_ranges, default=None, metavar="RANGES",
                   help="fly only these MAVs here, e.g. 0-5 (the others on other hosts, with the same --run and "
                        "--seed, reached through --listen, --connect or a geomav router; see geomav merge)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="extra Zenoh endpoint this host's first agent process listens on (repeatable), "
                        "e.g. tcp/10.0.0.1:7447")
    p.add_argument("--telemetry", action="store_true",
                   help="agents tell a live view what they do, on a key space of its own (see geomav watch)")
    p.add_argument("--live", action="store_true",
                   help="serve the run live over the Foxglove WebSocket protocol while it flies (implies --telemetry)")
    add_live(p)
    p.add_argument("--run", default=None, help="run id (default: time, seed and algorithm)")
    p.add_argument("--out", default=None, help="recording path (default recordings/<run>.mcap)")
    p.add_argument("--timeout", type=positive, default=None, help="overall seconds before the run is stopped")
    p.add_argument("--flush-s", type=positive, default=1.0, metavar="S",
                   help="seconds at most an agent's records wait in its buffer before they reach the OS (besides "
                        "every step's end): what a crash of every process at once may cost each agent (default 1)")
    p.add_argument("--keep-parts", action="store_true",
                   help="keep the parts folder (the spawner's and each agent's recording, the mission, the agents' "
                        "logs) after the merge, for inspection; a failed run always keeps it")
    add_json(p)
    p.set_defaults(verb=run)


def _dilated(world: World, params: RunParams, options: SwarmOptions) -> tuple[RunParams, str | None]:
    """The run at the dilation --dilation auto picks for this host (said on stderr, and why), once
    the layout is known to be one that can be flown."""
    from geomav.runtime.dilation import auto
    from geomav.runtime.layout import check_layout

    ids = tuple(range(world.n)) if options.ids is None else tuple(sorted(options.ids))
    check_layout(params, options.agents_per_process, ids, world.n)
    if len(ids) < world.n:  # each host would pick its own: their clocks must go alike
        print("geomav swarm: dilation 1 (auto: a run split across hosts goes by the --dilation it is given, the "
              "same on every host)", file=sys.stderr)
        return params, None
    picked = auto(world, params, options.agents_per_process)
    why = f"for {world.n} MAVs, {options.agents_per_process} a process: {picked.line()}"
    print(f"geomav swarm: dilation {picked.factor:g} (auto: {why})", file=sys.stderr)
    return msgspec.structs.replace(params, dilation=picked.factor), why


def run(args: argparse.Namespace) -> int:
    from geomav.bus.io.topology import session_config
    from geomav.present.report import print_result, progress
    from geomav.runtime.layout import SwarmOptions
    from geomav.runtime.recover import parts_folder
    from geomav.runtime.swarm import run_swarm

    world = world_from(args)
    alg = algorithm_from(args, world)
    session_config(args.listen, args.connect, args.zenoh_config)  # a bad file or endpoint: an input error, now
    run_id = args.run or f"{time.strftime('%Y%m%d-%H%M%S')}-s{args.seed}-a{alg.label}".replace(":", "-")
    params = RunParams(run_id, args.seed, alg, faults_from(args), args.deadline, args.startup_timeout, args.speed,
                       args.time_scale, args.recovery, args.loss_layer, args.transport, args.survive,
                       args.secure, args.batch, args.dilation or 1.0, args.routers, channel_from(args)).check(world)
    out = writable(args.out or f"recordings/{run_id}.mcap")
    if args.ids is not None and args.run is None:
        raise InputError("--ids flies a part of a run: give it its --run, the same on every host")
    if args.agents_per_process > 1 and args.survive is not None:
        raise InputError("--survive counts agent deaths, and no process of several agents is struck: "
                         "drop it with --agents-per-process")
    options = SwarmOptions(timeout=args.timeout, connect=args.connect, listen=args.listen,
                           zenoh_config=args.zenoh_config, agents_per_process=args.agents_per_process, ids=args.ids,
                           telemetry=args.telemetry, live=live_from(args, args.live, "--live"), flush_s=args.flush_s,
                           keep_parts=args.keep_parts)
    params, why = _dilated(world, params, options) if args.dilation is None else (params, None)
    with progress(hidden=args.json) as bar:
        task = bar.add_task(f"{world.n} MAVs, algorithm {alg.label}", total=world.n * len(world.steps))
        result = run_swarm(world, params, out, options,
                           on_live=lambda said: print(f"geomav swarm: live view {'on ' * said.startswith('ws')}{said}",
                                                      file=sys.stderr),
                           on_progress=lambda done, total: bar.update(task, completed=done),
                           on_parts=lambda folder: print(f"geomav swarm: recording the parts in {folder}/ (if this "
                                                         f"spawner dies: geomav recover {out})", file=sys.stderr))
    result = msgspec.structs.replace(result, dilation_auto=why)
    if args.json:
        print(dumps(result))
    else:
        print_result(result)
    if args.ids is not None and len(args.ids) < world.n:
        print(f"geomav swarm: this host's part of run {run_id} (agents {format_ids(args.ids)} of {world.n}); "
              f"join it with the others' parts: geomav merge PART.mcap ... -o RUN.mcap", file=sys.stderr)
    if result.failure is not None:
        print(f"geomav swarm: run failed: {result.failure}", file=sys.stderr)
        return 1
    if args.keep_parts:
        print(f"geomav swarm: the parts are kept in {parts_folder(out)}/", file=sys.stderr)
    return 0
