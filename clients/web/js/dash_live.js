// The live view: uses the shared renderer (/static/js/game_canvas.js, /static/js/view_socket.js)
// when the server has them, otherwise the minimal fallback below (same API).

const RAIL_M = 0.30;
const ITEM_TOP_M = 0.41;

/** Minimal view socket: hello → welcome → frames/events. */
export class FallbackViewSocket {
  constructor(url, token, { onFrame, onEvent, onError, onWelcome } = {}) {
    this.url = url; this.token = token;
    this.cb = { onFrame, onEvent, onError, onWelcome };
    this.closed = false;
    this.open();
  }
  open() {
    const ws = new WebSocket(this.url);
    this.ws = ws;
    ws.onopen = () => ws.send(JSON.stringify({ type: "hello", protocol: 1, token: this.token, client: "haptinet-dashboard" }));
    ws.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      if (msg.type === "frame") this.cb.onFrame?.(msg);
      else if (msg.type === "event") this.cb.onEvent?.(msg);
      else if (msg.type === "welcome") this.cb.onWelcome?.(msg);
      else if (msg.type === "error") { this.fatal = msg.code; this.cb.onError?.(new Error(`${msg.code}: ${msg.message}`)); }
    };
    ws.onclose = () => {
      if (this.closed || this.fatal === "auth" || this.fatal === "room_closed") return;
      this.retry = setTimeout(() => this.open(), 1000);
    };
  }
  close() {
    this.closed = true;
    clearTimeout(this.retry);
    try { this.ws.close(); } catch { /* already */ }
  }
}

const COLORS = ["#4fa3ff", "#ffb347", "#7ddc84", "#d9a6ff"];

/** Minimal canvas renderer: rail, target, box(es), hands, items; redrawn every display frame. */
export class FallbackGameCanvas {
  constructor(canvas, { ownSlot = null } = {}) {
    this.canvas = canvas; this.ctx = canvas.getContext("2d"); this.ownSlot = ownSlot;
    this.frame = null; this.raf = 0; this.frames = 0;
  }
  push(frame) { this.frame = frame; }
  start() {
    const loop = (ts) => { this.draw(ts); this.raf = requestAnimationFrame(loop); };
    this.raf = requestAnimationFrame(loop);
  }
  stop() { cancelAnimationFrame(this.raf); }
  draw(ts) {
    const { canvas, ctx } = this;
    const rect = canvas.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    const W = Math.max(320, Math.round(rect.width * dpr)), H = Math.round(W * 9 / 16);
    if (canvas.width !== W || canvas.height !== H) { canvas.width = W; canvas.height = H; }
    this.frames++;
    const f = this.frame;
    ctx.fillStyle = "#10243a";
    ctx.fillRect(0, 0, W, H);
    const railY = H * 0.82;
    const X = (x) => W / 2 + (x / RAIL_M) * (W * 0.45);
    const Y = (y) => railY - 14 - (y / ITEM_TOP_M) * (railY - 40);
    ctx.strokeStyle = "#8fa6bf"; ctx.lineWidth = 3;
    ctx.beginPath(); ctx.moveTo(X(-RAIL_M), railY); ctx.lineTo(X(RAIL_M), railY); ctx.stroke();
    ctx.font = `${Math.round(14 * dpr)}px system-ui, sans-serif`;
    ctx.fillStyle = "#ffffff";
    if (!f || f.game_t === undefined) {
      const st = f ? f.state : "connecting";
      ctx.fillText(`Waiting — ${st}`, 16 * dpr, 28 * dpr);
      if (f && f.last) ctx.fillText(`Last trial ${f.last.trial}: ${f.last.status}, score ${Math.round(f.last.score ?? 0)}`, 16 * dpr, 50 * dpr);
      return;
    }
    // target
    if (typeof f.target_x === "number") {
      ctx.strokeStyle = "#ffffff"; ctx.setLineDash([6 * dpr, 6 * dpr]); ctx.lineWidth = 2 * dpr;
      ctx.beginPath(); ctx.moveTo(X(f.target_x), 30 * dpr); ctx.lineTo(X(f.target_x), railY); ctx.stroke();
      ctx.setLineDash([]);
    }
    const games = f.games || [{ slots: (f.replicas || []).map((_, i) => i), box_x: f.box_x, items: f.items || [], score: f.score, caught: f.caught, dropped: f.dropped }];
    games.forEach((g, gi) => {
      const bw = W * 0.09, bh = 22 * dpr;
      ctx.fillStyle = games.length > 1 ? COLORS[gi % COLORS.length] : "#e8eef5";
      if (typeof g.box_x === "number") ctx.fillRect(X(g.box_x) - bw / 2, railY - bh, bw, bh);
      ctx.fillStyle = games.length > 1 ? COLORS[gi % COLORS.length] : "#ffd23f";
      for (const [x, y] of g.items || []) { ctx.beginPath(); ctx.arc(X(x), Y(y), 8 * dpr, 0, 2 * Math.PI); ctx.fill(); }
    });
    (f.hands || []).forEach((x, i) => {
      ctx.fillStyle = COLORS[i % COLORS.length];
      ctx.beginPath(); ctx.moveTo(X(x), railY + 4 * dpr); ctx.lineTo(X(x) - 8 * dpr, railY + 20 * dpr); ctx.lineTo(X(x) + 8 * dpr, railY + 20 * dpr); ctx.fill();
    });
    ctx.fillStyle = "#ffffff";
    const t = f.game_t < 0 ? `starting in ${(-f.game_t).toFixed(1)} s` : `${f.game_t.toFixed(1)} / ${(f.seconds ?? 0).toFixed(0)} s`;
    ctx.fillText(`Trial ${f.trial ?? "–"}${f.phase ? " · " + f.phase : ""} · ${t}`, 16 * dpr, 28 * dpr);
    const scores = games.map((g) => `${Math.round(g.score ?? 0)}% (${g.caught ?? 0}/${g.dropped ?? 0})`).join("  ");
    ctx.fillText(`Score ${scores}`, 16 * dpr, 50 * dpr);
  }
}

/** {GameCanvas, ViewSocket, shared: bool}: the shared modules if present, else the fallback. */
export async function loadRenderer() {
  try {
    const [gc, vs] = await Promise.all([import("/static/js/game_canvas.js"), import("/static/js/view_socket.js")]);
    if (gc.GameCanvas && vs.ViewSocket) return { GameCanvas: gc.GameCanvas, ViewSocket: vs.ViewSocket, shared: true };
  } catch { /* not there yet */ }
  return { GameCanvas: FallbackGameCanvas, ViewSocket: FallbackViewSocket, shared: false };
}
