// Foxglove's own TypeScript readers on a ROS 2 bag (tests/test_ros2.py): @mcap/core streams the
// file (CRCs validated), @foxglove/rosmsg parses each ros2msg schema, and
// @foxglove/rosmsg2-serialization decodes every CDR message. Prints one JSON line per message
// ({topic, schema, log_time, msg}); exits 1 on any failure.
import { readFileSync } from "node:fs";
import { McapStreamReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { decompress } from "fzstd";

const reader = new McapStreamReader({
  validateCrcs: true,
  decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
});
reader.append(readFileSync(process.argv[2]));
const schemas = new Map();
const channels = new Map();
let profile = null;
let done = false;
for (let r; (r = reader.nextRecord()); ) {
  if (r.type === "Header") profile = r.profile;
  else if (r.type === "Schema") schemas.set(r.id, r);
  else if (r.type === "Channel") {
    const s = schemas.get(r.schemaId);
    if (s.encoding !== "ros2msg" || r.messageEncoding !== "cdr") throw new Error(r.topic);
    const defs = parse(new TextDecoder().decode(s.data), { ros2: true });
    channels.set(r.id, { topic: r.topic, schema: s.name, reader: new MessageReader(defs) });
  } else if (r.type === "Message") {
    const c = channels.get(r.channelId);
    const msg = c.reader.readMessage(r.data);
    const out = { topic: c.topic, schema: c.schema, log_time: r.logTime.toString(), msg };
    console.log(JSON.stringify(out, (k, v) => (typeof v === "bigint" ? v.toString() : v)));
  } else if (r.type === "Footer") done = true;
}
if (!done || !reader.done() || profile !== "ros2") {
  console.error(`incomplete: footer ${done}, profile ${profile}`);
  process.exit(1);
}
