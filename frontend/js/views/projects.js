// @ts-check
/**
 * Projects and their scans: progress per scan (labelled %, verified %, mean uncertainty), a
 * thumbnail, the ingest state while a scan is being processed (refreshed until it is ready); the
 * project's members (managed by its curators).
 */

import * as api from "../api.js";
import { errorText, h, progressBar } from "../dom.js";
import { setViewShortcuts } from "../keys.js";
import { membersPanel } from "./members.js";

const CURRENT_PROJECT = "spherelabel.project";

/** @returns {number|null} the project last opened */
export function currentProject() {
  const v = localStorage.getItem(CURRENT_PROJECT);
  return v ? Number(v) : null;
}
/** @param {number} id */
export function rememberProject(id) { localStorage.setItem(CURRENT_PROJECT, String(id)); }

/**
 * A project picker for the views that work on one project (review, jobs).
 * @param {api.Project[]} list @param {number|null} selected @param {(id:number)=>void} onPick
 */
export function projectPicker(list, selected, onPick) {
  const sel = h("select", { id: "project-picker", "aria-label": "Project", title: "Project",
    onchange: () => onPick(Number(sel.value)) },
  ...list.map((p) => h("option", { value: p.id, selected: p.id === selected }, p.name)));
  return sel;
}

/** @param {api.ClassInfo[]} classes */
function swatches(classes) {
  return h("span", { class: "swatches" }, ...classes.map((c) => h("i", { style: `background:${c.color}`, title: `${c.id}: ${c.name}` })));
}

/** @param {number} scanId @param {HTMLElement} holder */
async function loadThumbnail(scanId, holder) {
  try {
    const bmp = await api.thumbnail(scanId);
    const c = h("canvas", { width: bmp.width, height: bmp.height, class: "thumb", "aria-hidden": "true" });
    /** @type {CanvasRenderingContext2D} */ (c.getContext("2d")).drawImage(bmp, 0, 0);
    holder.replaceChildren(c);
  } catch {
    holder.replaceChildren(h("span", { class: "thumb none" }, "no preview"));
  }
}

/** @param {api.Scan} s */
function statusCell(s) {
  if (s.status === "ready") return h("span", { class: "status ready" }, "ready");
  if (s.status === "failed") {
    return h("div", {}, h("span", { class: "status failed", title: s.error || "" }, "failed"),
      s.error ? h("div", { class: "error small scan-error" }, s.error.split("\n").slice(-1)[0].slice(0, 300)) : null);
  }
  const pct = 100 * (s.ingest_progress || 0);
  return h("div", {}, h("span", { class: `status ${s.status}` }, s.status), progressBar(pct, "ingest"));
}

/** @param {HTMLElement} root @param {{id: number|null}} params */
export async function mount(root, { id }) {
  const list = await api.projects();
  const projectId = id ?? currentProject() ?? (list[0] ? list[0].id : null);
  const proj = list.find((p) => p.id === projectId) || null;
  if (proj) rememberProject(proj.id);
  /** @type {number|undefined} */
  let timer;
  const thumbs = new Map();

  const cards = h("ul", { class: "project-list", "aria-label": "Projects" }, ...list.map((p) =>
    h("li", { class: p.id === projectId ? "card selected" : "card" },
      h("a", { href: `#/projects/${p.id}`, "data-project": p.id },
        h("strong", {}, p.name),
        h("span", { class: "muted" }, ` ${p.scan_count} scan${p.scan_count === 1 ? "" : "s"} · ${p.schema_name} · ${p.shape[0]}×${p.shape[1]}`)),
      swatches(p.classes))));
  const table = h("tbody");
  const section = h("section", { class: "scans" });
  root.append(h("div", { class: "page projects-page" },
    h("aside", {}, h("h2", {}, "Projects"), list.length ? cards : h("p", { class: "muted" }, "No projects yet: create one through the API or `spherelabel demo`, or ask a project's curator to add you.")),
    section));
  if (!proj) return;

  section.append(...[
    h("header", { class: "section-head" }, h("h2", {}, proj.name),
      h("a", { class: "button", href: `#/review/${proj.id}`, title: "The uncertainty review queue of this project" }, "Review queue"),
      h("a", { class: "button", href: `#/jobs/${proj.id}`, title: "Jobs and model versions" }, "Jobs & models")),
    proj.description ? h("p", { class: "muted" }, proj.description) : null,
    h("table", { class: "scan-table" },
      h("thead", {}, h("tr", {}, h("th", {}, ""), h("th", {}, "Scan"), h("th", {}, "Status"), h("th", {}, "Labelled"),
        h("th", {}, "Verified"), h("th", { title: "Mean mutual information of the latest prediction" }, "Mean uncertainty"),
        h("th", {}, "Version"))),
      table),
    membersPanel(proj, await api.me())].filter((x) => x !== null));

  async function refresh() {
    /** @type {api.Scan[]} */
    let scans;
    try { scans = await api.scans(/** @type {api.Project} */ (proj).id); } catch (e) {
      table.replaceChildren(h("tr", {}, h("td", { colspan: 7, class: "error" }, errorText(e))));
      return;
    }
    table.replaceChildren(...scans.map((s) => {
      let holder = thumbs.get(s.id);
      if (!holder) {
        holder = h("div", { class: "thumb-holder" });
        thumbs.set(s.id, holder);
        if (s.status === "ready") loadThumbnail(s.id, holder);
      }
      const open = s.status === "ready"
        ? h("a", { href: `#/scan/${s.id}`, "data-scan": s.id, title: `Annotate ${s.name}` }, s.name)
        : h("span", {}, s.name);
      return h("tr", { "data-scan-row": s.id },
        h("td", {}, holder), h("td", {}, open, s.height ? h("div", { class: "muted small" }, `${s.height}×${s.width}`) : null),
        h("td", {}, statusCell(s)),
        h("td", {}, progressBar(s.labelled_pct, "labelled")), h("td", {}, progressBar(s.verified_pct, "verified", "verified")),
        h("td", { class: "num" }, s.mean_uncertainty === null ? "—" : s.mean_uncertainty.toFixed(3)),
        h("td", { class: "num" }, s.head_version ? `v${s.head_version}` : "—"));
    }));
    if (!scans.length) table.append(h("tr", {}, h("td", { colspan: 7, class: "muted" }, "No scans: upload one (POST /api/v1/projects/{id}/scans).")));
    const busy = scans.some((s) => s.status === "queued" || s.status === "processing");
    clearTimeout(timer);
    timer = window.setTimeout(refresh, busy ? 2000 : 15000);
  }
  await refresh();
  setViewShortcuts([
    { keys: ["r"], label: "Refresh the scan list", group: "Projects", run: () => refresh() },
  ]);
  return { unmount: () => clearTimeout(timer) };
}
