// @ts-check
/**
 * 8-bit greyscale PNG encode/decode in the browser, exact to the byte: label masks travel as PNG
 * (uint8 class ids, 255 = unlabelled), and a PNG decoded through <img>/canvas may be colour-managed
 * or premultiplied, which would corrupt class ids. Uses the built-in (de)CompressionStream("deflate"),
 * which speaks zlib as PNG's IDAT does.
 */

const SIGNATURE = [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a];

/** @type {Uint32Array|null} */
let crcTable = null;

/** @param {Uint8Array} bytes @returns {number} CRC-32 as PNG chunks use it */
export function crc32(bytes) {
  if (!crcTable) {
    crcTable = new Uint32Array(256);
    for (let n = 0; n < 256; n++) {
      let c = n;
      for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
      crcTable[n] = c >>> 0;
    }
  }
  let c = 0xffffffff;
  for (let i = 0; i < bytes.length; i++) c = crcTable[(c ^ bytes[i]) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

/** @param {Uint8Array} data @param {"deflate"} fmt @param {boolean} inflate @returns {Promise<Uint8Array>} */
async function pipe(data, fmt, inflate) {
  const stream = inflate ? new DecompressionStream(fmt) : new CompressionStream(fmt);
  const out = new Blob([/** @type {BlobPart} */ (data)]).stream().pipeThrough(stream);
  return new Uint8Array(await new Response(out).arrayBuffer());
}

/**
 * @param {string} type four ASCII letters @param {Uint8Array} body
 * @returns {Uint8Array}
 */
function chunk(type, body) {
  const out = new Uint8Array(12 + body.length);
  const view = new DataView(out.buffer);
  view.setUint32(0, body.length);
  for (let i = 0; i < 4; i++) out[4 + i] = type.charCodeAt(i);
  out.set(body, 8);
  view.setUint32(8 + body.length, crc32(out.subarray(4, 8 + body.length)));
  return out;
}

/**
 * Encode H × W uint8 values as a greyscale PNG (filter 0 on every row: masks are runs of equal
 * values, which deflate handles well without prediction).
 * @param {Uint8Array} data H*W
 * @param {number} height @param {number} width
 * @returns {Promise<Blob>}
 */
export async function encodeGray8(data, height, width) {
  const raw = new Uint8Array(height * (width + 1));
  for (let r = 0; r < height; r++) raw.set(data.subarray(r * width, (r + 1) * width), r * (width + 1) + 1);
  const ihdr = new Uint8Array(13);
  const v = new DataView(ihdr.buffer);
  v.setUint32(0, width);
  v.setUint32(4, height);
  ihdr[8] = 8; // bit depth
  ihdr[9] = 0; // greyscale
  const idat = await pipe(raw, "deflate", false);
  const parts = [Uint8Array.from(SIGNATURE), chunk("IHDR", ihdr), chunk("IDAT", idat), chunk("IEND", new Uint8Array(0))];
  return new Blob(/** @type {BlobPart[]} */ (parts), { type: "image/png" });
}

/** @param {number} a @param {number} b @param {number} c */
function paeth(a, b, c) {
  const p = a + b - c;
  const pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
  return pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
}

/**
 * Decode an 8-bit greyscale or palette-index PNG (non-interlaced) to its raw sample values.
 * @param {ArrayBuffer} buf
 * @returns {Promise<{height:number, width:number, data:Uint8Array}>}
 */
export async function decodeGray8(buf) {
  const bytes = new Uint8Array(buf);
  for (let i = 0; i < 8; i++) if (bytes[i] !== SIGNATURE[i]) throw new Error("not a PNG");
  const view = new DataView(buf);
  let pos = 8, width = 0, height = 0;
  /** @type {Uint8Array[]} */
  const idat = [];
  while (pos < bytes.length) {
    const len = view.getUint32(pos);
    const type = String.fromCharCode(...bytes.subarray(pos + 4, pos + 8));
    const body = bytes.subarray(pos + 8, pos + 8 + len);
    if (type === "IHDR") {
      width = view.getUint32(pos + 8);
      height = view.getUint32(pos + 12);
      const depth = body[8], colour = body[9], interlace = body[12];
      if (depth !== 8 || (colour !== 0 && colour !== 3) || interlace !== 0) {
        throw new Error(`only 8-bit greyscale/indexed non-interlaced PNG masks (got depth ${depth}, colour ${colour})`);
      }
    } else if (type === "IDAT") idat.push(body);
    else if (type === "IEND") break;
    pos += 12 + len;
  }
  const total = idat.reduce((n, b) => n + b.length, 0);
  const z = new Uint8Array(total);
  let o = 0;
  for (const b of idat) { z.set(b, o); o += b.length; }
  const raw = await pipe(z, "deflate", true);
  const data = new Uint8Array(height * width);
  const stride = width + 1;
  if (raw.length < height * stride) throw new Error("truncated PNG");
  for (let r = 0; r < height; r++) {
    const f = raw[r * stride];
    const src = raw.subarray(r * stride + 1, (r + 1) * stride);
    const dst = data.subarray(r * width, (r + 1) * width);
    const up = r > 0 ? data.subarray((r - 1) * width, r * width) : null;
    for (let c = 0; c < width; c++) {
      const a = c > 0 ? dst[c - 1] : 0, b = up ? up[c] : 0, d = up && c > 0 ? up[c - 1] : 0;
      const x = src[c];
      dst[c] = f === 0 ? x : f === 1 ? x + a : f === 2 ? x + b : f === 3 ? x + ((a + b) >> 1) : x + paeth(a, b, d);
    }
  }
  return { height, width, data };
}
