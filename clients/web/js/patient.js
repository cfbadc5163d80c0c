// The patient game view: /patient?token=<patient token> (docs/web.md).
import { ViewSocket, viewSocketUrl, ERROR_TEXT } from "./view_socket.js";
import { GameCanvas, gameForSlot, SLOT_COLOURS } from "./game_canvas.js";
import { Questionnaire } from "./questionnaire.js";

const $ = (id) => document.getElementById(id);
const isNum = (v) => typeof v === "number" && Number.isFinite(v);

const PHASE_NAMES = { baseline: "Baseline", training: "Training", "post-test": "Final test" };
const SCORE_ANNOUNCE_S = 15;   // at most one spoken score update per this many seconds

function phaseTitle(name) {
  if (!name) return "";
  return PHASE_NAMES[name] || name.charAt(0).toUpperCase() + name.slice(1);
}

class PatientPage {
  constructor(token) {
    this.token = token;
    this.slot = null;
    this.room = null;
    this.config = null;
    this.lastFrame = null;
    this.lastRun = null;          // the latest running frame
    this.asked = new Set();       // phase keys already asked about
    this.partnerDown = new Set();
    this.countShown = null;
    this.goUntil = 0;
    this.lastScoreSpoken = 0;
    this.lastTrialSeen = null;
    this.canvas = new GameCanvas($("canvas"), { ownSlot: null, highContrast: true });
    this.quest = new Questionnaire($("quest"), (body) => this.postAnswers(body), () => this.render());
    this.socket = new ViewSocket(viewSocketUrl(), token, {
      onWelcome: (m) => this.welcome(m),
      onFrame: (f) => this.frame(f),
      onEvent: (e) => this.event(e),
      onError: (e) => this.error(e),
      onClose: (c) => this.closed(c),
      onStatus: (text) => this.setStatus(text),
    });
    $("game").hidden = false;
    this.canvas.start();
    window.haptinet = { page: this, canvas: this.canvas, socket: this.socket };
  }

  announce(text) {
    const a = $("announce");
    a.textContent = "";
    // A fresh text node each time so screen readers speak repeated messages too.
    requestAnimationFrame(() => { a.textContent = text; });
  }

  setStatus(text) {
    $("status").textContent = text;
  }

  welcome(m) {
    this.slot = isNum(m.slot) && m.slot >= 0 ? m.slot : null;
    this.room = m.room;
    this.canvas.setOwnSlot(this.slot);
    const legend = $("legend-partners");
    legend.replaceChildren();
    for (let i = 0; i < (m.users || 0); i += 1) {
      if (i === this.slot) continue;
      const key = document.createElement("span");
      key.className = "key key-partner";
      key.style.setProperty("--partner", SLOT_COLOURS[i % SLOT_COLOURS.length]);
      key.textContent = `Partner ${i + 1}`;
      legend.append(key);
    }
    document.body.dataset.slot = String(this.slot ?? "");
    this.setStatus("Waiting for your therapist…");
    this.fetchConfig();
  }

  async fetchConfig() {
    try {
      const r = await fetch(`/api/rooms/${encodeURIComponent(this.room)}`, {
        headers: { Authorization: `Bearer ${this.token}` },
      });
      if (r.ok) {
        const body = await r.json();
        this.config = { ...(body.config || {}), plan: body.plan || body.config?.plan || null };
        this.render();
      }
    } catch (_) { /* the page works without it: "Trial 3" instead of "Trial 3 of 5" */ }
  }

  /** Trials in the current phase (0/null: no limit or unknown). */
  trialsInPhase(frame) {
    const cfg = this.config;
    if (!cfg) return null;
    if (Array.isArray(cfg.plan) && cfg.plan.length && isNum(frame?.phase_index)) {
      const ph = cfg.plan[frame.phase_index] || cfg.plan.find((p) => p.phase === frame.phase);
      return ph && isNum(ph.trials) ? ph.trials : null;
    }
    return isNum(cfg.trials) ? cfg.trials : null;
  }

  phaseKey(f) {
    return `${f.phase_index ?? ""}:${f.phase ?? ""}`;
  }

  frame(f) {
    const prev = this.lastFrame;
    this.lastFrame = f;
    this.canvas.push(f);
    const running = f.state === "running";
    if (running) {
      // A trial of a new phase while the previous phase was never asked about.
      if (this.lastRun && f.phase !== undefined && this.phaseKey(f) !== this.phaseKey(this.lastRun)
          && this.lastRun.trial !== undefined) {
        this.askFor(this.lastRun);
      }
      this.lastRun = f;
    } else if (prev && prev.state === "running" && this.lastRun && f.phase !== undefined
               && this.phaseKey(f) !== this.phaseKey(this.lastRun)) {
      // The trial ended and the room moved on to another phase.
      this.askFor(this.lastRun);
    }
    if (running && f.trial !== this.lastTrialSeen) {
      this.lastTrialSeen = f.trial;
      this.lastScoreSpoken = 0;
    }
    if (prev && prev.state === "running" && !running) {
      const s = f.last && isNum(f.last.score) ? ` Score ${Math.round(f.last.score)}.` : "";
      this.announce(`Trial finished.${s}`);
    }
    this.render();
  }

  event(e) {
    if (e.kind === "partner_dropped" && e.slot !== this.slot) {
      this.partnerDown.add(e.slot);
      this.announce("Your partner's connection dropped.");
    } else if (e.kind === "partner_back") {
      this.partnerDown.delete(e.slot);
      if (!this.partnerDown.size) this.announce("Your partner is back.");
    } else if (e.kind === "phase_end") {
      const f = this.lastRun || this.lastFrame || {};
      this.askFor({ ...f, phase: e.phase ?? f.phase, phase_index: e.phase_index ?? f.phase_index,
        condition: e.condition ?? f.condition });
    } else if ((e.kind === "catch" || e.kind === "miss") && isNum(e.score)) {
      const now = performance.now() / 1000;
      if (now - this.lastScoreSpoken > SCORE_ANNOUNCE_S) {
        this.lastScoreSpoken = now;
        this.announce(`Score ${Math.round(e.score)}.`);
      }
    }
    this.render();
  }

  askFor(f) {
    const key = this.phaseKey(f);
    if (this.asked.has(key)) return;
    this.asked.add(key);
    const solo = f.condition === "solo";
    this.quest.show(f.phase || "training", solo);
  }

  async postAnswers(body) {
    const r = await fetch("/api/questionnaire", {
      method: "POST",
      headers: { Authorization: `Bearer ${this.token}`, "Content-Type": "application/json" },
      body: JSON.stringify(body),
    });
    if (!r.ok) {
      let msg = `error ${r.status}`;
      try { msg = (await r.json()).error || msg; } catch (_) { /* not JSON */ }
      throw new Error(msg);
    }
  }

  error(e) {
    if (!e.fatal) return;
    this.fatalScreen(e.code === "auth" ? "This link does not work" : "The game has stopped",
      e.text || ERROR_TEXT[e.code] || e.message);
  }

  closed(c) {
    if (c.fatal) return;
    if (!c.willRetry) return;
    this.setStatus("Connection lost. Reconnecting…");
  }

  fatalScreen(title, text) {
    this.canvas.stop();
    this.canvas.destroy();
    this.quest.hide();
    $("game").hidden = true;
    $("game").remove();
    $("fatal-title").textContent = title;
    $("fatal-text").textContent = text;
    $("fatal").hidden = false;
    document.title = `HaptiNet — ${title}`;
  }

  render() {
    const f = this.lastFrame;
    if (!f) return;
    const running = f.state === "running";
    const down = [...this.partnerDown].filter((s) => s !== this.slot);
    const offline = running && Array.isArray(f.terminals)
      ? f.terminals.filter((t) => t.slot !== this.slot && t.connected === false).length : 0;

    // Trial x of y · phase
    const trial = running ? f.trial : f.last?.trial;
    const total = this.trialsInPhase(f);
    $("trial").textContent = isNum(trial)
      ? `Trial ${trial}${total ? ` of ${total}` : ""}` : "Trial —";
    const phases = isNum(f.phases) && f.phases > 1 && isNum(f.phase_index)
      ? ` (part ${f.phase_index + 1} of ${f.phases})` : "";
    $("phase").textContent = f.phase ? `${phaseTitle(f.phase)}${phases}` : "";

    // Score
    const g = running ? gameForSlot(f, this.slot) : null;
    const score = g && isNum(g.score) ? g.score : running ? null : f.last?.score;
    $("score").textContent = isNum(score) ? String(Math.round(score)) : "—";
    $("caught").textContent = g && isNum(g.caught) && isNum(g.dropped) && g.dropped > 0
      ? `${g.caught} of ${g.dropped} caught` : "";

    // Countdown: "3, 2, 1, Go!"
    let cd = isNum(f.countdown_s) ? f.countdown_s : 0;
    if (!isNum(f.countdown_s) && running && isNum(f.game_t) && f.game_t < 0) cd = -f.game_t;
    const now = performance.now();
    let shown = null;
    if (running && cd > 0) {
      shown = String(Math.ceil(cd - 1e-6));
      this.goUntil = -1;
    } else if (running && this.goUntil === -1) {
      this.goUntil = now + 900;
    }
    if (shown === null && running && this.goUntil > now) shown = "Go!";
    if (!running) this.goUntil = 0;
    const box = $("countdown");
    if (shown !== this.countShown) {
      this.countShown = shown;
      box.hidden = shown === null;
      box.textContent = shown ?? "";
      if (shown) this.announce(shown);
      if (shown === "Go!") setTimeout(() => this.render(), 950);
    }

    // Status line
    let status;
    if (down.length || offline) status = "Your partner's connection dropped";
    else if (running && cd > 0) status = "Get ready…";
    else if (running) status = "Follow the yellow line and catch the balls";
    else if (f.state === "closed") status = "The session has ended. Thank you!";
    else if (f.state === "lobby" || f.state === "created") status = "Waiting for everyone to join…";
    else status = "Waiting for your therapist…";
    if (this.socket && !this.socket.connected) status = "Connection lost. Reconnecting…";
    this.setStatus(status);
    document.body.dataset.state = f.state;
  }
}

function main() {
  const token = new URLSearchParams(window.location.search).get("token") || "";
  if (!token) {
    const page = document.getElementById("fatal");
    document.getElementById("game").remove();
    document.getElementById("fatal-title").textContent = "This link does not work";
    document.getElementById("fatal-text").textContent = ERROR_TEXT.auth;
    page.hidden = false;
    return;
  }
  new PatientPage(token); // eslint-disable-line no-new
}

main();
