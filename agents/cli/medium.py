"""The network's flags, for the verbs that fly missions (swarm, montecarlo): the link model or one
shared 802.11 channel (--channel), its settings (--channel-config, or a fault file's [channel]
table) and when the MAVs hand their messages to the radio (--send-jitter)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import msgspec

from geomav.bus.channel.settings import Channel, ChannelError, channel_of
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
        if args.channel_config is not None or args.send_jitter is not None or (source and channel_table(source)):
            raise ChannelError("--channel-config, --send-jitter and a fault file's [channel] table set the wifi "
                               "channel: give --channel wifi with them")
        return None
    table = {} if source is None else channel_table(source)
    return channel_of({**table, **(args.send_jitter or {})}, source or "channel")


def send_jitter(text: str) -> dict[str, Any]:
    """--send-jitter MS (uniform in [0, MS]; 0: at once) or tdma:SLOT_MS, as [channel] keys."""
    try:
        if text.startswith("tdma:"):
            slot = float(text[5:])
            if not slot > 0:
                raise ValueError
            return {"tdma_slot_ms": slot, "send_jitter_ms": 0.0}
        jitter = float(text)
        if not jitter >= 0:
            raise ValueError
        return {"send_jitter_ms": jitter, "tdma_slot_ms": None}
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a jitter in ms (>= 0) nor tdma:SLOT_MS (> 0): {text!r}") from None


def add_channel(p: argparse.ArgumentParser) -> None:
    p.add_argument("--channel", choices=("links", "wifi"), default="links",
                   help="the network: the link model (each link on its own, the default) or one shared 802.11 "
                        "channel, whose loss emerges (docs/channel.md)")
    p.add_argument("--channel-config", default=None, metavar="FILE",
                   help="with --channel wifi: a file whose [channel] table sets the channel (preset, "
                        "send_jitter_ms, ...; default: the fault file's, if it has one)")
    p.add_argument("--send-jitter", type=send_jitter, default=None, metavar="MS|tdma:SLOT_MS",
                   help="with --channel wifi: when each MAV hands a message to its radio, after it is due: uniform "
                        "in [0, MS] (default 10; 0: at once, as synchronised rounds do), or in its own TDMA slot "
                        "(MAV u at u * SLOT_MS into the round)")
