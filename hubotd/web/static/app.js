// hubot web: the evaluation page. Plain JS, no library: state comes over the websocket /ws
// (the server pushes a snapshot at most 20 times a second), scores and commands go as JSON
// POSTs to /api/score and /api/command, which the server turns into Zenoh queries with its own
// credentials (the daemon's access control decides). A daemon in pairwise mode asks which of
// the last two candidates was better instead of a score: those choices go to /api/choice. Every
// score and choice carries the rater's name. A
// replay (GET /api/replay) redraws what the arm measured during a display, from the server's
// buffer: nothing is sent to the daemon. The learning panel is GET /api/learning (the daemon's
// knowledge/stats). Keys work on the whole document.
"use strict";

const $ = (id) => document.getElementById(id);
const SVGNS = "http://www.w3.org/2000/svg";
let snap = null; // the last snapshot
let sent = new Set(); // "rater\ntrial/h" scored or skipped from this page, per rater
let skipped = new Set(); // the same keys, skipped: no score was sent for it
let accepted = new Set(); // the same keys, whose score the daemon took
let rater = null; // who scores from this page, once a name is set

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

// ------------------------------------------------------------------ the rater

// The daemon's rule (hubotd.knowledge.raters.check_rater), in its words, so that the page
// refuses what the server and the daemon would: trimmed as Python's str.strip() trims (its
// whitespace, not JS's: \x1c-\x1f and \x85 are, \ufeff is not), 1 to 64 characters (code
// points, as Python counts), not "*" (every rater, in the learning curve), printable as
// str.isprintable() (no Other or Separator but " ").
const RATER_MAX = 64;
const RATER_KEY = "hubot.rater"; // localStorage: a reload keeps the name
const ALL_RATERS = "*"; // the learning curve of every rater together: no one's name
const PY_SPACE = "[\\t\\n\\v\\f\\r\\x1c-\\x1f \\x85\\xa0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000]";
const PY_TRIM = new RegExp("^" + PY_SPACE + "+|" + PY_SPACE + "+$", "g");
const UNPRINTABLE = /(?! )[\p{C}\p{Z}]/u;

function hex(n, width) { return n.toString(16).padStart(width, "0"); }

// Python's repr() of a string: the refusal names the text as the daemon's message does.
function pyRepr(text) {
  const q = text.includes("'") && !text.includes('"') ? '"' : "'";
  let out = q;
  for (const c of text) {
    const n = c.codePointAt(0);
    if (c === "\\" || c === q) out += "\\" + c;
    else if (c === "\t") out += "\\t";
    else if (c === "\n") out += "\\n";
    else if (c === "\r") out += "\\r";
    else if (!UNPRINTABLE.test(c)) out += c;
    else if (n < 0x100) out += "\\x" + hex(n, 2);
    else if (n < 0x10000) out += "\\u" + hex(n, 4);
    else out += "\\U" + hex(n, 8);
  }
  return out + q;
}

function checkRater(name) {
  if (typeof name !== "string") return { error: "rater " + String(name) + ": expected a name (text)" };
  const trimmed = name.replace(PY_TRIM, "");
  const length = [...trimmed].length;
  if (!length) return { error: "rater name is empty: expected 1 to " + RATER_MAX + " printable characters" };
  if (length > RATER_MAX) return { error: "rater name of " + length + " characters: expected at most " + RATER_MAX };
  if (trimmed === ALL_RATERS) return { error: "rater name " + pyRepr(ALL_RATERS) + " is reserved for every rater together" };
  const bad = trimmed.match(UNPRINTABLE);
  if (bad) {
    const code = bad[0].codePointAt(0).toString(16).toUpperCase().padStart(4, "0");
    return { error: "rater name " + pyRepr(trimmed) + " holds the control character U+" + code + ": expected printable characters only" };
  }
  return { name: trimmed };
}

// source: "url" (?rater=), "stored" (localStorage) or "typed" (the name field).
function setRater(name, source) {
  const checked = checkRater(name);
  if (checked.error) { say("name refused: " + checked.error, true); return false; }
  rater = checked.name;
  $("rater").textContent = rater;
  $("rater").classList.remove("unset");
  $("rater-name").value = rater;
  $("rater-set").textContent = "change name";
  if (source === "typed") {
    try { localStorage.setItem(RATER_KEY, rater); } catch (e) { /* storage off: this page only */ }
    const url = new URL(location.href);
    if (url.searchParams.has("rater")) { // ?rater= wins on a reload: it must say the new name
      url.searchParams.set("rater", rater);
      history.replaceState(null, "", url);
    }
    say("you score as " + rater, false);
  }
  render();
  return true;
}

function initialRater() {
  const given = new URLSearchParams(location.search).get("rater");
  if (given !== null) { setRater(given, "url"); return; } // ?rater= wins over the stored name
  let stored = null;
  try { stored = localStorage.getItem(RATER_KEY); } catch (e) { /* storage off */ }
  if (stored !== null) setRater(stored, "stored");
}

$("rater-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  setRater($("rater-name").value, "typed");
});

// ------------------------------------------------------------------ scoring

function mine(key) { return rater + "\n" + key; }

// The daemon's [evaluation] mode as its candidate events show it: "score", "pairwise", or null
// before the server has seen a candidate.
function mode() { return snap ? snap.evaluation : null; }

// What a candidate awaiting an answer takes: "score" (0-9) or "choice" (a, same, b).
function takes(t) { return t.answer === "choice" ? "choice" : "score"; }

function awaited() {
  const t = snap && snap.trial;
  if (!t || t.status !== "awaiting") return null;
  const key = t.trial + "/" + t.h;
  // The daemon's list counts too: this rater may have answered it before a reload.
  if (sent.has(mine(key)) || (rater !== null && (t.raters || []).includes(rater))) return null;
  return { trial: t.trial, h: t.h, key: key, takes: takes(t), versus: t.versus || null };
}

// A pairwise candidate's A: the one it is compared with, "candidate 1", as far as it is known.
function candidateA(t) {
  const v = t && (t.versus || (t.h > 1 ? t.h - 1 : null));
  return v ? "candidate " + v : "the candidate before";
}

// A pairwise trial's first candidate: shown, with nothing to answer (the daemon's events).
function firstShown(t) {
  return mode() === "pairwise" && t && t.status === "displayed" && t.h === 1;
}

const CHOICE_KEYS = { a: "a", "=": "same", b: "b" }; // as hubot eval's keys

function choiceWords(choice, t) {
  if (choice === "a") return "A: " + candidateA(t) + " better";
  if (choice === "b") return "B: candidate " + t.h + " better";
  return "the same";
}

// Why an answer of this kind does not fit the daemon's mode, or null when it does: the page
// refuses it, as the daemon would, and sends nothing.
function wrongMode(kind, label) {
  const a = awaited();
  const m = a ? (a.takes === "choice" ? "pairwise" : "score") : mode();
  if (kind === "score" && m === "pairwise") {
    return label + " refused: this robot asks for pairwise choices ([evaluation] mode = \"pairwise\"): " +
      "press a (" + candidateA(snap.trial) + " better), = (the same) or b (this one better)";
  }
  if (kind === "choice" && m === "score") {
    return label + " refused: this robot asks for scores 0-9 ([evaluation] mode = \"score\"): " +
      "press 0 (excellent) … 9 (worst)";
  }
  return null;
}

// This page's rater's scores through this server: the fatigue limit is counted per person.
function given() { return rater && snap && snap.scores_by ? snap.scores_by[rater] || 0 : 0; }

function fatigued() {
  return snap && given() >= snap.fatigue_limit;
}

function score(value) { answer("score", value); }

function choose(choice) { answer("choice", choice); }

// A score 0-9 or a pairwise choice for the candidate awaiting one, once, from this page's rater.
function answer(kind, value) {
  const wrong = wrongMode(kind, kind + " " + value);
  if (wrong) { say(wrong, true); return; }
  if (!rater) { say("enter your name first", true); $("rater-name").focus(); return; }
  const a = awaited();
  if (!a) {
    const t = snap && snap.trial;
    if (firstShown(t)) say("candidate " + t.h + " is shown; the next one will be compared with it: nothing to answer yet", true);
    else say("no candidate awaits a " + kind, true);
    return;
  }
  if (fatigued()) { say("the session's limit of scores is reached: take a break", true); return; }
  const key = mine(a.key);
  const who = rater;
  const t = Object.assign({}, snap.trial); // the words say what was asked, whatever comes next
  sent.add(key);
  render();
  const body = { trial: a.trial, h: a.h, rater: who };
  body[kind] = value;
  post(kind === "score" ? "/api/score" : "/api/choice", body).then((r) => {
    if (r.ok) {
      accepted.add(key);
      const what = kind === "score" ? " scored " + value : " chose " + choiceWords(value, t);
      say("trial " + a.trial + ", candidate " + a.h + ": " + who + what, false);
    } else { sent.delete(key); say(kind + " refused: " + r.error, true); }
    render();
  });
}

function skip() {
  const a = awaited();
  if (!a) return;
  sent.add(mine(a.key)); // as hubot eval: no score is sent, the candidate waits for its timeout
  skipped.add(mine(a.key));
  say("candidate " + a.h + " skipped: no " + a.takes + " sent", false);
  render();
}

// ------------------------------------------------------------------ replay (draws only)

const replays = new Map(); // "trial/h" -> the promise of GET /api/replay's answer
const replayed = new Map(); // "trial/h" -> its answer, once it came (a key starts at once)
let replaying = null; // { key (on display), label (replayed), frames, start, index } while one runs
let trail = null; // { key, r: [...], l: [...] }: the replayed hands' path so far

// The candidate on display, when a replay of it can be asked for; in pairwise mode also the
// candidate it is compared with (A), whose display this server saw before.
function onDisplay() {
  const t = snap && snap.trial;
  if (!t || !t.h || !Array.isArray(t.display)) return null;
  if (t.status !== "awaiting" && t.status !== "displayed") return null;
  const versus = t.status === "awaiting" && takes(t) === "choice" ? t.versus || null : null;
  return { trial: t.trial, h: t.h, key: t.trial + "/" + t.h, versus: versus };
}

// Asked for as soon as a candidate is on display, so that r draws its first frame at once.
function fetchReplay(c) {
  if (!replays.has(c.key)) {
    while (replays.size >= 8) { const old = replays.keys().next().value; replays.delete(old); replayed.delete(old); }
    const p = fetch("/api/replay?trial=" + c.trial + "&h=" + c.h)
      .then((r) => r.json()).catch((e) => ({ ok: false, error: String(e) }))
      .then((r) => { replayed.set(c.key, r); return r; });
    replays.set(c.key, p);
  }
  return replays.get(c.key);
}

// which: "b", the candidate on display (r), or "a", the one a pairwise candidate is compared
// with (shift+R). Either is drawn while the candidate on display stays on display.
function replay(which) {
  const c = onDisplay();
  if (!c) { say("no candidate on display to replay", true); return; }
  let of = c;
  let label = "candidate " + c.h;
  if (which === "a") {
    if (!c.versus) {
      if (mode() === "pairwise") say("candidate " + c.h + " is compared with no candidate A yet: r replays it", true);
      else say("no candidate A to replay: this robot asks for scores 0-9 ([evaluation] mode = \"score\"); r replays the candidate", true);
      return;
    }
    of = { trial: c.trial, h: c.versus, key: c.trial + "/" + c.versus };
    label = "A, candidate " + c.versus;
  } else if (c.versus) label = "B, candidate " + c.h;
  const ready = replayed.get(of.key);
  if (ready && ready.ok) { startReplay(c, label, ready); return; }
  if (ready) { replays.delete(of.key); replayed.delete(of.key); } // it failed: ask again
  $("replay-status").textContent = "fetching " + label + "'s replay…";
  fetchReplay(of).then((r) => {
    if (r.ok) startReplay(c, label, r);
    else { $("replay-status").textContent = ""; say("replay refused: " + r.error, true); }
  });
}

// c: the candidate on display (the replay ends when it does); label: what is replayed.
function startReplay(c, label, r) {
  if (!r.frames.length) return;
  replaying = { key: c.key, label: label, frames: r.frames, start: performance.now(), index: -1 };
  trail = { key: c.key, r: [], l: [] };
  $("replay-status").textContent = "replaying " + label + (r.complete ? "" : " (its start was no longer kept)");
  stepReplay(); // the first frame now, not at the next animation frame
}

// Each animation frame, the last measured frame at or before the time since the replay began:
// the path at its real speed, whatever the browser's frame rate.
function stepReplay() {
  const run = replaying;
  if (!run) return;
  const frames = run.frames;
  const at = frames[0].t + (performance.now() - run.start) / 1000;
  let i = Math.max(run.index, 0);
  while (i + 1 < frames.length && frames[i + 1].t <= at) i++;
  if (i !== run.index) {
    for (let k = run.index + 1; k <= i; k++) {
      for (const side of ["r", "l"]) {
        const arm = frames[k].arms[side];
        if (arm && arm.length) trail[side].push(arm[arm.length - 1]);
      }
    }
    run.index = i;
    drawDiagnostics();
  drawRobot();
  }
  if (i >= frames.length - 1) {
    replaying = null;
    $("replay-status").textContent = "replayed " + run.label + " (" + frames[i].t.toFixed(1) + " s)";
    drawRobot();
    return;
  }
  requestAnimationFrame(stepReplay);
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
  // A name has spaces in it: in the name field a space is the name's (the E-STOP button stays).
  const naming = ev.target && ev.target.id === "rater-name";
  if ((ev.key === " " || ev.code === "Space") && !naming) {
    if ($("controls")) { ev.preventDefault(); estop(); } // the e-stop works from anywhere
    return;
  }
  if (typing) return; // digits typed into the target are the target's
  const k = ev.key.length === 1 ? ev.key.toLowerCase() : ev.key;
  if (k >= "0" && k <= "9") { ev.preventDefault(); score(Number(k)); }
  else if (Object.hasOwn(CHOICE_KEYS, k)) { ev.preventDefault(); choose(CHOICE_KEYS[k]); }
  else if (k === "s") { ev.preventDefault(); skip(); }
  // Shift, not the key's case: Caps Lock gives "R" too, and r must still replay B then.
  else if (k === "r") { ev.preventDefault(); replay(ev.shiftKey ? "a" : "b"); }
});

for (const b of document.querySelectorAll("[data-score]")) {
  b.addEventListener("click", () => score(Number(b.dataset.score)));
}
for (const b of document.querySelectorAll("[data-choice]")) {
  b.addEventListener("click", () => choose(b.dataset.choice));
}
$("skip").addEventListener("click", skip);
$("replay").addEventListener("click", () => replay("b"));
$("replay-a").addEventListener("click", () => replay("a"));

// ------------------------------------------------------------------ drawing

function clear(svg) { while (svg.firstChild) svg.removeChild(svg.firstChild); }

function line(svg, pts, cls) {
  const el = document.createElementNS(SVGNS, "polyline");
  el.setAttribute("points", pts.map((p) => p[0] + "," + p[1]).join(" "));
  el.setAttribute("class", cls);
  svg.appendChild(el);
  return el;
}

function dot(svg, p, r, cls) {
  const el = document.createElementNS(SVGNS, "circle");
  el.setAttribute("cx", p[0]); el.setAttribute("cy", p[1]); el.setAttribute("r", r);
  el.setAttribute("class", cls);
  svg.appendChild(el);
  return el;
}

// Two 2-D views of the base frame (m), SVG's y pointing down: side = (x, -z); front = (y, -z),
// as a person facing the robot sees it (its right arm, y < 0, on the viewer's left).
const VIEWS = { "view-side": (p) => [p[0], -p[2]], "view-front": (p) => [p[1], -p[2]] };

function drawRobot() {
  if (!snap) return;
  const c = onDisplay();
  if (replaying && (!c || c.key !== replaying.key)) { replaying = null; $("replay-status").textContent = ""; }
  if (trail && (!c || c.key !== trail.key)) { trail = null; $("replay-status").textContent = ""; }
  // While a replay runs the views show its frame, not the live arm (which stands still then).
  const arms = replaying ? replaying.frames[Math.max(replaying.index, 0)].arms : snap.arms;
  for (const [id, proj] of Object.entries(VIEWS)) {
    const svg = $(id);
    clear(svg);
    line(svg, [[-1, 0], [1.5, 0]].map((q) => q), "floor");
    line(svg, [proj([0, 0, 0]), proj([0, 0, 1.11])], "torso");
    if (trail) {
      for (const side of ["r", "l"]) if (trail[side].length > 1) line(svg, trail[side].map(proj), "trail trail-" + side);
    }
    for (const side of ["r", "l"]) {
      const pts = (arms[side] || []).map(proj);
      if (!pts.length) continue;
      line(svg, pts, "arm arm-" + side + (replaying ? " replay" : ""));
      const hand = dot(svg, pts[pts.length - 1], 0.025, "hand" + (replaying ? " replay" : ""));
      hand.setAttribute("data-testid", "hand-" + side);
      if (replaying) hand.setAttribute("data-replay", String(replaying.index));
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

// A score as the learner got it: a panel's mean may be a fraction.
function fmtScore(v) {
  if (typeof v !== "number" || !Number.isFinite(v)) return "?";
  return Number.isInteger(v) ? String(v) : v.toFixed(2);
}

function raters(n) { return n === 1 ? "1 more rater" : n + " more raters"; }

// The status of a candidate awaiting scores (or choices): this page's rater's part and the
// panel's.
function awaitingStatus(t) {
  const key = t.trial + "/" + t.h;
  const noun = takes(t);
  const panel = t.panel || 1;
  const named = t.raters || [];
  const others = named.filter((n) => n !== rater);
  const mineIn = rater !== null && (accepted.has(mine(key)) || named.includes(rater));
  const count = others.length + (mineIn ? 1 : 0);
  const more = Math.max(panel - count, 0);
  const by = others.length ? (noun === "score" ? "scored by " : "chosen by ") + others.join(", ") : "";
  if (awaited()) {
    let s = "awaiting your " + noun + (rater ? "" : " (enter your name first)");
    if (noun === "choice") s += ": was candidate " + t.h + " (B) better than " + candidateA(t) + " (A)?";
    if (by) s += (noun === "choice" ? " " : ": ") + by + "; waiting for " + raters(more);
    return s;
  }
  if (skipped.has(mine(key))) return "skipped (no " + noun + " sent): the trial waits for another evaluator or its score timeout";
  if (mineIn && panel > 1 && more > 0) return "your " + noun + " is in; waiting for " + raters(more) + (by ? " (" + by + ")" : "");
  return noun + " sent; waiting for the next candidate";
}

function render() {
  if (!snap) return;
  $("robot-id").textContent = snap.robot_id;
  $("state").textContent = snap.state || "?";
  $("mode").textContent = snap.mode || "?";
  $("role").textContent = snap.role;
  $("score-count").textContent = String(given());
  $("fatigue-limit").textContent = String(snap.fatigue_limit);
  const t = snap.trial || { status: "idle" };
  let status = "idle";
  if (fatigued()) status = "fatigue limit reached: " + snap.fatigue_limit + " scores this session; take a break";
  else if (t.status === "awaiting") status = awaitingStatus(t);
  else if (t.status === "scored") {
    const by = (t.raters || []).length ? " by " + t.raters.join(", ") : "";
    // In pairwise mode the score is the learner's estimate from the trial's choices.
    const how = mode() === "pairwise" ? " estimated " + fmtScore(t.score) + " from the choices" : " scored " + fmtScore(t.score);
    status = "trial " + t.trial + ": the arm is moving (candidate " + t.h + how + by + ")";
  }
  else if (firstShown(t)) status = "candidate " + t.h + " is shown; the next one will be compared with it";
  else if (t.status === "started" || t.status === "displayed") status = "trial " + t.trial + ": the arm is moving";
  else if (t.status === "finished") status = "trial " + t.trial + " finished: best score " + fmtScore(t.best_score) + " after " + t.evaluations + " evaluations";
  else if (t.status === "aborted") status = "trial " + t.trial + " aborted" + (t.reason ? ": " + t.reason : "");
  else if (t.status === "cooling") status = "trial " + t.trial + ": pausing while " + t.joint + " cools";
  $("trial-status").textContent = status;
  $("candidate").textContent = t.h ? "candidate " + t.h + " of " + t.H : "";
  $("target").textContent = Array.isArray(t.target) ? "target [" + t.target.map((v) => fmt(v, 3)).join(", ") + "] m" : "";
  // One kind of answer buttons at a time, the daemon's mode's (scores until a candidate shows
  // the mode); the other kind hidden and disabled, so neither a click nor a script sends one.
  const a = awaited();
  const pairwise = mode() === "pairwise";
  for (const b of document.querySelectorAll("[data-score]")) {
    b.hidden = pairwise;
    b.disabled = pairwise || fatigued() || !a || a.takes !== "score";
  }
  for (const b of document.querySelectorAll("[data-choice]")) {
    b.hidden = !pairwise;
    b.disabled = !pairwise || fatigued() || !a || a.takes !== "choice";
  }
  $("choice-a").textContent = "A: " + candidateA(t) + " better";
  $("answers").setAttribute("aria-label", pairwise
    ? "Which was better: A, " + candidateA(t) + ", or B, this one?"
    : "Score the candidate on display: 0 excellent, 9 worst");
  $("keys-score").hidden = pairwise;
  $("keys-pairwise").hidden = !pairwise;
  $("skip").disabled = !a;
  const c = onDisplay();
  $("replay").disabled = !c;
  $("replay").textContent = c && c.versus ? "replay B (r)" : "replay (r)";
  $("replay-a").hidden = !pairwise;
  $("replay-a").disabled = !(c && c.versus);
  if (c) fetchReplay(c);
  // A's frames were asked for while it was on display; asked again if they were dropped since.
  if (c && c.versus) fetchReplay({ trial: c.trial, h: c.versus, key: c.trial + "/" + c.versus });
  if (snap.finished !== learningSeen) { learningSeen = snap.finished; refreshLearning(); }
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

// What the daemon makes of its health figures (state/health "diagnostics"), in its words.
function drawDiagnostics() {
  const list = $("diagnostics");
  if (!list) return;
  const found = snap.diagnostics || [];
  const key = JSON.stringify(found);
  if (list.dataset.shown === key) return; // redrawn only when they change
  list.dataset.shown = key;
  while (list.firstChild) list.removeChild(list.firstChild);
  if (!found.length) {
    const li = document.createElement("li");
    li.textContent = "nothing to report";
    list.appendChild(li);
    return;
  }
  for (const d of found) {
    const li = document.createElement("li");
    li.className = "diag-" + (d.level === "error" ? "error" : "warning");
    li.setAttribute("data-code", d.code);
    li.textContent = d.level + " " + d.code + ": " + d.message; // text, never HTML
    list.appendChild(li);
  }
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

// ------------------------------------------------------------------ learning at a glance

let learningSeen = null; // the snapshot's count of finished trials the panel was drawn after
let learningBusy = false;
const PALETTE = ["#1c4fa0", "#d9480f", "#2b8a3e", "#862e9c", "#c92a2a", "#0b7285", "#e67700", "#5c940d"];

function refreshLearning() {
  if (learningBusy) return; // one request at a time, whatever asks for it
  learningBusy = true;
  fetch("/api/learning").then((r) => r.json()).catch((e) => ({ ok: false, error: String(e) }))
    .then((r) => {
      learningBusy = false;
      try { drawLearning(r); } catch (e) { // the figures are the daemon's: say so, keep the page
        $("learning-status").textContent = "learning figures: could not be drawn (" + e + ")";
      }
    });
}

function textEl(tag, text, cls) {
  const el = document.createElement(tag);
  el.textContent = text;
  if (cls) el.className = cls;
  return el;
}

function drawLearning(r) {
  const notes = [];
  const svg = $("curve");
  const legend = $("curve-legend");
  const table = $("raters");
  clear(svg); clear(legend); clear(table);
  if (!r.ok) {
    $("learning-status").textContent = "learning figures: " + r.error;
    $("alpha").textContent = "";
    return;
  }
  // The curve: mean best score per block of 10 trials, one line per rater ("*": all trials).
  const curve = r.curve;
  if (curve === null) notes.push("the learning curve is not given by this daemon");
  else if (!curve.length) notes.push("no finished trial yet");
  else {
    const lines = new Map();
    for (const p of curve) { if (!lines.has(p.rater)) lines.set(p.rater, []); lines.get(p.rater).push(p); }
    // At least 5 blocks wide: the first points are where a curve starts, not a whole axis.
    const last = Math.max(...curve.map((p) => p.block), 4);
    const x = (b) => 6 + (188 * b) / last;
    const y = (s) => 4 + (52 * s) / 9;
    for (const s of [0, 9]) line(svg, [[0, y(s)], [200, y(s)]], "grid");
    let n = 0;
    for (const [who, pts] of lines) {
      const colour = who === "*" ? "#1b1b1b" : PALETTE[n++ % PALETTE.length];
      const xy = pts.map((p) => [x(p.block), y(p.mean_best)]);
      if (xy.length > 1) line(svg, xy, "curve" + (who === "*" ? " all" : "")).style.stroke = colour;
      // A dot as a stroke of no length with round caps: round in pixels, however the figure
      // is stretched (preserveAspectRatio="none"), as a circle would not be.
      for (const q of xy) line(svg, [q, q], "curve-dot").style.stroke = colour;
      const li = textEl("li", "", "");
      li.setAttribute("data-testid", "curve-rater");
      const sw = textEl("span", "", "swatch");
      sw.style.background = colour;
      li.appendChild(sw);
      li.appendChild(document.createTextNode(who === "*" ? "all trials" : who));
      legend.appendChild(li);
    }
  }
  // The raters: names, how many scores, their mean.
  if (r.raters === null) notes.push("the raters are not given by this daemon");
  else {
    const names = Object.keys(r.raters);
    if (!names.length) notes.push("no rater has scored yet");
    else {
      const head = document.createElement("tr");
      for (const h of ["rater", "scores", "mean"]) { const th = textEl("th", h); th.scope = "col"; head.appendChild(th); }
      table.appendChild(head);
      for (const name of names) {
        const row = document.createElement("tr");
        row.setAttribute("data-testid", "rater-row");
        const th = textEl("th", name); th.scope = "row";
        row.appendChild(th);
        row.appendChild(textEl("td", String(r.raters[name].count ?? "–")));
        row.appendChild(textEl("td", fmt(r.raters[name].mean, 2)));
        table.appendChild(row);
      }
    }
  }
  // α, and how many candidates it rests on.
  const units = r.alpha_units;
  let alpha;
  if (typeof r.alpha === "number") alpha = "α = " + r.alpha.toFixed(2) + " over " + units + (units === 1 ? " candidate" : " candidates");
  else if (units) alpha = "α: undefined over " + units + (units === 1 ? " candidate" : " candidates") + " (every score the same)";
  else if (units === 0) alpha = "α: needs candidates scored by two raters";
  else alpha = "α: not given by this daemon";
  $("alpha").textContent = alpha;
  $("learning-status").textContent = notes.join("; ");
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
initialRater();
fetch("/api/state").then((r) => r.json()).then((s) => { snap = s; render(); }).catch(() => {});
wireControls();
connect();
setInterval(refreshLearning, 10000); // and after every finished trial (render)
