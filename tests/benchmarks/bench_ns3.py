"""Benchmark: geomav's shared medium beside ns-3 3.44 on the same scenarios, PDR side by side.

Bursts: n senders uniform in a disc of 10 m, one 200 B broadcast each at 1 s + U[0, jitter] (the
positions and instants of `geomav channel`'s bursts, seed 1). Distance: one sender, one receiver, a
broadcast every 10 ms, with and without Nakagami fading, and the distance where PDR crosses 0.5.
Wide discs: the same bursts in discs of 30-60 m (ns-3's channel) and 150-300 m (uav's path loss,
exponent 2, no fading), where most frames arrive between CcaSensitivity (-82 dBm) and the energy
threshold (-62 dBm), beside geomav with sensing "energy" (before records version 15).
The aim (docs/channel.md): |PDR - PDR_ns3| <= 0.03 averaged over the bursts, crossings within 10 %.
Without ns-3 (see _ns3.py), and with --smoke, it prints geomav's column alone.

    python tests/benchmarks/bench_ns3.py [--n 2,5,10,20,30,60] [--jitter-ms 0,1,5,10] [--bursts 10]
        [--distances 30,35,...] [--broadcasts 1000] [--disc-bursts 30] [--smoke]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _ns3 import as_run, ns3_python, run
from _smoke import check, parse

from geomav.bus.channel.settings import channel_of
from geomav.bus.channel.wifi import WifiMedium
from geomav.bus.medium import Listener, Transmission
from geomav.cli.args import floats
from geomav.sim.probe import burst

SEED = 1
# the wide discs: (preset, ns-3's path-loss exponent, radii in m, n, jitters in ms)
DISCS = (("ns3", 3.0, (30, 45, 60), (10, 20, 30), (5, 1)), ("uav", 2.0, (150, 300), (20, 30), (10,)))


def _crossing(distances: list[float], pdrs: list[float]) -> float | None:
    for i in range(1, len(pdrs)):
        if pdrs[i] <= 0.5 < pdrs[i - 1]:
            return float(np.interp(0.5, [pdrs[i], pdrs[i - 1]], [distances[i], distances[i - 1]]))
    return None


def bursts(args: argparse.Namespace, python: Path | None) -> list[float]:
    """Every (n, jitter) cell's bursts, through ns-3 in one batch."""
    medium = WifiMedium(channel_of({}), SEED)
    cells = [(int(n), jitter, [burst(int(n), 200, jitter / 1e3, 10.0, SEED, b) for b in range(args.bursts)])
             for n in args.n for jitter in args.jitter_ms]
    runs = [as_run(sent, to, b + 1) for _, _, scenarios in cells for b, (sent, to) in enumerate(scenarios)]
    pdrs = None if python is None else run(python, {}, runs)
    print("| n | jitter (ms) | geomav | ns-3 | difference |\n|---|---|---|---|---|")
    gaps = []
    for i, (n, jitter, scenarios) in enumerate(cells):
        ours = float(np.mean([medium.air(sent, to).pdr() for sent, to in scenarios]))
        theirs = None if pdrs is None else float(np.mean(pdrs[i * args.bursts:(i + 1) * args.bursts]))
        gap = None if theirs is None else ours - theirs
        gaps += [] if gap is None else [abs(gap)]
        print(f"| {n} | {jitter:g} | {ours:.3f} | {'–' if theirs is None else f'{theirs:.3f}'} | "
              f"{'–' if gap is None else f'{gap:+.3f}'} |")
        check(0.0 <= ours <= 1.0, f"a PDR of {ours}")
    return gaps


def discs(args: argparse.Namespace, python: Path | None) -> None:
    """The wide discs' bursts, each preset's through ns-3 in one batch, beside both of geomav's sensings."""
    print("\nWide discs (sensing ns3 / energy against ns-3):\n| preset | radius (m) | n | jitter (ms) | ns-3 | "
          "ns3 | difference | energy | difference |\n|---|---|---|---|---|---|---|---|---|")
    gaps: dict[str, list[float]] = {"ns3": [], "energy": []}
    for preset, exponent, radii, ns, jitters in DISCS:
        cells = [(r, n, jitter, [burst(n, 200, jitter / 1e3, float(r), SEED, b) for b in range(args.disc_bursts)])
                 for r in radii for n in ns for jitter in jitters]
        runs = [as_run(sent, to, b + 1) for *_, scenarios in cells for b, (sent, to) in enumerate(scenarios)]
        pdrs = None if python is None else run(python, {"exponent": exponent}, runs)
        media = {sensing: WifiMedium(channel_of({"preset": preset, "fading": "none", "sensing": sensing}), SEED)
                 for sensing in gaps}
        for i, (r, n, jitter, scenarios) in enumerate(cells):
            ours = {k: float(np.mean([m.air(sent, to).pdr() for sent, to in scenarios])) for k, m in media.items()}
            theirs = None if pdrs is None else float(np.mean(pdrs[i * args.disc_bursts:(i + 1) * args.disc_bursts]))
            columns = []
            for sensing, pdr in ours.items():
                check(0.0 <= pdr <= 1.0, f"a PDR of {pdr}")
                columns.append(f"{pdr:.3f} | " + ("–" if theirs is None else f"{pdr - theirs:+.3f}"))
                gaps[sensing] += [] if theirs is None else [abs(pdr - theirs)]
            print(f"| {preset} | {r} | {n} | {jitter:g} | {'–' if theirs is None else f'{theirs:.3f}'} | "
                  + " | ".join(columns) + " |")
    if gaps["ns3"]:
        print(", ".join(f"{k}: mean |difference| {np.mean(v):.3f}, largest {max(v):.3f}" for k, v in gaps.items()))


def distance(args: argparse.Namespace, python: Path | None, fading: str) -> None:
    medium = WifiMedium(channel_of({"fading": fading}), SEED)
    ours, runs = [], []
    for i, d in enumerate(args.distances):
        sent = [Transmission(0, i, (k,), 1.0 + 0.01 * k, (0.0, 0.0), 200) for k in range(args.broadcasts)]
        to = [Listener(0, (0.0, 0.0)), Listener(1, (float(d), 0.0))]
        ours.append(medium.air(sent, to).pdr())
        runs.append(as_run(sent, to, i + 1))
    theirs = None if python is None else run(python, {"fading": fading}, runs)
    print(f"\nPDR against distance, fading {fading}: " + ", ".join(
        f"{d:g} m {o:.3f}" + ("" if theirs is None else f"/{t:.3f}")
        for d, o, t in zip(args.distances, ours, theirs or ours, strict=True)) + (" (geomav/ns-3)" if theirs else ""))
    print(f"0.5 crossed at: geomav {_crossing(list(args.distances), ours)} m"
          + ("" if theirs is None else f", ns-3 {_crossing(list(args.distances), theirs)} m"))
    check(ours[0] >= ours[-1], f"PDR rose with distance: {ours}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=floats, default=(2, 5, 10, 20, 30, 60))
    parser.add_argument("--jitter-ms", type=floats, default=(0, 1, 5, 10))
    parser.add_argument("--bursts", type=int, default=10)
    parser.add_argument("--distances", type=floats, default=tuple(float(d) for d in range(30, 72, 3)))
    parser.add_argument("--broadcasts", type=int, default=1000)
    parser.add_argument("--disc-bursts", type=int, default=30, help="bursts a wide-disc cell (0: none)")
    args = parse(parser, n=(5,), jitter_ms=(5,), bursts=1, distances=(40, 60), broadcasts=20, disc_bursts=1)
    python = None if args.smoke else ns3_python()  # ns-3 takes seconds to import: the smoke run checks ours
    print("ns-3: " + ("left out (--smoke), or absent (see tests/benchmarks/_ns3.py): geomav alone"
                      if python is None else str(python)))
    gaps = bursts(args, python)
    if gaps:
        print(f"mean |difference| {np.mean(gaps):.3f}, largest {max(gaps):.3f}")
    for fading in ("none", "nakagami"):
        distance(args, python, fading)
    if args.disc_bursts:
        discs(args, python)


if __name__ == "__main__":
    main()
