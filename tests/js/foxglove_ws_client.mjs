// The live view's test peer for the original Foxglove WebSocket protocol: the official client
// of `foxglove.websocket.v1` (npm @foxglove/ws-protocol, `FoxgloveClient`), which Lichtblick
// and older Foxglove Studio releases speak, over the `ws` package's WebSocket.
//
//     node foxglove_ws_client.mjs URL OUT.json
//
// Connects offering only `foxglove.websocket.v1`, subscribes to every advertised channel,
// decodes every message until the server closes the connection (the run ended), and writes what
// it saw to OUT.json in the format of tests/py/foxglove_client.py's `listen`, so that its
// `check` compares it with run.mcap. Exits 1 if the connection fails or nothing arrives.
import { createHash } from "node:crypto";
import { writeFileSync } from "node:fs";
// The package is CommonJS: its classes hang off the default export under node.
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, outPath] = process.argv.slice(2);
if (!url || !outPath) {
  console.error("usage: node foxglove_ws_client.mjs URL OUT.json");
  process.exit(2);
}

const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
let serverInfo = null;
const channels = new Map(); // channel id -> advertised channel
const subscribed = new Map(); // subscription id -> channel id
const seen = {}; // topic -> { count, first_ns, last_ns, digests, decoded }
const times = [];
const errors = [];
let opened = false;

// A run that never ends must not hang the test.
const guard = setTimeout(() => {
  errors.push("no close from the server in 120 s");
  ws.terminate();
}, 120_000);

client.on("open", () => {
  opened = true;
  if (ws.protocol !== FoxgloveClient.SUPPORTED_SUBPROTOCOL) {
    errors.push(`server chose subprotocol ${JSON.stringify(ws.protocol)}`);
  }
});
client.on("error", (e) => errors.push(`client error: ${e.message ?? e}`));
client.on("serverInfo", (info) => {
  serverInfo = info;
});
client.on("advertise", (list) => {
  for (const ch of list) {
    channels.set(ch.id, ch);
    subscribed.set(client.subscribe(ch.id), ch.id);
  }
});
client.on("time", ({ timestamp }) => times.push(timestamp));
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const ch = channels.get(subscribed.get(subscriptionId));
  if (!ch) {
    errors.push(`message on unknown subscription ${subscriptionId}`);
    return;
  }
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const s = (seen[ch.topic] ??= {
    count: 0, first_ns: timestamp, last_ns: timestamp, digests: [], decoded: 0,
  });
  s.count += 1;
  s.last_ns = timestamp;
  s.digests.push(createHash("sha1").update(bytes).digest("hex"));
  try {
    const value = JSON.parse(Buffer.from(bytes).toString("utf8"));
    if (typeof value !== "object" || value === null) {
      errors.push(`${ch.topic}: message is JSON but not an object`);
    } else {
      s.decoded += 1;
      if (ch.topic === "/robots" && s.first_robots === undefined) {
        s.first_robots = (value.poses ?? []).length;
      }
    }
  } catch (e) {
    errors.push(`${ch.topic}: message is not JSON: ${e.message}`);
  }
});
client.on("close", () => {
  clearTimeout(guard);
  const num = (t) => Number(t);
  const rates = {};
  for (const [topic, s] of Object.entries(seen)) {
    const span = (num(s.last_ns) - num(s.first_ns)) / 1e9;
    rates[topic] = span > 0 ? Math.round(((s.count - 1) / span) * 1000) / 1000 : null;
    s.first_ns = num(s.first_ns);
    s.last_ns = num(s.last_ns);
  }
  const monotonic = times.every((t, i) => i === 0 || times[i - 1] <= t);
  const out = {
    client: "@foxglove/ws-protocol FoxgloveClient",
    subprotocol: ws.protocol,
    server_info: serverInfo,
    channels: [...channels.values()]
      .map((c) => ({
        topic: c.topic, encoding: c.encoding, schemaName: c.schemaName,
        schemaEncoding: c.schemaEncoding ?? null, schema: c.schema,
      }))
      .sort((a, b) => (a.topic < b.topic ? -1 : a.topic > b.topic ? 1 : 0)),
    seen,
    rates_per_mission_s: rates,
    times: {
      count: times.length, monotonic,
      first: times.length ? num(times[0]) : null,
      last: times.length ? num(times[times.length - 1]) : null,
    },
    errors,
  };
  writeFileSync(outPath, JSON.stringify(out));
  process.exit(opened && Object.keys(seen).length > 0 ? 0 : 1);
});
