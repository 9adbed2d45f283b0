"""Benchmark: `geomav filter` (records read and judged a second, the excerpt written), against the
mcap library's own reader and writer making the cut they can make alike (a time span).

    python tests/benchmarks/bench_filter.py [--recording RUN.mcap] [--n 90] [--k 11] [--smoke]

Without --recording it flies `geomav swarm --n 90 --algorithm 3 --m 5 --k 11` first (a minute or two);
--smoke filters golden-v15. Aim: 500 000 records a second.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _smoke import check, parse, recording
from mcap.reader import make_reader
from mcap.writer import Writer

AIM = 500_000


def with_mcap(path: Path, out: Path, start_s: float, end_s: float) -> tuple[int, float]:
    """mcap's reader and writer: the messages logged between start_s and end_s after the first;
    (kept, seconds)."""
    started = time.perf_counter()
    with open(path, "rb") as f:
        first = min(m.log_time for _, _, m in make_reader(f).iter_messages())
    kept = 0
    with open(path, "rb") as f, open(out, "wb") as o:
        writer, channels, schemas = Writer(o), {}, {}
        writer.start()
        lo, hi = first + int(start_s * 1e9), first + int(end_s * 1e9)
        for schema, channel, message in make_reader(f).iter_messages(starting_at=lo, ending_at=hi):
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])
            writer.add_message(channels[channel.id], message.log_time, message.data, message.publish_time)
            kept += 1
        writer.finish()
    return kept, time.perf_counter() - started


def with_geomav(path: Path, out: Path, *flags: str) -> dict:
    done = subprocess.run([sys.executable, "-m", "geomav.cli", "filter", str(path), "-o", str(out), "--json", *flags],
                          capture_output=True, text=True)
    check(done.returncode == 0, f"geomav filter {' '.join(flags)} failed: {done.stderr.strip()}")
    return json.loads(done.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--recording", type=Path)
    parser.add_argument("--n", type=int, default=90, help="MAVs of the swarm flown without --recording")
    parser.add_argument("--k", type=int, default=11, help="waypoints of the swarm flown without --recording")
    args = parse(parser, recording=Path(__file__).parents[2] / "recordings" / "golden-v15.mcap")  # smoke: a golden
    with tempfile.TemporaryDirectory() as tmp:
        path = recording(args.recording, args.n, args.k, tmp)
        whole = with_geomav(path, Path(tmp) / "all.mcap")
        check(whole["records"] == whole["of"] > 0, f"{path}: the filter that keeps all kept {whole['records']}")
        count = whole["of"]
        print(f"{path}: {count} records, {path.stat().st_size / 2**20:.1f} MiB")
        kept, took = with_mcap(path, Path(tmp) / "mcap.mcap", 1.0, 3.0)
        print(f"  mcap's reader and writer, 1 s to 3 s: {kept} kept, {took:.2f} s, {count / took:,.0f} records/s")
        rates = []
        for flags in ((), ("--start", "1", "--end", "3"), ("--steps", "2:2"), ("--mavs", "0-2"),
                      ("--kinds", "decision,round"), ("--fates", "dropped")):
            report = whole if not flags else with_geomav(path, Path(tmp) / "cut.mcap", *flags)
            rates.append(report["records_per_s"])
            print(f"  geomav filter {' '.join(flags) or '(everything)'}: {report['records']} kept, "
                  f"{report['seconds']:.2f} s, {report['records_per_s']:,.0f} records/s")
        slowest = min(rates)
        print(f"  slowest cut {slowest:,.0f} records/s, {slowest / (count / took):.2f}x mcap's time cut; aim "
              f"{AIM:,}: {'met' if slowest >= AIM else 'not met'}")


if __name__ == "__main__":
    main()
