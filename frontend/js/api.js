// @ts-check
/**
 * The HTTP client of the REST API under /api/v1 (docs/api.md). Holds the bearer token (kept in
 * localStorage so a reload stays logged in), turns error bodies {"detail", "code"} into ApiError,
 * and names every route the app uses in one place.
 */

import { decodeGray8, encodeGray8 } from "./png.js";
import { parseNpy } from "./npy.js";

export const API = "/api/v1";
const TOKEN_KEY = "spherelabel.token";

/**
 * What to tell a person about an error answer: the server's one-line detail, else what the status
 * means; with the wait the server asked for (Retry-After).
 * @param {number} status @param {any} body @param {string|null} [retryAfter]
 */
export function problemText(status, body, retryAfter = null) {
  const wait = retryAfter && /^\d+$/.test(retryAfter) ? ` Try again in ${retryAfter} s.` : "";
  if (body && typeof body.detail === "string" && body.detail) return wait ? `${body.detail.replace(/\.$/, "")}.${wait}` : body.detail;
  if (status === 429) return `Too many attempts.${wait || " Wait a moment and try again."}`;
  if (status === 502 || status === 503 || status === 504) return `The server is busy or restarting.${wait || " Try again in a moment."}`;
  if (status >= 500) return "The server failed to answer this request. Try again; if it keeps failing, tell your administrator.";
  return `The request was refused (HTTP ${status}).`;
}

export class ApiError extends Error {
  /** @param {number} status @param {any} body @param {string|null} [retryAfter] */
  constructor(status, body, retryAfter = null) {
    super(problemText(status, body, retryAfter));
    this.status = status;
    this.code = (body && body.code) || "";
    this.body = body || {};
    this.retryAfter = retryAfter ? Number(retryAfter) : null;
  }
}

/** The server could not be reached or is not serving for now (down, restarting, busy: 502-504). */
export class OfflineError extends Error {}

/** @typedef {{id:number,name:string,color:string}} ClassInfo */
/** @typedef {{id:number,name:string,description:string,schema_name:string,classes:ClassInfo[],void:number|null,shape:[number,number],stacks:string[],review_map:'mutual_info'|'entropy',scan_count:number}} Project */
/** @typedef {{id:number,project_id:number,name:string,status:string,error:string|null,height:number|null,width:number|null,head_version:number,labelled_pct:number,verified_pct:number,mean_uncertainty:number|null,ingest_status:string|null,ingest_progress:number|null,stats?:any,scanner_position?:number[]|null,pose_provenance?:string|null,pose_score?:number|null,off_grid_points?:number|null,off_grid_fraction?:number|null}} Scan */
/** @typedef {{scan_id:number,version:number,parent_version:number|null,author_id:number|null,source:string,labelled_pixels:number,created_at:string,message:string}} LabelVersion */
/** @typedef {{name:string,kind:"stack"|"channel"|"map"|"ground_truth"|"prediction",channels:string[],png:string|null,npy:string|null}} LayerInfo */
/** @typedef {{id:number,type:string,status:string,progress:number,message:string,payload:any,result:any,error:string|null,project_id:number|null,scan_id:number|null,created_at:string,started_at:string|null,finished_at:string|null}} Job */
/** @typedef {{id:number,project_id:number,version:number,name:string,status:string,metrics:any,members:any[],job_id:number|null,created_at:string}} ModelVersion */
/** @typedef {"annotator"|"curator"} MemberRole */
/** @typedef {{user_id:number,user:string,role:MemberRole,global_role:string,active:boolean,created_at:string}} Member */
/** @typedef {{row0:number,col0:number,row1:number,col1:number}} Region half-open [row0,row1)×[col0,col1); col1 may pass W */
/** @typedef {{id:number,project_id:number,scan_id:number,model_version_id:number|null,region:Region,score:number,status:string,resolution:string|null,assignee_id:number|null,label_version:number|null,note:string,majority_class:number|null}} ReviewItem */

export function getToken() { return localStorage.getItem(TOKEN_KEY); }
/** @param {string|null} t */
export function setToken(t) {
  if (t) localStorage.setItem(TOKEN_KEY, t);
  else localStorage.removeItem(TOKEN_KEY);
}

/** @returns {Record<string,string>} */
export function authHeaders() {
  const t = getToken();
  return t ? { Authorization: `Bearer ${t}` } : {};
}

/**
 * @param {string} path under /api/v1
 * @param {RequestInit & {json?: any}} [init]
 * @returns {Promise<Response>} a 2xx/304 response; ApiError otherwise
 */
export async function request(path, init = {}) {
  const headers = new Headers(init.headers);
  for (const [k, v] of Object.entries(authHeaders())) headers.set(k, v);
  let body = init.body;
  if (init.json !== undefined) {
    headers.set("Content-Type", "application/json");
    body = JSON.stringify(init.json);
  }
  let res;
  try {
    res = await fetch(API + path, { ...init, headers, body });
  } catch (e) {
    throw new OfflineError(`the server is unreachable (${e instanceof Error ? e.message : e})`);
  }
  if (!res.ok && res.status !== 304) {
    let data = null;
    try { data = await res.json(); } catch { /* not JSON */ }
    const retryAfter = res.headers.get("Retry-After");
    if (res.status === 502 || res.status === 503 || res.status === 504) throw new OfflineError(problemText(res.status, data, retryAfter));
    if (res.status === 401 && !path.startsWith("/auth/login")) window.dispatchEvent(new CustomEvent("sl-unauthorized"));
    throw new ApiError(res.status, data, retryAfter);
  }
  return res;
}

/** @template T @param {string} path @param {RequestInit & {json?: any}} [init] @returns {Promise<T>} */
export async function json(path, init) {
  const res = await request(path, init);
  return res.status === 204 ? /** @type {T} */ (/** @type {unknown} */ (null)) : res.json();
}

// -- auth -------------------------------------------------------------------------------------
/** @param {string} username @param {string} password */
export async function login(username, password) {
  const form = new URLSearchParams({ username, password });
  /** @type {{access_token:string}} */
  const tok = await json("/auth/login", { method: "POST", body: form });
  setToken(tok.access_token);
  return tok;
}
export async function logout() {
  try { await request("/auth/logout", { method: "POST" }); } finally { setToken(null); }
}
/** @returns {Promise<{id:number,name:string,role:string}>} */
export const me = () => json("/auth/me");

// -- projects and scans -----------------------------------------------------------------------
/** @returns {Promise<Project[]>} */
export const projects = () => json("/projects");
/** @param {number} id @returns {Promise<Project>} */
export const project = (id) => json(`/projects/${id}`);
/** @param {number} id @param {{description?: string, review_map?: Project["review_map"]}} body @returns {Promise<Project>} */
export const updateProject = (id, body) => json(`/projects/${id}`, { method: "PATCH", json: body });
/** @param {number} projectId @returns {Promise<Scan[]>} */
export const scans = (projectId) => json(`/projects/${projectId}/scans`);

// -- project members --------------------------------------------------------------------------
/** @param {number} projectId @returns {Promise<Member[]>} */
export const members = (projectId) => json(`/projects/${projectId}/members`);
/**
 * Add a member, or change a member's role (curators of the project, admins).
 * @param {number} projectId @param {string} user @param {MemberRole} role @returns {Promise<Member>}
 */
export const addMember = (projectId, user, role) => json(`/projects/${projectId}/members`, { method: "POST", json: { user, role } });
/** Users review items of the project can be assigned to (curators only). @param {number} projectId @returns {Promise<Array<{id:number,name:string,role:string}>>} */
export const assignableUsers = (projectId) => json(`/users/assignable?project_id=${projectId}`);
/** @param {number} projectId @param {string} user a 409 for the last curator */
export const removeMember = (projectId, user) => json(`/projects/${projectId}/members/${encodeURIComponent(user)}`, { method: "DELETE" });
/**
 * The caller's role in a project: "admin" for admins, the member role, or null (not a member).
 * @param {{id:number,role:string}} me @param {Member[]} list @returns {"admin"|MemberRole|null}
 */
export function projectRole(me, list) {
  if (me.role === "admin") return "admin";
  const mine = list.find((m) => m.user_id === me.id);
  return mine ? mine.role : null;
}
/** @param {number} id @returns {Promise<Scan>} */
export const scan = (id) => json(`/scans/${id}`);

// -- layers -----------------------------------------------------------------------------------
/** @param {number} scanId @returns {Promise<LayerInfo[]>} */
export const layers = (scanId) => json(`/scans/${scanId}/layers`);

/**
 * A layer as an image (a rendered stack, feature map or thumbnail).
 * @param {string} url absolute path under the API
 * @returns {Promise<ImageBitmap>}
 */
export async function fetchBitmap(url) {
  const res = await request(url.startsWith(API) ? url.slice(API.length) : url);
  return createImageBitmap(await res.blob(), { colorSpaceConversion: "none", premultiplyAlpha: "none" });
}

/**
 * A small preview of a scan for lists: the server's thumbnail (its first stack, downscaled).
 * @param {number} scanId @param {number} [width] pixels (16–1024)
 * @returns {Promise<ImageBitmap>}
 */
export async function thumbnail(scanId, width = 160) {
  const res = await request(`/scans/${scanId}/thumbnail.png?width=${width}`);
  return createImageBitmap(await res.blob());
}

/** @param {string} url @returns {Promise<import('./npy.js').NpyArray>} */
export async function fetchNpy(url) {
  const res = await request(url.startsWith(API) ? url.slice(API.length) : url);
  return parseNpy(await res.arrayBuffer());
}

// -- labels -----------------------------------------------------------------------------------
/**
 * The scan's current mask with the version it is.
 * @param {number} scanId
 * @returns {Promise<{version:number, etag:string, mask:Uint8Array, height:number, width:number}>}
 */
export async function currentLabels(scanId) {
  const res = await request(`/scans/${scanId}/labels`, { cache: "no-store" });
  const png = await decodeGray8(await res.arrayBuffer());
  return {
    version: Number(res.headers.get("X-Label-Version") || 0),
    etag: res.headers.get("ETag") || "",
    mask: png.data,
    height: png.height,
    width: png.width,
  };
}

/**
 * Save a new label version based on `baseVersion`. A 409 (someone saved first) comes back as an
 * ApiError with status 409 and body.current_version.
 * @param {number} scanId
 * @param {{mask:Uint8Array, verified?:Uint8Array, height:number, width:number, baseVersion:number, tool?:string, activeSeconds?:number, message?:string}} save
 *   verified: H*W, non-zero = a person checked the pixel (omitted: the server keeps the base's)
 * @returns {Promise<LabelVersion>}
 */
export async function saveLabels(scanId, save) {
  const form = new FormData();
  form.append("mask", await encodeGray8(save.mask, save.height, save.width), "mask.png");
  if (save.verified) form.append("verified", await encodeGray8(save.verified, save.height, save.width), "verified.png");
  if (save.tool) form.append("tool", save.tool.slice(0, 32));
  if (save.activeSeconds !== undefined) form.append("active_seconds", String(Math.min(86400, Math.round(save.activeSeconds * 10) / 10)));
  if (save.message) form.append("message", save.message);
  return json(`/scans/${scanId}/labels`, { method: "PUT", body: form, headers: { "If-Match": String(save.baseVersion) } });
}

/** The current verified-pixel mask (1 = a person checked it). @param {number} scanId @returns {Promise<Uint8Array>} */
export async function currentVerified(scanId) {
  const res = await request(`/scans/${scanId}/labels/verified.png`, { cache: "no-store" });
  return (await decodeGray8(await res.arrayBuffer())).data;
}

/** @param {number} scanId @returns {Promise<LabelVersion[]>} */
export const labelVersions = (scanId) => json(`/scans/${scanId}/labels/versions`);

/** @param {number} scanId @param {number} version @returns {Promise<Uint8Array>} */
export async function versionMask(scanId, version) {
  const res = await request(`/scans/${scanId}/labels/versions/${version}/mask.png`);
  return (await decodeGray8(await res.arrayBuffer())).data;
}

// -- review queue -----------------------------------------------------------------------------
/**
 * One page of the queue and how many items match the filters in all (X-Total-Count).
 * @param {{project_id?:number|null, scan_id?:number|null, status?:string|null, class_id?:number|null, mine?:boolean, limit?:number}} [filters]
 * @returns {Promise<{items: ReviewItem[], total: number}>}
 */
export async function reviewPage(filters = {}) {
  const res = await request(`/review?${reviewQuery(filters)}`);
  const items = await res.json();
  return { items, total: Number(res.headers.get("X-Total-Count") ?? items.length) };
}
/** @param {Record<string, unknown>} filters */
function reviewQuery(filters) {
  const q = new URLSearchParams({ sort: "-score" });
  for (const [k, v] of Object.entries(filters)) if (v !== null && v !== undefined && v !== "" && v !== false) q.set(k, String(v));
  return q;
}
/** @param {number} itemId @returns {Promise<ReviewItem>} */
export const claimReview = (itemId) => json(`/review/${itemId}/claim`, { method: "POST" });
/** @param {number} itemId @returns {Promise<ReviewItem>} */
export const releaseReview = (itemId) => json(`/review/${itemId}/release`, { method: "POST" });
/**
 * Close an item. accept_pseudo (with "accepted") saves the pseudo-label in the region as a new
 * label version based on `baseVersion` (If-Match).
 * @param {number} itemId
 * @param {{resolution:"accepted"|"corrected"|"skipped", label_version?:number|null, accept_pseudo?:boolean, note?:string}} body
 * @param {number} [baseVersion]
 * @returns {Promise<ReviewItem>}
 */
export const resolveReview = (itemId, body, baseVersion) => json(`/review/${itemId}/resolve`, {
  method: "POST", json: body, headers: baseVersion === undefined ? {} : { "If-Match": String(baseVersion) },
});
/** @param {number} itemId @param {number|null} userId @returns {Promise<ReviewItem>} */
export const assignReview = (itemId, userId) => json(`/review/${itemId}/assign`, { method: "POST", json: { user_id: userId } });

// -- jobs and models --------------------------------------------------------------------------
/** @param {Record<string, string|number>} [filters] @returns {Promise<Job[]>} */
export function jobs(filters = {}) {
  const q = new URLSearchParams(Object.entries(filters).map(([k, v]) => [k, String(v)]));
  return json(`/jobs?${q}`);
}
/** @param {any} body {type, payload} @returns {Promise<Job>} */
export const submitJob = (body) => json("/jobs", { method: "POST", json: body });
/** @param {number} id @returns {Promise<Job>} */
export const cancelJob = (id) => json(`/jobs/${id}/cancel`, { method: "POST" });
/** @param {number} id */
export const jobEventsUrl = (id) => `${API}/jobs/${id}/events`;
/** @param {number} projectId @returns {Promise<ModelVersion[]>} */
export const models = (projectId) => json(`/projects/${projectId}/models`);
/** @param {number} id @returns {Promise<ModelVersion>} */
export const promoteModel = (id) => json(`/models/${id}/promote`, { method: "POST" });
/** @param {number} id @returns {Promise<ModelVersion>} */
export const retireModel = (id) => json(`/models/${id}/retire`, { method: "POST" });
