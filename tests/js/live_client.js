// A Foxglove WebSocket client (Foxglove's own @foxglove/ws-protocol over `ws`) for the tests:
// connects to a live run, subscribes to every channel it advertises and reports, as one JSON
// line on stdout, what it saw: the server's info, the channels with their schemas, the number
// of messages and the first and last message per topic, and the time messages.
//
//   node live_client.js URL SECONDS [--stall]
//
// --stall: subscribe, then never read the socket again (a client that cannot keep up).
"use strict";
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const [url, secondsText, flag] = process.argv.slice(2);
const seconds = Number(secondsText);
const stall = flag === "--stall";
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const report = { serverInfo: null, channels: {}, counts: {}, first: {}, last: {}, times: [] };
const bySub = new Map();
const decoder = new TextDecoder();

let finished = false;
function finish(reason) {
  if (finished) return;
  finished = true;
  report.reason = reason;
  const text = JSON.stringify(report, (k, v) => (typeof v === "bigint" ? Number(v) : v)) + "\n";
  process.stdout.write(text, () => process.exit(0)); // exit once a pipe has taken it all
}

client.on("serverInfo", (info) => {
  report.serverInfo = info;
});
client.on("advertise", (channels) => {
  for (const ch of channels) {
    report.channels[ch.topic] = { encoding: ch.encoding, schemaName: ch.schemaName, schemaEncoding: ch.schemaEncoding, schema: ch.schema };
    bySub.set(client.subscribe(ch.id), ch.topic);
  }
  if (stall) {
    ws._socket.pause(); // never read again: the server's queue for this client fills up
    setTimeout(() => finish("stalled"), seconds * 1000);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const topic = bySub.get(subscriptionId);
  report.counts[topic] = (report.counts[topic] || 0) + 1;
  const text = decoder.decode(data);
  if (!(topic in report.first)) report.first[topic] = text.length < 20000 ? JSON.parse(text) : null;
  report.last[topic] = text.length < 20000 ? JSON.parse(text) : null;
});
client.on("time", ({ timestamp }) => {
  report.times.push(Number(timestamp));
});
client.on("error", (e) => finish("error: " + (e && e.message)));
client.on("close", () => finish("closed"));
if (!stall) setTimeout(() => finish("timeout"), seconds * 1000);
