// @ts-check
/**
 * The project's annotation guideline in the annotate view: a collapsible side panel that renders
 * the markdown curators write, and (for curators and admins) an edit box that saves it.
 *
 * Routes: GET /projects/{id}/guideline (any role) -> {markdown, updated_at};
 * PUT the same path with {markdown} (curator, admin). A server without the route answers 404:
 * the panel then stays hidden.
 *
 * The markdown is user input shown to every annotator, so it is never parsed as HTML: a small
 * subset (headings, paragraphs, lists, pipe tables, rules, **bold**, *italic*, `code`, links
 * to http(s), relative or #anchors) is turned into DOM nodes whose text goes in through text
 * nodes only; anything else shows as the literal text it is.
 */

import { json, ApiError } from "../api.js";
import { h, toast, errorText } from "../dom.js";

const OPEN_KEY = "spherelabel.guideline.open";
const SAFE_HREF = /^(https?:\/\/|#|\.{0,2}\/|[\w-]+(\.[\w-]+)*(\/|$|#|\?))/i;
const INLINE = /(\*\*(.+?)\*\*|__(.+?)__|`([^`]+)`|\[([^\]]+)\]\(([^)\s]+)\)|\*([^*\s][^*]*?)\*|_([^_\s][^_]*?)_)/;

/**
 * Inline markup of one line as nodes.
 * @param {string} text
 * @returns {Array<Node|string>}
 */
export function inline(text) {
  /** @type {Array<Node|string>} */
  const out = [];
  let rest = text;
  while (rest) {
    const m = INLINE.exec(rest);
    if (!m) { out.push(rest); break; }
    if (m.index > 0) out.push(rest.slice(0, m.index));
    if (m[2] !== undefined || m[3] !== undefined) out.push(h("strong", {}, ...inline(m[2] ?? m[3])));
    else if (m[4] !== undefined) out.push(h("code", {}, m[4]));
    else if (m[5] !== undefined) {
      const href = m[6];
      if (SAFE_HREF.test(href) && !/^\s*(javascript|data|vbscript):/i.test(href)) {
        out.push(h("a", { href, target: href.startsWith("#") ? null : "_blank", rel: "noopener noreferrer" }, ...inline(m[5])));
      } else out.push(m[0]);
    } else out.push(h("em", {}, ...inline(m[7] ?? m[8])));
    rest = rest.slice(m.index + m[0].length);
  }
  return out;
}

/** @param {string} line */
function cells(line) {
  return line.trim().replace(/^\|/, "").replace(/\|$/, "").split("|").map((c) => c.trim());
}

/**
 * The markdown subset as a DOM fragment (no HTML is ever interpreted).
 * @param {string} markdown
 * @returns {DocumentFragment}
 */
export function renderMarkdown(markdown) {
  const frag = document.createDocumentFragment();
  const lines = markdown.replace(/\r\n?/g, "\n").split("\n");
  /** @type {string[]} */
  let para = [];
  const flush = () => {
    if (para.length) frag.append(h("p", {}, ...inline(para.join(" "))));
    para = [];
  };
  for (let i = 0; i < lines.length; i++) {
    const line = lines[i];
    const heading = /^(#{1,4})\s+(.*)$/.exec(line);
    const bullet = /^\s*[-*+]\s+(.*)$/;
    const numbered = /^\s*\d+[.)]\s+(.*)$/;
    if (!line.trim()) { flush(); continue; }
    if (heading) {
      flush();
      const level = Math.min(heading[1].length + 2, 6);  // the panel sits under an h3
      frag.append(h(/** @type {"h3"} */ (`h${level}`), {}, ...inline(heading[2])));
    } else if (/^\s*([-*_])(\s*\1){2,}\s*$/.test(line)) {
      flush();
      frag.append(h("hr"));
    } else if (bullet.test(line) || numbered.test(line)) {
      flush();
      const ordered = numbered.test(line);
      const re = ordered ? numbered : bullet;
      const list = h(ordered ? "ol" : "ul");
      while (i < lines.length && re.test(lines[i])) {
        list.append(h("li", {}, ...inline(/** @type {RegExpExecArray} */ (re.exec(lines[i]))[1])));
        i++;
      }
      i--;
      frag.append(list);
    } else if (line.trim().startsWith("|") && i + 1 < lines.length && /^\s*\|?\s*:?-{3,}/.test(lines[i + 1])) {
      flush();
      const head = h("tr", {}, ...cells(line).map((c) => h("th", {}, ...inline(c))));
      const body = h("tbody");
      i += 2;
      while (i < lines.length && lines[i].trim().startsWith("|")) {
        body.append(h("tr", {}, ...cells(lines[i]).map((c) => h("td", {}, ...inline(c)))));
        i++;
      }
      i--;
      frag.append(h("table", {}, h("thead", {}, head), body));
    } else para.push(line.trim());
  }
  flush();
  return frag;
}

/**
 * The guideline panel of project ``projectId`` into ``holder`` (a <details> the view placed).
 * @param {HTMLDetailsElement} holder
 * @param {number} projectId
 * @param {{role: string}} user the role in the project ("curator" and "admin" edit)
 */
export async function mountGuideline(holder, projectId, user) {
  const path = `/projects/${projectId}/guideline`;
  /** @type {{markdown: string, updated_at: string|null}} */
  let doc;
  try {
    doc = await json(path);
  } catch (e) {
    if (e instanceof ApiError && (e.status === 404 || e.status === 405)) { holder.hidden = true; return; }
    throw e;
  }
  const canEdit = user.role === "curator" || user.role === "admin";
  const body = h("div", { id: "guideline-body", class: "guideline-body" });
  const stamp = h("p", { class: "muted small", id: "guideline-updated" });
  const editBtn = h("button", { id: "guideline-edit", class: "ghost", onclick: () => edit() }, "Edit");
  const text = h("textarea", { id: "guideline-text", rows: 14, "aria-label": "Guideline (markdown)", spellcheck: "true" });
  const saveBtn = h("button", { id: "guideline-save", class: "primary", onclick: () => save() }, "Save guideline");
  const cancelBtn = h("button", { id: "guideline-cancel", onclick: () => show() }, "Cancel");
  const editor = h("div", { class: "guideline-editor", hidden: true }, text,
    h("p", { class: "muted small" }, "Markdown: # headings, - lists, | tables |, **bold**, *italic*, `code`, [links](https://…). HTML is shown as text."),
    h("div", { class: "buttons" }, saveBtn, cancelBtn));
  const summary = h("summary", {}, h("h3", {}, "Guideline"));
  holder.replaceChildren(...[summary, body, stamp, canEdit ? editBtn : null, canEdit ? editor : null].filter((n) => n !== null));
  holder.id = "guideline-panel";
  holder.open = (localStorage.getItem(`${OPEN_KEY}.${projectId}`) ?? "1") === "1";
  holder.addEventListener("toggle", () => localStorage.setItem(`${OPEN_KEY}.${projectId}`, holder.open ? "1" : "0"));

  function show() {
    body.replaceChildren(doc.markdown.trim() ? renderMarkdown(doc.markdown) : h("p", { class: "muted" }, canEdit ? "No guideline yet: write one with Edit." : "No guideline for this project yet."));
    stamp.textContent = doc.updated_at ? `Updated ${new Date(doc.updated_at).toLocaleString()}` : "";
    editor.hidden = true;
    body.hidden = false;
    editBtn.hidden = false;
  }
  function edit() {
    text.value = doc.markdown;
    editor.hidden = false;
    body.hidden = true;
    editBtn.hidden = true;
    holder.open = true;
    text.focus();
  }
  async function save() {
    saveBtn.disabled = true;
    try {
      doc = await json(path, { method: "PUT", json: { markdown: text.value } });
      show();
      toast("Guideline saved");
    } catch (e) {
      toast(`Guideline not saved: ${errorText(e)}`, "error");
    } finally {
      saveBtn.disabled = false;
    }
  }
  // keys typed into the editor must not reach the view's shortcuts (ctrl+s saves the labels)
  text.addEventListener("keydown", (e) => {
    e.stopPropagation();
    if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "s") { e.preventDefault(); save(); }
    if (e.key === "Escape") show();
  });
  show();
}
