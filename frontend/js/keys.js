// @ts-check
/**
 * Keyboard shortcuts: each view registers its own (with a label and a group), the app dispatches
 * key presses to them, and the help overlay (`?`) lists exactly what is active. Tooltips name the
 * same keys, so what the help says and what the keys do cannot drift.
 */

/** @typedef {{keys: string[], label: string, group: string, run: (e: KeyboardEvent) => void}} Shortcut */

/** @type {Shortcut[]} global ones (help, navigation) */
const globalShortcuts = [];
/** @type {Shortcut[]} the current view's */
let viewShortcuts = [];

/**
 * The canonical name of a key press: modifiers in a fixed order, then the key in lower case.
 * Shift is named only for letters and named keys ("shift+f", "shift+tab"); for symbols it is in
 * the character already ("?", "{").
 * @param {KeyboardEvent} e
 * @returns {string}
 */
export function comboOf(e) {
  const parts = [];
  if (e.ctrlKey || e.metaKey) parts.push("ctrl");
  if (e.altKey) parts.push("alt");
  let key = e.key === " " ? "space" : e.key;
  const letterOrNamed = /^[a-z]$/i.test(key) || key.length > 1;
  if (e.shiftKey && letterOrNamed) parts.push("shift");
  parts.push(key.toLowerCase());
  return parts.join("+");
}

/** @param {Shortcut[]} list */
export function setGlobalShortcuts(list) { globalShortcuts.splice(0, globalShortcuts.length, ...list); }

/** The view's shortcuts (replacing the previous view's). @param {Shortcut[]} list */
export function setViewShortcuts(list) { viewShortcuts = list; }

/** @returns {Shortcut[]} */
export function activeShortcuts() { return [...viewShortcuts, ...globalShortcuts]; }

/** @param {EventTarget|null} t */
function typing(t) {
  if (!(t instanceof HTMLElement)) return false;
  if (t instanceof HTMLTextAreaElement || t instanceof HTMLSelectElement) return true;
  if (t instanceof HTMLInputElement) return !["range", "checkbox", "radio", "button", "submit", "color"].includes(t.type);
  return t.isContentEditable;
}

/**
 * Run the shortcut bound to a key press; true if one ran.
 * @param {KeyboardEvent} e
 */
export function dispatchKey(e) {
  const combo = comboOf(e);
  if (typing(e.target) && combo !== "escape" && combo !== "ctrl+s") return false;
  for (const s of activeShortcuts()) {
    if (s.keys.includes(combo)) {
      e.preventDefault();
      s.run(e);
      return true;
    }
  }
  return false;
}

/** How a combo is shown to people. @param {string} combo */
export function keyLabel(combo) {
  return combo
    .split("+")
    .map((p) => ({ ctrl: "Ctrl", shift: "Shift", alt: "Alt", space: "Space", escape: "Esc", arrowleft: "←", arrowright: "→", arrowup: "↑", arrowdown: "↓", enter: "Enter", delete: "Del" })[p] || p.toUpperCase())
    .join("+");
}

/** A tooltip naming the shortcut: "Brush (B)". @param {string} label @param {string[]} keys */
export function tip(label, keys) {
  return keys.length ? `${label} (${keys.map(keyLabel).join(" / ")})` : label;
}

/** @param {HTMLElement} body the help overlay's content */
export function renderHelp(body) {
  /** @type {Map<string, Shortcut[]>} */
  const groups = new Map();
  for (const s of activeShortcuts()) {
    if (!groups.has(s.group)) groups.set(s.group, []);
    /** @type {Shortcut[]} */ (groups.get(s.group)).push(s);
  }
  body.replaceChildren();
  for (const [group, list] of groups) {
    const sec = document.createElement("section");
    const h = document.createElement("h3");
    h.textContent = group;
    const dl = document.createElement("dl");
    for (const s of list) {
      const dt = document.createElement("dt");
      s.keys.forEach((k, i) => {
        if (i) dt.append(" / ");
        const kbd = document.createElement("kbd");
        kbd.textContent = keyLabel(k);
        dt.append(kbd);
      });
      const dd = document.createElement("dd");
      dd.textContent = s.label;
      dl.append(dt, dd);
    }
    sec.append(h, dl);
    body.append(sec);
  }
}
