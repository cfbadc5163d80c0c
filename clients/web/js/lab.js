// The 3D lab view: meshcat's viewer, fed by /ws/lab.
//
// meshcat's own viewer.connect() opens a socket and never authenticates, so this page opens the
// socket itself: it sends our protocol's hello with the room token from ?token=, then hands each
// binary frame (one msgpack-encoded meshcat command) to viewer.handle_command_bytearray. Text
// frames are our JSON: welcome, error, and "lab" (room state for the overlay).
//
// window.labStats counts what arrived (the browser tests read it); window.labPosition(path)
// returns a scene object's position as the viewer has it.

const PROTOCOL = 1;
const RECONNECT_MAX_MS = 10000;

const $ = (id) => document.getElementById(id);

const stats = {
  binary: 0,
  text: 0,
  welcome: null,
  lab: null,
  error: null,
  connected: false,
  webgl: false,
  opens: 0,
};
window.labStats = stats;

function showMessage(title, text) {
  $("message-title").textContent = title;
  $("message-text").textContent = text;
  $("message").hidden = false;
  $("overlay").hidden = true;
}

function hasWebGL() {
  try {
    const c = document.createElement("canvas");
    return !!(c.getContext("webgl2") || c.getContext("webgl"));
  } catch (_e) {
    return false;
  }
}

function makeViewer() {
  if (typeof MeshCat === "undefined") {
    return { viewer: null, why: "The 3D viewer (meshcat) is not installed on this server." };
  }
  if (!hasWebGL()) {
    return { viewer: null, why: "This browser has no WebGL, so the 3D view cannot be drawn." };
  }
  try {
    return { viewer: new MeshCat.Viewer($("pane")), why: "" };
  } catch (e) {
    return { viewer: null, why: `The 3D view could not start (${e && e.message ? e.message : e}).` };
  }
}

function fmtState(lab) {
  const s = lab.state || "—";
  const phase = lab.phase ? ` · ${lab.phase}` : "";
  const cond = lab.condition ? ` · ${lab.condition}` : "";
  return `Room ${s}${phase}${cond}`;
}

function renderOverlay(lab) {
  $("status").textContent = fmtState(lab);
  if (lab.trial != null) {
    const t = lab.game_t != null ? Math.max(0, lab.game_t).toFixed(1) : "—";
    const total = lab.seconds != null ? ` / ${Number(lab.seconds).toFixed(0)} s` : " s";
    $("trial").textContent =
      lab.game_t != null && lab.game_t < 0
        ? `Trial ${lab.trial} — starting in ${(-lab.game_t).toFixed(0)} s`
        : `Trial ${lab.trial} — ${t}${total}`;
    const scores = lab.scores || [];
    $("score").textContent = scores.length
      ? `Score ${scores.map((x) => Number(x).toFixed(0)).join(" · ")}`
      : "";
    $("caught").textContent =
      lab.caught != null ? `${lab.caught} of ${lab.dropped} items caught` : "";
  } else {
    $("trial").textContent = "Between trials";
    $("score").textContent = "";
    $("caught").textContent = "";
  }
  const legend = $("legend");
  if (legend.childElementCount !== (lab.colors || []).length + 2) {
    legend.replaceChildren();
    (lab.colors || []).forEach((c, i) => {
      const s = document.createElement("span");
      s.style.setProperty("--c", c);
      s.textContent = `Terminal ${i + 1}`;
      legend.append(s);
    });
    for (const [c, label] of [["#22c55e", "Target"], ["#f5b301", "Items"]]) {
      const s = document.createElement("span");
      s.style.setProperty("--c", c);
      s.textContent = label;
      legend.append(s);
    }
  }
}

const AUTH_TEXT = {
  auth: "This lab-view link is not valid: the token is unknown, expired, or not a room's viewer or patient token. Ask the therapist for a new link.",
  room_closed: "The room of this link has been closed.",
  version: "This page is out of date with the server; reload it.",
};

function main() {
  const token = new URLSearchParams(location.search).get("token");
  if (!token) {
    showMessage("This link does not work", "The address has no ?token=… — open the lab view from the therapist dashboard.");
    return;
  }
  const { viewer, why } = makeViewer();
  stats.webgl = viewer !== null;
  if (viewer === null) {
    $("title").textContent = "HaptiNet lab view (no 3D)";
    $("pane").textContent = "";
    const p = document.createElement("p");
    p.className = "dim";
    p.textContent = why;
    $("overlay").append(p);
  }
  window.labViewer = viewer;
  window.labPosition = (path) => {
    if (!viewer) return null;
    const node = viewer.scene_tree.find(path.split("/").filter((s) => s.length > 0));
    const o = node.object;
    return o ? [o.position.x, o.position.y, o.position.z, o.visible] : null;
  };

  let delay = 1000;
  let final = false;

  function connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}/ws/lab`);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => {
      stats.opens += 1;
      ws.send(JSON.stringify({ type: "hello", protocol: PROTOCOL, token, client: "lab.js" }));
    };
    ws.onmessage = (ev) => {
      if (typeof ev.data !== "string") {
        stats.binary += 1;
        if (viewer) viewer.handle_command_bytearray(new Uint8Array(ev.data));
        return;
      }
      stats.text += 1;
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch (_e) {
        return;
      }
      if (msg.type === "welcome") {
        stats.welcome = msg;
        stats.connected = true;
        delay = 1000;
        $("title").textContent = `HaptiNet lab view — room ${msg.room}`;
        $("status").textContent = "Connected";
      } else if (msg.type === "lab") {
        stats.lab = msg;
        renderOverlay(msg);
      } else if (msg.type === "error") {
        stats.error = msg;
        if (msg.code in AUTH_TEXT) {
          final = true;
          showMessage(
            msg.code === "room_closed" ? "The room is closed" : "This link does not work",
            AUTH_TEXT[msg.code] + (msg.code === "auth" ? "" : ` (${msg.message})`),
          );
        }
      }
    };
    ws.onclose = () => {
      stats.connected = false;
      if (final) return;
      // A lost connection (server restart, network): the scene is replayed on reconnect.
      $("status").textContent = "Connection lost — reconnecting…";
      setTimeout(connect, delay);
      delay = Math.min(RECONNECT_MAX_MS, delay * 2);
    };
  }
  connect();
}

main();
