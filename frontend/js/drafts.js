// @ts-check
/**
 * Local drafts in IndexedDB: the mask being edited survives a closed tab, a crash or the server being
 * down, and is offered back on return. One record per scan (and user): the mask, the version it was
 * based on with that version's mask (so a draft older than the server's head can still be merged:
 * theirs, then mine), and when it was written.
 */

const DB_NAME = "spherelabel";
const STORE = "drafts";

/**
 * @typedef {Object} Draft
 * @property {string} scanId  key: "<user>/<scan id>"
 * @property {number} baseVersion label version the edits started from (0 = none yet)
 * @property {Uint8Array} base the mask of baseVersion (H*W)
 * @property {Uint8Array} mask the edited mask (H*W)
 * @property {number} height @property {number} width
 * @property {number} savedAt ms since the epoch
 */

/** @returns {Promise<IDBDatabase>} */
function openDb() {
  return new Promise((resolve, reject) => {
    const req = indexedDB.open(DB_NAME, 1);
    req.onupgradeneeded = () => req.result.createObjectStore(STORE, { keyPath: "scanId" });
    req.onsuccess = () => resolve(req.result);
    req.onerror = () => reject(req.error);
  });
}

/**
 * @template T
 * @param {"readonly"|"readwrite"} mode
 * @param {(store: IDBObjectStore) => IDBRequest<T>} op
 * @returns {Promise<T>}
 */
async function withStore(mode, op) {
  const db = await openDb();
  return new Promise((resolve, reject) => {
    const tx = db.transaction(STORE, mode);
    const req = op(tx.objectStore(STORE));
    tx.oncomplete = () => { db.close(); resolve(req.result); };
    tx.onerror = () => { db.close(); reject(tx.error); };
  });
}

/** @param {Draft} draft */
export function saveDraft(draft) {
  return withStore("readwrite", (s) => s.put(draft));
}

/** @param {string} scanId @returns {Promise<Draft|undefined>} */
export function loadDraft(scanId) {
  return withStore("readonly", (s) => s.get(scanId));
}

/** @param {string} scanId */
export function dropDraft(scanId) {
  return withStore("readwrite", (s) => s.delete(scanId));
}
