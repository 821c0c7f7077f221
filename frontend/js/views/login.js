// @ts-check
/** The login page: user name and password for a bearer token, then back where the user was going. */

import * as api from "../api.js";
import { errorText, h } from "../dom.js";

/** @param {HTMLElement} root @param {{query: URLSearchParams}} params */
export function mount(root, { query }) {
  const next = query.get("next") || "#/projects";
  const error = h("p", { class: "error", id: "login-error", role: "alert" });
  const user = h("input", { id: "login-user", name: "username", autocomplete: "username", required: true, autofocus: true });
  const pass = h("input", { id: "login-password", name: "password", type: "password", autocomplete: "current-password", required: true });
  const submit = h("button", { id: "login-submit", type: "submit", class: "primary" }, "Log in");
  const form = h("form", { class: "login-card", onsubmit: async (/** @type {Event} */ e) => {
    e.preventDefault();
    error.textContent = "";
    submit.disabled = true;
    try {
      await api.login(user.value.trim(), pass.value);
      window.dispatchEvent(new CustomEvent("sl-login"));
      location.hash = next.startsWith("#/login") ? "#/projects" : next;
    } catch (err) {
      error.textContent = err instanceof api.ApiError && err.status === 401 ? "Wrong user name or password." : errorText(err);
      pass.select();
    } finally {
      submit.disabled = false;
    }
  } },
  h("h1", {}, "SphereLabel"),
  h("p", { class: "muted" }, "Dense labels for terrestrial laser scans."),
  h("label", { for: "login-user" }, "User name"), user,
  h("label", { for: "login-password" }, "Password"), pass,
  error, submit);
  root.append(h("div", { class: "login-page" }, form));
  user.focus();
}
