// hubot web: the evaluation page. Plain JS, no library: state comes over the websocket /ws
// (the server pushes a snapshot at most 20 times a second), scores and commands go as JSON
// POSTs to /api/score and /api/command, which the server turns into Zenoh queries with its own
// credentials (the daemon's access control decides). Keys work on the whole document.
"use strict";

const $ = (id) => document.getElementById(id);
const SVGNS = "http://www.w3.org/2000/svg";
let snap = null; // the last snapshot
let sent = new Set(); // "trial/h" scored or skipped from this page
let skipped = new Set(); // "trial/h" skipped: no score was sent for it

function post(path, body) {
  return fetch(path, {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  }).then((r) => r.json()).catch((e) => ({ ok: false, error: String(e) }));
}

function say(text, bad) {
  const m = $("message");
  m.textContent = text;
  m.className = "message" + (bad ? " bad" : "");
}

// ------------------------------------------------------------------ scoring

function awaited() {
  const t = snap && snap.trial;
  if (!t || t.status !== "awaiting") return null;
  const key = t.trial + "/" + t.h;
  return sent.has(key) ? null : { trial: t.trial, h: t.h, key: key };
}

function fatigued() {
  return snap && snap.scores_sent >= snap.fatigue_limit;
}

function score(value) {
  const a = awaited();
  if (!a) { say("no candidate awaits a score", true); return; }
  if (fatigued()) { say("the session's limit of scores is reached: take a break", true); return; }
  sent.add(a.key);
  post("/api/score", { trial: a.trial, h: a.h, score: value }).then((r) => {
    if (r.ok) say("trial " + a.trial + ", candidate " + a.h + ": scored " + value, false);
    else { sent.delete(a.key); say("score refused: " + r.error, true); }
  });
}

function skip() {
  const a = awaited();
  if (!a) return;
  sent.add(a.key); // as hubot eval: no score is sent, the candidate waits for its timeout
  skipped.add(a.key);
  say("candidate " + a.h + " skipped: no score sent", false);
  render();
}

// ------------------------------------------------------------------ controls (operators)

function command(body, what) {
  return post("/api/command", body).then((r) => {
    if (r.ok) say(what + ": ok", false);
    else say(what + " refused: " + r.error, true);
    return r;
  });
}

function estop() { command({ verb: "estop" }, "e-stop"); }

function wireControls() {
  if (!$("controls")) return;
  $("estop").addEventListener("click", estop);
  $("reset").addEventListener("click", () => command({ verb: "reset" }, "reset"));
  $("trial-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const target = ["x", "y", "z"].map((a) => Number($("target-" + a).value));
    if (target.some((v) => !Number.isFinite(v))) { say("the target needs three numbers (m)", true); return; }
    command({ verb: "handover", target: target }, "trial at [" + target.join(", ") + "]");
  });
  $("mode-apply").addEventListener("click", () => {
    const mode = $("mode-select").value;
    command({ verb: "mode", mode: mode }, "mode " + mode);
  });
  $("view-side").addEventListener("click", (ev) => {
    const p = svgPoint($("view-side"), ev);
    $("target-x").value = p.x.toFixed(2);
    $("target-z").value = (-p.y).toFixed(2);
  });
}

function svgPoint(svg, ev) {
  const pt = svg.createSVGPoint();
  pt.x = ev.clientX; pt.y = ev.clientY;
  return pt.matrixTransform(svg.getScreenCTM().inverse());
}

// ------------------------------------------------------------------ keys, on the whole document

document.addEventListener("keydown", (ev) => {
  if (ev.ctrlKey || ev.altKey || ev.metaKey) return;
  const typing = ev.target && (ev.target.tagName === "INPUT" || ev.target.tagName === "SELECT");
  if (ev.key === " " || ev.code === "Space") {
    if ($("controls")) { ev.preventDefault(); estop(); } // the e-stop works from anywhere
    return;
  }
  if (typing) return; // digits typed into the target are the target's
  if (ev.key >= "0" && ev.key <= "9") { ev.preventDefault(); score(Number(ev.key)); }
  else if (ev.key === "s" || ev.key === "S") { ev.preventDefault(); skip(); }
});

for (const b of document.querySelectorAll("[data-score]")) {
  b.addEventListener("click", () => score(Number(b.dataset.score)));
}
$("skip").addEventListener("click", skip);

// ------------------------------------------------------------------ drawing

function clear(svg) { while (svg.firstChild) svg.removeChild(svg.firstChild); }

function line(svg, pts, cls) {
  const el = document.createElementNS(SVGNS, "polyline");
  el.setAttribute("points", pts.map((p) => p[0] + "," + p[1]).join(" "));
  el.setAttribute("class", cls);
  svg.appendChild(el);
}

function dot(svg, p, r, cls) {
  const el = document.createElementNS(SVGNS, "circle");
  el.setAttribute("cx", p[0]); el.setAttribute("cy", p[1]); el.setAttribute("r", r);
  el.setAttribute("class", cls);
  svg.appendChild(el);
}

// Two 2-D views of the base frame (m), SVG's y pointing down: side = (x, -z); front = (y, -z),
// as a person facing the robot sees it (its right arm, y < 0, on the viewer's left).
const VIEWS = { "view-side": (p) => [p[0], -p[2]], "view-front": (p) => [p[1], -p[2]] };

function drawRobot() {
  for (const [id, proj] of Object.entries(VIEWS)) {
    const svg = $(id);
    clear(svg);
    line(svg, [[-1, 0], [1.5, 0]].map((q) => q), "floor");
    line(svg, [proj([0, 0, 0]), proj([0, 0, 1.11])], "torso");
    for (const side of ["r", "l"]) {
      const pts = (snap.arms[side] || []).map(proj);
      if (pts.length) { line(svg, pts, "arm arm-" + side); dot(svg, pts[pts.length - 1], 0.025, "hand"); }
    }
    const h = snap.head;
    line(svg, [proj(h.eye), proj(h.ahead)], "gaze");
    dot(svg, proj(h.eye), 0.03, "headdot");
    const t = snap.trial && snap.trial.target;
    if (Array.isArray(t)) dot(svg, proj(t), 0.03, "target");
  }
}

function drawHistory() {
  const svg = $("history");
  clear(svg);
  const hs = snap.history;
  if (!hs.length) return;
  const n = Math.max(hs.length - 1, 1);
  const pts = hs.map((s, i) => [hs.length > 1 ? (200 * i) / n : 100, 2 + (36 * s) / 9]);
  line(svg, pts, "history");
  for (const p of pts) dot(svg, p, 1.2, "score-dot");
}

function fmt(v, d) { return typeof v === "number" && Number.isFinite(v) ? v.toFixed(d) : "–"; }

function render() {
  if (!snap) return;
  $("robot-id").textContent = snap.robot_id;
  $("state").textContent = snap.state || "?";
  $("mode").textContent = snap.mode || "?";
  $("role").textContent = snap.role;
  $("score-count").textContent = String(snap.scores_sent);
  $("fatigue-limit").textContent = String(snap.fatigue_limit);
  const t = snap.trial || { status: "idle" };
  let status = "idle";
  if (fatigued()) status = "fatigue limit reached: " + snap.fatigue_limit + " scores this session; take a break";
  else if (t.status === "awaiting") {
    if (awaited()) status = "awaiting your score";
    else if (skipped.has(t.trial + "/" + t.h)) status = "skipped (no score sent): the trial waits for another evaluator or its score timeout";
    else status = "score sent; waiting for the next candidate";
  }
  else if (t.status === "started" || t.status === "scored" || t.status === "displayed") status = "trial " + t.trial + ": the arm is moving";
  else if (t.status === "finished") status = "trial " + t.trial + " finished: best score " + t.best_score + " after " + t.evaluations + " evaluations";
  else if (t.status === "aborted") status = "trial " + t.trial + " aborted" + (t.reason ? ": " + t.reason : "");
  else if (t.status === "cooling") status = "trial " + t.trial + ": pausing while " + t.joint + " cools";
  $("trial-status").textContent = status;
  $("candidate").textContent = t.h ? "candidate " + t.h + " of " + t.H : "";
  $("target").textContent = Array.isArray(t.target) ? "target [" + t.target.map((v) => fmt(v, 3)).join(", ") + "] m" : "";
  for (const b of document.querySelectorAll("[data-score]")) b.disabled = fatigued() || !awaited();
  $("skip").disabled = !awaited();
  const rows = $("joints");
  for (const [name, value] of Object.entries(snap.joints)) {
    let cell = rows.querySelector('[data-testid="joint-' + name + '"]');
    if (!cell) {
      const tr = document.createElement("tr");
      const th = document.createElement("th");
      th.textContent = name; th.scope = "row";
      cell = document.createElement("td");
      cell.setAttribute("data-testid", "joint-" + name);
      tr.appendChild(th); tr.appendChild(cell); rows.appendChild(tr);
    }
    cell.textContent = value.toFixed(3);
  }
  const b = snap.base || {};
  $("base").textContent = "x " + fmt(b.x, 2) + " m, y " + fmt(b.y, 2) + " m, yaw " + fmt(b.yaw, 2) + " rad";
  $("head").textContent = "pan " + fmt(snap.joints.head_pan, 2) + ", tilt " + fmt(snap.joints.head_tilt, 2) + " rad";
  const units = Object.entries(snap.units);
  $("units").textContent = units.length ? units.map(([u, n]) => "unit " + u + ": " + n).join(", ") : "none yet";
  const sel = $("mode-select");
  if (sel && !sel.options.length) {
    for (const m of snap.modes) { const o = document.createElement("option"); o.value = m; o.textContent = m; sel.appendChild(o); }
    sel.value = snap.mode || "manual";
  }
  drawRobot();
  drawHistory();
  drawCamera();
}

let cameraSeq = -1;
let cameraLoading = false;
function drawCamera() {
  const c = snap.camera;
  $("camera-figure").hidden = !c;
  if (!c || c.seq === cameraSeq || cameraLoading) return; // one frame in flight at a time
  cameraLoading = true;
  cameraSeq = c.seq;
  const img = $("camera");
  img.onload = img.onerror = () => { cameraLoading = false; };
  img.src = "/api/camera?seq=" + c.seq;
}

// ------------------------------------------------------------------ the live link

function connect() {
  const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
  ws.onopen = () => { $("link").textContent = "live"; $("link").className = "link live"; };
  ws.onmessage = (ev) => { snap = JSON.parse(ev.data); render(); };
  ws.onclose = () => {
    $("link").textContent = "reconnecting…"; $("link").className = "link";
    setTimeout(connect, 1000);
  };
}

for (const el of document.querySelectorAll(".op-only")) el.hidden = !$("controls");
fetch("/api/state").then((r) => r.json()).then((s) => { snap = s; render(); }).catch(() => {});
wireControls();
connect();
