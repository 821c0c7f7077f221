// @ts-check
/**
 * The members panel of a project's page: who works in the project and with which role. Every
 * member sees the list; curators of the project (and admins) add people by user name, change a
 * role and remove members. The server refuses to remove or demote the last curator (409), which
 * shows as a toast and leaves the list as it was.
 */

import * as api from "../api.js";
import { errorText, h, toast } from "../dom.js";

const ROLES = /** @type {api.MemberRole[]} */ (["annotator", "curator"]);

/** @param {api.MemberRole} selected @param {Record<string, any>} attrs */
function roleSelect(selected, attrs) {
  return h("select", attrs, ...ROLES.map((r) => h("option", { value: r, selected: r === selected }, r)));
}

/**
 * @param {api.Project} project @param {{id:number,name:string,role:string}} me
 * @returns {HTMLElement} the panel; it loads itself
 */
export function membersPanel(project, me) {
  const body = h("tbody");
  const form = h("form", { id: "member-add", class: "member-add", hidden: true });
  const panel = h("section", { class: "members", id: "members-panel", "aria-label": "Project members" },
    h("h3", {}, "Members"), h("table", { class: "member-table" },
      h("thead", {}, h("tr", {}, h("th", {}, "User"), h("th", {}, "Role in the project"), h("th", {}, ""))), body),
    form);
  const userInput = h("input", { id: "member-user", type: "text", placeholder: "user name", "aria-label": "User name", required: true, maxlength: 64 });
  const roleInput = roleSelect("annotator", { id: "member-role", "aria-label": "Role" });
  form.append(userInput, roleInput, h("button", { type: "submit", id: "member-add-submit" }, "Add member"));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const name = userInput.value.trim();
    if (!name) return;
    try {
      await api.addMember(project.id, name, /** @type {api.MemberRole} */ (roleInput.value));
      toast(`${name} is a ${roleInput.value} of ${project.name}`);
      userInput.value = "";
    } catch (err) { toast(errorText(err), "error"); }
    await load();
  });

  /** @param {() => Promise<unknown>} change @param {string} done */
  async function apply(change, done) {
    try { await change(); toast(done); } catch (err) { toast(errorText(err), "error"); }
    await load();
  }

  async function load() {
    /** @type {api.Member[]} */
    let list;
    try { list = await api.members(project.id); } catch (err) {
      body.replaceChildren(h("tr", {}, h("td", { colspan: 3, class: "error" }, errorText(err))));
      return;
    }
    const mine = api.projectRole(me, list);
    const manage = mine === "curator" || mine === "admin";
    form.hidden = !manage;
    panel.dataset.role = mine || "";
    body.replaceChildren(...list.map((m) => {
      const role = manage
        ? roleSelect(m.role, { class: "member-role", "aria-label": `Role of ${m.user}`,
          onchange: (/** @type {Event} */ e) => {
            const to = /** @type {api.MemberRole} */ (/** @type {HTMLSelectElement} */ (e.target).value);
            apply(() => api.addMember(project.id, m.user, to), `${m.user} is a ${to} now`);
          } })
        : h("span", {}, m.role);
      const remove = manage
        ? h("button", { class: "member-remove", type: "button", title: `Remove ${m.user} from the project`,
          onclick: () => apply(() => api.removeMember(project.id, m.user), `${m.user} was removed`) }, "Remove")
        : null;
      return h("tr", { "data-member": m.user },
        h("td", {}, m.user, m.active ? null : h("span", { class: "muted small" }, " (deactivated)")),
        h("td", {}, role), h("td", {}, remove));
    }));
  }
  load();
  return panel;
}
