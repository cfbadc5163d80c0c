// HaptiNet JSON API client (docs/web.md, README "The API").
// Every call resolves to the parsed JSON body or throws an ApiError carrying the server's
// own {"error": "…"} message and the HTTP status.

export class ApiError extends Error {
  constructor(status, message, body) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.body = body;
  }
}

let bearer = null;

/** Use a room token (viewer/patient) instead of the session cookie for every request. */
export function useToken(token) {
  bearer = token || null;
}

export async function call(method, path, body) {
  const headers = { Accept: "application/json" };
  const init = { method, headers, credentials: "same-origin" };
  if (bearer) headers.Authorization = `Bearer ${bearer}`;
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  } else if (method !== "GET") {
    headers["Content-Type"] = "application/json";
    init.body = "{}";
  }
  let resp;
  try {
    resp = await fetch(path, init);
  } catch (err) {
    throw new ApiError(0, "The server cannot be reached. Check the network and try again.", null);
  }
  const ctype = resp.headers.get("Content-Type") || "";
  let data = null;
  if (ctype.includes("json")) {
    try { data = await resp.json(); } catch { data = null; }
  } else {
    data = await resp.text();
  }
  if (!resp.ok) {
    const msg = data && typeof data === "object" && data.error
      ? data.error
      : `${resp.status} ${resp.statusText || "error"}${typeof data === "string" && data ? ": " + data.slice(0, 200) : ""}`;
    throw new ApiError(resp.status, msg, data);
  }
  return data;
}

export const get = (path) => call("GET", path);
export const post = (path, body) => call("POST", path, body === undefined ? {} : body);

const enc = encodeURIComponent;

export const api = {
  me: () => get("/api/me"),
  login: (username, password) => post("/api/login", { username, password }),
  logout: () => post("/api/logout", {}),
  status: () => get("/api/status"),
  rooms: () => get("/api/rooms"),
  createRoom: (config) => post("/api/rooms", config),
  room: (id) => get(`/api/rooms/${enc(id)}`),
  links: (id) => get(`/api/rooms/${enc(id)}/links`),
  action: (id, action, body = {}) => post(`/api/rooms/${enc(id)}/${enc(action)}`, body),
  roomTrials: (id) => get(`/api/rooms/${enc(id)}/trials`),
  results: (id) => get(`/api/rooms/${enc(id)}/results`),
  trial: (tid) => get(`/api/trials/${enc(tid)}`),
  trialPhysio: (tid) => get(`/api/trials/${enc(tid)}/physio`),
  patients: () => get("/api/patients"),
  addPatient: (code, notes) => post("/api/patients", { code, notes }),
  editPatient: (code, notes) => post(`/api/patients/${enc(code)}`, { notes }),
  patientTrials: (code) => get(`/api/patients/${enc(code)}/trials`),
  erasePatient: (code, confirm) => post(`/api/patients/${enc(code)}/erase`, { confirm }),
  audit: (limit) => get(`/api/audit?limit=${enc(limit)}`),
  sharePatient: (code, username) => post(`/api/patients/${enc(code)}/share`, { username }),
};

export const urls = {
  trialCsv: (tid) => `/api/trials/${enc(tid)}/csv`,
  patientCsv: (code) => `/api/patients/${enc(code)}/csv`,
  patientJson: (code) => `/api/patients/${enc(code)}/export`,
  qr: (id, slot) => `/api/rooms/${enc(id)}/qr/${enc(slot)}.svg`,
  viewSocket: () => `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/view`,
  dashboardSocket: () => `${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws/dashboard`,
};
