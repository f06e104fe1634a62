// Foxglove's TypeScript MCAP reader on a project log (tests/test_repair.py): @mcap/core's
// McapIndexedReader opens the file through its summary (footer, summary offsets, chunk indexes),
// validates every CRC and reads every message in log-time order. Prints one JSON object:
// {messages, channels: {topic: count}, metadata: [names], attachments: [names], first, last}
// (log times in ns as strings); exits 1 on any failure.
//
// The project's chunks are LZ4 frames; @mcap/core takes the decompressor from its caller, and
// this one is written from the LZ4 frame and block format specifications (lz4.org): the chunk's
// CRC of the uncompressed data, checked by @mcap/core, proves it decoded right.
import { openSync, readSync, fstatSync } from "node:fs";
import { McapIndexedReader } from "@mcap/core";

function lz4Frame(src, size) {
  const out = new Uint8Array(Number(size));
  let o = 0;
  let p = 0;
  const u32 = (i) => (src[i] | (src[i + 1] << 8) | (src[i + 2] << 16) | (src[i + 3] << 24)) >>> 0;
  while (p < src.length) {
    if (u32(p) !== 0x184d2204) throw new Error(`lz4: bad frame magic at ${p}`);
    const flg = src[p + 4];
    p += 6 + (flg & 0x08 ? 8 : 0) + (flg & 0x01 ? 4 : 0) + 1; // magic, FLG, BD, size, dict, HC
    for (;;) {
      const word = u32(p);
      p += 4;
      if (word === 0) break; // end mark
      const len = word & 0x7fffffff;
      const end = p + len;
      if (word & 0x80000000) {
        out.set(src.subarray(p, end), o); // an uncompressed block
        o += len;
      } else {
        while (p < end) {
          const token = src[p++];
          let lit = token >> 4;
          if (lit === 15) for (let b = 255; b === 255; lit += b) b = src[p++];
          out.set(src.subarray(p, p + lit), o);
          o += lit;
          p += lit;
          if (p >= end) break; // the last sequence has literals only
          const offset = src[p] | (src[p + 1] << 8);
          p += 2;
          let n = token & 15;
          if (n === 15) for (let b = 255; b === 255; n += b) b = src[p++];
          n += 4;
          for (let i = 0; i < n; i++, o++) out[o] = out[o - offset]; // may overlap
        }
      }
      if (flg & 0x10) p += 4; // block checksum
    }
    if (flg & 0x04) p += 4; // content checksum
  }
  if (o !== out.length) throw new Error(`lz4: ${o} bytes decoded, ${out.length} expected`);
  return out;
}

const fd = openSync(process.argv[2], "r");
const fileSize = BigInt(fstatSync(fd).size);
const readable = {
  size: async () => fileSize,
  read: async (offset, length) => {
    const buf = new Uint8Array(Number(length));
    readSync(fd, buf, 0, buf.length, Number(offset));
    return buf;
  },
};
try {
  const reader = await McapIndexedReader.Initialize({
    readable,
    decompressHandlers: { lz4: lz4Frame },
  });
  const topics = new Map([...reader.channelsById].map(([id, c]) => [id, c.topic]));
  const channels = {};
  let messages = 0;
  let first = null;
  let last = null;
  for await (const m of reader.readMessages({ validateCrcs: true })) {
    const topic = topics.get(m.channelId);
    channels[topic] = (channels[topic] ?? 0) + 1;
    messages += 1;
    if (first === null) first = m.logTime;
    last = m.logTime;
  }
  const metadata = [];
  for await (const md of reader.readMetadata()) metadata.push(md.name);
  const attachments = [];
  for await (const a of reader.readAttachments()) attachments.push(a.name);
  console.log(
    JSON.stringify({
      messages,
      channels,
      metadata,
      attachments,
      first: first?.toString() ?? null,
      last: last?.toString() ?? null,
    }),
  );
} catch (e) {
  console.error(`@mcap/core: ${e.message}`);
  process.exit(1);
}
