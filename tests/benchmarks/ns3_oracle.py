"""ns-3 as an oracle for a shared IEEE 802.11 broadcast medium: runs the scenarios read from standard
input in ns-3 and writes, for each run, which receiver's application got which broadcast and when.

A pure-Python model of the medium is only as good as what it is checked against; ns-3's wifi module
(DCF channel access, Yans PHY, table-based error rates, preamble detection, frame capture) is the
reference. This script keeps ns-3 out of geomav: it imports only the standard library and the `ns`
bindings of the pip `ns3` wheel (3.44), so it runs in a virtual environment of its own:

    python3 -m venv /work/ns3venv && /work/ns3venv/bin/pip install ns3
    /work/ns3venv/bin/python tests/benchmarks/ns3_oracle.py < scenarios.json > results.json

Input: {"standard": "80211a" | "80211p" | "80211b" | "80211g", "rate_mbps": 6, "exponent": 3.0,
"reference_distance_m": 1.0, "reference_loss_db": 46.6777, "fading": "none" | "nakagami",
"preamble_detection": true, "capture": false, "tx_power_dbm": 16.0206,
"runs": [{"seed": 1, "positions": [[x, y, z], ...], "sends": [{"sender": 0, "at_s": 1.0001, "size": 200}]}]}
(every key but "runs" may be left out: the values above are the defaults, which are ns-3's). A send is
one UDP broadcast datagram of `size` payload bytes (at least 4) to 255.255.255.255 from the sender's
socket at `at_s` simulated seconds.

Output: {"runs": [{"deliveries": [[send_index, receiver, rx_time_s], ...], "pdr": ...}], "ns3_version": ...}
where a delivery is a datagram that reached the receiver's UDP socket (its first reception, if ever
more than one), and pdr = distinct (send, receiver) deliveries / (sends x (nodes - 1)).

The network: ad hoc non-QoS WifiMac (DCF), YansWifiPhy on the channel of YansWifiChannelHelper::Default()
(ConstantSpeedPropagationDelay + LogDistance, here with the given exponent and reference), with
NakagamiPropagationLossModel (its defaults) chained after it for "nakagami"; ns-3's default PHY
attributes but the transmit power; ConstantRateWifiManager at the given rate for DataMode, ControlMode
and NonUnicastMode: without the last, ns-3 sends every broadcast at the lowest basic rate, whatever
DataMode says. "preamble_detection": false installs no preamble detection model; "capture": true
installs SimpleFrameCaptureModel (default margin, 5 dB), which ns-3 consults only for a frame arriving
within its CaptureWindow (16 µs) of the preamble it is receiving: a later, stronger frame is never captured.

ns-3's Python bindings (cppyy) do not call Python trace sinks or scheduled Python functions reliably,
so the sending and the receiving sockets are C++ (`cppdef` below): the send index travels in the
payload's first 4 bytes. All runs share one process, as importing `ns` costs seconds; the simulator is
destroyed after each run, and every run is seeded (SetSeed(1), SetRun(seed), ResetNextStreamIndex())
so that it repeats exactly, alone or in a batch.

--smoke (tests/benchmarks/smoke.sh): two nodes 10 m apart, three broadcasts, each must arrive; under an
interpreter without the `ns3` wheel it says so and exits 0. --timeout bounds the whole process.
"""

from __future__ import annotations

import argparse
import faulthandler
import importlib.metadata
import json
import os
import signal
import sys
import time
from typing import Any, TextIO

PORT = 9
DEFAULTS: dict[str, Any] = {
    "standard": "80211a", "rate_mbps": 6, "exponent": 3.0, "reference_distance_m": 1.0,
    "reference_loss_db": 46.6777, "fading": "none", "preamble_detection": True, "capture": False,
    "tx_power_dbm": 16.0206,
}
SMOKE: dict[str, Any] = {"runs": [{"seed": 1, "positions": [[0, 0, 0], [10, 0, 0]], "sends": [
    {"sender": 0, "at_s": 1.0, "size": 200}, {"sender": 1, "at_s": 1.01, "size": 200},
    {"sender": 0, "at_s": 1.02, "size": 1000}]}]}

# The sockets and the trace sink: a datagram's send index is its payload's first 4 bytes, big-endian.
CPP = r"""
#include <map>
#include <vector>
namespace geomav_oracle {
using namespace ns3;
std::vector<uint32_t> g_send, g_receiver;
std::vector<double> g_time;
std::vector<Ptr<Socket>> g_sockets;
std::map<uint32_t, uint32_t> g_index;  // node id -> position in the run's node list

void Receive(Ptr<Socket> socket) {
    Address from;
    while (Ptr<Packet> packet = socket->RecvFrom(from)) {
        if (packet->GetSize() < 4) continue;
        uint8_t head[4];
        packet->CopyData(head, 4);
        g_send.push_back((uint32_t(head[0]) << 24) | (uint32_t(head[1]) << 16) | (uint32_t(head[2]) << 8) | head[3]);
        g_receiver.push_back(g_index[socket->GetNode()->GetId()]);
        g_time.push_back(Simulator::Now().GetSeconds());
    }
}

void Send(uint32_t sender, uint32_t size, uint32_t index) {
    std::vector<uint8_t> payload(size, 0);
    for (int i = 0; i < 4; ++i) payload[i] = uint8_t(index >> (24 - 8 * i));
    g_sockets[sender]->SendTo(Create<Packet>(payload.data(), size), 0,
                              InetSocketAddress(Ipv4Address::GetBroadcast(), PORT_));
}

// One UDP socket a node, bound to the port, sending to 255.255.255.255 and receiving; then the sends.
void Prepare(NodeContainer nodes, const std::vector<uint32_t>& sender, const std::vector<double>& at,
             const std::vector<uint32_t>& size) {
    g_send.clear(); g_receiver.clear(); g_time.clear(); g_sockets.clear(); g_index.clear();
    for (uint32_t i = 0; i < nodes.GetN(); ++i) {
        Ptr<Socket> socket = Socket::CreateSocket(nodes.Get(i), UdpSocketFactory::GetTypeId());
        socket->SetAllowBroadcast(true);
        socket->Bind(InetSocketAddress(Ipv4Address::GetAny(), PORT_));
        socket->SetRecvCallback(MakeCallback(&Receive));
        g_sockets.push_back(socket);
        g_index[nodes.Get(i)->GetId()] = i;
    }
    for (size_t k = 0; k < sender.size(); ++k)
        Simulator::Schedule(Seconds(at[k]), &Send, sender[k], size[k], uint32_t(k));
}

void Release() { g_sockets.clear(); }
}
""".replace("PORT_", str(PORT))


def load_ns() -> Any:
    """The `ns` bindings with the C++ above defined; None when this interpreter has no `ns3` wheel."""
    try:
        from ns import ns  # type: ignore[import-not-found]  # seconds: cppyy loads every module
    except ImportError:
        return None
    # cppyy's crash handler prints a C++ stack trace, which deadlocks when the fault was inside malloc
    # (seen once, in cling's JIT): the default action instead, after faulthandler's Python stack, so
    # that a crash ends the process at once (exit status 139) and its caller can run it again
    for fatal in (signal.SIGSEGV, signal.SIGBUS, signal.SIGILL, signal.SIGFPE, signal.SIGABRT):
        signal.signal(fatal, signal.SIG_DFL)
    faulthandler.enable()
    ns.cppyy.cppdef(CPP)
    return ns


def mode_name(standard: str, rate_mbps: float) -> str:
    """ns-3's WifiMode name for a rate of a standard: OfdmRate6Mbps, OfdmRate3MbpsBW10MHz, DsssRate1Mbps."""
    rate = f"{rate_mbps:g}".replace(".", "_")
    if standard == "80211b" or (standard == "80211g" and rate_mbps in (1, 2, 5.5, 11)):
        return f"DsssRate{rate}Mbps"
    if standard == "80211g":
        return f"ErpOfdmRate{rate}Mbps"
    if standard == "80211p":
        return f"OfdmRate{rate}MbpsBW10MHz"
    if standard == "80211a":
        return f"OfdmRate{rate}Mbps"
    raise SystemExit(f"ns3_oracle: unknown standard {standard!r}")


def channel(ns: Any, config: dict[str, Any]) -> Any:
    """YansWifiChannelHelper::Default() with the given log-distance parameters, and Nakagami after it."""
    helper = ns.YansWifiChannelHelper()
    helper.SetPropagationDelay("ns3::ConstantSpeedPropagationDelayModel")
    helper.AddPropagationLoss(
        "ns3::LogDistancePropagationLossModel", "Exponent", ns.DoubleValue(config["exponent"]),
        "ReferenceDistance", ns.DoubleValue(config["reference_distance_m"]),
        "ReferenceLoss", ns.DoubleValue(config["reference_loss_db"]))
    if config["fading"] == "nakagami":
        helper.AddPropagationLoss("ns3::NakagamiPropagationLossModel")
    return helper.Create()


def devices(ns: Any, config: dict[str, Any], nodes: Any) -> Any:
    """Ad hoc DCF stations on a Yans PHY at a constant rate, installed on the nodes."""
    phy = ns.YansWifiPhyHelper()
    phy.SetChannel(channel(ns, config))
    phy.Set("TxPowerStart", ns.DoubleValue(config["tx_power_dbm"]))
    phy.Set("TxPowerEnd", ns.DoubleValue(config["tx_power_dbm"]))
    if not config["preamble_detection"]:
        phy.DisablePreambleDetectionModel()
    if config["capture"]:
        phy.SetFrameCaptureModel("ns3::SimpleFrameCaptureModel")
    wifi = ns.WifiHelper()
    wifi.SetStandard(getattr(ns, f"WIFI_STANDARD_{config['standard']}"))
    mode = ns.StringValue(mode_name(config["standard"], config["rate_mbps"]))
    wifi.SetRemoteStationManager("ns3::ConstantRateWifiManager", "DataMode", mode, "ControlMode", mode,
                                 "NonUnicastMode", mode)
    mac = ns.WifiMacHelper()
    mac.SetType("ns3::AdhocWifiMac")  # QosSupported false by default: DCF
    return wifi.Install(phy, mac, nodes)


def network(ns: Any, config: dict[str, Any], positions: list[list[float]]) -> Any:
    """The run's nodes: fixed at their positions, with wifi and an IPv4 stack."""
    nodes = ns.NodeContainer()
    nodes.Create(len(positions))
    allocator = ns.ListPositionAllocator()
    for x, y, z in positions:
        allocator.Add(ns.Vector(float(x), float(y), float(z)))
    mobility = ns.MobilityHelper()
    mobility.SetPositionAllocator(allocator)
    mobility.SetMobilityModel("ns3::ConstantPositionMobilityModel")
    mobility.Install(nodes)
    installed = devices(ns, config, nodes)
    ns.InternetStackHelper().Install(nodes)
    addresses = ns.Ipv4AddressHelper()
    addresses.SetBase(ns.Ipv4Address("10.0.0.0"), ns.Ipv4Mask("255.0.0.0"))
    addresses.Assign(installed)
    return nodes


def configuration(scenario: dict[str, Any]) -> dict[str, Any]:
    """The scenario's settings over the defaults, once its keys and every run's sends are checked."""
    unknown = set(scenario) - set(DEFAULTS) - {"runs"}
    if unknown:
        raise SystemExit(f"ns3_oracle: unknown keys {sorted(unknown)}")
    config = {**DEFAULTS, **{k: v for k, v in scenario.items() if k != "runs"}}
    mode_name(config["standard"], config["rate_mbps"])
    if config["fading"] not in ("none", "nakagami"):
        raise SystemExit(f"ns3_oracle: unknown fading {config['fading']!r}")
    for number, run in enumerate(scenario["runs"]):
        nodes = len(run["positions"])
        for send in run["sends"]:
            if not 0 <= send["sender"] < nodes or send["size"] < 4 or send["at_s"] < 0:
                raise SystemExit(f"ns3_oracle: run {number}: a sender among its {nodes} nodes, a size of at "
                                 f"least 4 bytes (the send index travels in them) and a time >= 0: {send}")
    return config


def simulate(ns: Any, config: dict[str, Any], run: dict[str, Any]) -> dict[str, Any]:
    """One run from a fresh simulator: its deliveries and PDR."""
    sends = run["sends"]
    ns.RngSeedManager.SetSeed(1)
    ns.RngSeedManager.SetRun(int(run["seed"]))
    ns.RngSeedManager.ResetNextStreamIndex()
    nodes = network(ns, config, run["positions"])
    vector = ns.cppyy.gbl.std.vector
    oracle = ns.cppyy.gbl.geomav_oracle
    oracle.Prepare(nodes, vector["uint32_t"]([int(s["sender"]) for s in sends]),
                   vector["double"]([float(s["at_s"]) for s in sends]),
                   vector["uint32_t"]([int(s["size"]) for s in sends]))
    last = max((float(s["at_s"]) for s in sends), default=0.0)
    ns.Simulator.Stop(ns.Seconds(last + 10.0))  # the queues drain long before; a bound all the same
    ns.Simulator.Run()
    deliveries, seen = [], set()
    for index, receiver, at in zip(list(oracle.g_send), list(oracle.g_receiver), list(oracle.g_time), strict=True):
        if (index, receiver) not in seen and receiver != sends[index]["sender"]:
            seen.add((index, receiver))
            deliveries.append([index, receiver, at])
    oracle.Release()
    ns.Simulator.Destroy()
    possible = len(sends) * (len(run["positions"]) - 1)
    return {"deliveries": deliveries, "pdr": len(deliveries) / possible if possible else 0.0}


def smoke(ns: Any, out: TextIO) -> None:
    """The built-in two-node scenario: every broadcast must reach the other node."""
    if ns is None:
        print("ns3_oracle: smoke skipped, this interpreter has no ns3 wheel (see the docstring)", file=out)
        return
    result = simulate(ns, DEFAULTS, SMOKE["runs"][0])
    if result["pdr"] != 1.0:
        raise SystemExit(f"ns3_oracle: smoke run delivered {result['deliveries']}, PDR {result['pdr']}")
    print(f"ns3_oracle: smoke ok, deliveries {result['deliveries']}", file=out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--smoke", action="store_true", help="a built-in two-node scenario instead of stdin")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds before the process aborts")
    args = parser.parse_args()
    faulthandler.dump_traceback_later(args.timeout, exit=True)  # a native thread: fires inside ns-3 too
    out = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # whatever ns-3 or cling prints goes to stderr
    scenario = SMOKE if args.smoke else json.load(sys.stdin)
    config = configuration(scenario)  # before the seconds of loading ns-3
    ns = load_ns()
    if args.smoke:
        smoke(ns, out)
        return
    if ns is None:
        raise SystemExit("ns3_oracle: no ns3 wheel in this interpreter (see the docstring)")
    started = time.monotonic()
    runs = [simulate(ns, config, run) for run in scenario["runs"]]
    print(f"ns3_oracle: {len(runs)} runs in {time.monotonic() - started:.1f} s", file=sys.stderr)
    json.dump({"runs": runs, "ns3_version": importlib.metadata.version("ns3")}, out)
    out.write("\n")
    out.flush()


if __name__ == "__main__":
    main()
