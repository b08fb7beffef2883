// Decode recorded ROS 2 messages the way Foxglove does: parse each schema
// text with @foxglove/rosmsg ({ros2: true}), read each CDR message with
// @foxglove/rosmsg2-serialization's MessageReader.
//   node decode.js < input.json > output.json
// input:  {"schemas": {"<type>": "<ros2msg text>"},
//          "messages": [{"type": "<type>", "data": "<base64 CDR>"}]}
// output: {"schemas": {"<type>": "ok" | "<error>"},
//          "messages": [{"ok": true, "value": <decoded>} | {"ok": false, "error": "..."}]}
"use strict";
const { parse } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

function plain(v) {
  if (typeof v === "bigint") return Number(v);
  if (ArrayBuffer.isView(v)) return Array.from(v, plain);
  if (Array.isArray(v)) return v.map(plain);
  if (v && typeof v === "object") {
    const o = {};
    for (const [k, x] of Object.entries(v)) o[k] = plain(x);
    return o;
  }
  return v;
}

const input = JSON.parse(require("fs").readFileSync(0, "utf8"));
const readers = {};
const out = { schemas: {}, messages: [] };
for (const [type, text] of Object.entries(input.schemas)) {
  try {
    readers[type] = new MessageReader(parse(text, { ros2: true }));
    out.schemas[type] = "ok";
  } catch (e) {
    out.schemas[type] = String(e && e.message ? e.message : e);
  }
}
for (const m of input.messages) {
  const reader = readers[m.type];
  if (!reader) {
    out.messages.push({ ok: false, error: `no parsed schema for ${m.type}` });
    continue;
  }
  try {
    const value = reader.readMessage(Buffer.from(m.data, "base64"));
    out.messages.push({ ok: true, value: plain(value) });
  } catch (e) {
    out.messages.push({ ok: false, error: String(e && e.message ? e.message : e) });
  }
}
process.stdout.write(JSON.stringify(out));
