"""The network's flags, for the verbs that fly missions (swarm, sweep, montecarlo): the link model or one
shared 802.11 channel (--channel), its settings (--channel-config, or a fault file's [channel]
table) and when the MAVs hand their messages to the radio (--send-jitter)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import msgspec

from geomav.bus.channel.settings import Channel, ChannelError, channel_of, sending
from geomav.errors import read_file


def channel_table(path: str | Path) -> dict[str, Any]:
    """The [channel] table of a file (TOML, or JSON by its .json suffix); ChannelError, one line."""
    data = read_file(path, "channel config", ChannelError)
    try:
        decoded = msgspec.json.decode(data) if str(path).endswith(".json") else msgspec.toml.decode(data)
    except msgspec.DecodeError as exc:
        raise ChannelError(f"{path}: {exc}") from None
    if not isinstance(decoded, dict) or not isinstance(decoded.get("channel", {}), dict):
        raise ChannelError(f"{path}: its channel must be a table")
    return dict(decoded.get("channel", {}))


def channel_from(args: argparse.Namespace) -> Channel | None:
    """--channel wifi's channel: the [channel] table of its --channel-config file, or else of the
    fault file, on its preset, with --send-jitter on top; else None (the link model)."""
    source = args.channel_config or getattr(args, "faults", None)
    if args.channel == "links":
        jitter = getattr(args, "send_jitter", None) or getattr(args, "send_jitters", None)
        if args.channel_config is not None or jitter is not None or (source and channel_table(source)):
            raise ChannelError("--channel-config, --send-jitter and a fault file's [channel] table set the wifi "
                               "channel: give --channel wifi with them")
        return None
    table = {} if source is None else channel_table(source)
    return channel_of({**table, **(getattr(args, "send_jitter", None) or {})}, source or "channel")


def send_jitter(text: str) -> dict[str, Any]:
    try:
        return sending(text)
    except ChannelError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def send_jitters(text: str) -> tuple[str, ...]:
    """A comma-separated list of --send-jitter settings, each judged."""
    settings = tuple(x.strip() for x in text.split(",") if x.strip())
    for setting in settings or (text,):
        send_jitter(setting)
    return settings


def add_channel(p: argparse.ArgumentParser, sweep: bool = False) -> None:
    """The network's flags; sweep: --send-jitter takes a list, every mission flown under each."""
    p.add_argument("--channel", choices=("links", "wifi"), default="links",
                   help="the network: the link model (each link on its own, the default) or one shared 802.11 "
                        "channel, whose loss emerges (docs/channel.md)")
    p.add_argument("--channel-config", default=None, metavar="FILE",
                   help="with --channel wifi: a file whose [channel] table sets the channel (preset, "
                        "send_jitter_ms, ...; default: the fault file's, if it has one)")
    p.add_argument("--send-jitter", type=send_jitters if sweep else send_jitter, default=None,
                   dest="send_jitters" if sweep else "send_jitter", metavar="MS|tdma:SLOT_MS" + ",..." * sweep,
                   help="with --channel wifi: when each MAV hands a message to its radio, after it is due: uniform "
                        "in [0, MS] (default 10; 0: at once, as synchronised rounds do), or in its own TDMA slot "
                        "(MAV u at u * SLOT_MS into the round)" + ("; comma-separated, each flown on every mission"
                                                                    if sweep else ""))
