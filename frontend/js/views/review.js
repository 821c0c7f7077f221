// @ts-check
/**
 * The review queue: regions where the ensemble is most uncertain, across the project's scans,
 * highest score first, each with crops (base map, pseudo-label, and the project's review map:
 * mutual information or predictive entropy); filters by
 * scan, class (the region's majority pseudo-label) and status; accept / correct (opens the annotate
 * view on the region) / skip / assign; driven by the keyboard (J/K to move, A/C/S/G to act).
 */

import * as api from "../api.js";
import { errorText, h, toast } from "../dom.js";
import { setViewShortcuts, tip } from "../keys.js";
import { ScanLayers } from "../annotate/layers.js";
import { packPalette } from "../renderer.js";
import { colormapLut, robustMax } from "../colormap.js";
import { currentProject, projectPicker, rememberProject } from "./projects.js";

const CROP_W = 168;
/** Items fetched per page of the queue (the count above it is the real total). */
const PAGE = 200;

/**
 * "Regions ranked by …": for curators a choice of the project's review map (PATCH the project;
 * it applies from the next prediction), for annotators the plain sentence.
 * @param {api.Project} project @param {{long: string}} current @param {boolean} curator
 */
function reviewMapLine(project, current, curator) {
  const line = h("p", { class: "muted small", id: "review-map" });
  if (!curator) {
    line.append(`Regions ranked by ${current.long} (the project's review map).`);
    return line;
  }
  const select = h("select", { id: "review-map-select", "aria-label": "Review map" },
    ...Object.entries(REVIEW_MAPS).map(([value, m]) => h("option", { value, selected: value === project.review_map }, m.long)));
  select.addEventListener("change", async () => {
    const value = /** @type {api.Project["review_map"]} */ (/** @type {HTMLSelectElement} */ (select).value);
    try {
      const saved = await api.updateProject(project.id, { review_map: value });
      project.review_map = saved.review_map;
      toast(`Review map: ${REVIEW_MAPS[saved.review_map].long}, from the next prediction (retrain or predict)`);
    } catch (e) {
      /** @type {HTMLSelectElement} */ (select).value = project.review_map;
      toast(errorText(e), "error");
    }
  });
  line.append("Regions ranked by ", select, " (the project's review map; a change applies from the next prediction).");
  return line;
}

/**
 * Scan data for crops, loaded once per scan; ``unc`` is the review map's array.
 * @typedef {{layers: ScanLayers, base: ImageBitmap|null, unc: Float32Array|null, uncMax: number}} CropSource
 */

/** What each review map is called in the view (the project's ``review_map``). */
const REVIEW_MAPS = {
  mutual_info: { field: /** @type {const} */ ("mi"), short: "MI", long: "mutual information" },
  entropy: { field: /** @type {const} */ ("entropy"), short: "entropy", long: "predictive entropy" },
};

/**
 * Draw a region of a grid-sized array into a crop canvas (columns wrap).
 * @param {HTMLCanvasElement} canvas @param {api.Region} r @param {number} W
 * @param {(i: number) => number} colourAt packed RGBA of grid pixel i
 */
function cropFromArray(canvas, r, W, colourAt) {
  const rw = r.col1 - r.col0, rh = r.row1 - r.row0;
  const small = new OffscreenCanvas(rw, rh);
  const sctx = /** @type {OffscreenCanvasRenderingContext2D} */ (small.getContext("2d"));
  const img = sctx.createImageData(rw, rh);
  const out = new Uint32Array(img.data.buffer);
  for (let y = 0; y < rh; y++) for (let x = 0; x < rw; x++) out[y * rw + x] = colourAt((r.row0 + y) * W + ((r.col0 + x) % W));
  sctx.putImageData(img, 0, 0);
  const ctx = /** @type {CanvasRenderingContext2D} */ (canvas.getContext("2d"));
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(small, 0, 0, canvas.width, canvas.height);
}

/** @param {HTMLCanvasElement} canvas @param {api.Region} r @param {ImageBitmap} bmp */
function cropFromBitmap(canvas, r, bmp) {
  const W = bmp.width, rw = r.col1 - r.col0, rh = r.row1 - r.row0;
  const ctx = /** @type {CanvasRenderingContext2D} */ (canvas.getContext("2d"));
  ctx.imageSmoothingEnabled = false;
  const k = canvas.width / rw;
  const c0 = r.col0 % W;
  const first = Math.min(rw, W - c0);
  ctx.drawImage(bmp, c0, r.row0, first, rh, 0, 0, first * k, canvas.height);
  if (first < rw) ctx.drawImage(bmp, 0, r.row0, rw - first, rh, first * k, 0, (rw - first) * k, canvas.height);
}

/** @param {HTMLElement} root @param {{id: number|null}} params */
export async function mount(root, { id }) {
  const projects = await api.projects();
  const projectId = id ?? currentProject() ?? (projects[0] ? projects[0].id : null);
  const project = projects.find((p) => p.id === projectId);
  if (!project) {
    root.append(h("div", { class: "page" }, h("h2", {}, "Review queue"), h("p", { class: "muted" }, "No project yet.")));
    return;
  }
  rememberProject(project.id);
  const [scans, me, members] = await Promise.all([api.scans(project.id), api.me(), api.members(project.id)]);
  const role = api.projectRole(me, members);  // the role in this project decides
  const curator = role === "curator" || role === "admin";
  /** @type {Array<{id:number,name:string}>} who the server lets items be assigned to */
  const people = curator ? await api.assignableUsers(project.id) : [];
  const scanById = new Map(scans.map((s) => [s.id, s]));
  const classes = project.classes;
  const reviewMap = REVIEW_MAPS[project.review_map] ?? REVIEW_MAPS.mutual_info;
  const palette = packPalette(classes);
  const className = (/** @type {number|null} */ v) => v === null ? "—" : (classes.find((c) => c.id === v)?.name ?? `class ${v}`);
  /** @type {Map<number, Promise<CropSource>>} */
  const sources = new Map();

  const scanFilter = h("select", { id: "filter-scan", "aria-label": "Scan" }, h("option", { value: "" }, "all scans"),
    ...scans.map((s) => h("option", { value: s.id }, s.name)));
  const classFilter = h("select", { id: "filter-class", "aria-label": "Class" }, h("option", { value: "" }, "all classes"),
    ...classes.map((c) => h("option", { value: c.id }, c.name)));
  const statusFilter = h("select", { id: "filter-status", "aria-label": "Status" },
    ...["open", "claimed", "resolved", ""].map((s) => h("option", { value: s, selected: s === "open" }, s || "any status")));
  const mineFilter = h("input", { id: "filter-mine", type: "checkbox" });
  const list = h("ol", { id: "review-list", class: "review-list", "aria-label": "Review items" });
  const count = h("span", { class: "muted", id: "review-count" });
  root.append(h("div", { class: "page review-page" },
    h("header", { class: "section-head" }, h("h2", {}, "Review queue"),
      projectPicker(projects, project.id, (pid) => { location.hash = `#/review/${pid}`; }), count),
    h("div", { class: "filters" }, scanFilter, classFilter, statusFilter, h("label", {}, mineFilter, " assigned to me"),
      h("button", { class: "ghost", title: tip("Refresh", ["r"]), onclick: () => refresh() }, "Refresh")),
    reviewMapLine(project, reviewMap, curator),
    h("p", { class: "muted small" }, "J / K or ↓ / ↑ move · A accept the pseudo-label · C correct in the annotate view · S skip · G assign · ? all keys"),
    list));

  /** @type {api.ReviewItem[]} */
  let items = [];
  let total = 0;
  let selected = 0;

  /** @param {number} scanId @returns {Promise<CropSource>} */
  function source(scanId) {
    let p = sources.get(scanId);
    if (!p) {
      const s = scanById.get(scanId);
      p = (async () => {
        if (!s || !s.height || !s.width) throw new Error("scan not ready");
        const layers = await ScanLayers.open(scanId, s.height, s.width);
        const [base] = await Promise.all([
          layers.bases.length ? layers.base(layers.bases[0].name) : Promise.resolve(null),
          layers.loadArrays(["pseudo", reviewMap.field]),
        ]);
        const unc = layers[reviewMap.field];
        return { layers, base, unc, uncMax: unc ? robustMax(unc) : 1 };
      })();
      sources.set(scanId, p);
    }
    return p;
  }

  /** @param {api.ReviewItem} item @param {HTMLElement} holder */
  async function drawCrops(item, holder) {
    const r = item.region;
    const rw = r.col1 - r.col0, rh = r.row1 - r.row0;
    const ch = Math.max(8, Math.round(CROP_W * rh / rw));
    /** @param {string} label */
    const canvas = (label) => h("canvas", { width: CROP_W, height: ch, title: label, "aria-label": label });
    const base = canvas("base map"), pseudo = canvas("pseudo-label"), unc = canvas(reviewMap.long);
    holder.replaceChildren(h("figure", {}, base, h("figcaption", {}, "base")), h("figure", {}, pseudo, h("figcaption", {}, "pseudo-label")),
      h("figure", {}, unc, h("figcaption", {}, reviewMap.short)));
    try {
      const src = await source(item.scan_id);
      const W = src.layers.width;
      if (src.base) cropFromBitmap(base, r, src.base);
      const p = src.layers.pseudo;
      if (p) {
        cropFromArray(pseudo, r, W, (i) => palette[p[i]] | 0xff000000);
      }
      const m = src.unc;
      if (m) {
        const lut = colormapLut(localStorage.getItem("spherelabel.colourblind") === "1" ? "cividis" : "inferno", false);
        const k = 255 / src.uncMax;
        cropFromArray(unc, r, W, (i) => lut[Math.max(0, Math.min(255, Math.round(m[i] * k)))]);
      }
    } catch (e) {
      holder.append(h("p", { class: "error small" }, errorText(e)));
    }
  }

  function render() {
    selected = Math.min(selected, Math.max(0, items.length - 1));
    // the filters' real total (the server filters by class too), not the page's length
    count.textContent = `${total} item${total === 1 ? "" : "s"}` + (total > items.length ? ` (the ${items.length} most uncertain shown)` : "");
    list.replaceChildren(...items.map((item, k) => {
      const s = scanById.get(item.scan_id);
      const crops = h("div", { class: "crops" });
      const majority = h("span", { class: "muted small" }, `pseudo-label: ${className(item.majority_class)}`);
      drawCrops(item, crops);
      const assign = people.length
        ? h("select", { class: "assign", "aria-label": "Assign to", title: tip("Assign to someone", ["g"]),
          onchange: (/** @type {Event} */ e) => act("assign", item, Number(/** @type {HTMLSelectElement} */ (e.target).value) || null) },
        h("option", { value: "" }, "assign…"), ...people.map((u) => h("option", { value: u.id, selected: u.id === item.assignee_id }, u.name)))
        : null;
      const r = item.region;
      return h("li", { class: k === selected ? "item selected" : "item", "data-item": item.id, tabindex: -1,
        onclick: () => { selected = k; highlight(); } },
      crops,
      h("div", { class: "meta" },
        h("strong", {}, `score ${item.score.toFixed(3)}`),
        h("span", {}, s ? s.name : `scan ${item.scan_id}`),
        h("span", { class: "muted small" }, `rows ${r.row0}–${r.row1}, cols ${r.col0}–${r.col1}`),
        h("span", { class: `status ${item.status}` }, item.resolution ? `${item.status}: ${item.resolution}` : item.status),
        item.note ? h("span", { class: "muted small note" }, `note: ${item.note}`) : null,
        majority),
      h("div", { class: "actions" },
        h("button", { class: "primary", "data-action": "accept", title: tip("Accept the pseudo-label in this region", ["a"]), onclick: () => act("accept", item) }, "Accept"),
        h("button", { "data-action": "correct", title: tip("Correct it in the annotate view", ["c"]), onclick: () => act("correct", item) }, "Correct"),
        h("button", { "data-action": "skip", title: tip("Skip", ["s"]), onclick: () => act("skip", item) }, "Skip"),
        assign));
    }));
    if (!items.length) list.append(h("li", { class: "muted" }, "Nothing to review with these filters."));
  }

  function highlight() {
    list.querySelectorAll("li.item").forEach((el, k) => el.classList.toggle("selected", k === selected));
    const el = /** @type {HTMLElement|undefined} */ (list.querySelectorAll("li.item")[selected]);
    if (el) el.scrollIntoView({ block: "nearest" });
  }

  async function refresh() {
    try {
      ({ items, total } = await api.reviewPage({
        project_id: project?.id, scan_id: scanFilter.value ? Number(scanFilter.value) : null,
        status: statusFilter.value || null, class_id: classFilter.value ? Number(classFilter.value) : null,
        mine: mineFilter.checked, limit: PAGE,
      }));
    } catch (e) {
      list.replaceChildren(h("li", { class: "error" }, errorText(e)));
      return;
    }
    render();
  }

  /**
   * @param {"accept"|"correct"|"skip"|"assign"} action
   * @param {api.ReviewItem} item
   * @param {number|null} [userId]
   */
  async function act(action, item, userId = null) {
    try {
      if (action === "assign") {
        await api.assignReview(item.id, userId);
        toast(userId ? "Assigned" : "Unassigned");
        return refresh();
      }
      /** @type {string|null} */
      let note = "";
      if (action === "skip") {
        note = window.prompt("Skip this region: a note for the others (why it is not worth labelling)", "");
        if (note === null) return;  // cancelled
      }
      if (item.status === "open" && !(curator && action === "skip")) await api.claimReview(item.id);
      if (action === "correct") {
        const r = item.region;
        location.hash = `#/scan/${item.scan_id}?review=${item.id}&r0=${r.row0}&c0=${r.col0}&r1=${r.row1}&c1=${r.col1}`;
        return;
      }
      if (action === "skip") await api.resolveReview(item.id, { resolution: "skipped", ...(note.trim() ? { note: note.trim().slice(0, 2000) } : {}) });
      else await acceptItem(item);
      toast(action === "accept" ? "Accepted: the pseudo-label is saved in the region" : "Skipped");
      await refresh();
    } catch (e) {
      toast(errorText(e), "error");
    }
  }

  /** Accept with the pseudo-label saved, based on the scan's head version (retried once if it moved). @param {api.ReviewItem} item */
  async function acceptItem(item) {
    for (let attempt = 0; ; attempt++) {
      const s = await api.scan(item.scan_id);
      try {
        return await api.resolveReview(item.id, { resolution: "accepted", accept_pseudo: true }, s.head_version);
      } catch (e) {
        if (!(e instanceof api.ApiError && e.status === 409 && e.code === "stale_version") || attempt > 0) throw e;
      }
    }
  }

  const current = () => items[selected];
  for (const f of [scanFilter, classFilter, statusFilter, mineFilter]) f.addEventListener("change", () => { selected = 0; refresh(); });
  setViewShortcuts([
    { keys: ["j", "arrowdown"], label: "Next item", group: "Review", run: () => { selected = Math.min(items.length - 1, selected + 1); highlight(); } },
    { keys: ["k", "arrowup"], label: "Previous item", group: "Review", run: () => { selected = Math.max(0, selected - 1); highlight(); } },
    { keys: ["a"], label: "Accept the pseudo-label in the region", group: "Review", run: () => { const it = current(); if (it) act("accept", it); } },
    { keys: ["c", "enter"], label: "Correct: open the region in the annotate view", group: "Review", run: () => { const it = current(); if (it) act("correct", it); } },
    { keys: ["s"], label: "Skip", group: "Review", run: () => { const it = current(); if (it) act("skip", it); } },
    { keys: ["g"], label: "Assign (focus the assignee list)", group: "Review", run: () => {
      const el = /** @type {HTMLSelectElement|null} */ (list.querySelectorAll("li.item")[selected]?.querySelector("select.assign"));
      if (el) el.focus(); else toast("Assigning needs the curator role in this project");
    } },
    { keys: ["r"], label: "Refresh", group: "Review", run: () => refresh() },
  ]);
  await refresh();
}
