"""geomav world: a seeded world file."""

from __future__ import annotations

import argparse

from geomav.cli.args import add_world, world_from, writable
from geomav.worldgen import save_world


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("world", help="generate a seeded world file", description="Generate a seeded world as JSON.")
    add_world(p, defaults=True)
    p.add_argument("-o", "--out", default="world.json", help="output file")
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    world = world_from(args)
    save_world(world, writable(args.out))
    print(f"wrote {args.out}: n={world.n} MAVs, k={world.k} waypoints, m={world.m} indicators, {world.layout} decoys")
    return 0
