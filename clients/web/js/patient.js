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
    this.lastFrame = null;
    this.lastRun = null;          // the latest running frame
    this.submitted = new Set();   // phases whose answers this page has stored
    this.asking = null;           // the phase of the questionnaire the server asked for
    this.partnerDown = new Set();
    this.countShown = null;
    this.goUntil = 0;
    this.lastScoreSpoken = 0;
    this.lastTrialSeen = null;
    this.canvas = new GameCanvas($("canvas"), { ownSlot: null, highContrast: true });
    this.quest = new Questionnaire($("quest"), (body) => this.postAnswers(body), () => {
      if (this.lastFrame) this.syncQuestionnaire(this.lastFrame);
      this.render();
    });
    this.socket = new ViewSocket(viewSocketUrl(), token, {
      onWelcome: (m) => this.welcome(m),
      onFrame: (f) => this.frame(f),
      onEvent: (e) => this.event(e),
      onError: (e) => this.error(e),
      onClose: (c) => this.closed(c),
      onStatus: (text) => this.setStatus(text),
      // Its room is on another node now (this page's died, or the link named the wrong one):
      // the page is that node's from here on, so its answers are posted where the room is.
      onMoved: (base) => window.location.replace(`${base}${window.location.pathname}${window.location.search}`),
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
  }

  /** The questionnaire this patient owes, from the server's session state: the first ended
   * phase whose answers the server still awaits from this slot (null: none). */
  owed(f) {
    const qs = f.session && Array.isArray(f.session.questionnaires) ? f.session.questionnaires : [];
    return qs.find((q) => Array.isArray(q.waiting) && q.waiting.includes(this.slot)
      && !this.submitted.has(q.phase)) || null;
  }

  /** Show or hide the questionnaire: the server says what is owed; it is asked between trials
   * only (a trial started anyway hides it until that trial has ended, never loses it). */
  syncQuestionnaire(f) {
    if (this.slot === null) return;
    const q = this.quest;
    if (f.state === "running" || f.state === "closed") {
      if (q.open) q.hide();            // the game (or the end screen) comes first
      return;
    }
    // "Thank you" shows its moment, then we look again; and while the answers are on their
    // way, the server's next frame may already say they arrived (the socket beat the POST's
    // reply): hiding the form then would swallow the "Thank you" the reply brings.
    if (q.thanking || q.busy) return;
    const owed = this.owed(f);
    if (owed && (!q.open || q.phase !== owed.phase)) {
      q.show(owed.phase, owed.condition === "solo", phaseTitle(owed.phase));
      this.asking = owed.phase;
    } else if (!owed && q.open && q.phase === this.asking) {
      q.hide();                        // answered elsewhere (another screen of this slot)
    }
  }

  frame(f) {
    const prev = this.lastFrame;
    this.lastFrame = f;
    this.canvas.push(f);
    const running = f.state === "running";
    if (running) this.lastRun = f;
    this.syncQuestionnaire(f);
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
    } else if ((e.kind === "catch" || e.kind === "miss") && isNum(e.score)) {
      const now = performance.now() / 1000;
      if (now - this.lastScoreSpoken > SCORE_ANNOUNCE_S) {
        this.lastScoreSpoken = now;
        this.announce(`Score ${Math.round(e.score)}.`);
      }
    }
    this.render();
  }

  async postAnswers(body) {
    const r = await fetch("/api/questionnaire", {
      method: "POST",
      headers: { Authorization: `Bearer ${this.token}`, "Content-Type": "application/json" },
      body: JSON.stringify(body),
    });
    // 409: this phase's answers are already stored (sent twice, e.g. a retry after a lost
    // reply): the first answer stands, nothing more to ask.
    if (r.ok || r.status === 409) {
      this.submitted.add(body.phase);
      return;
    }
    let msg = `error ${r.status}`;
    try { msg = (await r.json()).error || msg; } catch (_) { /* not JSON */ }
    throw new Error(msg);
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

    // "Trial k of n" within the phase, from the server's session state (a stopped trial's
    // re-run keeps its number); between trials the last one played.
    const ss = f.session || {};
    const tr = ss.trial;
    const complete = ss.complete === true;
    $("trial").textContent = complete ? "Session complete"
      : tr && isNum(tr.number) ? `Trial ${tr.number}${tr.of ? ` of ${tr.of}` : ""}` : "Trial —";
    const phaseName = tr ? tr.phase : ss.phase ?? f.phase;
    const nPh = Array.isArray(ss.phases) ? ss.phases.length : f.phases;
    const pIdx = tr ? tr.phase_index : ss.phase_index ?? f.phase_index;
    const phases = isNum(nPh) && nPh > 1 && isNum(pIdx) ? ` (part ${pIdx + 1} of ${nPh})` : "";
    $("phase").textContent = phaseName && !complete ? `${phaseTitle(phaseName)}${phases}` : "";
    // No partners to show in a solo game (the running one, else the one Start runs next).
    const condition = running ? f.condition : ss.next?.condition;
    $("legend-partners").hidden = condition === "solo";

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
    else if (complete && !this.owed(f)) status = "The session is complete. Thank you!";
    else if (ss.stopped) status = "Your therapist stopped the trial. Please wait…";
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
