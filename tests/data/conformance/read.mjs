// An outside reader of geomav recordings: mcap's own TypeScript reader (@mcap/core) and a zstd
// decoder, no geomav code. It derives each recording's summary as summary.py defines it and prints
// them as one JSON object, by file name: `node read.mjs RUN.mcap ...` (docs/recordings.md,
// "The conformance kit").
import { readFileSync } from "node:fs";
import { basename } from "node:path";
import { McapStreamReader } from "@mcap/core";
import { decompress } from "fzstd";

const text = new TextDecoder();

function summary(path) {
  const reader = new McapStreamReader({
    decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
    validateCrcs: true,
  });
  reader.append(readFileSync(path));
  const schemas = new Map(), channels = new Map(), byTopic = {}, metadata = {}, attachments = [];
  const decisions = {}, fates = {}, kinds = {};
  const count = (into, key) => { into[key] = (into[key] ?? 0) + 1; };
  for (let record; (record = reader.nextRecord()) !== undefined;) {
    if (record.type === "Schema") schemas.set(record.id, record);
    else if (record.type === "Channel") channels.set(record.id, record);
    else if (record.type === "Metadata") metadata[record.name] = Object.fromEntries(record.metadata);
    else if (record.type === "Attachment") attachments.push(record.name);
    else if (record.type === "Message") {
      const channel = channels.get(record.channelId);
      const c = (byTopic[channel.topic] ??= { schema: schemas.get(channel.schemaId).name, records: 0,
                                              first: record.logTime, last: record.logTime });
      c.records += 1;
      if (record.logTime < c.first) c.first = record.logTime;
      if (record.logTime > c.last) c.last = record.logTime;
      if (["/geomav/decision", "/geomav/received", "/geomav/sent"].includes(channel.topic)) {
        const body = JSON.parse(text.decode(record.data));
        if (channel.topic === "/geomav/decision") count(decisions, String(body.step));
        else if (channel.topic === "/geomav/received") count(fates, body.fate);
        else count(kinds, body.message.kind);
      }
    }
  }
  if (!reader.done()) throw new Error(`${path}: the reader did not reach the end of the file`);
  const run = Object.fromEntries(Object.entries(metadata["geomav.run"]).map(([k, v]) => [k, JSON.parse(v)]));
  const sorted = (o, key = (k) => k) => Object.fromEntries(
    Object.entries(o).sort(([a], [b]) => (key(a) < key(b) ? -1 : key(a) > key(b) ? 1 : 0)));
  return {
    records: Object.values(byTopic).reduce((n, c) => n + c.records, 0),
    run: run.run, records_version: run.records_version ?? 1,
    metadata: Object.keys(metadata).sort(), attachments: attachments.sort(),
    channels: sorted(Object.fromEntries(Object.entries(byTopic).map(([topic, c]) => [topic, {
      schema: c.schema, records: c.records, first_ns: c.first.toString(), last_ns: c.last.toString() }]))),
    decisions_by_step: sorted(decisions, Number), fates: sorted(fates), sent_by_kind: sorted(kinds),
  };
}

const out = {};
for (const path of process.argv.slice(2)) out[basename(path, ".mcap")] = summary(path);
console.log(JSON.stringify(out));
