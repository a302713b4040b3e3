// The Torus dashboard: frames from /api/events (server-sent events, 10 per second), each with
// the axis samples since the last one; plots keep the last WINDOW_S seconds.
"use strict";

const WINDOW_S = 60;
const AXES = ["ra", "dec"];
const PLOTS = [
  { title: "Position and setpoint (°)", series: [["position", "#5ab0f0", "position_deg"], ["setpoint", "#f0b429", "setpoint_deg"]] },
  { title: "Rate (°/s)", series: [["rate", "#4cc38a", "rate_deg_s"]] },
  { title: "Drive command (kHz)", series: [["command", "#c38af0", "command_khz"]] },
  { title: "Following error (″)", series: [["error", "#f2555a", "error_arcsec"]] },
];

const $ = (id) => document.getElementById(id);
const fixed = (v, d) => (v === null || v === undefined || !Number.isFinite(v)) ? "—" : v.toFixed(d);

// What the tests (and a curious operator in the console) can read.
window.dashboard = { frames: 0, samples: [0, 0], last: null, role: null, verdicts: [] };

const traces = AXES.map(() => ({ t: [], position_deg: [], setpoint_deg: [], rate_deg_s: [], command_khz: [], error_arcsec: [] }));
const plots = AXES.map((name) => {
  const host = $(`${name}-plots`);
  return PLOTS.map((p) => {
    const div = document.createElement("div");
    host.appendChild(div);
    const opts = {
      title: p.title,
      width: Math.max(240, Math.floor(host.clientWidth / 2) - 8),
      height: 150,
      scales: { x: { time: false } },
      legend: { live: false },
      cursor: { show: false },
      series: [{ label: "t (s)" }, ...p.series.map(([label, stroke]) => ({ label, stroke, width: 1.5, spanGaps: false }))],
      axes: [{ stroke: "#8a96a0", grid: { stroke: "#2a323a" } }, { stroke: "#8a96a0", grid: { stroke: "#2a323a" }, size: 60 }],
    };
    return { plot: new uPlot(opts, [[], ...p.series.map(() => [])], div), keys: p.series.map((s) => s[2]) };
  });
});

function append(i, s) {
  const tr = traces[i];
  for (const k of Object.keys(tr)) tr[k].push(...s[k]);
  const t = tr.t;
  if (t.length === 0) return;
  // A restarted stack's clock goes back: start the window again.
  const tEnd = t[t.length - 1];
  let cut = 0;
  while (cut < t.length && (t[cut] < tEnd - WINDOW_S || t[cut] > tEnd)) cut++;
  if (cut > 0) for (const k of Object.keys(tr)) tr[k].splice(0, cut);
}

function redraw(i) {
  const tr = traces[i];
  for (const p of plots[i]) p.plot.setData([tr.t, ...p.keys.map((k) => tr[k])]);
}

// Alt/az to the chart: zenith at the centre, north up, east left (the sky seen from below).
function skyPoint(alt, az) {
  const r = 100 * (90 - alt) / 90;
  const a = az * Math.PI / 180;
  return [120 - r * Math.sin(a), 120 - r * Math.cos(a)];
}

function place(id, altaz) {
  const g = $(id);
  if (!altaz || altaz[0] < -5) { g.setAttribute("visibility", "hidden"); return; }
  const [x, y] = skyPoint(altaz[0], altaz[1]);
  g.setAttribute("transform", `translate(${x.toFixed(1)} ${y.toFixed(1)})`);
  g.setAttribute("visibility", "visible");
}

const hms = (h) => { if (h === null || h === undefined) return "—"; const s = Math.round(h * 36000) / 10; return `${String(Math.floor(s / 3600)).padStart(2, "0")}h${String(Math.floor(s / 60) % 60).padStart(2, "0")}m${(s % 60).toFixed(1).padStart(4, "0")}s`; };
const dms = (d) => { if (d === null || d === undefined) return "—"; const sg = d < 0 ? "−" : "+"; const s = Math.round(Math.abs(d) * 3600); return `${sg}${Math.floor(s / 3600)}°${String(Math.floor(s / 60) % 60).padStart(2, "0")}′${String(s % 60).padStart(2, "0")}″`; };

function show(f) {
  const d = window.dashboard;
  d.frames += 1;
  d.last = f;
  const link = $("link");
  link.textContent = f.heard ? "mount heard" : "mount silent";
  link.className = "badge " + (f.heard ? "ok" : "bad");
  (f.axes || []).forEach((a, i) => {
    const n = AXES[i];
    $(`${n}-state`).textContent = a.state;
    $(`${n}-faults`).textContent = a.faults ? `faults: ${a.faults}` : "";
    $(`${n}-pos`).textContent = fixed(a.position_deg, 4);
    $(`${n}-rate`).textContent = fixed(a.rate_deg_s, 5);
    $(`${n}-cmd`).textContent = fixed(a.command_khz, 2);
    $(`${n}-mode`).textContent = a.mode;
    d.samples[i] += a.samples.t.length;
    append(i, a.samples);
    redraw(i);
  });
  const t = f.telescope;
  if (t) {
    $("state").textContent = t.state + (t.slewing ? " (slewing)" : "");
    $("pier").textContent = t.pier_side;
    $("tracking").textContent = t.tracking ? t.track_mode : "off";
    $("utc").textContent = new Date(t.utc_unix_s * 1000).toISOString().slice(0, 19).replace("T", " ");
    $("lst").textContent = hms(t.lst_h);
    $("radec").textContent = t.ra_h === null ? "—" : `${hms(t.ra_h)} ${dms(t.dec_deg)}`;
    $("altaz").textContent = `${fixed(t.alt_deg, 2)}° / ${fixed(t.az_deg, 2)}°`;
    $("target").textContent = t.target ? `${hms(t.target[0])} ${dms(t.target[1])}` : "—";
    $("ttt").textContent = t.time_to_target_s === null ? "—" : `${t.time_to_target_s.toFixed(1)} s`;
    $("ferr").textContent = `${fixed(t.following_error_arcsec, 1)}″`;
    place("tube-mark", [t.alt_deg, t.az_deg]);
    place("target-mark", t.target_alt_az);
  }
  if (f.horizon_deg !== null && f.horizon_deg !== undefined) {
    $("limit").setAttribute("r", (100 * (90 - f.horizon_deg) / 90).toFixed(1));
  }
  const nodes = $("nodes");
  nodes.replaceChildren(...(f.nodes || []).map((n) => {
    const tr = document.createElement("tr");
    const name = document.createElement("th");
    name.textContent = n.name;
    const age = document.createElement("td");
    age.textContent = `${n.heard_ms_ago} ms ago`;
    if (n.heard_ms_ago > 500) age.className = "stale";
    // The node's timing: how late it wakes for SYNC, SYNC → its part of the cycle, the worst.
    const timing = document.createElement("td");
    const t = n.timing;
    if (t) {
      const us = (v) => (v === null || v === undefined ? "—" : v >= 1000 ? `${(v / 1000).toFixed(1)} ms` : `${v} µs`);
      const parts = [`wake p99 ${us(t.wake_p99_us)}`];
      if (t.cycle_p99_us !== null) parts.push(`cycle p99 ${us(t.cycle_p99_us)}`);
      parts.push(`max ${us(t.max_us)}`);
      if (t.over_budget) parts.push(`${t.over_budget} over budget`);
      timing.textContent = parts.join(" · ");
      if (t.over_budget) timing.className = "stale";
    }
    tr.append(name, age, timing);
    return tr;
  }));
  const b = f.bus;
  $("bus").textContent = b ? `${b.received_per_s.toFixed(0)} frames/s in, ${b.sent_per_s.toFixed(0)} out, ${b.malformed} malformed, ${b.lost} lost` : "—";
  const list = $("refusals");
  if (f.refusals && f.refusals.length) {
    list.replaceChildren(...f.refusals.map((r) => {
      const li = document.createElement("li");
      li.textContent = `${new Date(r.utc_unix_s * 1000).toISOString().slice(11, 19)} ${r.reason}`;
      return li;
    }));
  }
}

// The sky the mount cannot reach, shaded once the bridge has said (asked again until then).
let workingAreaShown = false, workingAreaAsked = false;
async function showWorkingArea() {
  if (workingAreaShown || workingAreaAsked) return;
  workingAreaAsked = true;
  let w;
  try { w = await (await fetch("/api/working-area")).json(); } catch (err) { w = {}; }
  workingAreaAsked = false;
  if (!w.cells || !w.cells.length) return;
  const h = w.step_deg / 2;
  const g = $("working-area");
  g.replaceChildren(...w.cells.map(([alt, az]) => {
    const p = document.createElementNS("http://www.w3.org/2000/svg", "polygon");
    const corners = [[alt - h, az - h], [alt - h, az + h], [alt + h, az + h], [alt + h, az - h]];
    p.setAttribute("points", corners.map(([a, z]) => skyPoint(Math.min(a, 90), z).map((v) => v.toFixed(1)).join(",")).join(" "));
    return p;
  }));
  workingAreaShown = true;
  window.dashboard.unreachableCells = w.cells.length;
}

const events = new EventSource("/api/events");
events.onmessage = (e) => {
  let f;
  try { f = JSON.parse(e.data); } catch (err) { console.warn("bad frame", err); return; }
  if (f.axes) show(f);
  if (f.horizon_deg !== null && f.horizon_deg !== undefined) showWorkingArea();
};
events.onerror = () => { const l = $("link"); l.textContent = "dashboard disconnected: retrying"; l.className = "badge bad"; };

// Logins and commands. The server decides who may do what; the page only shows an operator's
// controls, and sends each command with the session's token in a header.
let session = null;

async function post(path, body) {
  const headers = { "content-type": "application/json" };
  if (session) headers["x-torus-csrf"] = session.csrf;
  const r = await fetch(path, { method: "POST", headers, body: JSON.stringify(body || {}), credentials: "same-origin" });
  let answer = {};
  try { answer = await r.json(); } catch (err) { answer = { error: `HTTP ${r.status}` }; }
  return [r.status, answer];
}

function setSession(s, logins) {
  session = s && s.user ? s : null;
  window.dashboard.role = session ? session.role : null;
  $("login").hidden = !!session || !logins;
  $("who").hidden = !session;
  if (session) {
    $("who-name").textContent = session.user;
    $("who-role").textContent = session.role === "operator" ? "operator" : "observer: no commands";
  }
  const slot = $("controls-slot");
  slot.replaceChildren();
  if (session && session.role === "operator") {
    slot.appendChild($("controls-template").content.cloneNode(true));
    wireControls();
  }
}

// "5h35m17.2s", "5:35:17.2", "5 35 17.2" or "5.588"; the sign of the first field applies.
function sexagesimal(text) {
  const t = text.trim();
  const negative = /^[-−]/.test(t);
  const parts = t.replace(/^[-−+]/, "").split(/[^0-9.]+/).filter((p) => p !== "");
  if (parts.length === 0 || parts.length > 3 || parts.some((p) => !/^[0-9]*\.?[0-9]+$|^[0-9]+\.$/.test(p))) return NaN;
  const v = parts.reduce((acc, p, i) => acc + Number(p) / Math.pow(60, i), 0);
  return negative ? -v : v;
}

function showVerdict(what, status, v) {
  const p = $("verdict");
  if (!p) return;
  const verdict = v.verdict || "refused";
  const reason = v.reason || v.error || "";
  p.textContent = `${what}: ${verdict}${reason ? " — " + reason : ""}`;
  p.className = "note " + verdict;
  window.dashboard.verdicts.push({ what, status, verdict, reason });
  if (status === 401) refreshSession();
}

async function command(body) {
  const [status, v] = await post("/api/command", body);
  showVerdict(body.command, status, v);
}

function wireControls() {
  for (const b of document.querySelectorAll("#controls [data-command]")) {
    b.addEventListener("click", () => command({ command: b.dataset.command }));
  }
  $("track-set").addEventListener("click", () => command({ command: "track", mode: $("track-mode").value }));
  // The tracking menu is the mount's vocabulary: every mode it tracks at, then off.
  fetch("/api/track-modes").then((r) => r.json()).then((modes) => {
    $("track-mode").replaceChildren(...modes.map((m) => Object.assign(document.createElement("option"), { textContent: m })));
  }).catch(() => {});
  $("goto-form").addEventListener("submit", (e) => {
    e.preventDefault();
    const ra = sexagesimal($("goto-ra").value), dec = sexagesimal($("goto-dec").value);
    if (!(ra >= 0 && ra < 24)) { showVerdict("goto", 0, { verdict: "refused", reason: "RA: hours, 0 to 24" }); return; }
    if (!(dec >= -90 && dec <= 90)) { showVerdict("goto", 0, { verdict: "refused", reason: "Dec: degrees, -90 to 90" }); return; }
    command({ command: "goto", ra_h: ra, dec_deg: dec });
  });
}

async function refreshSession() {
  try {
    const r = await fetch("/api/me", { credentials: "same-origin" });
    const me = await r.json();
    setSession(me, me.logins);
  } catch (err) {
    console.warn("session", err);
  }
}

$("login").addEventListener("submit", async (e) => {
  e.preventDefault();
  const [status, answer] = await post("/api/login", { user: $("login-user").value, password: $("login-password").value });
  $("login-password").value = "";
  if (status === 200) {
    $("login-error").textContent = "";
    setSession(answer, true);
  } else {
    $("login-error").textContent = answer.error || `HTTP ${status}`;
  }
});
$("logout").addEventListener("click", async () => {
  await post("/api/logout");
  setSession(null, true);
});
refreshSession();
