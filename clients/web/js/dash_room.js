// The room page: status and lobby (polled ~2 Hz), controls, join links and QR codes, the live
// view from /ws/view, and the results with their plots.

import { api, urls, ApiError } from "./api.js";
import { $, h, fmt, showError, announce, decodeFlags } from "./dash_util.js";
import { loadRenderer } from "./dash_live.js";
import { renderResults, summarise } from "./dash_results.js";
import { lateCell, linkLimit, LOOP_P99_WARN_MS, renderAnswers, renderTimeline } from "./dash_session.js";

const POLL_MS = 500;
export const READ_ONLY_START = "Viewers are read-only: log in as a therapist to start trials.";

export class RoomPage {
  constructor(id, { readOnly = false, token = null, onGone = () => {} } = {}) {
    this.id = id; this.readOnly = readOnly; this.token = token; this.onGone = onGone;
    this.status = null; this.frame = null; this.alive = true; this.closed = false;
    this.resultsKey = null; this.viewerToken = readOnly ? token : null;
    this.handlers = [];
    this.closeArmed = 0;
  }

  start() {
    $("#room-h").textContent = `Room ${this.id}`;
    document.title = `HaptiNet — room ${this.id}`;
    $("#results").replaceChildren(h("p.muted", {}, "No finished trials yet."));
    $("#links").replaceChildren(h("p.muted", {}, "Loading links…"));
    $("#lobby-table tbody").replaceChildren();
    $("#live-status").textContent = "Not connected.";
    showError($("#room-error"), null);
    this.bind("#btn-start", () => this.action("start"));
    this.bind("#btn-pause", () => this.action("pause"));
    this.bind("#btn-next", () => this.action("next"));
    this.bind("#btn-anyway", () => this.action("next", { skip_questionnaires: true }));
    this.bind("#btn-close", () => this.closeRoom());
    $("#btn-close").textContent = "Close room";
    if (!this.readOnly) this.loadLinks();
    this.poll();
  }

  bind(sel, fn) {
    const el = $(sel);
    el.addEventListener("click", fn);
    this.handlers.push([el, fn]);
  }

  destroy() {
    this.alive = false;
    clearTimeout(this.pollTimer);
    clearTimeout(this.resultsTimer);
    for (const [el, fn] of this.handlers) el.removeEventListener("click", fn);
    this.stopLive();
  }

  // -- status and lobby --------------------------------------------------------------------------

  async poll() {
    if (!this.alive) return;
    // One poll chain only: an action's immediate re-poll supersedes the one in flight.
    const gen = (this.pollGen = (this.pollGen || 0) + 1);
    try {
      const st = await api.room(this.id);
      if (!this.alive || gen !== this.pollGen) return;
      this.status = st;
      this.render();
      if (!this.live && (this.viewerToken || this.readOnly)) this.startLive();
      // A new answer changes the results too (the answers table), not only a trial's end.
      const key = `${st.trials_done}:${st.state}:${JSON.stringify(st.session?.answered ?? {})}`;
      if (!this.readOnly && key !== this.resultsKey && st.state !== "running") {
        this.resultsKey = key;
        this.loadResults();
        // The records are written by the server's DB thread: look again once they have landed.
        clearTimeout(this.resultsTimer);
        this.resultsTimer = setTimeout(() => { if (this.alive) this.loadResults(); }, 1200);
      }
    } catch (e) {
      if (!this.alive || gen !== this.pollGen) return;
      if (e instanceof ApiError && e.status === 404) { this.roomClosed(); return; }
      if (e instanceof ApiError && e.status === 401 && this.readOnly) {
        this.setState("closed");
        showError($("#room-error"), "This link has expired or its room was closed.");
        return;
      }
      showError($("#room-error"), e);
    }
    this.pollTimer = setTimeout(() => this.poll(), POLL_MS);
  }

  roomClosed() {
    this.closed = true;
    this.setState("closed");
    $("#room-phase").textContent = "–";
    $("#room-trial").textContent = "–";
    $("#room-clock").textContent = "–";
    $("#lobby-table tbody").replaceChildren(h("tr", {}, h("td", { colspan: 7 }, "The room is closed: no terminals.")));
    for (const id of ["#btn-start", "#btn-pause", "#btn-next", "#btn-close"]) $(id).disabled = true;
    $("#btn-anyway").hidden = true;
    this.stopLive();
    $("#live-status").textContent = "The room is closed.";
    if (!this.readOnly) {
      $("#links").replaceChildren(h("p.muted", {}, "The room is closed: its links no longer work."));
      this.loadResults();
    }
  }

  setState(stateName) {
    const badge = $("#room-state");
    badge.textContent = stateName;
    badge.className = `state-badge state-${stateName.replace(/ /g, "-")}`;
  }

  render() {
    const st = this.status;
    const ss = st.session || {};
    const running = st.state === "running";
    // The plan's end disables Start and Next: the server would refuse them anyway.
    const planDone = ss.complete === true;
    $("#btn-start").disabled = planDone || running;
    $("#btn-next").disabled = planDone || running;
    $("#btn-pause").disabled = !running;
    $("#btn-close").disabled = false;
    $("#room-h").textContent = st.name ? `Room: ${st.name}` : `Room ${st.id}`;
    // STOPPED is its own state for the therapist (the lifecycle calls it "results").
    this.setState(ss.stopped && st.state === "results" ? "stopped"
      : planDone && st.state === "results" ? "plan complete" : st.state);
    const cfg = st.config || {};
    const phases = Array.isArray(ss.phases) ? ss.phases : [];
    const plan = Array.isArray(st.plan) && st.plan.length ? st.plan : (Array.isArray(cfg.plan) ? cfg.plan : null);
    const shown = ss.trial;        // the running trial, else the last one ended
    const phase = running && shown ? shown.phase : ss.phase;
    const pIdx = running && shown ? shown.phase_index : ss.phase_index;
    $("#room-phase").textContent = planDone ? "plan complete"
      : phase ? `${phase}${phases.length > 1 ? ` (phase ${pIdx + 1} of ${phases.length})` : ""}` : "–";
    const tr = st.trial;
    const of = (t) => `${t.phase} ${t.number}${t.of ? ` of ${t.of}` : ""}`;
    $("#room-trial").textContent = tr && shown
      ? `${of(shown)} · score ${fmt(tr.score, 0, "%")}`
      : `${ss.done ?? st.trials_done} done${ss.total ? ` of ${ss.total}` : ""}`;
    $("#room-next").textContent = planDone ? "nothing: every phase has run"
      : ss.next ? `${of(ss.next)}${ss.trials_left != null ? ` · ${ss.trials_left} trial${ss.trials_left === 1 ? "" : "s"} left` : ""}`
      : running ? "after this trial" : "–";
    renderTimeline($("#room-timeline"), phases);
    renderAnswers($("#room-answers"), $("#room-screens"), ss, st);
    const waiting = Array.isArray(ss.questionnaires) && ss.questionnaires.length > 0;
    $("#btn-anyway").hidden = this.readOnly || !waiting || running || planDone;
    if (tr && typeof tr.game_t_s === "number") {
      $("#room-clock").textContent = tr.game_t_s < 0
        ? `countdown ${(-tr.game_t_s).toFixed(1)} s`
        : `${tr.game_t_s.toFixed(1)} of ${fmt(cfg.seconds, 0, "s")}`;
    } else {
      $("#room-clock").textContent = planDone ? "plan complete"
        : st.autostart ? "the plan runs: the next trial starts by itself"
          : st.held_between_phases ? "paused between phases: Start runs the next phase"
            : "waiting for Start (or Next for one trial)";
    }
    $("#room-settings").textContent = [
      `${cfg.users} ${cfg.users === 1 ? "user" : "users"}`, cfg.condition, `R ${fmt(cfg.resistance_n, 0, "N")}`,
      (cfg.predictor || "").toUpperCase(), `latency ${cfg.latency}`, `${fmt(cfg.seconds, 0, "s")} trials`,
      channelText(cfg.channel), cfg.deadband ? "deadband on" : "deadband off",
      fallbackText(tr, cfg, st.terminals),
      plan && plan.length > 1 ? `plan: ${plan.map((p) => `${p.phase} (${p.condition}) ${p.trials}`).join(" → ")}` : null,
      cfg.autostart ? "autostart" : null,
      cfg.pause_between_phases ? "pause between phases" : null,
    ].filter(Boolean).join(" · ");
    const last = st.last_result;
    $("#room-last").textContent = last
      ? `trial ${last.trial} ${last.status}${last.phase ? ` (${last.phase} ${last.in_phase ?? "?"}${last.of ? ` of ${last.of}` : ""})` : ""}: score ${fmt(last.room?.score, 0, "%")}, MAE ${fmt(last.room?.tracking_mae_cm, 2, "cm")}`
      : "–";
    this.renderLobby();
  }

  renderLobby() {
    const st = this.status;
    const frameTerms = (this.frame && this.frame.terminals) || [];
    const patients = (st.config && st.config.patients) || [];
    const rows = st.terminals.map((t) => {
      const rep = t.report || {};
      const ft = frameTerms.find((x) => x.slot === t.slot);
      const bits = ft && typeof ft.flags === "number" ? ft.flags : rep.flags;
      const flags = decodeFlags(bits);
      const delay = typeof rep.link_delay_ms === "number" && rep.link_delay_ms >= 0 ? rep.link_delay_ms : null;
      return h("tr", { dataset: { slot: t.slot, connected: t.connected ? "yes" : "no" } },
        h("th", { scope: "row" }, `Terminal ${t.slot + 1}`),
        h("td", {}, patients[t.slot] || "–"),
        h("td", {}, t.connected
          ? h("span.ok-text.connected", {}, "✓ connected")
          : h("span.bad-text.disconnected", {}, t.dropped_s_ago != null ? `✗ dropped ${t.dropped_s_ago.toFixed(0)} s ago` : "✗ not connected")),
        lateCell(delay, linkLimit(st.config), "link delay", fmt(delay, 1, "ms")),
        lateCell(rep.loop_p99_ms, LOOP_P99_WARN_MS, "loop lateness", fmt(rep.loop_p99_ms, 2, "ms")),
        h("td.flags", {}, flags.length ? flags.map((fl) => h(`span.flag${fl.severe ? ".severe" : ""}`, {}, fl.name)) : h("span.muted", {}, "none")),
        h("td.small", {}, hardwareText(t)));
    });
    $("#lobby-table tbody").replaceChildren(...rows);
    const lines = $("#physio-lines");
    if (lines) lines.replaceChildren(...physioLines(st.terminals));
  }

  // -- actions -----------------------------------------------------------------------------------

  async action(name, body = {}) {
    const err = $("#room-error");
    showError(err, null);
    if (this.readOnly) {
      const what = { start: "start trials", pause: "pause trials", next: "start the next trial", close: "close the room" }[name] || name;
      const msg = name === "start" ? READ_ONLY_START : `Viewers are read-only: log in as a therapist to ${what}.`;
      showError(err, msg);
      announce(msg, "error");
      return;
    }
    try {
      const res = await api.action(this.id, name, body);
      announce(name === "start" || name === "next"
        ? `Trial ${res.trial ?? ""} starting.` : name === "pause" ? "Trial paused." : `${name} done.`, "ok");
    } catch (e) {
      showError(err, e.message);
    }
    clearTimeout(this.pollTimer);
    this.poll();
  }

  async closeRoom() {
    if (this.readOnly) return this.action("close");
    const btn = $("#btn-close");
    if (Date.now() - this.closeArmed > 5000) {
      this.closeArmed = Date.now();
      btn.textContent = "Confirm close";
      announce("Press “Confirm close” to close the room: its links stop working.", "info");
      setTimeout(() => { if (this.alive && Date.now() - this.closeArmed >= 5000) btn.textContent = "Close room"; }, 5100);
      return;
    }
    this.closeArmed = 0;
    btn.textContent = "Close room";
    try {
      await api.action(this.id, "close");
      announce("Room closed.", "ok");
    } catch (e) { showError($("#room-error"), e.message); }
    clearTimeout(this.pollTimer);
    this.poll();
  }

  async stop() {
    if (this.readOnly) { announce("Viewers are read-only: log in as a therapist to stop the room.", "error"); return; }
    if (this.closed) { announce("The room is closed: nothing to stop.", "info"); return; }
    try {
      await api.action(this.id, "stop");
      announce("STOP sent: motors off.", "ok");
    } catch (e) {
      announce(`STOP failed: ${e.message}`, "error");
      showError($("#room-error"), `STOP failed: ${e.message}`);
    }
    clearTimeout(this.pollTimer);
    this.poll();
  }

  // -- links -------------------------------------------------------------------------------------

  async loadLinks() {
    const box = $("#links");
    let links = null;
    let qr = true;
    try {
      links = await api.links(this.id);
    } catch (e) {
      // Servers without GET …/links: the tokens this tab received when it created the room.
      const saved = JSON.parse(sessionStorage.getItem(`haptinet.created.${this.id}`) || "null");
      if (!saved) {
        box.replaceChildren(h("p.error", {}, `The join links cannot be shown: ${e.message}`));
        return;
      }
      qr = false;
      const t = saved.tokens;
      links = {
        terminals: t.terminals.map((tok, slot) => ({ slot, token: tok, command: saved.links.agents[slot] })),
        patients: t.patients.map((tok, slot) => ({ slot, token: tok, url: `${location.origin}/patient?token=${encodeURIComponent(tok)}` })),
        viewer: { token: t.viewer, url: `${location.origin}/?token=${encodeURIComponent(t.viewer)}` },
        lab_url: null,
      };
    }
    if (!this.alive) return;
    this.viewerToken = links.viewer && links.viewer.token;
    if (!this.live) this.startLive();
    const boxes = links.terminals.map((t) => {
      const p = (links.patients || []).find((x) => x.slot === t.slot);
      return h("div.link-box", { dataset: { slot: t.slot } },
        h("h3", {}, `Terminal ${t.slot + 1}`),
        h("p", {}, h("strong", {}, "Device agent command")),
        h("code.cmd.terminal-command", { dataset: { slot: t.slot } }, t.command),
        h("p.small", {}, "Token: ", h("code.terminal-token", { dataset: { slot: t.slot } }, t.token)),
        h("button.secondary.small", { type: "button", onclick: () => copy(t.command, `Command for terminal ${t.slot + 1} copied.`) }, "Copy command"),
        p ? [
          h("p", {}, h("strong", {}, "Patient screen")),
          h("p", {}, h("a.patient-link", { href: p.url, target: "_blank", rel: "noopener", dataset: { slot: p.slot } }, `Open patient view ${p.slot + 1}`)),
          h("p.small", {}, "Token: ", h("code.patient-token", {}, p.token)),
          qr ? h("img.qr", { src: urls.qr(this.id, p.slot), alt: `QR code of the patient link for terminal ${p.slot + 1}`, width: 160, height: 160 }) : null,
        ] : null);
    });
    const v = links.viewer;
    box.replaceChildren(...[
      h("div.links-grid", {}, boxes),
      v ? h("p", {}, h("strong", {}, "Read-only viewer: "), h("a.viewer-link", { href: v.url, target: "_blank", rel: "noopener" }, "viewer link"),
        " · token ", h("code.viewer-token", {}, v.token)) : null,
      links.lab_url ? h("p", {}, h("a", { href: links.lab_url, target: "_blank", rel: "noopener" }, "3D lab view")) : null,
      qr ? null : h("p.muted.small", {}, "QR codes need a newer server (GET /api/rooms/{id}/links)."),
    ].filter(Boolean));
  }

  // -- live view ---------------------------------------------------------------------------------

  async startLive() {
    const token = this.viewerToken;
    if (!token || this.live || this.closed) return;
    this.live = "starting";
    const { GameCanvas, ViewSocket, shared } = await loadRenderer();
    if (!this.alive) return;
    const canvas = $("#live-canvas");
    this.canvas = new GameCanvas(canvas, { ownSlot: null });
    this.canvas.start();
    this.rendererName = shared ? "shared renderer" : "fallback renderer";
    $("#live-status").textContent = `Connecting (${this.rendererName})…`;
    let frames = 0;
    this.socket = new ViewSocket(urls.viewSocket(), token, {
      onFrame: (fr) => {
        this.frame = fr;
        this.canvas.push(fr);
        if (++frames === 1 || frames % 30 === 0) {
          $("#live-status").textContent = `Live · ${fr.state}${fr.trial ? ` · trial ${fr.trial}` : ""} · ${this.rendererName}`;
        }
      },
      onEvent: () => {},
      onError: (e) => { $("#live-status").textContent = `Live view: ${e.message || e}`; },
    });
    this.live = "on";
  }

  stopLive() {
    try { this.socket && this.socket.close(); } catch { /* closed */ }
    try { if (this.canvas) (this.canvas.destroy ? this.canvas.destroy() : this.canvas.stop()); } catch { /* stopped */ }
    this.socket = null; this.canvas = null; this.live = null;
  }

  // -- results -----------------------------------------------------------------------------------

  async loadResults() {
    const box = $("#results");
    let res;
    try {
      res = await api.results(this.id);
    } catch (e) {
      if (!(e instanceof ApiError) || ![404, 405].includes(e.status)) {
        box.replaceChildren(h("p.error", {}, e.message));
        return;
      }
      try { res = await this.resultsFromTrials(); } catch (e2) {
        box.replaceChildren(h("p.error", {}, e2.message));
        return;
      }
    }
    if (!this.alive) return;
    renderResults(box, res, this.status && this.status.config);
  }

  /** Older servers: one "training" phase from …/trials and each /api/trials/{id}. */
  async resultsFromTrials() {
    const { trials } = await api.roomTrials(this.id);
    const done = trials.filter((t) => t.status !== "running");
    await Promise.all(done.map(async (t) => { t.metrics = (await api.trial(t.id)).metrics; }));
    const byPhase = new Map();
    for (const t of done) {
      const ph = t.phase || "training";
      if (!byPhase.has(ph)) byPhase.set(ph, { phase: ph, condition: t.condition, trials: [] });
      byPhase.get(ph).trials.push(t);
    }
    const phases = [...byPhase.values()].map((p) => ({ ...p, summary: summarise(p.trials) }));
    return { phases, improvement: {} };
  }
}

async function copy(text, msg) {
  try { await navigator.clipboard.writeText(text); announce(msg, "ok"); } catch { announce("Copy is not available here: select the text instead.", "info"); }
}

/** The lobby's physiological lines (issue 18): per terminal whose agent reported its LSL
 * streams, a warning for each stream it did not find and for what its last upload lacked or
 * lost, else one plain line naming its streams. Nothing for a terminal that never reported. */
export function physioLines(terminals) {
  const out = [];
  for (const t of terminals || []) {
    const ph = t.physio;
    if (!ph) continue;
    const who = `terminal ${t.slot + 1}`;
    const warn = (text) => out.push(h("li.warn-text.physio-warning", { dataset: { slot: t.slot } }, `⚠ ${text}`));
    for (const name of ph.missing || []) warn(`${who}: LSL stream '${name}' not found`);
    const up = ph.last_upload;
    if (up) {
      for (const name of up.missing || []) warn(`${who}: trial ${up.trial} was recorded without LSL stream '${name}'`);
      for (const [name, n] of Object.entries(up.dropped || {})) if (n > 0) warn(`${who}: trial ${up.trial} lost ${n} samples of '${name}'`);
    }
    if (!(ph.missing || []).length && (ph.streams || []).length) {
      const names = ph.streams.map((s) => `${s.name} (${s.type}, ${Array.isArray(s.channels) ? s.channels.length : s.channels} ch, ${fmt(s.srate, 0, "Hz")})`);
      out.push(h("li.physio-ok", { dataset: { slot: t.slot } }, `${who}: LSL streams ${names.join(", ")}`));
    }
  }
  return out;
}

/** The lobby's Device cell: the board the terminal said it drives (model, serial, firmware,
 * calibration date), else its --device text. */
function hardwareText(t) {
  const hw = t.hardware;
  if (!hw) return t.device || "–";
  if (hw.device_id === "sim") return `simulated (${hw.serial_number})`;
  const parts = [`${hw.device_id} sn ${hw.serial_number}`];
  if (hw.firmware) parts.push(`fw ${hw.firmware}`);
  parts.push(hw.calibrated ? `calibrated ${hw.calibrated}` : "not calibrated");
  return parts.join(" · ");
}

/** What the running trial runs instead of the room's channel and deadband, and why (a terminal
 * that speaks only wire protocol 1 cannot run them: docs/protocol.md, "Versions"); null when it
 * runs what the room asks, or no trial runs. */
function fallbackText(tr, cfg, terminals) {
  if (!tr || typeof tr.channel !== "string") return null;
  if (tr.channel === (cfg.channel || "gain") && tr.deadband === Boolean(cfg.deadband)) return null;
  const old = (terminals || []).filter((t) => t.protocol === 1).map((t) => t.slot + 1);
  const why = old.length ? `terminal ${old.join(", ")} speaks only protocol 1` : "a solo phase";
  return `this trial runs the ${channelText(tr.channel)}, deadband ${tr.deadband ? "on" : "off"} (${why})`;
}

/** The room's haptic channel in the settings line (a config without one ran the gain schedule). */
function channelText(channel) {
  return channel === "passivity" ? "passivity layer" : "gain schedule";
}
