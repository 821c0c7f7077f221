// @ts-check
/**
 * Jobs and model versions of a project: start a retrain (or a prediction), watch progress live
 * (Server-Sent Events read through fetch, so the bearer token goes in a header), cancel, and
 * promote / retire model versions.
 */

import * as api from "../api.js";
import { errorText, h, progressBar, toast } from "../dom.js";
import { setViewShortcuts, tip } from "../keys.js";
import { streamEvents } from "../sse.js";
import { currentProject, projectPicker, rememberProject } from "./projects.js";

const MAX_STREAMS = 3; // browsers allow ~6 connections per host over HTTP/1.1: leave room for the rest
const FINISHED = new Set(["succeeded", "failed", "cancelled"]);

/** @param {string|null} iso */
const when = (iso) => (iso ? new Date(iso).toLocaleString() : "—");

/** @param {any} metrics */
function metricText(metrics) {
  if (!metrics || typeof metrics !== "object") return "—";
  // a model version keeps its validation scores under "val" and the decisive one as "val_miou"
  const val = metrics.val && typeof metrics.val === "object" ? metrics.val : {};
  const flat = { ...val, ...metrics, miou: metrics.val_miou ?? metrics.miou ?? val.miou };
  const names = [["miou", "mIoU"], ["oacc", "oAcc"], ["macc", "mAcc"], ["auprc_mi", "AUPRC MI"], ["ece", "ECE"]];
  const shown = names.filter(([k]) => typeof flat[k] === "number");
  return shown.length ? shown.map(([k, label]) => `${label} ${Number(flat[k]).toFixed(3)}`).join(" · ") : "—";
}

/** @param {HTMLElement} root @param {{id: number|null}} params */
export async function mount(root, { id }) {
  const projects = await api.projects();
  const projectId = id ?? currentProject() ?? (projects[0] ? projects[0].id : null);
  const project = projects.find((p) => p.id === projectId);
  if (!project) {
    root.append(h("div", { class: "page" }, h("h2", {}, "Jobs & models"), h("p", { class: "muted" }, "No project yet.")));
    return;
  }
  rememberProject(project.id);
  const abort = new AbortController();
  /** @type {Map<number, HTMLTableRowElement>} */
  const rows = new Map();
  /** @type {Set<number>} jobs with an open event stream */
  const streaming = new Set();
  /** @type {number|undefined} */
  let pollTimer;

  const members = h("input", { id: "train-members", type: "number", min: 1, max: 32, value: 3, title: "Ensemble members" });
  const epochs = h("input", { id: "train-epochs", type: "number", min: 1, max: 10000, value: 5, title: "Epochs (a CPU worker: 2-5; early stopping ends sooner)" });
  /** The base choices before the versions: "" fine-tunes the active version (a train job's default warm start). */
  const baseChoices = () => [h("option", { value: "" }, "fine-tune the active version"), h("option", { value: "scratch" }, "from scratch")];
  const baseModel = h("select", { id: "train-base", title: "Fine-tune a version (members that fit start from its weights) or start from scratch" }, ...baseChoices());
  const jobsBody = h("tbody", { id: "jobs-body" });
  const modelsBody = h("tbody", { id: "models-body" });
  const form = h("form", { class: "train-form", id: "train-form", onsubmit: (/** @type {Event} */ e) => { e.preventDefault(); startTrain(); } },
    h("h3", {}, "Retrain the ensemble"),
    h("label", {}, "Members ", members), h("label", {}, "Epochs ", epochs), h("label", {}, "Base ", baseModel),
    h("button", { id: "start-train", class: "primary", type: "submit", title: tip("Start a retrain on every labelled scan", ["t"]) }, "Start retrain"),
    h("button", { id: "start-predict", type: "button", title: tip("Predict every ready scan with the active model", ["p"]), onclick: () => startPredict() }, "Run prediction"));

  root.append(h("div", { class: "page jobs-page" },
    h("header", { class: "section-head" }, h("h2", {}, "Jobs & models"),
      projectPicker(projects, project.id, (pid) => { location.hash = `#/jobs/${pid}`; })),
    form,
    h("h3", {}, "Model versions"),
    h("table", { class: "models" }, h("thead", {}, h("tr", {}, ...["Version", "Name", "Status", "Metrics", "Members", "Created", ""].map((t) => h("th", {}, t)))), modelsBody),
    h("h3", {}, "Jobs"),
    h("table", { class: "jobs" }, h("thead", {}, h("tr", {}, ...["#", "Type", "Status", "Progress", "Message", "Created", ""].map((t) => h("th", {}, t)))), jobsBody)));

  /** @param {api.Job} j */
  function jobRow(j) {
    const cancel = FINISHED.has(j.status) ? null
      : h("button", { class: "ghost", "data-cancel": j.id, title: "Cancel this job", onclick: async () => {
        try { update(await api.cancelJob(j.id)); } catch (e) { toast(errorText(e), "error"); }
      } }, "Cancel");
    const tr = h("tr", { "data-job": j.id, "data-status": j.status },
      h("td", {}, String(j.id)), h("td", {}, j.type), h("td", {}, h("span", { class: `status ${j.status}` }, j.status)),
      h("td", {}, progressBar(100 * j.progress, "progress"), eta(j)),
      h("td", { class: "message", title: j.error || "" }, j.error ? j.error.split("\n").slice(-1)[0] : j.message),
      h("td", { class: "small" }, when(j.created_at)), h("td", {}, cancel));
    return tr;
  }

  /** "~3 min left" for a running job from its pace so far (nothing before 2 % or a start). @param {api.Job} j */
  function eta(j) {
    if (j.status !== "running" || !j.started_at || j.progress < 0.02 || j.progress >= 1) return null;
    const elapsed = (Date.now() - Date.parse(j.started_at)) / 1000;
    const left = elapsed * (1 - j.progress) / j.progress;
    if (!(left > 0) || !Number.isFinite(left)) return null;
    const text = left < 90 ? `${Math.max(1, Math.round(left))} s` : left < 5400 ? `${Math.round(left / 60)} min` : `${(left / 3600).toFixed(1)} h`;
    return h("span", { class: "eta muted small", title: "at the pace so far" }, `~${text} left`);
  }

  /** @param {api.Job} j */
  function update(j) {
    const old = rows.get(j.id);
    const tr = jobRow(j);
    rows.set(j.id, tr);
    if (old) old.replaceWith(tr);
    else jobsBody.prepend(tr);
    if (!FINISHED.has(j.status)) watch(j.id);
  }

  /** Follow a job over its event stream (or by polling when enough streams are open). @param {number} jobId */
  function watch(jobId) {
    if (streaming.has(jobId) || streaming.size >= MAX_STREAMS) return;
    streaming.add(jobId);
    streamEvents(api.jobEventsUrl(jobId), api.authHeaders(), (msg) => {
      try { update(JSON.parse(msg.data)); } catch { /* a keep-alive or malformed event */ }
      if (msg.event === "end") loadModels();
    }, abort.signal).catch(() => { /* aborted or dropped: the poll below picks it up */ })
      .finally(() => { streaming.delete(jobId); });
  }

  async function loadJobs() {
    try {
      const list = await api.jobs({ project_id: /** @type {api.Project} */ (project).id, limit: 100 });
      jobsBody.replaceChildren();
      rows.clear();
      for (const j of list.slice().reverse()) update(j);
      if (!list.length) jobsBody.append(h("tr", {}, h("td", { colspan: 7, class: "muted" }, "No jobs yet.")));
    } catch (e) { jobsBody.replaceChildren(h("tr", {}, h("td", { colspan: 7, class: "error" }, errorText(e)))); }
  }

  async function loadModels() {
    try {
      const list = await api.models(/** @type {api.Project} */ (project).id);
      const chosen = baseModel.value;
      baseModel.replaceChildren(...baseChoices(),
        ...list.map((m) => h("option", { value: m.id, selected: String(m.id) === chosen }, `fine-tune v${m.version}${m.status === "active" ? " (active)" : ""}`)));
      modelsBody.replaceChildren(...list.map((m) => h("tr", { "data-model": m.id },
        h("td", {}, `v${m.version}`), h("td", {}, m.name || "—"), h("td", {}, h("span", { class: `status ${m.status}` }, m.status)),
        h("td", { class: "small" }, metricText(m.metrics)), h("td", {}, String(m.members.length)), h("td", { class: "small" }, when(m.created_at)),
        h("td", {}, m.status === "active" ? null : h("button", { class: "ghost", title: "Make this the active model", onclick: async () => {
          try { await api.promoteModel(m.id); toast(`v${m.version} is active`); loadModels(); } catch (e) { toast(errorText(e), "error"); }
        } }, "Promote"),
        m.status === "retired" ? null : h("button", { class: "ghost", title: "Retire this version", onclick: async () => {
          try { await api.retireModel(m.id); loadModels(); } catch (e) { toast(errorText(e), "error"); }
        } }, "Retire")))));
      if (!list.length) modelsBody.append(h("tr", {}, h("td", { colspan: 7, class: "muted" }, "No model versions yet: start a retrain.")));
    } catch (e) { modelsBody.replaceChildren(h("tr", {}, h("td", { colspan: 7, class: "error" }, errorText(e)))); }
  }

  async function startTrain() {
    const base = baseModel.value;
    const payload = { project_id: /** @type {api.Project} */ (project).id, members: Number(members.value), epochs: Number(epochs.value),
      ...(base === "scratch" ? { options: { warm_start: false } } : base ? { base_model_version_id: Number(base) } : {}) };
    try {
      const job = await api.submitJob({ type: "train", payload });
      toast(`Retrain queued (job ${job.id})`);
      update(job);
    } catch (e) { toast(errorText(e), "error"); }
  }

  async function startPredict() {
    try {
      const job = await api.submitJob({ type: "predict", payload: { project_id: /** @type {api.Project} */ (project).id } });
      toast(`Prediction queued (job ${job.id})`);
      update(job);
    } catch (e) { toast(errorText(e), "error"); }
  }

  /**
   * Jobs not streamed (over the stream limit, or their stream dropped) are refreshed by polling;
   * while any job runs, the list is read again too, so the jobs it starts (ensemble members, the
   * follow-up predict) appear without a reload.
   */
  async function poll() {
    const waiting = [...rows.entries()].filter(([jid, tr]) => !FINISHED.has(tr.dataset.status || "") && !streaming.has(jid));
    for (const [jid] of waiting) {
      try { update(await api.json(`/jobs/${jid}`)); } catch { /* offline: next round */ }
    }
    if ([...rows.values()].some((tr) => !FINISHED.has(tr.dataset.status || ""))) {
      try {
        const list = await api.jobs({ project_id: /** @type {api.Project} */ (project).id, limit: 100 });
        for (const j of list.slice().reverse()) if (!rows.has(j.id)) update(j);
      } catch { /* offline: next round */ }
    }
    pollTimer = window.setTimeout(poll, 3000);
  }

  setViewShortcuts([
    { keys: ["t"], label: "Start a retrain", group: "Jobs", run: () => startTrain() },
    { keys: ["p"], label: "Run a prediction", group: "Jobs", run: () => startPredict() },
    { keys: ["r"], label: "Refresh", group: "Jobs", run: () => { loadJobs(); loadModels(); } },
  ]);
  await Promise.all([loadJobs(), loadModels()]);
  pollTimer = window.setTimeout(poll, 3000);
  return { unmount: () => { abort.abort(); clearTimeout(pollTimer); } };
}
