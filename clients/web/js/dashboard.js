// HaptiNet therapist dashboard: login, patients, rooms, the room page (dash_room.js) and the
// read-only token views. Hash routes: #/ · #/room/<id> · #/patient/<code>.
// Why one module of ~470 lines: it is the router and the three list pages it routes to (rooms,
// the room form, patients with their history), each a few small render functions over one API
// call; the room page, its results, the session panel and the live room list are modules of
// their own.

import { api, useToken, urls, ApiError } from "./api.js";
import { lineChart } from "./charts.js";
import { $, $$, h, fmt, showError, announce, dateTime } from "./dash_util.js";
import { RoomPage } from "./dash_room.js";
import { RoomList } from "./dash_rooms.js";
import { ANSWER_ITEMS } from "./dash_session.js";
import { MOVEMENT_COLUMNS } from "./dash_results.js";

const state = { user: null, token: null, role: null, tokenRoom: null, room: null, patients: [], rooms: null };
const VIEWS = ["login-view", "home-view", "room-view", "patient-view", "token-view", "audit-view"];
/** The audit page lists this many of the newest entries (the CSV has them all). */
const AUDIT_SHOWN = 200;

function show(view) {
  $("#loading").hidden = true;
  const changed = document.body.dataset.view !== view;
  for (const v of VIEWS) $("#" + v).hidden = v !== view;
  // A new page opens at its top (not where the previous page's form was scrolled to).
  if (changed) window.scrollTo(0, 0);
  const stop = $("#stop-button");
  // STOP is on every page where there is something to stop (never on the login form).
  stop.hidden = !["home-view", "room-view", "patient-view", "audit-view"].includes(view);
  $("#stop-sub").textContent = view === "room-view" ? "this room · Esc" : "all live rooms · Esc";
  document.body.dataset.view = view;
}

function leaveRoom() {
  if (state.room) { state.room.destroy(); state.room = null; }
  if (state.rooms) { state.rooms.stop(); state.rooms = null; }
}

// -- login -------------------------------------------------------------------------------------

async function boot() {
  wireStatic();
  const params = new URLSearchParams(location.search);
  const token = params.get("token");
  if (token) return openToken(token);
  try {
    const me = await api.me();
    if (!me.username) return showLogin();  // nobody logged in: {"username": null}
    setUser(me.username, me.role);
    route();
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) showLogin();
    else { showLogin(); showError($("#login-error"), err); }
  }
}

function setUser(name, role = null) {
  state.user = name;
  state.admin = role === "admin";  // erasing, the audit log: an administrator's (the server checks)
  $("#audit-link").hidden = !state.admin;
  $("#account").hidden = !name;
  $("#who").textContent = name ? `Logged in as ${name}` : "";
}

function showLogin() {
  leaveRoom();
  setUser(null);
  show("login-view");
  $("#login-user").focus();
}

async function onLogin(ev) {
  ev.preventDefault();
  const err = $("#login-error");
  showError(err, null);
  const user = $("#login-user").value.trim();
  const pass = $("#login-pass").value;
  if (!user || !pass) { showError(err, "Enter your username and password."); return; }
  const btn = $("#login-button");
  btn.disabled = true;
  try {
    const me = await api.login(user, pass);
    $("#login-pass").value = "";
    setUser(me.username, me.role);
    if (!location.hash || location.hash === "#") location.hash = "#/";
    route();
  } catch (e) {
    showError(err, e.status === 401 ? "Wrong username or password." : e.message);
    $("#login-pass").select();
  } finally {
    btn.disabled = false;
  }
}

async function onLogout() {
  try { await api.logout(); } catch (e) { announce(e.message, "error"); }
  announce("Logged out.", "info");
  location.hash = "";
  showLogin();
}

// -- routing -----------------------------------------------------------------------------------

function route() {
  if (state.token) return;
  if (!state.user) return showLogin();
  leaveRoom();
  const hash = location.hash.replace(/^#\/?/, "");
  const [kind, ...rest] = hash.split("/");
  const arg = decodeURIComponent(rest.join("/"));
  if (kind === "room" && arg) return openRoom(arg);
  if (kind === "patient" && arg) return openPatient(arg);
  if (kind === "audit") return openAudit();
  return openHome();
}

function focusHeading(sel) {
  const el = $(sel);
  if (el) { el.tabIndex = -1; el.focus({ preventScroll: false }); }
}

// -- home --------------------------------------------------------------------------------------

async function openHome() {
  show("home-view");
  document.title = "HaptiNet — sessions and patients";
  const notice = $("#home-notice");
  notice.textContent = state.notice || "";
  notice.hidden = !state.notice;
  state.notice = null;  // said once
  // The room list reads itself once its push stream is live, then follows the stream.
  state.rooms = new RoomList($("#rooms-list"), $("#rooms-feed"));
  state.rooms.start();
  await loadPatients();
}

async function loadPatients() {
  const box = $("#patients-list");
  try {
    const { patients } = await api.patients();
    state.patients = patients;
    renderSlotPatients();
    if (!patients.length) { box.replaceChildren(h("p.muted", {}, "No patients yet.")); return; }
    box.replaceChildren(h("table", {},
      h("caption.sr-only", {}, "Patients"),
      h("thead", {}, h("tr", {}, h("th", { scope: "col" }, "Code"), h("th", { scope: "col" }, "Notes"), h("th", { scope: "col" }, "Added"))),
      h("tbody", {}, patients.map((p) => h("tr", {},
        h("td", {}, h("a", { href: `#/patient/${encodeURIComponent(p.code)}` }, p.code)),
        h("td", {}, p.notes || ""),
        h("td.small", {}, dateTime(p.created_s)))))));
  } catch (e) {
    box.replaceChildren(h("p.error", {}, e.message));
  }
}

async function onAddPatient(ev) {
  ev.preventDefault();
  const err = $("#patient-error");
  showError(err, null);
  const code = $("#patient-code").value.trim();
  const notes = $("#patient-notes").value;
  if (!code) { showError(err, "Enter a pseudonymous code."); $("#patient-code").focus(); return; }
  try {
    const p = await api.addPatient(code, notes);
    $("#patient-code").value = "";
    $("#patient-notes").value = "";
    announce(`Patient ${p.code} added.`, "ok");
    await loadPatients();
  } catch (e) {
    showError(err, e.message);
    $("#patient-code").focus();
  }
}

// -- new room form -----------------------------------------------------------------------------

function renderSlotPatients() {
  const box = $("#slot-patients");
  const n = Number($("#room-users").value);
  const prev = $$("select", box).map((s) => s.value);
  box.replaceChildren();
  for (let i = 0; i < n; i++) {
    const sel = h("select", { id: `slot-patient-${i}`, name: `patient${i}` },
      h("option", { value: "" }, "— none —"),
      state.patients.map((p) => h("option", { value: p.code }, p.code)));
    if (prev[i] && state.patients.some((p) => p.code === prev[i])) sel.value = prev[i];
    box.append(h("div.field", {}, h("label", { for: `slot-patient-${i}` }, `Terminal ${i + 1}`), sel));
  }
}

function syncFormVisibility() {
  $("#resistance-custom-field").hidden = $("#room-resistance").value !== "custom";
  $("#latency-custom").hidden = $("#room-latency").value !== "custom";
  $("#plan-fields").hidden = !$("#plan-on").checked;
}

function num(sel) {
  const v = $(sel).value.trim();
  return v === "" ? NaN : Number(v);
}

/** The POST /api/rooms body from the form; the server validates (its errors are shown as-is). */
export function roomConfigFromForm() {
  const cfg = {
    name: $("#room-name").value.trim(),
    users: Number($("#room-users").value),
    condition: $("#room-condition").value,
    predictor: $("#room-predictor").value,
    channel: $("#room-channel").value,
    deadband: $("#room-deadband").checked,
    seconds: num("#room-seconds"),
    autostart: $("#room-autostart").checked,
    pause_between_phases: $("#room-pause-phases").checked,
  };
  const r = $("#room-resistance").value;
  cfg.resistance_n = r === "custom" ? num("#room-resistance-custom") : Number(r);
  const lat = $("#room-latency").value;
  if (lat === "custom") {
    const parts = [`delay=${$("#lat-delay").value.trim() || 0}`];
    if ($("#lat-jitter").value.trim()) parts.push(`jitter=${$("#lat-jitter").value.trim()}`);
    if ($("#lat-loss").value.trim()) parts.push(`loss=${$("#lat-loss").value.trim()}`);
    cfg.latency = parts.join(",");
  } else {
    cfg.latency = lat;
  }
  const patients = $$("#slot-patients select").map((s) => s.value);
  if (patients.some((p) => p)) cfg.patients = patients;
  if ($("#plan-on").checked) {
    const phases = [
      { phase: "baseline", condition: "solo", trials: num("#plan-baseline") },
      { phase: "training", condition: cfg.condition, trials: num("#plan-training") },
      { phase: "post-test", condition: "solo", trials: num("#plan-post") },
    ];
    cfg.plan = phases.filter((p) => p.phase === "training" || p.trials !== 0);
  } else {
    cfg.trials = num("#room-trials");
  }
  return cfg;
}

async function onCreateRoom(ev) {
  ev.preventDefault();
  const err = $("#create-error");
  showError(err, null);
  const cfg = roomConfigFromForm();
  const btn = $("#room-create");
  btn.disabled = true;
  try {
    const res = await api.createRoom(cfg);
    const id = res.room.id;
    // Kept for this tab only, in case the server cannot list the links (GET …/links) itself.
    try { sessionStorage.setItem(`haptinet.created.${id}`, JSON.stringify({ tokens: res.tokens, links: res.links })); } catch { /* private mode */ }
    announce(`Room "${res.room.name}" created.`, "ok");
    location.hash = `#/room/${encodeURIComponent(id)}`;
  } catch (e) {
    showError(err, e.message);
    err.focus?.();
  } finally {
    btn.disabled = false;
  }
}

// -- one patient -------------------------------------------------------------------------------

/** A questionnaire's answers in one short line (1 least … 5 most), or "–". */
function answersText(q) {
  if (!q) return "–";
  return ANSWER_ITEMS.filter(([k]) => q[k] != null).map(([k, label]) => `${label} ${q[k]}`).join(" · ");
}

// -- the audit log -------------------------------------------------------------------------------

async function openAudit() {
  show("audit-view");
  document.title = "HaptiNet — audit log";
  const box = $("#audit-list");
  box.replaceChildren(h("p.muted", {}, "Loading…"));
  showError($("#audit-error"), null);
  try {
    const { entries } = await api.audit(AUDIT_SHOWN);  // newest first
    box.replaceChildren(entries.length ? auditTable(entries) : h("p.muted", {}, "No entries yet."));
  } catch (e) {
    box.replaceChildren();
    showError($("#audit-error"), e);
  }
  focusHeading("#audit-h");
}

function auditTable(entries) {
  return h("div.table-wrap", {}, h("table#audit-table", {},
    h("caption", {}, `The ${entries.length} newest entries`),
    h("thead", {}, h("tr", {}, ["When", "Who", "What", "On", "From", "Answer", "Detail"]
      .map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", {}, entries.map((e) => h("tr", { dataset: { action: e.action } },
      h("td.small", {}, dateTime(e.t_s)), h("td", {}, e.actor), h("th", { scope: "row" }, e.action),
      h("td.small", {}, e.target || "–"), h("td.small", {}, e.address || "–"),
      h("td.num", {}, String(e.status)), h("td.small", {}, e.detail || ""))))));
}

/** The session means behind the trend charts, as a table (the charts' numbers in text). */
function sessionTable(sessions) {
  return h("div.table-wrap", {}, h("table#patient-sessions", {},
    h("caption", {}, "Per session (means over its complete trials)"),
    h("thead", {}, h("tr", {}, ["Session", "Date", "Complete trials", "Score", "MAE", ...MOVEMENT_COLUMNS.map((c) => c[1])]
      .map((c) => h("th", { scope: "col" }, c)))),
    h("tbody", {}, sessions.map((s) => h("tr", {},
      h("th", { scope: "row" }, h("a", { href: `#/room/${encodeURIComponent(s.room_id)}` }, s.room_id)),
      h("td.small", {}, dateTime(s.started_s)),
      h("td.num", {}, `${s.complete_trials} of ${s.trials}`),
      h("td.num", {}, fmt(s.score, 0, "%")), h("td.num", {}, fmt(s.tracking_mae_cm, 2, "cm")),
      MOVEMENT_COLUMNS.map(([k, , digits, unit]) => h("td.num", { dataset: { metric: k } }, fmt(s[k], digits, unit))))))));
}

async function onErase(ev) {
  ev.preventDefault();
  const code = $("#erase-form").dataset.code;
  const typed = $("#erase-confirm").value.trim();
  if (typed !== code) return;
  const btn = $("#erase-button");
  btn.disabled = true;
  try {
    const r = await api.erasePatient(code, typed);
    state.notice = `Patient ${code} erased: ${r.trials_deleted} trials deleted, `
      + `${r.slots_removed} shared trials without their part, ${r.questionnaires_removed} answers.`;
    location.hash = "#/";
  } catch (e) {
    showError($("#erase-error"), e);
    btn.disabled = false;
  }
}

async function openPatient(code) {
  show("patient-view");
  document.title = `HaptiNet — patient ${code}`;
  $("#patient-h").textContent = `Patient ${code}`;
  $("#notes-form").dataset.code = code;
  $("#patient-csv").href = urls.patientCsv(code);
  $("#patient-csv").setAttribute("download", `haptinet-patient-${code}.csv`);
  $("#patient-json").href = urls.patientJson(code);
  $("#patient-json").setAttribute("download", `haptinet-patient-${code}.json`);
  $("#erase-card").hidden = !state.admin;
  $("#erase-form").dataset.code = code;
  $("#erase-confirm").value = "";
  $("#erase-button").disabled = true;
  showError($("#erase-error"), null);
  showError($("#notes-error"), null);
  showError($("#share-error"), null);
  try {
    const { patients } = await api.patients();
    const p = patients.find((x) => x.code === code);
    $("#patient-notes-edit").value = p ? p.notes || "" : "";
  } catch (e) { showError($("#notes-error"), e); }
  const chart = $("#patient-chart");
  const table = $("#patient-trials");
  chart.replaceChildren();
  table.replaceChildren(h("p.muted", {}, "Loading trials…"));
  try {
    const { trials, sessions } = await api.patientTrials(code);
    // Without per-trial metrics in the list, fetch them (older servers).
    await Promise.all(trials.slice(-60).map(async (t) => {
      if (t.metrics === undefined) {
        try { t.metrics = (await api.trial(t.id)).metrics; } catch { t.metrics = null; }
      }
    }));
    const rows = trials.map((t) => {
      const slot = t.patients ? t.patients.indexOf(code) : -1;
      const m = t.metrics || {};
      const user = m.user || (m.users || []).find((u) => u.slot === slot) || (m.users || [])[slot] || {};
      const room = m.room || {};
      return { t, slot, user, score: user.score ?? room.score, mae: room.tracking_mae_cm, force: user.applied_force_n };
    });
    chart.replaceChildren(lineChart({
      title: `Score over trials — ${code}`, xLabel: "trial (oldest first)", yLabel: "score (%)", yMax: 100,
      points: rows.map((r) => ({ y: r.score, label: `trial ${r.t.id} (${r.t.condition}, ${dateTime(r.t.started_s)})` })),
    }));
    // The trend over sessions (rooms): means over each session's complete trials.
    if (sessions && sessions.length) {
      const label = (s) => `session ${s.room_id} (${dateTime(s.started_s)}, ${s.complete_trials} complete)`;
      const trendScore = lineChart({
        title: `Session-mean score — ${code}`, xLabel: "session (oldest first)", yLabel: "score (%)", yMax: 100,
        points: sessions.map((s) => ({ y: s.score, label: label(s) })),
      });
      trendScore.id = "chart-trend-score";
      const trendSparc = lineChart({
        title: `Session-mean SPARC — ${code} (closer to 0 is smoother)`, xLabel: "session (oldest first)", yLabel: "SPARC",
        points: sessions.map((s) => ({ y: s.sparc, label: label(s) })), digits: 2, negative: true,
      });
      trendSparc.id = "chart-trend-sparc";
      chart.append(h("div.charts", {}, trendScore, trendSparc), sessionTable(sessions));
    }
    if (!rows.length) { table.replaceChildren(h("p.muted", {}, "No trials yet.")); return; }
    table.replaceChildren(h("div.table-wrap", {}, h("table", {},
      h("caption.sr-only", {}, `Trials of ${code}`),
      h("thead", {}, h("tr", {}, ["Date", "Room", "Phase", "Condition", "R", "Predictor", "Latency", "Status", "Score", "MAE", "Own force",
        ...MOVEMENT_COLUMNS.map((c) => c[1]), "Answers", "CSV"]
        .map((c) => h("th", { scope: "col" }, c)))),
      h("tbody", {}, rows.map((r) => h("tr", {},
        h("td.small", {}, dateTime(r.t.started_s)),
        h("td", {}, h("a", { href: `#/room/${encodeURIComponent(r.t.room_id)}` }, r.t.room_id)),
        h("td", {}, r.t.phase || "–"),
        h("td", {}, r.t.condition),
        h("td.num", {}, fmt(r.t.resistance_n, 0, "N")),
        h("td", {}, r.t.predictor),
        h("td.small", {}, r.t.latency_profile),
        h("td", {}, r.t.status),
        h("td.num", {}, fmt(r.score, 0, "%")),
        h("td.num", {}, fmt(r.mae, 2, "cm")),
        h("td.num", {}, fmt(r.force, 2, "N")),
        MOVEMENT_COLUMNS.map(([k, , digits, unit]) => h("td.num", { dataset: { metric: k } }, fmt(r.user[k], digits, unit))),
        h("td.small.answers", {}, answersText(r.t.questionnaire)),
        h("td", {}, h("a", { href: urls.trialCsv(r.t.id), download: `haptinet-trial-${r.t.id}.csv` }, "CSV"))))))));
  } catch (e) {
    table.replaceChildren(h("p.error", {}, e.message));
  }
}

async function onSaveNotes(ev) {
  ev.preventDefault();
  const code = $("#notes-form").dataset.code;
  const err = $("#notes-error");
  showError(err, null);
  try {
    await api.editPatient(code, $("#patient-notes-edit").value);
    announce(`Notes of ${code} saved.`, "ok");
  } catch (e) {
    showError(err, e.message);
  }
}

async function onSharePatient(ev) {
  ev.preventDefault();
  const code = $("#notes-form").dataset.code;
  const err = $("#share-error");
  showError(err, null);
  const user = $("#share-user").value.trim();
  if (!user) { showError(err, "Enter the colleague's username."); return; }
  try {
    await api.sharePatient(code, user);
    $("#share-user").value = "";
    announce(`${code} shared with ${user}: they can read the patient's records now.`, "ok");
  } catch (e) {
    showError(err, e.message);
  }
}

// -- rooms -------------------------------------------------------------------------------------

function openRoom(id, readOnly = false) {
  show("room-view");
  document.body.classList.toggle("read-only", readOnly);
  $$(".therapist-only").forEach((el) => { el.hidden = readOnly; });
  // A viewer can change nothing: no controls to press that would only answer "read-only".
  if (readOnly) $("#stop-button").hidden = true;
  $("#read-only-note").hidden = !readOnly;
  state.room = new RoomPage(id, { readOnly, token: state.token, onGone: () => { if (!readOnly) location.hash = "#/"; } });
  state.room.start();
}

// -- token links (/?token=…) -------------------------------------------------------------------

async function openToken(token) {
  state.token = token;
  useToken(token);
  let st;
  try {
    st = await api.status();
  } catch (e) {
    show("token-view");
    $("#token-h").textContent = "This link does not work";
    $("#token-message").replaceChildren(h("p", {}, `${e.message}. The link may have expired or its room may be closed.`),
      h("p", {}, h("a", { href: "/" }, "Go to the therapist login")));
    return;
  }
  const room = (st.rooms || [])[0];
  let role = st.role;
  if (!role && room) role = await roleFromSocket(token);
  state.role = role;
  if (role === "patient" || role === "terminal") {
    show("token-view");
    const patientUrl = `/patient?token=${encodeURIComponent(token)}`;
    if (role === "patient") {
      $("#token-h").textContent = "This is a patient link";
      $("#token-message").replaceChildren(
        h("p", {}, "This link belongs to a patient's game screen, not to the therapist dashboard. Nothing was changed."),
        h("p", {}, h("a", { href: patientUrl, id: "patient-page-link" }, "Open the patient page")));
    } else {
      $("#token-h").textContent = "This is a terminal token";
      $("#token-message").replaceChildren(
        h("p", {}, "This token is for a robot terminal's device agent (haptinet agent --token …), not for the dashboard. Nothing was changed."));
    }
    return;
  }
  if (!room) {
    show("token-view");
    $("#token-h").textContent = "Room not found";
    $("#token-message").replaceChildren(h("p", {}, "The room of this link is not live any more."));
    return;
  }
  $("#account").hidden = true;
  openRoom(room.id, true);
}

/** The token's role from the view socket's welcome (for servers whose /api/status has no role). */
function roleFromSocket(token) {
  return new Promise((resolve) => {
    let ws;
    const done = (r) => { try { ws.close(); } catch { /* closed */ } resolve(r); };
    try { ws = new WebSocket(urls.viewSocket()); } catch { resolve("viewer"); return; }
    const timer = setTimeout(() => done("viewer"), 3000);
    ws.onopen = () => ws.send(JSON.stringify({ type: "hello", protocol: 1, token, client: "haptinet-dashboard" }));
    ws.onmessage = (ev) => {
      clearTimeout(timer);
      let msg = {};
      try { msg = JSON.parse(ev.data); } catch { /* ignore */ }
      done(msg.type === "welcome" ? msg.role : "terminal");
    };
    ws.onerror = () => { clearTimeout(timer); done("terminal"); };
  });
}

// -- STOP --------------------------------------------------------------------------------------

async function onStop() {
  if (state.token) {
    announce("Viewers are read-only: log in as a therapist to stop the room.", "error");
    return;
  }
  if (state.room) return state.room.stop();
  try {
    const { live } = await api.rooms();
    if (!live.length) { announce("No live rooms to stop.", "info"); return; }
    const results = await Promise.allSettled(live.map((r) => api.action(r.id, "stop")));
    const failed = results.filter((r) => r.status === "rejected");
    if (failed.length) announce(`STOP failed for ${failed.length} room(s): ${failed[0].reason.message}`, "error");
    else announce(`STOP sent to ${live.length} live room(s): motors off.`, "ok");
    if (state.rooms) state.rooms.reload();
  } catch (e) {
    announce(`STOP failed: ${e.message}`, "error");
  }
}

// -- wiring ------------------------------------------------------------------------------------

function wireStatic() {
  $("#login-form").addEventListener("submit", onLogin);
  // Erase: the button wakes only when the code typed is the patient's, then asks once more.
  $("#erase-confirm").addEventListener("input", () => {
    $("#erase-button").disabled = $("#erase-confirm").value.trim() !== $("#erase-form").dataset.code;
  });
  $("#erase-form").addEventListener("submit", onErase);
  $("#logout").addEventListener("click", onLogout);
  $("#patient-form").addEventListener("submit", onAddPatient);
  $("#room-form").addEventListener("submit", onCreateRoom);
  $("#notes-form").addEventListener("submit", onSaveNotes);
  $("#share-form").addEventListener("submit", onSharePatient);
  $("#room-users").addEventListener("change", renderSlotPatients);
  for (const sel of ["#room-resistance", "#room-latency", "#plan-on"]) $(sel).addEventListener("change", syncFormVisibility);
  $("#stop-button").addEventListener("click", onStop);
  document.addEventListener("keydown", (ev) => {
    if (ev.key === "Escape" && !$("#stop-button").hidden && !ev.repeat) {
      ev.preventDefault();
      onStop();
    }
  });
  window.addEventListener("hashchange", route);
  renderSlotPatients();
  syncFormVisibility();
}

export { focusHeading };

boot();
