// @ts-check
/**
 * The app shell: a hash router (#/login, #/projects[/id], #/scan/id, #/review[/project],
 * #/jobs[/project]), the logged-in user, the help overlay and the global shortcuts.
 */

import * as api from "./api.js";
import { dispatchKey, renderHelp, setGlobalShortcuts, setViewShortcuts } from "./keys.js";
import { errorText, h, toast } from "./dom.js";

/** @typedef {{unmount?: () => void}} Mounted */
/** @typedef {(root: HTMLElement, params: {id: number|null, query: URLSearchParams}) => Promise<Mounted|void>|Mounted|void} ViewMount */

/** @type {Record<string, () => Promise<{mount: ViewMount}>>} loaded on first use */
const VIEWS = {
  login: () => import("./views/login.js"),
  projects: () => import("./views/projects.js"),
  scan: () => import("./views/annotate.js"),
  review: () => import("./views/review.js"),
  jobs: () => import("./views/jobs.js"),
};

const root = /** @type {HTMLElement} */ (document.getElementById("view"));
const help = /** @type {HTMLElement} */ (document.getElementById("help"));
/** @type {Mounted|null} */
let current = null;
let routeSeq = 0;

/** @returns {{name: string, id: number|null, query: URLSearchParams}} */
function parseHash() {
  const raw = location.hash.replace(/^#\/?/, "");
  const [path, qs] = raw.split("?");
  const [name, id] = path.split("/");
  return { name: name || "projects", id: id ? Number(id) : null, query: new URLSearchParams(qs || "") };
}

/** @param {string} hash */
export function navigate(hash) { location.hash = hash; }

function toggleHelp(/** @type {boolean} */ show = help.hidden) {
  if (show) renderHelp(/** @type {HTMLElement} */ (document.getElementById("help-body")));
  help.hidden = !show;
}

async function route() {
  const seq = ++routeSeq;
  /** @type {any} */ (window).__routeStart = performance.now(); // views time themselves from here
  let { name, id, query } = parseHash();
  if (!VIEWS[name]) name = "projects";
  const loggedIn = !!api.getToken();
  if (!loggedIn && name !== "login") {
    navigate(`#/login?next=${encodeURIComponent(location.hash || "#/projects")}`);
    return;
  }
  if (current && current.unmount) current.unmount();
  current = null;
  setViewShortcuts([]);
  toggleHelp(false);
  const top = /** @type {HTMLElement} */ (document.getElementById("topbar"));
  top.hidden = name === "login";
  for (const a of document.querySelectorAll("[data-nav]")) a.classList.toggle("active", a.getAttribute("data-nav") === name);
  root.replaceChildren(h("p", { class: "muted loading" }, "Loading…"));
  root.dataset.view = "";
  try {
    const mod = await VIEWS[name]();
    if (seq !== routeSeq) return;
    root.replaceChildren();
    const mounted = await mod.mount(root, { id, query });
    if (seq !== routeSeq) { if (mounted && mounted.unmount) mounted.unmount(); return; }
    current = mounted || null;
    root.dataset.view = name === "scan" ? "annotate" : name;
  } catch (e) {
    if (seq !== routeSeq) return;
    if (e instanceof api.ApiError && e.status === 401) return;  // handled by sl-unauthorized
    root.replaceChildren(h("div", { class: "error-page" }, h("h2", {}, "Could not open this page"), h("p", {}, errorText(e)),
      h("p", {}, h("a", { href: "#/projects" }, "Back to projects"))));
    root.dataset.view = "error";
  }
}

async function showUser() {
  const who = /** @type {HTMLElement} */ (document.getElementById("whoami"));
  if (!api.getToken()) { who.textContent = ""; return; }
  try {
    const u = await api.me();
    who.textContent = `${u.name} (${u.role})`;
    document.body.dataset.role = u.role;
  } catch { who.textContent = ""; }
}

setGlobalShortcuts([
  { keys: ["?"], label: "Show / hide this help", group: "General", run: () => toggleHelp() },
  { keys: ["escape"], label: "Close the help / cancel", group: "General", run: () => toggleHelp(false) },
]);

window.addEventListener("keydown", (e) => {
  if (!help.hidden && (e.key === "Escape" || e.key === "?")) { e.preventDefault(); toggleHelp(false); return; }
  dispatchKey(e);
});
help.addEventListener("click", (e) => { if (e.target === help) toggleHelp(false); });
/** @type {HTMLElement} */ (document.getElementById("help-button")).addEventListener("click", () => toggleHelp());
/** @type {HTMLElement} */ (document.getElementById("logout")).addEventListener("click", async () => {
  try { await api.logout(); } catch { api.setToken(null); }
  navigate("#/login");
});
window.addEventListener("sl-unauthorized", () => {
  api.setToken(null);
  toast("Your session ended: log in again.", "error");
  navigate(`#/login?next=${encodeURIComponent(location.hash)}`);
});
window.addEventListener("sl-login", () => { showUser(); });
window.addEventListener("hashchange", route);
showUser();
route();
