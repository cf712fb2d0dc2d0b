// Live dashboard: floorplan, density heatmap, clients with heading, their routes, exits with counts, hazards.
// Polls /v1/state (clients, exits, hazards) and /v1/density (grid) with the operator key, closes and reopens
// exits and areas through /v1/hazards; no build step, plain canvas. The operator key is asked for in a form
// (or taken once from the address's #operator=... fragment, which never reaches the server) and kept in
// sessionStorage for this tab only.
"use strict";

const STATE_PERIOD_MS = 500;
const DENSITY_PERIOD_MS = 1000;
const EXIT_COLOURS = ["#ff9f0a", "#0a84ff", "#30d158", "#bf5af2", "#ff375f", "#64d2ff", "#ffd60a", "#ac8e68"];
const CLIENT_ROWS = 40;

const canvas = document.getElementById("canvas");
const ctx = canvas.getContext("2d");
const dashboard = window.evacDashboard = {
  clientsDrawn: 0, routesDrawn: 0, exitsDrawn: 0, hazardsDrawn: 0, densityVersion: -1, updates: 0, lastError: null,
};
const HAZARD_COLOUR = "rgba(255, 59, 48, 0.45)";
let drawing = null;       // vertices of the closed area being drawn, world metres (null: not drawing)

let plan = null;          // /v1/floorplan
let floorImage = null;    // /v1/floorplan.png
let densityCanvas = null; // the density grid as an image, one pixel per cell
let state = null;         // latest /v1/state

function heat(t) {
  // inferno-like ramp: black-purple -> red -> yellow, t in [0, 1]
  const stops = [[0, 0, 4], [87, 16, 110], [188, 55, 84], [249, 142, 9], [252, 255, 164]];
  const x = Math.min(Math.max(t, 0), 1) * (stops.length - 1);
  const i = Math.min(Math.floor(x), stops.length - 2), f = x - i;
  return stops[i].map((v, k) => Math.round(v + f * (stops[i + 1][k] - v)));
}

function toCanvas(x, y) {
  const scale = canvas.width / plan.size_m[0];
  return [(x - plan.origin[0]) * scale, canvas.height - (y - plan.origin[1]) * scale];
}

function exitColour(name) {
  const index = plan.exits.findIndex(e => e.name === name);
  return EXIT_COLOURS[(index < 0 ? 0 : index) % EXIT_COLOURS.length];
}

function freshnessColour(client) {
  const age = client.source === "frame" && client.localized_s !== null ? client.localized_s : client.last_seen_s;
  return age < 2 ? "#4cd964" : age < 5 ? "#ffcc00" : "#ff3b30";
}

const KEY_STORAGE = "evac-operator-key";

function takeKeyFromAddress() {
  // #operator=... hands the operator key over once; it is then dropped from the address (other fields stay)
  const fields = new URLSearchParams(location.hash.slice(1));
  if (fields.has("operator")) {
    sessionStorage.setItem(KEY_STORAGE, fields.get("operator"));
    fields.delete("operator");
    const rest = fields.toString();
    history.replaceState(null, "", location.pathname + location.search + (rest ? `#${rest}` : ""));
  }
}

function askForKey(message) {
  sessionStorage.removeItem(KEY_STORAGE);
  const form = document.getElementById("login");
  document.getElementById("login-message").textContent = message;
  form.hidden = false;
  return new Promise(resolve => form.addEventListener("submit", event => {
    event.preventDefault();
    sessionStorage.setItem(KEY_STORAGE, document.getElementById("key").value.trim());
    form.hidden = true;
    resolve();
  }, { once: true }));
}

async function operatorFetch(path) {
  // An operator endpoint: 401/403 (no or a wrong key) asks for the key again.
  for (;;) {
    const key = sessionStorage.getItem(KEY_STORAGE);
    if (!key) { await askForKey("Enter the operator key (keys.json of the server)."); continue; }
    const response = await fetch(path, { headers: { Authorization: `Bearer ${key}` } });
    if (response.status === 401 || response.status === 403) {
      await askForKey(`The server refused this key (HTTP ${response.status}); enter the operator key.`);
      continue;
    }
    if (!response.ok) throw new Error(`${path}: HTTP ${response.status}`);
    return response.json();
  }
}

async function loadPlan() {
  plan = await (await fetch("/v1/floorplan")).json();
  canvas.height = Math.round(canvas.width * plan.size_m[1] / plan.size_m[0]);
  floorImage = new Image();
  floorImage.src = plan.image;
  await floorImage.decode();
}

async function loadDensity() {
  const density = await operatorFetch("/v1/density");
  const off = document.createElement("canvas");
  off.width = density.cols;
  off.height = density.rows;
  const octx = off.getContext("2d");
  const image = octx.createImageData(density.cols, density.rows);
  const peak = Math.max(density.max, 1e-9);
  density.grid.forEach((row, r) => row.forEach((value, c) => {
    const t = value / peak, [red, green, blue] = heat(t), k = 4 * (r * density.cols + c);
    image.data[k] = red; image.data[k + 1] = green; image.data[k + 2] = blue;
    image.data[k + 3] = t > 0.02 ? Math.round(220 * Math.min(t * 1.5, 1)) : 0;
  }));
  octx.putImageData(image, 0, 0);
  densityCanvas = off;
  dashboard.densityVersion = density.density_version;
}

function drawPolygon(points, fill, stroke) {
  ctx.beginPath();
  points.forEach(([x, y], i) => { const [u, v] = toCanvas(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
  ctx.closePath();
  ctx.fillStyle = fill; ctx.fill();
  ctx.strokeStyle = stroke; ctx.stroke();
}

function drawClient(client) {
  const [u, v] = toCanvas(client.position[0], client.position[1]);
  const angle = -client.heading_deg * Math.PI / 180; // canvas y points down
  ctx.save();
  ctx.translate(u, v);
  ctx.rotate(angle);
  ctx.beginPath();
  ctx.moveTo(9, 0); ctx.lineTo(-5, 5); ctx.lineTo(-2, 0); ctx.lineTo(-5, -5); ctx.closePath();
  ctx.fillStyle = freshnessColour(client); ctx.fill();
  ctx.strokeStyle = "#111"; ctx.lineWidth = 1; ctx.stroke();
  ctx.restore();
}

function draw() {
  if (!plan) return;
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(floorImage, 0, 0, canvas.width, canvas.height);
  if (densityCanvas) {
    ctx.imageSmoothingEnabled = true;
    ctx.drawImage(densityCanvas, 0, 0, canvas.width, canvas.height);
  }
  const assigned = Object.fromEntries((state ? state.exits : []).map(e => [e.name, e.assigned]));
  plan.exits.forEach(exit => drawPolygon(exit.polygon, exitColour(exit.name), "#fff"));
  const hazards = state ? state.hazards : [];
  for (const hazard of hazards) {
    const exit = hazard.exit && plan.exits.find(e => e.name === hazard.exit);
    drawPolygon(exit ? exit.polygon : hazard.polygon, HAZARD_COLOUR, "#ff3b30");
  }
  if (drawing && drawing.length) drawPolygon(drawing, "rgba(255, 59, 48, 0.2)", "#ffcc00");
  let routes = 0, markers = 0;
  const clients = state ? state.clients.filter(c => c.position) : [];
  ctx.lineWidth = 1.5;
  ctx.globalAlpha = 0.55;
  for (const client of clients) {
    if (!client.waypoints) continue;
    ctx.beginPath();
    [client.position, ...client.waypoints.slice(1)].forEach(([x, y], i) => {
      const [u, v] = toCanvas(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v);
    });
    ctx.strokeStyle = exitColour(client.exit); ctx.stroke();
    routes += 1;
  }
  ctx.globalAlpha = 1;
  for (const client of clients) { drawClient(client); markers += 1; }
  ctx.font = "bold 15px system-ui, sans-serif";
  plan.exits.forEach(exit => {
    const xs = exit.polygon.map(p => p[0]), ys = exit.polygon.map(p => p[1]);
    let [u, v] = toCanvas(xs.reduce((a, b) => a + b) / xs.length, ys.reduce((a, b) => a + b) / ys.length);
    u = Math.min(Math.max(u, 4), canvas.width - 60); v = Math.min(Math.max(v, 16), canvas.height - 6);
    const label = `${exit.name}: ${assigned[exit.name] ?? 0}`;
    ctx.lineWidth = 3; ctx.strokeStyle = "#000"; ctx.strokeText(label, u, v);
    ctx.fillStyle = exitColour(exit.name); ctx.fillText(label, u, v);
  });
  dashboard.clientsDrawn = markers;
  dashboard.routesDrawn = routes;
  dashboard.exitsDrawn = plan.exits.length;
  dashboard.hazardsDrawn = hazards.length;
  canvas.dataset.hazards = hazards.length;
  canvas.dataset.clientMarkers = markers;
  canvas.dataset.routes = routes;
  canvas.dataset.exits = plan.exits.length;
}

function row(cells, header = false) {
  const tr = document.createElement("tr");
  cells.forEach(cell => {
    const td = document.createElement(header ? "th" : "td");
    if (cell instanceof Node) td.appendChild(cell); else td.textContent = cell;
    tr.appendChild(td);
  });
  return tr;
}

function swatch(colour) {
  const i = document.createElement("i");
  i.className = "swatch"; i.style.background = colour;
  return i;
}

function renderTables() {
  const summary = document.getElementById("summary");
  summary.replaceChildren(
    row(["clients", state.clients.length]),
    row(["policy", state.policy]),
    row(["route changes (median / p95)", `${state.route_changes.median} / ${state.route_changes.p95}`]),
    row(["frames/s", state.frames_per_s.toFixed(1)]),
    row(["localized", (100 * state.localized_fraction).toFixed(1) + " %"]),
    row(["density version", state.density_version]),
    row(["field age", state.field_age_s.toFixed(2) + " s"]));
  document.getElementById("exits").replaceChildren(row(["", "exit", "assigned", "out"], true),
    ...state.exits.map(e => row([swatch(exitColour(e.name)), `${e.name}`, e.assigned, e.departures])));
  document.getElementById("hazards").replaceChildren(row(["id", "closed", ""], true),
    ...state.hazards.map(h => row([h.id, h.exit ? `exit ${h.exit}` : `area (${h.polygon.length} corners)`,
                                   button("reopen", () => removeHazard(h.id))])));
  const clients = [...state.clients].sort((a, b) => a.last_seen_s - b.last_seen_s).slice(0, CLIENT_ROWS);
  document.getElementById("clients").replaceChildren(row(["", "name", "exit", "seen"], true),
    ...clients.map(c => row([swatch(freshnessColour(c)), c.name, c.exit ?? "–", c.last_seen_s.toFixed(1) + " s"])));
}

function button(label, onClick) {
  const b = document.createElement("button");
  b.textContent = label; b.onclick = onClick;
  return b;
}

async function hazardRequest(method, path, body) {
  const message = document.getElementById("hazard-message");
  const key = sessionStorage.getItem(KEY_STORAGE);
  const response = await fetch(path, {method, headers: {"Content-Type": "application/json",
                                                        Authorization: `Bearer ${key}`},
                                      body: body ? JSON.stringify(body) : undefined});
  message.textContent = response.ok ? "" : (await response.json()).detail;
  await pollState();
  return response.ok;
}

function removeHazard(id) { return hazardRequest("DELETE", `/v1/hazards/${id}`); }

function toWorld(event) {
  const box = canvas.getBoundingClientRect();
  const scale = plan.size_m[0] / box.width;
  return [plan.origin[0] + (event.clientX - box.left) * scale,
          plan.origin[1] + (box.bottom - event.clientY) * scale];
}

function setDrawing(points) {
  drawing = points;
  document.getElementById("finish-area").disabled = !points;
  document.getElementById("cancel-area").disabled = !points;
  draw();
}

function setUpHazardControls() {
  const select = document.getElementById("hazard-exit");
  select.replaceChildren(...plan.exits.map(e => Object.assign(document.createElement("option"), {textContent: e.name})));
  document.getElementById("close-exit").onclick = () => hazardRequest("POST", "/v1/hazards", {exit: select.value});
  document.getElementById("draw-area").onclick = () => setDrawing([]);
  document.getElementById("cancel-area").onclick = () => setDrawing(null);
  document.getElementById("finish-area").onclick = async () => {
    if (await hazardRequest("POST", "/v1/hazards", {polygon: drawing})) setDrawing(null);
  };
  canvas.addEventListener("click", event => { if (drawing) setDrawing([...drawing, toWorld(event)]); });
}

async function pollState() {
  const status = document.getElementById("status");
  try {
    state = await operatorFetch("/v1/state");
    renderTables();
    draw();
    dashboard.updates += 1;
    status.textContent = `live · ${new Date().toLocaleTimeString()}`;
    status.className = "";
  } catch (error) {
    dashboard.lastError = String(error);
    status.textContent = "server unreachable";
    status.className = "stale";
  }
}

async function pollDensity() {
  try { await loadDensity(); draw(); } catch (error) { dashboard.lastError = String(error); }
}

function showEnrolment() {
  // the phone client's link and QR code; an enrolment key given to the dashboard as #key=... goes along
  const key = new URLSearchParams(location.hash.slice(1)).get("key");
  const link = `${location.origin}/client${key ? `#key=${encodeURIComponent(key)}` : ""}`;
  document.getElementById("client-link").href = link;
  document.getElementById("client-link").textContent = link;
  document.getElementById("client-qr").src = `/client/qr.svg${key ? `?key=${encodeURIComponent(key)}` : ""}`;
}

async function main() {
  showEnrolment();
  takeKeyFromAddress();
  await loadPlan();
  setUpHazardControls();
  await Promise.all([pollDensity(), pollState()]);
  setInterval(pollState, STATE_PERIOD_MS);
  setInterval(pollDensity, DENSITY_PERIOD_MS);
}

main();
