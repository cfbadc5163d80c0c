// The /ws/view stream (docs/web.md, docs/protocol.md): hello → welcome, then ~30 Hz `frame`
// messages and `event`s. Read-only: the only thing a view ever sends after hello is `ping`.
//
//   const sock = new ViewSocket(viewSocketUrl(), token, {onWelcome, onFrame, onEvent, onError,
//                                                        onClose, onStatus});
//   sock.serverNow()   // best estimate of the server clock (s), from ping/pong (NTP style)
//   sock.close()
//
// Reconnects with exponential backoff (0.5 s doubling to 8 s) after an unexpected close; never
// after an error the server meant (auth, version, room_closed, replaced, …) or after close().
// In a cluster (docs/protocol.md): a `redirect` is followed at once to its `url` (after 0.5 s if
// that is the server that just could not be reached: the redirecting node has not noticed yet
// that it died); after `unavailable` (the room is moving off a dead node) the same server is
// asked again in 0.5 s; and the page learns the cluster's other nodes after a welcome from its
// own node (`nodes` of /api/status), so when that node cannot be reached it tries them in turn.
// Welcomed by another node than the page's own, it calls `onMoved(httpBase)` if given (the
// patient page then reloads itself from that node, so its API calls reach the room too: the
// page's CSP lets it fetch only from its own origin).

export const CLIENT_NAME = "haptinet-web/0.1";
export const PING_PERIOD_MS = 2000;

/** Messages shown to people for the server's error codes (docs/protocol.md). */
export const ERROR_TEXT = {
  auth: "This link has expired or is not valid. Ask your therapist for a new one.",
  room_closed: "This session has ended. Thank you!",
  replaced: "This page was opened somewhere else, so it stopped here.",
  version: "This page is out of date. Reload it, or ask your therapist for a new link.",
  server_shutdown: "The server is restarting. Reconnecting…",
  unavailable: "Moving your session to another server. One moment…",
};

/** Codes after which reconnecting cannot help (the same token would be refused again). */
const FATAL = new Set(["auth", "version", "room_closed", "replaced", "malformed", "bad_field",
  "unknown_type", "unexpected", "too_big", "flood"]);

/** ws(s)://<this host>/ws/view */
export function viewSocketUrl(loc = window.location) {
  const scheme = loc.protocol === "https:" ? "wss:" : "ws:";
  return `${scheme}//${loc.host}/ws/view`;
}

export class ViewSocket {
  constructor(wsUrl, token, { onWelcome = null, onFrame = null, onEvent = null, onError = null,
    onClose = null, onStatus = null, onMoved = null } = {}) {
    this.url = wsUrl || viewSocketUrl();
    this.urls = [this.url];   // every server to try, this one first (others learnt: _learnNodes)
    this.retryNowMs = null;   // the next retry's delay when the server said when (redirect…)
    this.lastFailed = null;   // the server of the last attempt that was not welcomed
    this.token = token;
    this.handlers = { onWelcome, onFrame, onEvent, onError, onClose, onStatus, onMoved };
    this.welcome = null;
    this.ws = null;
    this.closed = false;      // close() was called, or a fatal error arrived
    this.fatal = null;        // the fatal error {code, message}, if any
    this.backoffMs = 500;
    this.pingId = 0;
    this.pingTimer = null;
    this.retryTimer = null;
    this.samples = [];        // last 16 {rtt, offset}
    this.offset = null;       // server − local (s)
    this.rttMs = null;
    this.connected = false;
    this._connect();
  }

  /** Local clock (s) on the same base as ping t0. */
  static localNow() {
    return performance.now() / 1000;
  }

  /** The server clock now (s), or null before the first pong. */
  serverNow() {
    return this.offset === null ? null : ViewSocket.localNow() + this.offset;
  }

  close() {
    this.closed = true;
    this._stopPing();
    clearTimeout(this.retryTimer);
    if (this.ws) {
      try { this.ws.close(1000, "bye"); } catch (_) { /* already closing */ }
    }
  }

  _status(text, kind = "info") {
    if (this.handlers.onStatus) this.handlers.onStatus(text, kind);
  }

  _connect() {
    if (this.closed) return;
    let ws;
    try {
      ws = new WebSocket(this.url);
    } catch (exc) {
      this._scheduleRetry();
      return;
    }
    this.ws = ws;
    ws.addEventListener("open", () => {
      ws.send(JSON.stringify({ type: "hello", protocol: 1, token: this.token, client: CLIENT_NAME }));
    });
    ws.addEventListener("message", (ev) => {
      if (typeof ev.data !== "string") return;
      let msg;
      try { msg = JSON.parse(ev.data); } catch (_) { return; }
      if (!msg || typeof msg.type !== "string") return;
      this._dispatch(msg);
    });
    ws.addEventListener("close", (ev) => {
      const wasConnected = this.connected;
      this.connected = false;
      this._stopPing();
      if (this.ws === ws) this.ws = null;
      if (this.handlers.onClose) {
        this.handlers.onClose({ code: ev.code, reason: ev.reason, fatal: this.fatal,
          willRetry: !this.closed });
      }
      if (!this.closed) {
        if (wasConnected) this.backoffMs = 500;
        else if (this.retryNowMs === null) {
          this.lastFailed = this.url;
          this._nextServer();
        }
        this._status("Connection lost. Reconnecting…", "warn");
        this._scheduleRetry();
      }
    });
    // "error" always precedes "close"; nothing to do here (the close handler retries).
  }

  _scheduleRetry() {
    if (this.closed) return;
    clearTimeout(this.retryTimer);
    let delay = this.retryNowMs;
    if (delay === null) {
      delay = this.backoffMs;
      this.backoffMs = Math.min(8000, this.backoffMs * 2);
    }
    this.retryNowMs = null;
    this.retryTimer = setTimeout(() => this._connect(), delay);
  }

  /** A server that could not be reached: the next one of the cluster's (if known). */
  _nextServer() {
    const i = this.urls.indexOf(this.url);
    this.url = this.urls[(i + 1) % this.urls.length];
  }

  /** The http(s) base of the server in use, e.g. http://node-b:8080. */
  httpBase() {
    return this.url.replace(/^ws/, "http").replace(/\/ws\/view$/, "");
  }

  /** Is the server in use the page's own (the one it was loaded from)? */
  _onPageOrigin() {
    try {
      return new URL(this.url).host === window.location.host;
    } catch (_) {
      return false;
    }
  }

  /** The cluster's nodes, from the page's own node that just welcomed us (none when not
   * clustered; another node's /api/status is not the page's to fetch). */
  async _learnNodes() {
    if (!this._onPageOrigin()) return;
    try {
      const r = await fetch(`/api/status?token=${encodeURIComponent(this.token)}`);
      if (!r.ok) return;
      const nodes = (await r.json()).nodes;
      if (!Array.isArray(nodes)) return;
      const ws = nodes.filter((n) => typeof n === "string")
        .map((n) => `${n.replace(/^http/, "ws").replace(/\/$/, "")}/ws/view`);
      this.urls = [...new Set([this.url, ...ws])];
    } catch (_) { /* another node's page, or the node going away: keep what we know */ }
  }

  _dispatch(msg) {
    const h = this.handlers;
    switch (msg.type) {
      case "welcome":
        this.welcome = msg;
        this.connected = true;
        this.backoffMs = 500;
        this.samples = [];
        if (typeof msg.t === "number" && this.offset === null) {
          // Crude until the first pong: assume zero transit.
          this.offset = msg.t - ViewSocket.localNow();
        }
        this.lastFailed = null;
        if (h.onMoved && !this._onPageOrigin()) {
          // The room is on another node than the page's: the page moves there.
          this.close();
          h.onMoved(this.httpBase());
          break;
        }
        this._startPing();
        this._learnNodes();
        if (h.onWelcome) h.onWelcome(msg);
        break;
      case "frame":
        if (h.onFrame) h.onFrame(msg);
        break;
      case "event":
        if (h.onEvent) h.onEvent(msg);
        break;
      case "pong":
        this._pong(msg);
        break;
      case "error": {
        const code = String(msg.code || "");
        if (code === "redirect" && typeof msg.url === "string" && msg.url) {
          // The node that hosts the room: at once, unless it is the one that just failed.
          this.url = msg.url;
          this.retryNowMs = msg.url === this.lastFailed ? 500 : 0;
        } else if (code === "redirect") {
          this.retryNowMs = 0;  // the room moved: ask this node again, it knows where
        } else if (code === "unavailable") {
          this.retryNowMs = 500;
        }
        const text = ERROR_TEXT[code] || msg.message || "The server refused this page.";
        if (FATAL.has(code)) {
          this.closed = true;
          this.fatal = { code, message: msg.message || "" };
          clearTimeout(this.retryTimer);
        }
        if (h.onError) h.onError({ code, message: msg.message || "", text, fatal: FATAL.has(code) });
        break;
      }
      default:
        break;
    }
  }

  _startPing() {
    this._stopPing();
    this._ping();
    this.pingTimer = setInterval(() => this._ping(), PING_PERIOD_MS);
  }

  _stopPing() {
    if (this.pingTimer !== null) clearInterval(this.pingTimer);
    this.pingTimer = null;
  }

  _ping() {
    const ws = this.ws;
    if (!ws || ws.readyState !== WebSocket.OPEN) return;
    this.pingId += 1;
    ws.send(JSON.stringify({ type: "ping", id: this.pingId, t0: ViewSocket.localNow() }));
  }

  _pong(msg) {
    const t3 = ViewSocket.localNow();
    const { t0, t1, t2 } = msg;
    if (![t0, t1, t2].every((v) => typeof v === "number" && Number.isFinite(v))) return;
    const rtt = (t3 - t0) - (t2 - t1);
    const offset = ((t1 - t0) + (t2 - t3)) / 2;
    this.samples.push({ rtt, offset });
    if (this.samples.length > 16) this.samples.shift();
    let best = this.samples[0];
    for (const s of this.samples) if (s.rtt < best.rtt) best = s;
    this.offset = best.offset;
    this.rttMs = rtt * 1000;
  }
}
