// The home page's room list, kept up to date by the server: /ws/dashboard pushes the room list's
// events (docs/web.md, "The /ws/dashboard stream"). The list is read whole (GET /api/rooms) once
// each time the stream becomes live, because events sent while it was down are lost; while it is
// down the list is polled, slowly, and the page says so.

import { urls } from "./api.js";

/** How often the list is read while the stream is down. */
export const POLL_WHILE_DOWN_MS = 10000;
/** Waits before each new attempt to open the stream (the last one repeats). */
const RETRY_MS = [1000, 2000, 5000, 10000];
/** A logout or an expired session closes the stream with this: opening it again cannot work. */
const CLOSE_SESSION_ENDED = 4401;

export class RoomFeed {
  /**
   * onEvent(msg): one room-list event (room_created, room_changed, room_closed, node_joined,
   * node_dead, node_left); onResync(): read the whole list, returns a promise; onLive(live): the
   * stream is up and its server hears every event (true), or the list is being polled (false).
   */
  constructor({ onEvent, onResync, onLive }) {
    Object.assign(this, { onEvent, onResync, onLive });
    this.ws = null;
    this.live = null;  // unknown until the first answer, so the first one is always told
    this.nodeId = null;
    this.stopped = true;
    this.retries = 0;
    this.pollTimer = null;
    this.retryTimer = null;
    this.pending = null;  // events that arrive while the list is being read, applied after it
  }

  start() {
    this.stopped = false;
    this.connect();
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.retryTimer);
    clearInterval(this.pollTimer);
    this.pollTimer = null;
    if (this.ws) { this.ws.onclose = null; this.ws.close(); this.ws = null; }
  }

  connect() {
    let ws;
    try { ws = new WebSocket(urls.dashboardSocket()); } catch { this.down(); return; }
    this.ws = ws;
    ws.onmessage = (ev) => this.message(ev.data);
    ws.onclose = (ev) => {
      this.ws = null;
      if (this.stopped) return;
      this.down();
      if (ev.code === CLOSE_SESSION_ENDED) return;  // the poll shows "log in again"
      const wait = RETRY_MS[Math.min(this.retries++, RETRY_MS.length - 1)];
      this.retryTimer = setTimeout(() => { if (!this.stopped) this.connect(); }, wait);
    };
  }

  message(raw) {
    let msg;
    try { msg = JSON.parse(raw); } catch { return; }
    if (msg.type === "welcome") {
      this.retries = 0;
      this.nodeId = msg.node_id;
      msg.live ? this.up() : this.down();
    } else if (msg.type === "feed") {
      msg.live ? this.up() : this.down();
    } else if (msg.type !== "error") {
      if (this.pending) this.pending.push(msg);
      else this.onEvent(msg);
    }
  }

  /** The stream is live: read the list once (what was missed), then events only. */
  async up() {
    if (this.live === true) return;
    this.live = true;
    clearInterval(this.pollTimer);
    this.pollTimer = null;
    this.onLive(true);
    this.pending = [];
    try { await this.onResync(); } finally {
      const queued = this.pending || [];
      this.pending = null;
      for (const msg of queued) this.onEvent(msg);
    }
  }

  /** The stream is down (or its server is cut off from the cluster's events): poll, slowly. */
  down() {
    if (this.live === false) return;
    this.live = false;
    this.onLive(false);
    this.onResync();
    clearInterval(this.pollTimer);
    this.pollTimer = setInterval(() => { if (!this.stopped) this.onResync(); }, POLL_WHILE_DOWN_MS);
  }
}
