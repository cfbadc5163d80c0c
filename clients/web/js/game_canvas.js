// The live game renderer shared by the patient page and the therapist dashboard.
// (~460 lines on purpose: one class that buffers, interpolates and draws one frame format;
// splitting the drawing from the interpolation would put one frame's handling in two files.)
//
//   const gc = new GameCanvas(canvasElement, {ownSlot: 0});   // patient: own slot's replica
//   const gc = new GameCanvas(canvasElement, {ownSlot: null}); // therapist: the shared box(es)
//   gc.start();  socket frames → gc.push(frame);  gc.stop();
//
// Frames (docs/web.md, `/ws/view`) arrive at ~30 Hz stamped with the server time `t`; the canvas
// draws at the display's rate at a render time ≈ (latest server time estimate − delayS) by linear
// interpolation between the two buffered frames around it. A late frame therefore does not
// stutter: the render clock keeps running, the gap is bridged by short extrapolation from the
// last two frames (at most maxExtrapolateS, then it holds), and the render clock never runs
// backwards. Instrumentation for tests: `drawCount`, `lastDrawnAt` (performance.now() ms),
// `drawLog` (last draws: {t: render server time, box: the drawn box x, at: local ms}),
// `positionAt(t)`, `sample(t)`, `renderTime()`.

const RAIL_HALF_M = 0.30;
const BOX_HALF_W_M = 0.03;
const ITEM_R_M = 0.012;
const DROP_TOP_M = 0.42;  // items spawn with their centre 0.412 m above the box top
const BUFFER_S = 2.0;
const OFFSET_WINDOW = 90;    // frames (~3 s) over which the least-delayed arrival sets the clock
const DRAW_LOG = 1200;

const PALETTE = {
  high: {
    bg: "#05070d", lane: "#0c1222", rail: "#c8d2e6", tick: "#8a96ad", text: "#ffffff",
    dim: "#b9c3d6", target: "#ffd60a", box: "#29d3ff", boxEdge: "#ffffff", item: "#ff9f1c",
    itemEdge: "#ffffff", replica: "#29d3ff",
  },
  soft: {
    bg: "#101726", lane: "#172036", rail: "#aab5cc", tick: "#7d89a1", text: "#f2f5fa",
    dim: "#aab5cc", target: "#f5c84c", box: "#4cc3e8", boxEdge: "#e6f4ff", item: "#f59a42",
    itemEdge: "#fff4e6", replica: "#4cc3e8",
  },
};
/** Distinct, high-contrast slot colours (on the dark lane) for people's hands. */
export const SLOT_COLOURS = ["#ff6fb5", "#7dff5a", "#c8a2ff", "#ffffff", "#ff5c5c", "#9db4ff"];

const lerp = (a, b, u) => a + (b - a) * u;
const isNum = (v) => typeof v === "number" && Number.isFinite(v);

function lerpArray(a, b, u) {
  if (!Array.isArray(b)) return b ?? null;
  if (!Array.isArray(a) || a.length !== b.length) return b.slice();
  return b.map((vb, i) => (isNum(vb) && isNum(a[i]) ? lerp(a[i], vb, u) : vb));
}

/** Items keep their x while they fall: pair each item of b with the same item in a. */
function lerpItems(a, b, u) {
  if (!Array.isArray(b)) return [];
  const prev = Array.isArray(a) ? a : [];
  return b.map((it) => {
    const [xb, yb] = it;
    let best = null;
    for (const p of prev) {
      if (Math.abs(p[0] - xb) < 0.002 && p[1] >= yb - 1e-6 && (!best || p[1] < best[1])) best = p;
    }
    return best ? [lerp(best[0], xb, u), lerp(best[1], yb, u)] : [xb, yb];
  });
}

/** The frame's games; frames without `games` (older servers) have one game at the top level. */
export function gamesOf(frame) {
  if (Array.isArray(frame.games) && frame.games.length) return frame.games;
  if (!isNum(frame.target_x)) return [];
  const n = Array.isArray(frame.replicas) ? frame.replicas.length : 0;
  return [{
    slots: Array.from({ length: n }, (_, i) => i), box_x: frame.box_x, items: frame.items || [],
    score: frame.score, caught: frame.caught, dropped: frame.dropped,
  }];
}

/** The game a slot plays in (its own in solo phases, the shared one otherwise). */
export function gameForSlot(frame, slot) {
  const games = gamesOf(frame);
  if (slot === null || slot === undefined || slot < 0) return games[0] || null;
  return games.find((g) => Array.isArray(g.slots) && g.slots.includes(slot)) || games[0] || null;
}

function lerpFrame(a, b, u) {
  const ga = gamesOf(a);
  const gb = gamesOf(b);
  const games = gb.map((g, k) => {
    const p = ga[k];
    const same = p && JSON.stringify(p.slots) === JSON.stringify(g.slots);
    return {
      ...g,
      box_x: same && isNum(p.box_x) && isNum(g.box_x) ? lerp(p.box_x, g.box_x, u) : g.box_x,
      target_x: same && isNum(p.target_x) && isNum(g.target_x)
        ? lerp(p.target_x, g.target_x, u) : g.target_x,
      items: lerpItems(same ? p.items : null, g.items, u),
    };
  });
  return {
    ...b,
    t: lerp(a.t, b.t, u),
    game_t: isNum(a.game_t) && isNum(b.game_t) ? lerp(a.game_t, b.game_t, u) : b.game_t,
    target_x: isNum(a.target_x) && isNum(b.target_x) ? lerp(a.target_x, b.target_x, u) : b.target_x,
    replicas: lerpArray(a.replicas, b.replicas, u),
    hands: lerpArray(a.hands, b.hands, u),
    games,
  };
}

export class GameCanvas {
  constructor(canvas, { ownSlot = null, highContrast = true, delayS = 0.1,
    maxExtrapolateS = 0.2, showLabels = true } = {}) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.ownSlot = ownSlot;
    this.colours = highContrast ? PALETTE.high : PALETTE.soft;
    this.delayS = delayS;
    this.maxExtrapolateS = maxExtrapolateS;
    this.showLabels = showLabels;
    this.frames = [];         // running frames, ascending t
    this.idle = null;         // the latest between-trials frame
    this.trialKey = null;
    this.arrivals = [];       // (t − local arrival) of recent frames, for the clock estimate
    this.offset = null;       // server − local (s), from the least-delayed recent arrival
    this.renderT = null;      // the render clock (server s), monotone within a trial
    this.lastLocal = null;
    this.running = false;
    this.raf = null;
    this.drawCount = 0;
    this.lastDrawnAt = 0;
    this.drawLog = [];
    this.cssW = 0;
    this.cssH = 0;
    this.dpr = 1;
    this._tick = this._tick.bind(this);
    this._resize = this._resize.bind(this);
    if (typeof ResizeObserver !== "undefined") {
      this.resizeObserver = new ResizeObserver(this._resize);
      this.resizeObserver.observe(canvas);
    }
    window.addEventListener("resize", this._resize);
    this._resize();
  }

  setOwnSlot(slot) {
    this.ownSlot = slot === undefined || slot < 0 ? null : slot;
  }

  static localNow() {
    return performance.now() / 1000;
  }

  /** Add one `frame` message. Out-of-order frames are put in place; duplicates are ignored. */
  push(frame, arrivedLocalS = GameCanvas.localNow()) {
    if (!frame || !isNum(frame.t)) return;
    const ahead = frame.t - arrivedLocalS;
    this.arrivals.push(ahead);
    if (this.arrivals.length > OFFSET_WINDOW) this.arrivals.shift();
    this.offset = Math.max(...this.arrivals);
    const running = frame.state === "running" && isNum(frame.target_x);
    if (!running) {
      if (!this.idle || frame.t >= this.idle.t) this.idle = frame;
      if (this.frames.length && frame.t > this.frames[this.frames.length - 1].t) {
        this.frames = [];
        this.trialKey = null;
      }
      return;
    }
    const key = `${frame.phase_index ?? ""}/${frame.trial ?? ""}`;
    if (key !== this.trialKey) {
      // A new trial: start a fresh buffer (the render clock may jump to it).
      if (this.frames.length && frame.t < this.frames[this.frames.length - 1].t) return; // stale
      this.frames = [];
      this.trialKey = key;
      this.renderT = null;
    }
    this.idle = null;
    const fr = this.frames;
    let i = fr.length;
    while (i > 0 && fr[i - 1].t > frame.t) i -= 1;
    if (i > 0 && fr[i - 1].t === frame.t) return;
    fr.splice(i, 0, frame);
    const newest = fr[fr.length - 1].t;
    while (fr.length > 2 && fr[1].t < newest - BUFFER_S) fr.shift();
  }

  /** The render clock's target: the latest server time estimate − delayS. */
  targetRenderTime(localS = GameCanvas.localNow()) {
    return this.offset === null ? null : localS + this.offset - this.delayS;
  }

  /** The current render time (server s), or null with nothing to draw. */
  renderTime() {
    return this.renderT;
  }

  _advanceClock(localS) {
    const target = this.targetRenderTime(localS);
    if (target === null || !this.frames.length) {
      this.lastLocal = localS;
      return this.renderT;
    }
    if (this.renderT === null || this.lastLocal === null) {
      this.renderT = Math.max(target, this.frames[0].t);
    } else {
      const dt = Math.max(0, localS - this.lastLocal);
      let r = this.renderT + dt;
      const err = target - r;
      if (err > 0.5) r = target;                 // far behind (tab was hidden): catch up
      else r += Math.max(-0.5 * dt, Math.min(0.5 * dt, err * 0.1));  // slew gently
      this.renderT = Math.max(this.renderT, r);  // never backwards
    }
    this.lastLocal = localS;
    return this.renderT;
  }

  /** The interpolated frame at server time t (null with an empty buffer). */
  sample(t) {
    const fr = this.frames;
    if (!fr.length) return null;
    if (t <= fr[0].t) return fr[0];
    const last = fr[fr.length - 1];
    if (t >= last.t) {
      if (fr.length < 2) return last;
      // Bridge a late packet: extrapolate from the last two frames for a short while, then hold.
      const prev = fr[fr.length - 2];
      const span = last.t - prev.t;
      if (span <= 0) return last;
      const ahead = Math.min(t - last.t, this.maxExtrapolateS);
      const s = lerpFrame(prev, last, 1 + ahead / span);
      // Items and scores are not extrapolated: keep the last frame's.
      s.games = s.games.map((g, k) => ({ ...g, items: gamesOf(last)[k].items }));
      s.extrapolated = true;
      return s;
    }
    let lo = 0;
    let hi = fr.length - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (fr[mid].t <= t) lo = mid; else hi = mid;
    }
    const a = fr[lo];
    const b = fr[hi];
    return lerpFrame(a, b, (t - a.t) / (b.t - a.t));
  }

  /** The box this view draws at server time t: own replica for a patient, else the shared box. */
  boxOf(s) {
    if (!s) return null;
    const own = this.ownSlot;
    if (own !== null && Array.isArray(s.replicas) && isNum(s.replicas[own])) return s.replicas[own];
    const g = gameForSlot(s, own);
    return g && isNum(g.box_x) ? g.box_x : null;
  }

  positionAt(t) {
    return this.boxOf(this.sample(t));
  }

  start() {
    if (this.running) return;
    this.running = true;
    this.raf = requestAnimationFrame(this._tick);
  }

  stop() {
    this.running = false;
    if (this.raf !== null) cancelAnimationFrame(this.raf);
    this.raf = null;
  }

  destroy() {
    this.stop();
    if (this.resizeObserver) this.resizeObserver.disconnect();
    window.removeEventListener("resize", this._resize);
  }

  _tick() {
    if (!this.running) return;
    this.drawNow();
    this.raf = requestAnimationFrame(this._tick);
  }

  _resize() {
    const c = this.canvas;
    const rect = c.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(rect.width));
    const h = Math.max(1, Math.round(rect.height));
    if (w === this.cssW && h === this.cssH && dpr === this.dpr) return;
    this.cssW = w;
    this.cssH = h;
    this.dpr = dpr;
    c.width = Math.round(w * dpr);
    c.height = Math.round(h * dpr);
    if (!this.running) this.drawNow();
  }

  /** Draw one picture now (the rAF loop calls this). */
  drawNow() {
    const localS = GameCanvas.localNow();
    const t = this._advanceClock(localS);
    const s = t === null ? null : this.sample(t);
    const ctx = this.ctx;
    const W = this.cssW;
    const H = this.cssH;
    const C = this.colours;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.fillStyle = C.bg;
    ctx.fillRect(0, 0, W, H);
    if (s) {
      const own = this.ownSlot;
      const games = own === null ? gamesOf(s) : [gameForSlot(s, own)].filter(Boolean);
      const n = Math.max(1, games.length);
      const laneH = H / n;
      games.forEach((g, k) => this._drawLane(s, g, 0, k * laneH, W, laneH, n > 1 ? k : null));
      const box = this.boxOf(s);
      this.drawLog.push({ t, box, at: performance.now() });
      if (this.drawLog.length > DRAW_LOG) this.drawLog.shift();
    } else {
      this._drawLane(this.idle, null, 0, 0, W, H, null);
    }
    this.drawCount += 1;
    this.lastDrawnAt = performance.now();
  }

  _drawLane(s, g, x0, y0, W, H, laneIndex) {
    const ctx = this.ctx;
    const C = this.colours;
    const pad = Math.max(8, Math.min(W, H) * 0.02);
    ctx.fillStyle = C.lane;
    ctx.fillRect(x0 + pad * 0.5, y0 + pad * 0.5, W - pad, H - pad);
    const left = x0 + Math.max(24, W * 0.04);
    const right = x0 + W - Math.max(24, W * 0.04);
    const pxPerM = (right - left) / (2 * RAIL_HALF_M);
    const X = (x) => left + (x + RAIL_HALF_M) * pxPerM;
    const font = Math.round(Math.max(14, Math.min(28, H * 0.045)));
    const markerH = Math.max(22, Math.min(48, H * 0.07));
    const railY = y0 + H - pad - markerH - font * 2.8;
    const boxH = Math.max(18, Math.min(44, H * 0.06));
    const boxTop = railY - 3 - boxH;
    const top = y0 + pad + font * (laneIndex === null ? 0.6 : 1.8);
    const itemR = Math.max(9, ITEM_R_M * pxPerM);
    const vPerM = Math.max(1, (boxTop - top - 2 * itemR) / (DROP_TOP_M - ITEM_R_M));

    // The rail: a thick bar with a tick every 10 cm and end stops.
    ctx.fillStyle = C.rail;
    ctx.fillRect(left, railY - 2, right - left, 5);
    ctx.fillRect(left - 4, railY - 16, 8, 32);
    ctx.fillRect(right - 4, railY - 16, 8, 32);
    ctx.fillStyle = C.tick;
    for (let k = -2; k <= 2; k += 1) ctx.fillRect(X(k * 0.1) - 1.5, railY + 4, 3, 10);

    if (laneIndex !== null && this.showLabels && g) {
      ctx.fillStyle = C.text;
      ctx.font = `600 ${font}px system-ui, sans-serif`;
      ctx.textBaseline = "top";
      ctx.textAlign = "left";
      const who = (g.slots || []).map((i) => `P${i + 1}`).join(" + ");
      const score = isNum(g.score) ? ` · score ${Math.round(g.score)}` : "";
      ctx.fillText(`${who}${score}`, left, y0 + pad);
    }
    if (!s || !g) return;

    // The target: a tall band with a marker on the rail.
    const tx = isNum(g.target_x) ? g.target_x : s.target_x;
    if (isNum(tx)) {
      const px = X(tx);
      ctx.fillStyle = C.target;
      ctx.globalAlpha = 0.22;
      ctx.fillRect(px - BOX_HALF_W_M * pxPerM, top, 2 * BOX_HALF_W_M * pxPerM, railY - top);
      ctx.globalAlpha = 1;
      ctx.fillRect(px - 3, top, 6, railY - top);
      ctx.beginPath();
      ctx.moveTo(px, railY + 2);
      ctx.lineTo(px - 14, railY + 22);
      ctx.lineTo(px + 14, railY + 22);
      ctx.closePath();
      ctx.fill();
    }

    // Everyone's replica (therapist view) as thin outlines: how far the shared box disagrees.
    const own = this.ownSlot;
    const slots = Array.isArray(g.slots) ? g.slots : [];
    if (own === null && Array.isArray(s.replicas) && slots.length > 1) {
      ctx.strokeStyle = C.replica;
      ctx.lineWidth = 1.5;
      ctx.globalAlpha = 0.55;
      for (const i of slots) {
        const rx = s.replicas[i];
        if (isNum(rx)) ctx.strokeRect(X(rx) - BOX_HALF_W_M * pxPerM, boxTop, 2 * BOX_HALF_W_M * pxPerM, boxH);
      }
      ctx.globalAlpha = 1;
    }

    // The box.
    const bx = own !== null && Array.isArray(s.replicas) && isNum(s.replicas[own])
      ? s.replicas[own] : g.box_x;
    if (isNum(bx)) {
      const bl = X(bx) - BOX_HALF_W_M * pxPerM;
      const bw = 2 * BOX_HALF_W_M * pxPerM;
      ctx.fillStyle = C.box;
      ctx.fillRect(bl, boxTop, bw, boxH);
      ctx.strokeStyle = C.boxEdge;
      ctx.lineWidth = 3;
      ctx.strokeRect(bl, boxTop, bw, boxH);
    }

    // Falling items.
    ctx.fillStyle = C.item;
    ctx.strokeStyle = C.itemEdge;
    ctx.lineWidth = 2.5;
    for (const it of g.items || []) {
      if (!Array.isArray(it) || !isNum(it[0]) || !isNum(it[1])) continue;
      ctx.beginPath();
      // y is the centre's height above the box top: resting on the box at y = ITEM_R_M.
      const cy = boxTop - itemR - Math.max(0, it[1] - ITEM_R_M) * vPerM;
      ctx.arc(X(it[0]), cy, itemR, 0, 2 * Math.PI);
      ctx.fill();
      ctx.stroke();
    }

    // Hands: partners (for the therapist: everyone) as labelled markers under the rail. The
    // patient's own hand is not drawn: their box is them. Labels that would overlap go to a
    // second row.
    const hands = Array.isArray(s.hands) ? s.hands : null;
    const conn = Array.isArray(s.terminals) ? s.terminals : [];
    if (hands) {
      ctx.font = `700 ${font}px system-ui, sans-serif`;
      ctx.textAlign = "center";
      ctx.textBaseline = "top";
      const marks = [];
      for (const i of slots) {
        const hx = hands[i];
        if (!isNum(hx) || (own !== null && i === own)) continue;
        const offline = conn.find((c) => c.slot === i)?.connected === false;
        let label = own !== null ? `Partner ${i + 1}` : `P${i + 1}`;
        if (offline) label += " (offline)";
        marks.push({ i, px: X(hx), label, offline, w: ctx.measureText(label).width });
      }
      marks.sort((a, b) => a.px - b.px);
      // Partners follow one target, so their labels crowd: up to three rows (rooms of six),
      // each label in the first row where it fits, else in the row that ends first.
      const rowEnd = [-Infinity, -Infinity, -Infinity];
      for (const m of marks) {
        let row = rowEnd.findIndex((end) => m.px - m.w / 2 > end + 8);
        if (row < 0) row = rowEnd.indexOf(Math.min(...rowEnd));
        rowEnd[row] = m.px + m.w / 2;
        const yTop = railY + 26;
        ctx.globalAlpha = m.offline ? 0.55 : 1;
        ctx.fillStyle = SLOT_COLOURS[m.i % SLOT_COLOURS.length];
        ctx.beginPath();
        ctx.moveTo(m.px, yTop);
        ctx.lineTo(m.px - markerH * 0.45, yTop + markerH * 0.8);
        ctx.lineTo(m.px + markerH * 0.45, yTop + markerH * 0.8);
        ctx.closePath();
        ctx.fill();
        const ly = yTop + markerH * 0.85 + row * font * 1.1;
        const lx = Math.min(Math.max(m.px, x0 + m.w / 2 + 4), x0 + W - m.w / 2 - 4);
        ctx.fillText(m.label, lx, ly);
        ctx.globalAlpha = 1;
      }
    }
  }
}
