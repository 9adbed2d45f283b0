"""geomav agent: one agent process (one MAV, or several sharing it), as the spawner starts it."""

from __future__ import annotations

import argparse
import os
import sys

from geomav.cli.args import ids


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("agent", help="run one MAV (normally spawned by swarm)",
                       description="Run one MAV agent process over Zenoh, as the mission file says.")
    p.add_argument("--mission", required=True, metavar="FILE", help="the mission file the spawner wrote")
    p.add_argument("--id", type=ids, required=True, metavar="U[,U...]",
                   help="the ids, 0..n-1, of the MAVs this process flies")
    p.add_argument("--incarnation", type=int, default=0, help="restarts before this one (crash-restart)")
    p.add_argument("--joined", type=int, default=None, metavar="NS",
                   help="a restarted agent: when the mission started (wall clock, ns)")
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.runtime.process import agent

    code = agent(args.mission, list(args.id), args.incarnation, args.joined)
    # Zenoh's threads may still call into Python when the agent is done (a late sample over a lossy
    # TCP link, a session still closing): an interpreter finalizing under them aborts the process
    # ("FATAL: exception not rethrown", seen in 6 of 54 swarms at 20-40 % packet loss). The
    # recording is closed by now, so the agent ends without finalizing.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
