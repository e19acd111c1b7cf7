// Independent check of an MCAP file with Foxglove's own TypeScript reader (@mcap/core).
// Usage: node check_mcap.mjs FILE.mcap  -> prints one JSON object; exit status 1 on a problem.
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { decompress } from "fzstd";
import { open, readFile } from "node:fs/promises";

const path = process.argv[2];
const decompressHandlers = {
  zstd: (buffer, decompressedSize) => decompress(buffer, new Uint8Array(Number(decompressedSize))),
};
const problems = [];
const decoder = new TextDecoder("utf-8", { fatal: true });
const key = (m) => `${m.channelId}/${m.logTime}/${m.sequence}`;

// 1. linear pass over the whole file, CRCs validated
const linear = new Map();
const topics = {};
let linearCount = 0;
let metadataCount = 0;
let attachmentCount = 0;
{
  const data = await readFile(path);
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
  const channels = new Map();
  const schemas = new Map();
  for (let record; (record = reader.nextRecord()); ) {
    if (record.type === "Schema") {
      schemas.set(record.id, record);
      if (record.encoding !== "jsonschema") problems.push(`schema ${record.id} encoding ${record.encoding}`);
      JSON.parse(decoder.decode(record.data));
    } else if (record.type === "Channel") {
      channels.set(record.id, record);
      if (record.messageEncoding !== "json") problems.push(`channel ${record.topic} encoding ${record.messageEncoding}`);
      if (!schemas.has(record.schemaId)) problems.push(`channel ${record.topic} before its schema`);
    } else if (record.type === "Message") {
      linearCount++;
      const channel = channels.get(record.channelId);
      if (!channel) { problems.push(`message on unknown channel ${record.channelId}`); continue; }
      topics[channel.topic] = (topics[channel.topic] ?? 0) + 1;
      const k = key(record);
      linear.set(k, (linear.get(k) ?? 0) + 1);
      try { JSON.parse(decoder.decode(record.data)); } catch (e) {
        if (problems.length < 20) problems.push(`${channel.topic}: message is not JSON: ${e}`);
      }
    } else if (record.type === "Metadata") {
      metadataCount++;
    } else if (record.type === "Attachment") {
      attachmentCount++;
    }
  }
  if (!reader.done()) problems.push("stream reader did not reach a valid footer");
}

// 2. indexed reader: summary, chunk indexes, message indexes
const handle = await open(path, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const result = { linearMessages: linearCount, topics };
try {
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  result.summary = reader.chunkIndexes.length > 0 && reader.statistics !== undefined;
  result.chunks = reader.chunkIndexes.length;
  result.statisticsMessages = reader.statistics ? Number(reader.statistics.messageCount) : null;
  result.library = reader.header.library;
  let indexed = 0;
  const seen = new Map();
  let lastTime = -1n;
  let ordered = true;
  for await (const m of reader.readMessages({ validateCrcs: true })) {
    indexed++;
    const k = key(m);
    seen.set(k, (seen.get(k) ?? 0) + 1);
    if (m.logTime < lastTime) ordered = false;
    lastTime = m.logTime;
  }
  result.indexedMessages = indexed;
  result.logTimeOrdered = ordered;
  let meta = 0;
  for await (const _ of reader.readMetadata()) meta++;
  let att = 0;
  for await (const _ of reader.readAttachments({ validateCrcs: true })) att++;
  result.metadata = meta;
  result.attachments = att;
  if (!result.summary) problems.push("no summary / chunk indexes / statistics");
  if (indexed !== linearCount) problems.push(`indexed ${indexed} != linear ${linearCount}`);
  if (result.statisticsMessages !== linearCount) problems.push(`statistics ${result.statisticsMessages} != ${linearCount}`);
  for (const [k, n] of linear) if (seen.get(k) !== n) { problems.push(`message ${k} not indexed`); break; }
  if (!ordered) problems.push("indexed messages not in log-time order");
  if (meta !== metadataCount) problems.push(`metadata index ${meta} != ${metadataCount}`);
  if (att !== attachmentCount) problems.push(`attachment index ${att} != ${attachmentCount}`);
} catch (e) {
  problems.push(`indexed reader failed: ${e}`);
} finally {
  await handle.close();
}
result.problems = problems;
result.ok = problems.length === 0;
console.log(JSON.stringify(result));
process.exit(result.ok ? 0 : 1);
