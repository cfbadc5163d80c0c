// Small DOM helpers and formatting shared by the dashboard modules.

export const $ = (sel, root = document) => root.querySelector(sel);
export const $$ = (sel, root = document) => Array.from(root.querySelectorAll(sel));

/** h("tag.class", {attr: …, onclick: fn}, child, …) — text children are text nodes (no HTML). */
export function h(spec, attrs = {}, ...children) {
  const [head, ...classes] = spec.split(".");
  const [tag, id] = head.split("#");
  const node = document.createElement(tag || "div");
  if (id) node.id = id;
  if (classes.length) node.className = classes.join(" ");
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else if (k === "dataset") Object.assign(node.dataset, v);
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, v === true ? "" : String(v));
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

export function fmt(v, digits = 1, unit = "") {
  if (v === null || v === undefined || typeof v !== "number" || !Number.isFinite(v)) return "–";
  return `${v.toFixed(digits)}${unit ? " " + unit : ""}`;
}

export function showError(el, err) {
  if (!el) return;
  if (!err) { el.hidden = true; el.textContent = ""; return; }
  el.textContent = typeof err === "string" ? err : err.message || String(err);
  el.hidden = false;
}

let msgCount = 0;
/** Announce a message in the aria-live region (kind: info | ok | error). */
export function announce(text, kind = "info", ms = 5000) {
  const box = document.getElementById("messages");
  if (!box) return;
  const div = h(`div.msg.${kind}`, { id: `msg${++msgCount}` }, text);
  box.append(div);
  while (box.children.length > 3) box.firstChild.remove();
  setTimeout(() => div.remove(), ms);
}

/** Safety flag bits of docs/protocol.md. */
export const FLAGS = [
  [1, "clipped", false],
  [2, "slewed", false],
  [4, "STOPPED", true],
  [8, "LINK_LOST", true],
  [16, "STALE_REMOTE", false],
  [32, "FAULT", true],
];

export function decodeFlags(bits) {
  if (typeof bits !== "number") return [];
  return FLAGS.filter(([b]) => bits & b).map(([, name, severe]) => ({ name, severe }));
}

export function dateTime(s) {
  if (typeof s !== "number") return "–";
  return new Date(s * 1000).toLocaleString();
}
