// The home page's room list: live rooms (this server's and, in a cluster, every node's) and the
// recently closed ones. Read whole from GET /api/rooms when its push stream becomes live (and
// every 10 s while the stream is down: dash_feed.js), and between those kept up to date by the
// stream's events, so a room created anywhere shows without a poll.

import { api } from "./api.js";
import { h, dateTime } from "./dash_util.js";
import { RoomFeed, POLL_WHILE_DOWN_MS } from "./dash_feed.js";

/** One entry of the list, from a live room of GET /api/rooms (this server's: its full status;
 * another node's: its summary) or from an event's listing (docs/web.md). */
function listingOf(r) {
  return {
    id: r.id, name: r.name, state: r.state, trials_done: r.trials_done, phase: r.phase,
    users: r.users ?? r.config?.users, condition: r.condition ?? r.config?.condition,
    node_id: r.node_id ?? null,
  };
}

export class RoomList {
  constructor(box, note) {
    this.box = box;
    this.note = note;
    this.live = new Map();  // room id → listing, in the order the rooms were first listed
    this.closed = [];
    this.error = null;
    this.feed = new RoomFeed({
      onEvent: (ev) => this.apply(ev),
      onResync: () => this.reload(),
      onLive: (live) => this.showLive(live),
    });
  }

  start() { this.feed.start(); }

  stop() { this.feed.stop(); }

  async reload() {
    try {
      const { live, closed } = await api.rooms();
      this.live = new Map(live.map((r) => [r.id, listingOf(r)]));
      this.closed = closed;
      this.error = null;
    } catch (e) {
      this.error = e.message;
    }
    this.render();
  }

  dropNode(nodeId) {
    for (const [id, r] of this.live) if (r.node_id === nodeId) this.live.delete(id);
  }

  /** One event of the stream (server/dash_events.py). */
  apply(ev) {
    switch (ev.type) {
      case "room_created":
      case "room_changed":
        this.live.set(ev.room.id, listingOf(ev.room));
        break;
      case "room_closed": {
        const r = this.live.get(ev.room_id);
        this.live.delete(ev.room_id);
        if (r && !this.closed.some((c) => c.id === r.id)) this.closed.push({ id: r.id, name: r.name, state: "closed", closed_s: ev.t_s });
        break;
      }
      case "node_joined":  // a new incarnation has no rooms; a node back from the dead lists its own
        this.dropNode(ev.node_id);
        for (const r of ev.rooms || []) this.live.set(r.id, listingOf(r));
        break;
      case "node_dead":
      case "node_left":
        this.dropNode(ev.node_id);
        break;
      default:
        return;
    }
    this.render();
  }

  showLive(live) {
    this.note.dataset.live = live ? "yes" : "no";
    this.note.textContent = live ? "" : `Live updates paused: the list refreshes every ${POLL_WHILE_DOWN_MS / 1000} s.`;
    this.note.hidden = live;
  }

  render() {
    const box = this.box;
    box.replaceChildren();
    if (this.error) { box.append(h("p.error", {}, this.error)); return; }
    const live = [...this.live.values()];
    const closed = this.closed;
    if (!live.length && !closed.length) { box.append(h("p.muted", {}, "No rooms yet: create one below.")); return; }
    const here = this.feed.nodeId;
    if (live.length) {
      box.append(h("h3", {}, "Live"));
      box.append(h("ul.room-list", {}, live.map((r) => h("li", {},
        h("a", { href: `#/room/${encodeURIComponent(r.id)}`, dataset: { roomId: r.id } }, r.name || r.id),
        " ", h(`span.state-badge.state-${r.state}`, {}, r.state),
        " ", h("span.muted.small", {}, `${r.users} users · ${r.condition} · ${r.trials_done} trials done`
          + (here && r.node_id && r.node_id !== here ? ` · on ${r.node_id}` : ""))))));
    }
    if (closed.length) {
      box.append(h("h3", {}, "Closed"));
      // A room closed while the page looked on has no creation date here: its closing one.
      const when = (r) => r.created_s ?? r.closed_s ?? 0;
      const recent = closed.slice().sort((a, b) => when(b) - when(a)).slice(0, 8);
      box.append(h("ul.room-list", {}, recent.map((r) => h("li", {},
        h("a", { href: `#/room/${encodeURIComponent(r.id)}` }, r.name || r.id),
        " ", h("span.muted.small", {}, dateTime(when(r) || undefined))))));
    }
  }
}
