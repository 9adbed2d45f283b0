"""geomav channel: probe the shared radio medium with bursts or a distance curve; no mission flown."""

from __future__ import annotations

import argparse
from typing import Any

from geomav.bus.channel.settings import ChannelError, channel_of
from geomav.cli.args import add_json, floats, positive
from geomav.cli.medium import channel_table
from geomav.output import dumps

# the flags named like the [channel] keys they set
_SETTINGS = (("--preset", "preset", str), ("--standard", "standard", str), ("--rate", "rate_mbps", float),
             ("--tx-power", "tx_power_dbm", float), ("--exponent", "exponent", float),
             ("--propagation", "propagation", str), ("--fading", "fading", str), ("--access", "access", str),
             ("--cw-min", "cw_min", int), ("--aifsn", "aifsn", int))


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("channel", help="probe the shared 802.11 medium: bursts or PDR against distance",
                       description="Put bursts of broadcasts on the shared medium (no mission): --n senders "
                                   "uniform in a disc of --radius-m, each sending once at a uniform instant in "
                                   "[0, --jitter-ms]; or, with --distance-m, one sender and one receiver at each "
                                   "distance, a broadcast every 10 ms. See docs/channel.md.")
    p.add_argument("--n", type=int, default=10, help="senders of a burst (default 10)")
    p.add_argument("--size", type=int, default=200, help="application payload, bytes (default 200)")
    p.add_argument("--jitter-ms", type=float, default=5.0, help="the window the senders send in (default 5)")
    p.add_argument("--radius-m", type=positive, default=10.0, help="the disc the senders are in (default 10)")
    p.add_argument("--distance-m", type=floats, default=None, metavar="D1,D2,...",
                   help="a PDR curve at these distances instead of bursts")
    p.add_argument("--bursts", type=int, default=None,
                   help="bursts (default 10); with --distance-m, broadcasts at each distance (default 1000)")
    p.add_argument("--seed", type=int, default=1)
    for flag, key, kind in _SETTINGS:
        p.add_argument(flag, dest=key, type=kind, default=None, help=f"the channel's {key}")
    p.add_argument("--capture", action="store_true", default=None, help="frame capture (5 dB margin)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="a fault file (TOML, or JSON) whose [channel] table sets the channel; flags go on top")
    add_json(p)
    p.set_defaults(verb=run)


def _table(args: argparse.Namespace) -> dict[str, Any]:
    """The channel's table: the --config file's [channel], then the flags."""
    table = {} if args.config is None else channel_table(args.config)
    for _, key, _ in _SETTINGS:
        if getattr(args, key) is not None:
            table[key] = getattr(args, key)
    if args.capture:
        table["capture"] = True
    return table


def run(args: argparse.Namespace) -> int:
    from geomav.sim.probe import bursts, curve

    channel = channel_of(_table(args), args.config or "channel")
    count = args.bursts if args.bursts is not None else 10 if args.distance_m is None else 1000
    if args.n < 2 or args.size < 0 or count < 1 or args.jitter_ms < 0:
        raise ChannelError("need --n >= 2, --size >= 0, --bursts >= 1 and --jitter-ms >= 0")
    if args.distance_m is not None:
        if any(d < 0 for d in args.distance_m):
            raise ChannelError("--distance-m: distances must be >= 0")
        report = curve(channel, list(args.distance_m), args.size, count, args.seed)
    else:
        report = bursts(channel, args.n, args.size, args.jitter_ms / 1e3, args.radius_m, count, args.seed)
    if args.json:
        print(dumps(report))
        return 0
    lost = ", ".join(f"{cause} {share:.3f}" for cause, share in report.by_cause.items()
                     if share and cause != "delivered")
    print(f"{channel.standard} at {channel.rate_mbps:g} Mb/s, {args.size} B ({report.airtime_us:.0f} µs on the air): "
          f"pdr {report.pdr:.3f} over {report.frames} frames; lost: {lost or 'none'}; busy {report.busy_s:.4f} s")
    for point in report.curve or []:
        print(f"  {point.distance_m:8.1f} m  pdr {point.pdr:.3f}")
    return 0

