// The subset of msgpack the device protocol uses (maps, arrays, strings, numbers, booleans, nil, binary),
// so the browser client needs no build step or library. Numbers that are not integers go as float64.
"use strict";

const msgpack = (() => {
  const utf8 = new TextEncoder(), utf8Decode = new TextDecoder();

  function encode(value) {
    const parts = [];
    let size = 0;
    const push = bytes => { parts.push(bytes); size += bytes.length; };
    const header = (type, length, view) => { const b = new Uint8Array(1 + length); b[0] = type; view(new DataView(b.buffer), b); push(b); };
    function sized(length, fix, fixMax, t8, t16, t32) {
      if (fix !== null && length <= fixMax) push(Uint8Array.of(fix | length));
      else if (t8 !== null && length < 0x100) push(Uint8Array.of(t8, length));
      else if (length < 0x10000) header(t16, 2, v => v.setUint16(1, length));
      else header(t32, 4, v => v.setUint32(1, length));
    }
    function write(v) {
      if (v === null || v === undefined) push(Uint8Array.of(0xc0));
      else if (v === true || v === false) push(Uint8Array.of(v ? 0xc3 : 0xc2));
      else if (typeof v === "number") {
        if (Number.isInteger(v) && v >= 0 && v < 0x80) push(Uint8Array.of(v));
        else if (Number.isInteger(v) && v >= -0x80000000 && v < 0x100000000) {
          if (v < 0) header(0xd2, 4, d => d.setInt32(1, v)); else header(0xce, 4, d => d.setUint32(1, v));
        } else header(0xcb, 8, d => d.setFloat64(1, v));
      } else if (typeof v === "string") {
        const bytes = utf8.encode(v);
        sized(bytes.length, 0xa0, 31, 0xd9, 0xda, 0xdb);
        push(bytes);
      } else if (v instanceof Uint8Array) {
        sized(v.length, null, 0, 0xc4, 0xc5, 0xc6);
        push(v);
      } else if (Array.isArray(v)) {
        sized(v.length, 0x90, 15, null, 0xdc, 0xdd);
        v.forEach(write);
      } else {
        const keys = Object.keys(v).filter(k => v[k] !== undefined);
        sized(keys.length, 0x80, 15, null, 0xde, 0xdf);
        keys.forEach(k => { write(k); write(v[k]); });
      }
    }
    write(value);
    const out = new Uint8Array(size);
    let offset = 0;
    parts.forEach(p => { out.set(p, offset); offset += p.length; });
    return out;
  }

  function decode(buffer) {
    const bytes = new Uint8Array(buffer), view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    let at = 0;
    const take = n => { const start = at; at += n; if (at > bytes.length) throw new Error("truncated msgpack"); return start; };
    const str = n => utf8Decode.decode(bytes.subarray(take(n), at));
    const bin = n => bytes.slice(take(n), at);
    const array = n => Array.from({ length: n }, read);
    const map = n => { const o = {}; for (let i = 0; i < n; i++) { const k = read(); o[k] = read(); } return o; };
    function read() {
      const t = bytes[take(1)];
      if (t < 0x80) return t;
      if (t >= 0xe0) return t - 0x100;
      if ((t & 0xf0) === 0x80) return map(t & 0x0f);
      if ((t & 0xf0) === 0x90) return array(t & 0x0f);
      if ((t & 0xe0) === 0xa0) return str(t & 0x1f);
      switch (t) {
        case 0xc0: return null;
        case 0xc2: return false;
        case 0xc3: return true;
        case 0xc4: return bin(bytes[take(1)]);
        case 0xc5: return bin(view.getUint16(take(2)));
        case 0xc6: return bin(view.getUint32(take(4)));
        case 0xca: return view.getFloat32(take(4));
        case 0xcb: return view.getFloat64(take(8));
        case 0xcc: return bytes[take(1)];
        case 0xcd: return view.getUint16(take(2));
        case 0xce: return view.getUint32(take(4));
        case 0xcf: return Number(view.getBigUint64(take(8)));
        case 0xd0: return view.getInt8(take(1));
        case 0xd1: return view.getInt16(take(2));
        case 0xd2: return view.getInt32(take(4));
        case 0xd3: return Number(view.getBigInt64(take(8)));
        case 0xd9: return str(bytes[take(1)]);
        case 0xda: return str(view.getUint16(take(2)));
        case 0xdb: return str(view.getUint32(take(4)));
        case 0xdc: return array(view.getUint16(take(2)));
        case 0xdd: return array(view.getUint32(take(4)));
        case 0xde: return map(view.getUint16(take(2)));
        case 0xdf: return map(view.getUint32(take(4)));
        default: throw new Error(`unsupported msgpack type 0x${t.toString(16)}`);
      }
    }
    return read();
  }

  return { encode, decode };
})();
