// @ts-check
/**
 * Minimal reader of NumPy .npy files (version 1/2/3, C order, little-endian u1/i1/u2/i2/u4/i4/f4/f8/b1):
 * the server's raw-array endpoints send masks and uncertainty maps this way, exact to the bit
 * (a PNG through a canvas could be colour-managed).
 */

/** @typedef {{shape: number[], data: Uint8Array|Int8Array|Uint16Array|Int16Array|Uint32Array|Int32Array|Float32Array|Float64Array}} NpyArray */

const TYPES = /** @type {const} */ ({
  "|u1": Uint8Array, "|i1": Int8Array, "|b1": Uint8Array, "<u2": Uint16Array, "<i2": Int16Array,
  "<u4": Uint32Array, "<i4": Int32Array, "<f4": Float32Array, "<f8": Float64Array,
});

/** @param {ArrayBuffer} buf @returns {NpyArray} */
export function parseNpy(buf) {
  const bytes = new Uint8Array(buf);
  if (bytes[0] !== 0x93 || String.fromCharCode(...bytes.slice(1, 6)) !== "NUMPY") throw new Error("not a .npy file");
  const major = bytes[6];
  const view = new DataView(buf);
  const headerLen = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const start = major === 1 ? 10 : 12;
  const header = new TextDecoder().decode(bytes.slice(start, start + headerLen));
  const descr = /'descr':\s*'([^']+)'/.exec(header);
  const shape = /'shape':\s*\(([^)]*)\)/.exec(header);
  if (!descr || !shape) throw new Error("bad .npy header");
  if (/'fortran_order':\s*True/.test(header)) throw new Error("Fortran-order .npy is not supported");
  const Ctor = TYPES[/** @type {keyof typeof TYPES} */ (descr[1])];
  if (!Ctor) throw new Error(`unsupported dtype ${descr[1]}`);
  const dims = shape[1].split(",").map((s) => s.trim()).filter(Boolean).map(Number);
  const offset = start + headerLen;
  const count = dims.reduce((a, b) => a * b, 1);
  // copy so the typed array is aligned whatever the header length
  const data = new Ctor(buf.slice(offset, offset + count * Ctor.BYTES_PER_ELEMENT));
  return { shape: dims, data };
}
