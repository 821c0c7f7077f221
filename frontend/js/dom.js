// @ts-check
/** Building DOM nodes without a framework, and the shared toast. */

/**
 * Create an element: h("button", {class: "x", onclick: fn, title: "…"}, "text", child, …).
 * Attributes starting with "on" become listeners; `dataset`-style keys ("data-x") are attributes;
 * boolean `true` sets an empty attribute, `false`/null/undefined leaves it out.
 * @template {keyof HTMLElementTagNameMap} K
 * @param {K} tag
 * @param {Record<string, any>} [attrs]
 * @param {...(Node|string|number|null|undefined|false)} children
 * @returns {HTMLElementTagNameMap[K]}
 */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (k === "value" && "value" in el) /** @type {any} */ (el).value = v;
    else if (k === "checked" && "checked" in el) /** @type {any} */ (el).checked = v;
    else if (k === "style") el.style.cssText = String(v); // CSSOM: a style attribute would break the CSP
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    el.append(c instanceof Node ? c : String(c));
  }
  return el;
}

/** @type {number|undefined} */
let toastTimer;

/** A short message at the bottom of the screen. @param {string} text @param {"info"|"error"} [kind] */
export function toast(text, kind = "info") {
  const el = document.getElementById("toast");
  if (!el) return;
  el.textContent = text;
  el.className = `show ${kind}`;
  clearTimeout(toastTimer);
  toastTimer = window.setTimeout(() => { el.className = ""; }, kind === "error" ? 6000 : 2500);
}

/** @param {number} x 0..100 @param {string} label @param {string} [cls] */
export function progressBar(x, label, cls = "") {
  const pct = Math.max(0, Math.min(100, x));
  return h("div", { class: `bar ${cls}`, title: `${label}: ${pct.toFixed(1)} %`, role: "progressbar", "aria-valuenow": pct.toFixed(1), "aria-valuemin": 0, "aria-valuemax": 100, "aria-label": label },
    h("span", { style: `width:${pct}%` }), h("em", {}, `${pct.toFixed(1)} %`));
}

/** @param {unknown} e @returns {string} */
export function errorText(e) {
  return e instanceof Error ? e.message : String(e);
}
