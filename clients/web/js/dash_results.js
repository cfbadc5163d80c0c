// The room page's results: per phase and per trial, the improvement, the questionnaire answers,
// and the force plot (Fig. 1D). Rendering from the results JSON; a trial's physiology is fetched
// when asked for (dash_physio.js).

import { urls } from "./api.js";
import { groupedBars, PALETTE, RESULTANT_COLOR } from "./charts.js";
import { h, fmt } from "./dash_util.js";
import { answersTable } from "./dash_session.js";
import { showPhysio } from "./dash_physio.js";

export function summarise(trials) {
  const mean = (xs) => { const v = xs.filter((x) => Number.isFinite(x)); return v.length ? v.reduce((a, b) => a + b, 0) / v.length : null; };
  const users = [];
  const n = Math.max(0, ...trials.map((t) => (t.metrics?.users || []).length));
  for (let s = 0; s < n; s++) {
    users.push({
      slot: s,
      score: mean(trials.map((t) => t.metrics?.users?.[s]?.score ?? t.metrics?.room?.score)),
      applied_force_n: mean(trials.map((t) => t.metrics?.users?.[s]?.applied_force_n)),
    });
  }
  return {
    score: mean(trials.map((t) => t.metrics?.room?.score)),
    tracking_mae_cm: mean(trials.map((t) => t.metrics?.room?.tracking_mae_cm)),
    users,
  };
}

function userLabel(slot, patients) {
  const p = patients && patients[slot];
  return p ? `User ${slot + 1} (${p})` : `User ${slot + 1}`;
}

export function renderResults(box, res, cfg) {
  const phases = (res.phases || []).filter((p) => (p.trials || []).length);
  if (!phases.length) { box.replaceChildren(h("p.muted", {}, "No finished trials yet.")); return; }
  const patients = (cfg && cfg.patients) || [];
  const nodes = [];
  const imp = res.improvement || {};
  if (imp.baseline_to_training_score != null || imp.baseline_to_post_score != null) {
    nodes.push(h("p.improvement", {},
      h("strong", {}, "Improvement: "),
      `baseline → training ${signed(imp.baseline_to_training_score)} points`,
      imp.baseline_to_post_score != null ? `, baseline → post-test ${signed(imp.baseline_to_post_score)} points` : ""));
  }
  // Fig. 5E: score per phase and user.
  const nUsers = Math.max(1, ...phases.map((p) => (p.summary?.users || []).length));
  const series = Array.from({ length: nUsers }, (_, s) => userLabel(s, patients));
  const fig5 = groupedBars({
    title: "Score per phase and user", yLabel: "score (%)", series,
    groups: phases.map((p) => ({
      label: p.phase,
      values: series.map((_, s) => {
        const u = (p.summary?.users || []).find((x) => x.slot === s) || (p.summary?.users || [])[s];
        return u?.score ?? p.summary?.score ?? null;
      }),
    })),
    digits: 0, yMax: 100,
    note: imp.baseline_to_training_score != null ? `baseline → training: ${signed(imp.baseline_to_training_score)} points` : "",
  });
  fig5.id = "chart-phases";
  // Fig. 1D: applied force per user and the resultant vs R, for the latest finished trial.
  const all = phases.flatMap((p) => p.trials.map((t) => ({ ...t, phase: t.phase || p.phase })));
  const latest = all.filter((t) => Number.isFinite(t.metrics?.room?.resultant_force_n)).slice(-1)[0];
  const charts = h("div.charts", {}, fig5);
  if (latest) charts.append(forceChart(latest, patients));
  nodes.push(h("h3", {}, "Per phase"), phaseTable(phases, series), charts);
  const answers = answersTable(res.phases || [], patients);
  if (answers) nodes.push(h("h3", {}, "Questionnaire answers"), answers);
  // A trial's physiological recordings, shown when its "Physiology" button is pressed.
  const physio = h("div#physio-view", {});
  nodes.push(h("h3", {}, "Per trial"), trialTable(all, patients, charts, physio), physio);
  nodes.push(h("h3", {}, "Movement quality per trial and user"), movementTable(all, patients),
    h("p.muted.small", {}, "SPARC and LDLJ: smoothness, median over the trial's movements (negative; closer to 0 is smoother). "
      + "Movement time: time moving faster than 1 cm/s. Peaks/s: speed peaks (sub-movements) per second. "
      + "Path ratio: the hand's path over the target's (1 = no excess motion). "
      + "– : not available (e.g. trials recorded before movement metrics were)."));
  box.replaceChildren(...nodes);
}

function forceChart(t, patients) {
  const users = t.metrics.users || [];
  const R = t.resistance_n;
  const groups = users.map((u, i) => ({ label: userLabel(u.slot ?? i, patients), values: [u.applied_force_n] }));
  // A solo game has no partners' forces to add up: no resultant bar then.
  const solo = t.condition === "solo";
  if (!solo) groups.push({ label: "Resultant", values: [t.metrics.room.resultant_force_n] });
  const svg = groupedBars({
    title: `Forces, trial ${t.number} (${t.condition})`, yLabel: "mean |force| (N)", series: ["mean |F|"],
    groups, colors: [PALETTE[0]], ref: Number.isFinite(R) ? { value: R, label: "R" } : null, digits: 1,
    note: solo ? "Each user's applied force vs the resistance R (solo: each played alone)"
      : "Each user's applied force and the resultant |ΣF| vs the resistance R",
  });
  // Colour the resultant bar apart from the users'.
  const bars = svg.querySelectorAll("rect.bar");
  if (bars.length && !solo) bars[bars.length - 1].setAttribute("fill", RESULTANT_COLOR);
  svg.id = "chart-forces";
  return svg;
}

function signed(v) {
  return typeof v === "number" && Number.isFinite(v) ? `${v >= 0 ? "+" : ""}${v.toFixed(1)}` : "–";
}

function phaseTable(phases, series) {
  return h("div.table-wrap", {}, h("table#phase-table", {},
    h("caption.sr-only", {}, "Summary per phase"),
    h("thead", {}, h("tr", {}, ["Phase", "Condition", "Trials", "Score", "Tracking MAE", ...series.map((s) => `${s} score / force`)]
      .map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", {}, phases.map((p) => h("tr", {},
      h("th", { scope: "row" }, p.phase), h("td", {}, p.condition || "–"), h("td.num", {}, p.summary?.complete_trials != null && p.summary.complete_trials !== p.trials.length
        ? `${p.summary.complete_trials} complete of ${p.trials.length}` : p.trials.length),
      h("td.num", {}, fmt(p.summary?.score, 1, "%")), h("td.num", {}, fmt(p.summary?.tracking_mae_cm, 2, "cm")),
      series.map((_, s) => {
        const u = (p.summary?.users || []).find((x) => x.slot === s) || {};
        return h("td.num", {}, `${fmt(u.score, 0, "%")} / ${fmt(u.applied_force_n, 2, "N")}`);
      }))))));
}

function trialTable(trials, patients, charts, physio) {
  const nUsers = Math.max(0, ...trials.map((t) => (t.metrics?.users || []).length));
  const userCols = Array.from({ length: nUsers }, (_, s) => `F ${userLabel(s, patients)}`);
  return h("div.table-wrap", {}, h("table#trial-table", {},
    h("caption.sr-only", {}, "Trials of this room"),
    h("thead", {}, h("tr", {}, ["Trial", "Phase", "Condition", "Status", "Score", "Tracking MAE", ...userCols, "Resultant |ΣF|", "R", "Data"]
      .map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", {}, trials.map((t) => {
      const m = t.metrics || {};
      return h("tr", { dataset: { trialId: t.id } },
        h("th", { scope: "row" }, t.number),
        h("td", {}, t.phase || "–"), h("td", {}, t.condition), h("td", {}, t.status),
        h("td.num", {}, fmt(m.room?.score, 0, "%")), h("td.num", {}, fmt(m.room?.tracking_mae_cm, 2, "cm")),
        Array.from({ length: nUsers }, (_, s) => h("td.num", {}, fmt(m.users?.[s]?.applied_force_n, 2, "N"))),
        h("td.num", {}, fmt(m.room?.resultant_force_n, 2, "N")), h("td.num", {}, fmt(t.resistance_n, 0, "N")),
        h("td", {},
          h("a.csv-link", { href: urls.trialCsv(t.id), download: `haptinet-trial-${t.id}.csv` }, `CSV trial ${t.number}`),
          " ",
          Number.isFinite(m.room?.resultant_force_n) ? h("button.secondary.small", { type: "button", onclick: () => {
            const old = charts.querySelector("#chart-forces");
            const svg = forceChart(t, patients);
            if (old) old.replaceWith(svg); else charts.append(svg);
          } }, `Forces ${t.number}`) : null,
          " ",
          h("button.secondary.small.physio-button", { type: "button", onclick: () => showPhysio(physio, t, patients) },
            `Physiology ${t.number}`)));
    }))));
}


/** The movement metrics (game/movement.py) per trial and user, beside score, MAE and force. */
export const MOVEMENT_COLUMNS = [
  ["sparc", "SPARC", 2, ""], ["ldlj", "LDLJ", 2, ""], ["movement_time_s", "Movement time", 1, "s"],
  ["peaks_per_s", "Peaks/s", 2, ""], ["path_length_ratio", "Path ratio", 2, ""],
];

function movementTable(trials, patients) {
  const rows = trials.flatMap((t) => (t.metrics?.users || []).map((u, i) => ({ t, u, slot: u.slot ?? i })));
  return h("div.table-wrap", {}, h("table#movement-table", {},
    h("caption.sr-only", {}, "Movement quality per trial and user"),
    h("thead", {}, h("tr", {}, ["Trial", "User", "Score", "Tracking MAE", "Force", ...MOVEMENT_COLUMNS.map((c) => c[1])]
      .map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", {}, rows.map(({ t, u, slot }) => {
      const room = t.metrics?.room || {};
      return h("tr", { dataset: { trialId: t.id, slot } },
        h("th", { scope: "row" }, t.number), h("td", {}, userLabel(slot, patients)),
        h("td.num", {}, fmt(u.score ?? room.score, 0, "%")),
        h("td.num", {}, fmt(u.tracking_mae_cm ?? room.tracking_mae_cm, 2, "cm")),
        h("td.num", {}, fmt(u.applied_force_n, 2, "N")),
        MOVEMENT_COLUMNS.map(([k, , digits, unit]) => h("td.num", { dataset: { metric: k } }, fmt(u[k], digits, unit))));
    }))));
}
