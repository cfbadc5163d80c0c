// The room page's session panel: the plan as a timeline (done / now / next), who has answered
// the questionnaires the server still awaits, each patient screen's presence, and the answers
// in the results. Everything here reads the server's session state (status.session); nothing
// is counted in the page.

import { h } from "./dash_util.js";

export const ANSWER_ITEMS = [
  ["engagement", "Enjoyment"],
  ["haptic_realism", "Box felt real"],
  ["cooperation_difficulty", "Working together was hard"],
  ["cooperation_realism", "Partner felt there"],
];

function who(slot, patients) {
  return `${slot + 1}${patients[slot] ? ` (${patients[slot]})` : ""}`;
}

/** The plan as a timeline: each phase with its complete trials and done / now / next. */
export function renderTimeline(list, phases) {
  const items = phases.map((p) => h(`li.tl-${p.state}`, { dataset: { phase: p.phase, state: p.state } },
    h("strong", {}, p.phase), ` ${p.condition} · ${p.done}${p.trials ? ` of ${p.trials}` : ""} done`,
    h("span.sr-only", {}, ` (${p.state})`)));
  list.replaceChildren(...items);
  list.hidden = phases.length < 2;
}

/** Who has answered each questionnaire still awaited; whose patient screen is open. */
export function renderAnswers(answersEl, screensEl, ss, st) {
  const patients = (st.config && st.config.patients) || [];
  const qs = Array.isArray(ss.questionnaires) ? ss.questionnaires : [];
  answersEl.replaceChildren(...(qs.length ? qs.map((q) => h("span.answers", { dataset: { phase: q.phase } },
    `${q.phase} questionnaire: `,
    q.answered.length ? `answered ${q.answered.map((s) => who(s, patients)).join(", ")}; ` : "",
    h("span.warn-text", {}, `waiting for ${q.waiting.map((s) => who(s, patients)).join(", ")}`), " "))
    : ["none awaited"]));
  const screens = Array.isArray(st.patient_screens) ? st.patient_screens : [];
  screensEl.replaceChildren(...screens.map((n, slot) => h(
    n ? "span.ok-text.screen-open" : "span.bad-text.screen-closed", { dataset: { slot } },
    `${who(slot, patients)} ${n ? "✓ open" : "✗ closed"}`, slot < screens.length - 1 ? " · " : "")));
}

/** The stored questionnaire answers, one row per phase and user (null: none stored yet). */
export function answersTable(phases, patients) {
  const rows = phases.flatMap((p) => (p.questionnaires || []).map((q) => h("tr", { dataset: { phase: p.phase, slot: q.slot } },
    h("th", { scope: "row" }, p.phase),
    h("td", {}, q.patient ? `User ${q.slot + 1} (${q.patient})` : `User ${q.slot + 1}`),
    ...ANSWER_ITEMS.map(([k]) => h("td.num", {}, q[k] == null ? "–" : String(q[k]))))));
  if (!rows.length) return null;
  return h("div.table-wrap", {}, h("table#answers-table", {},
    h("caption.sr-only", {}, "Questionnaire answers per phase, 1 (least) to 5 (most)"),
    h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Phase"), h("th", { scope: "col" }, "User"),
      ...ANSWER_ITEMS.map(([, label]) => h("th", { scope: "col" }, label)))),
    h("tbody", {}, rows)));
}

// A 1 kHz loop whose p99 lateness passes one full tick renders its forces late: the figures of
// that terminal are not valid then (the demo's own limit, haptinet/capacity.py).
export const LOOP_P99_WARN_MS = 1.0;
// A measured link delay this far above the emulated one: a process on the way was late.
const LINK_EXCESS_WARN_MS = 10.0;

/** The link delay above which a terminal's partners are late (null: the profile has no plain
 * "<n>ms" delay to compare with). */
export function linkLimit(cfg) {
  const m = /^(\d+(?:\.\d+)?)ms$/.exec((cfg && cfg.latency) || "");
  return m ? Number(m[1]) + LINK_EXCESS_WARN_MS : null;
}

/** A lobby figure, in the warning colour with a sentence when it means the forces are wrong. */
export function lateCell(value, limit, what, text) {
  const late = typeof value === "number" && limit !== null && value > limit;
  return h(late ? "td.num.late" : "td.num", late ? { title: `${what} over ${limit} ms: this terminal's forces are rendered late` } : {},
    text, late ? h("span.late-note", {}, " ⚠ forces late") : null);
}
