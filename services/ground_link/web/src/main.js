// The browser ground station: the fleet live, the errors plotted, gains changed with the
// vehicle's answer shown. Everything it reads comes from `gcs web`'s Server-Sent Events
// (telemetry as `gcs watch --raw` prints it); everything it changes is one of the ground link's
// queries, answered by the vehicle (src/web.rs). It decides nothing itself: a refusal is the
// vehicle's, shown as it came.
import uPlot from "uplot";
import "uplot/dist/uPlot.min.css";
import "./style.css";

const $ = (id) => document.getElementById(id);
/** Seconds of history the plots and the trail keep. */
const WINDOW_S = 30;
/** A vehicle is "live" while its last sample is younger than this [s]. */
const LIVE_S = 1.5;

/**
 * `?bench` in the address: the page times itself for `bench/web_ground_station.py` — each
 * sample of the selected vehicle from the ground link's publication (its Zenoh timestamp) and
 * from gcs web's forwarding to the animation frame that draws it, and each gain change from
 * the button press to the frame that draws the vehicle's answer.
 */
const BENCH = new URLSearchParams(location.search).has("bench");
const bench = { published_ms: [], latency_ms: [], gain_ms: [], pending: [] };
if (BENCH) window.quadstackBench = bench;
const unixMs = () => performance.timeOrigin + performance.now();

/** Every vehicle seen: id -> its state as the telemetry gave it. */
const fleet = new Map();
let selected = null;
let source = null;

function vehicle(id) {
  let v = fleet.get(id);
  if (!v) {
    v = {
      id,
      law: null,
      gains: {},
      version: null,
      health: {},
      failsafe: null,
      transitions: [],
      lastSeen: 0,
      state: null,
      tracking: null,
      // ring buffers, in arrival order: t, n, e, alt, ref n, ref e, ref alt, ex, ey, ez
      hist: { t: [], n: [], e: [], alt: [], rn: [], re: [], ralt: [], ex: [], ey: [], ez: [] },
      canCommand: null,
      probing: false,
      // each law's gain ranges, from its gains read: {law: {gain: {lo, hi, lo_open}}}
      ranges: {},
    };
    fleet.set(id, v);
  }
  return v;
}

// ---- the session ------------------------------------------------------------------------

async function api(path, body) {
  const r = await fetch(path, {
    method: "POST",
    headers: { "content-type": "application/json" },
    body: body === undefined ? "" : typeof body === "string" ? body : JSON.stringify(body),
    credentials: "same-origin",
  });
  let answer;
  try {
    answer = await r.json();
  } catch (e) {
    answer = { ok: false, error: `HTTP ${r.status}: the answer is not JSON` };
  }
  return { status: r.status, answer };
}

/** A request to vehicle `id`: the ground link's key suffix and its JSON body. */
function ask(id, request, body) {
  return api(`/api/vehicle/${encodeURIComponent(id)}/${request}`, body);
}

async function login() {
  const user = $("user").value.trim();
  const password = $("password").value;
  $("login-error").textContent = "";
  $("connect").disabled = true;
  const body = user || password ? { user, password } : {};
  const { answer } = await api("/api/login", body);
  $("connect").disabled = false;
  if (!answer.ok) {
    $("login-error").textContent = answer.error;
    return;
  }
  $("login").hidden = true;
  $("main").hidden = false;
  $("logout").hidden = false;
  $("who").textContent = answer.user ? `as ${answer.user}` : "without credentials";
  listen();
}

async function logout() {
  if (source) source.close();
  source = null;
  await api("/api/logout");
  location.reload();
}

function setLink(ok, text) {
  const l = $("link");
  l.textContent = text;
  l.className = ok ? "link on" : "link off";
}

/**
 * Telemetry: EventSource reconnects by itself while the server cannot be reached; the header
 * says when the link is lost. An answer other than the stream (the session is gone: logged out
 * in another tab, or gcs web restarted) ends its retries: then the page asks for a login again
 * (401), or tries again itself (anything else).
 */
function listen() {
  const s = new EventSource("/api/events");
  source = s;
  s.onopen = () => setLink(true, "live");
  s.onerror = async () => {
    if (s.readyState !== EventSource.CLOSED) {
      setLink(false, "link lost: reconnecting");
      return;
    }
    const r = await fetch("/api/events").catch(() => null);
    if (r) r.body?.cancel();
    if (source !== s) return;
    if (r && r.status === 401) {
      setLink(false, "logged out");
      $("login").hidden = false;
      $("login-error").textContent =
        "the session ended (logged out in another tab, or gcs web restarted): log in again";
    } else {
      setLink(false, `link lost (${r ? `HTTP ${r.status}` : "no answer"}): reconnecting`);
      setTimeout(() => source === s && listen(), 2000);
    }
  };
  s.addEventListener("sample", (ev) => {
    const s = JSON.parse(ev.data);
    take(vehicle(s.vehicle), s.what, s.value);
    if (BENCH && s.vehicle === selected) bench.pending.push([s.published_unix_ms, s.forwarded_unix_ms]);
  });
  s.addEventListener("applied", (ev) => {
    const s = JSON.parse(ev.data);
    const v = vehicle(s.vehicle);
    if (s.value && s.value.applied) {
      v.gains = s.value.applied;
      v.version = s.value.version;
    }
  });
}

// ---- telemetry ---------------------------------------------------------------------------

function push(v, t, row) {
  const h = v.hist;
  h.t.push(t);
  for (const k of Object.keys(row)) h[k].push(row[k]);
  while (h.t.length > 1 && h.t[h.t.length - 1] - h.t[0] > WINDOW_S) {
    for (const k of Object.keys(h)) h[k].shift();
  }
}

/** Something new for the selected vehicle since the view was last drawn. */
let fresh = false;

function take(v, what, value) {
  v.lastSeen = performance.now() / 1000;
  if (v.id === selected) fresh = true;
  if (what === "state") {
    v.state = value;
  } else if (what === "tracking") {
    v.tracking = value;
    const p = v.state ? v.state.position_ned_m : null;
    const r = value.reference_ned_m;
    const e = value.error_ned_m;
    if (p && r && e) {
      push(v, value.t_s, {
        n: p[0], e: p[1], alt: -p[2], rn: r[0], re: r[1], ralt: -r[2], ex: e[0], ey: e[1], ez: e[2],
      });
    }
  } else if (what === "thrust_setpoint") {
    v.thrustSp = value;
  } else if (what === "rate_setpoint") {
    v.rateSp = value;
  } else if (what === "control") {
    const lawChanged = v.law !== value.law;
    v.law = value.law;
    v.gains = value.gains || {};
    v.version = value.version;
    if (lawChanged && v.canCommand && !v.ranges[v.law]) readRanges(v, v.law);
    if (lawChanged && v.id === selected) gainInputs(v);
  } else if (what === "health") {
    for (const h of value) {
      v.health[h.process] = h;
      if (h.process === "position_control" && h.failsafe && h.failsafe !== v.failsafe) {
        v.transitions.push({ at: new Date().toLocaleTimeString(), from: v.failsafe, to: h.failsafe });
        v.failsafe = h.failsafe;
      }
    }
  }
  if (v.canCommand === null && !v.probing && v.law) probe(v);
}

/**
 * Whether this session may command vehicle `v`: a gains read answered means the vehicle's
 * access control lets this user query it; no answer means it does not (the commands stay
 * disabled: the vehicle would refuse them anyway).
 */
async function probe(v) {
  v.probing = true;
  const { status, answer } = await ask(v.id, `gains/${v.law}`);
  v.probing = false;
  v.canCommand = answer.ok === true;
  v.probeAnswer = answer.ok ? "" : answer.error || `HTTP ${status}`;
  if (answer.ok && answer.ranges) v.ranges[answer.law] = answer.ranges;
  if (v.id === selected) redrawInputs(v);
}

/** The gain inputs drawn again (with ranges now known), unless the operator is typing. */
function redrawInputs(v) {
  const typing = [...$("gains").querySelectorAll("input")].some((i) => i.dataset.dirty === "1");
  if (typing) showRole(v);
  else gainInputs(v);
}

/** Law `law`'s gain ranges (a gains read), shown beside the inputs once they arrive. */
async function readRanges(v, law) {
  const { answer } = await ask(v.id, `gains/${law}`);
  if (!answer.ok || !answer.ranges) return;
  v.ranges[law] = answer.ranges;
  if (v.id === selected && v.law === law) redrawInputs(v);
}

/** A range as the vehicle states it: "(0, 1000]" (the bound refused) or "[0.05, 20]". */
function rangeText(r) {
  return `${r.lo_open ? "(" : "["}${r.lo}, ${r.hi}]`;
}

// ---- the fleet ----------------------------------------------------------------------------

/** The fleet list's rows, one per vehicle, kept (and their cells rewritten) so that a click
 * never lands on a row being replaced. */
const rowsOf = new Map();

function fleetRows() {
  const tb = $("fleet").querySelector("tbody");
  const now = performance.now() / 1000;
  const ids = [...fleet.keys()].sort((a, b) => a.localeCompare(b));
  ids.forEach((id, k) => {
    const v = fleet.get(id);
    let tr = rowsOf.get(id);
    if (!tr) {
      tr = document.createElement("tr");
      tr.dataset.vehicle = id;
      for (let i = 0; i < 5; i++) tr.append(document.createElement("td"));
      tr.onclick = () => select(id);
      rowsOf.set(id, tr);
    }
    if (tb.children[k] !== tr) tb.insertBefore(tr, tb.children[k] || null);
    tr.className = id === selected ? "selected" : "";
    const procs = Object.values(v.health);
    const misses = procs.reduce((s, h) => s + (h.deadline_misses || 0), 0);
    const age = now - v.lastSeen;
    const cells = [
      id,
      v.law || "-",
      v.failsafe || "-",
      `${procs.length} procs, ${misses} misses`,
      age < LIVE_S ? "live" : `${age.toFixed(0)} s ago`,
    ];
    cells.forEach((c, i) => {
      if (tr.children[i].textContent !== c) tr.children[i].textContent = c;
    });
  });
}

// ---- one vehicle ---------------------------------------------------------------------------

let altPlot = null;
let errPlot = null;

/** A plotted line, without point markers (50 Hz makes them a smear). */
const line = (label, stroke, dash) => ({ label, stroke, dash, points: { show: false } });

function plots() {
  const w = Math.min(600, Math.max(300, window.innerWidth - 860));
  // Millimetres matter here: y ticks with three decimals, room for them.
  const axes = [{ label: "t [s]" }, {
      size: 64,
      space: 20,
      incrs: [0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50],
      values: (u, ticks) => ticks.map((v) => v.toFixed(3)),
    }];
  // At least 0.1 m of y range: a hover's millimetres otherwise leave one tick on the axis.
  const y = {
    range: (u, min, max) => {
      const mid = (min + max) / 2;
      const half = Math.max(max - min, 0.1) * 0.6;
      return [mid - half, mid + half];
    },
  };
  altPlot = new uPlot(
    {
      width: w, height: 160, axes, scales: { x: { time: false }, y },
      series: [{}, line("altitude", "#1565c0"), line("reference", "#888", [4, 4])],
    },
    [[], [], []],
    $("alt"),
  );
  errPlot = new uPlot(
    {
      width: w + 360, height: 180, axes, scales: { x: { time: false }, y },
      series: [{}, line("x", "#c62828"), line("y", "#2e7d32"), line("z", "#1565c0")],
    },
    [[], [], [], []],
    $("err"),
  );
}

function select(id) {
  selected = id;
  fresh = true;
  const v = vehicle(id);
  $("vehicle").hidden = false;
  $("vid").textContent = id;
  if (!altPlot) plots();
  gainInputs(v);
  showRole(v);
  fleetRows();
}

function showRole(v) {
  const can = v.canCommand === true;
  for (const b of document.querySelectorAll(".cmd, #gains input, #law, #radius, #omega")) b.disabled = !can;
  $("role").textContent =
    v.canCommand === null
      ? "(asking the vehicle what this user may do)"
      : can
        ? "(commands enabled)"
        : `(read-only: ${v.probeAnswer})`;
}

function gainInputs(v) {
  $("glaw").textContent = v.law || "-";
  const box = $("gains");
  box.replaceChildren(
    ...Object.entries(v.gains).map(([k, x]) => {
      const l = document.createElement("label");
      l.className = "gain";
      const i = document.createElement("input");
      i.name = k;
      i.id = `gain-${k}`;
      i.value = String(x);
      i.size = 8;
      // Once the operator touches a field, telemetry no longer writes it (until applied).
      i.oninput = () => (i.dataset.dirty = "1");
      i.onfocus = () => (i.dataset.dirty = "1");
      const range = document.createElement("span");
      range.className = "range";
      range.id = `range-${k}`;
      const r = (v.ranges[v.law] || {})[k];
      if (r) {
        range.textContent = rangeText(r);
        i.title = `${k} in ${rangeText(r)}; the vehicle checks the loop's margins on top`;
      }
      const note = document.createElement("span");
      note.className = "note";
      note.id = `note-${k}`;
      l.append(k, " ", i, " ", range, " ", note);
      return l;
    }),
  );
  const sel = $("law");
  const laws = ["PD", "PID", "BS", "IBS", "SM", "ABS", "ISM", "STSM", "CASCADE"];
  if (sel.options.length === 0) {
    for (const l of laws) sel.append(new Option(l, l));
  }
  if (v.law) sel.value = v.law;
  showRole(v);
}

/** The changed gains: numbers where they parse, the text as typed otherwise (the vehicle names it). */
function changedGains() {
  const body = {};
  for (const i of $("gains").querySelectorAll("input")) {
    if (i.dataset.dirty !== "1") continue;
    const x = Number(i.value);
    body[i.name] = i.value.trim() !== "" && Number.isFinite(x) ? x : i.value;
  }
  return body;
}

function marginsText(m) {
  if (!m || m.error) return m ? m.error : "";
  const a = (x) => `gain margin ${x.gain_up == null ? "∞" : x.gain_up.toFixed(2)}, phase ${x.phase_deg == null ? "∞" : x.phase_deg.toFixed(0)}°`;
  return `x,y: ${a(m.xy)}; z: ${a(m.z)}${m.warning ? ` — warning: ${m.warning}` : ""}`;
}

async function gainsRequest(check) {
  const pressed = performance.now();
  const v = vehicle(selected);
  const body = changedGains();
  for (const n of $("gains").querySelectorAll(".note")) n.textContent = "";
  const { answer } = await ask(v.id, `gains/${v.law}/${check ? "check" : "set"}`, body);
  const out = $("gans");
  if (answer.ok) {
    out.className = "ok";
    out.textContent = check
      ? `would fly: ${marginsText(answer.margins)}`
      : `applied, version ${answer.version}: ${marginsText(answer.margins)}`;
    out.dataset.answers = String(Number(out.dataset.answers || 0) + 1);
    if (BENCH) requestAnimationFrame(() => bench.gain_ms.push(performance.now() - pressed));
    if (!check) {
      for (const i of $("gains").querySelectorAll("input")) delete i.dataset.dirty;
      v.gains = answer.applied || v.gains;
      v.version = answer.version;
      gainInputs(v);
    }
  } else {
    out.className = "error";
    out.textContent = `refused: ${answer.error}`;
    out.dataset.answers = String(Number(out.dataset.answers || 0) + 1);
    // Beside the field the refusal names, when it names one.
    for (const k of Object.keys(body)) {
      if (String(answer.error).includes(k)) $(`note-${k}`).textContent = answer.error;
    }
  }
}

async function command(request, body, label) {
  const { answer } = await ask(selected, request, body);
  const out = $("cans");
  out.className = answer.ok ? "ok" : "error";
  out.textContent = answer.ok ? `${label}: done (${JSON.stringify(answer)})` : `${label}: refused: ${answer.error}`;
}

/** PX4 commands take two clicks: the first turns the button into its confirmation. */
function confirmed(button, run) {
  if (button.dataset.armed === "1") {
    delete button.dataset.armed;
    button.textContent = button.id;
    run();
    return;
  }
  button.dataset.armed = "1";
  button.textContent = `confirm ${button.id}?`;
  setTimeout(() => {
    delete button.dataset.armed;
    button.textContent = button.id;
  }, 5000);
}

// ---- drawing, once a frame ----------------------------------------------------------------

function drawTop(v) {
  const c = $("top");
  const g = c.getContext("2d");
  const h = v.hist;
  g.clearRect(0, 0, c.width, c.height);
  const xs = [...h.n, ...h.rn];
  const ys = [...h.e, ...h.re];
  if (xs.length === 0) return;
  const span = Math.max(2, ...xs.map(Math.abs), ...ys.map(Math.abs)) * 1.2;
  const k = c.width / (2 * span);
  // north up, east right; the origin (home) in the middle
  const px = (n, e) => [c.width / 2 + e * k, c.height / 2 - n * k];
  g.strokeStyle = "#ddd";
  g.beginPath();
  g.moveTo(c.width / 2, 0);
  g.lineTo(c.width / 2, c.height);
  g.moveTo(0, c.height / 2);
  g.lineTo(c.width, c.height / 2);
  g.stroke();
  const line = (ns, es, style, dash) => {
    g.strokeStyle = style;
    g.setLineDash(dash);
    g.beginPath();
    ns.forEach((n, i) => {
      const [x, y] = px(n, es[i]);
      if (i === 0) g.moveTo(x, y);
      else g.lineTo(x, y);
    });
    g.stroke();
    g.setLineDash([]);
  };
  line(h.rn, h.re, "#888", [4, 4]);
  line(h.n, h.e, "#1565c0", []);
  const last = h.n.length - 1;
  const [x, y] = px(h.n[last], h.e[last]);
  g.fillStyle = "#c62828";
  g.beginPath();
  g.arc(x, y, 5, 0, 2 * Math.PI);
  g.fill();
  g.fillStyle = "#333";
  g.fillText(`${span.toFixed(1)} m`, 4, 12);
}

function euler(q) {
  const [w, x, y, z] = q;
  const roll = Math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y));
  const pitch = Math.asin(Math.max(-1, Math.min(1, 2 * (w * y - z * x))));
  const yaw = Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
  return [roll, pitch, yaw].map((a) => (a * 180) / Math.PI);
}

function nowText(v) {
  const s = v.state;
  if (!s) return "no state yet";
  const f = (a, d = 2) => a.map((x) => x.toFixed(d)).join(", ");
  const [r, p, y] = euler(s.attitude_wxyz);
  const e = v.tracking ? v.tracking.error_ned_m : null;
  return [
    `t ${s.t_s.toFixed(1)} s, position NED [${f(s.position_ned_m)}] m`,
    `velocity [${f(s.velocity_ned_m_s)}] m/s`,
    `roll ${r.toFixed(1)}°, pitch ${p.toFixed(1)}°, yaw ${y.toFixed(1)}°`,
    `body rates [${f(s.rates_frd_rad_s, 3)}] rad/s`,
    e ? `error [${f(e, 3)}] m` : "",
    setpointText(v),
  ].join("\n");
}

/** The chain's setpoints: position_control's thrust along its axis (the attitude it asks
 * for: the axis's tilt from vertical, and the yaw), attitude_control's body rates. */
function setpointText(v) {
  const out = [];
  const t = v.thrustSp;
  if (t) {
    const a = t.thrust_axis_ned;
    const tilt = (Math.acos(Math.min(1, Math.abs(a[2]))) * 180) / Math.PI;
    out.push(
      `thrust setpoint ${t.thrust_n.toFixed(2)} N, axis [${a.map((x) => x.toFixed(3)).join(", ")}]` +
        ` (tilt ${tilt.toFixed(1)}°), yaw ${((t.yaw_rad * 180) / Math.PI).toFixed(1)}°`,
    );
  }
  const r = v.rateSp;
  if (r) {
    out.push(
      `rate setpoint [${r.rates_frd_rad_s.map((x) => x.toFixed(3)).join(", ")}] rad/s,` +
        ` thrust ${r.thrust_n.toFixed(2)} N (${(100 * r.thrust_normalised).toFixed(0)}%)`,
    );
  }
  return out.join("\n");
}

let lastFleet = 0;
/** The vehicle view is redrawn at most this often [Hz], and only when something new
 * arrived: Chromium draws the plots in software on a machine without a GPU, and every frame
 * (60 Hz) took more than a core (bench/web_ground_station.py). */
const DRAW_HZ = 30;
let drawnAt = -Infinity;

function frame(now) {
  if (now - lastFleet > 500) {
    lastFleet = now;
    fleetRows();
  }
  if (selected && altPlot && fresh && now - drawnAt >= 1000 / DRAW_HZ - 2) {
    drawnAt = now;
    fresh = false;
    if (BENCH && bench.pending.length) {
      const t = unixMs();
      for (const [p, f] of bench.pending) {
        if (p) bench.published_ms.push(t - p);
        bench.latency_ms.push(t - f);
      }
      bench.pending.length = 0;
    }
    const v = vehicle(selected);
    const h = v.hist;
    altPlot.setData([h.t, h.alt, h.ralt]);
    errPlot.setData([h.t, h.ex, h.ey, h.ez]);
    drawTop(v);
    $("now").textContent = nowText(v);
    $("gver").textContent = v.version == null ? "-" : String(v.version);
    for (const i of $("gains").querySelectorAll("input")) {
      if (i.dataset.dirty !== "1" && v.gains[i.name] !== undefined && document.activeElement !== i) {
        i.value = String(v.gains[i.name]);
      }
    }
    $("timeline").replaceChildren(
      ...v.transitions.map((t) => {
        const li = document.createElement("li");
        li.textContent = `${t.at}: ${t.from || "(start)"} → ${t.to}`;
        return li;
      }),
    );
  }
  requestAnimationFrame(frame);
}

// ---- wiring -------------------------------------------------------------------------------

$("connect").onclick = login;
$("password").addEventListener("keydown", (e) => {
  if (e.key === "Enter") login();
});
$("logout").onclick = logout;
$("gcheck").onclick = () => gainsRequest(true);
$("gapply").onclick = () => gainsRequest(false);
$("lawset").onclick = () => command("control/law", { law: $("law").value }, `law ${$("law").value}`);
$("hold").onclick = () => command("setpoint/trajectory", { kind: "hold" }, "hold");
$("land").onclick = () => command("setpoint/trajectory", { kind: "land" }, "land");
$("hover").onclick = () => {
  const s = vehicle(selected).state;
  if (s) command("setpoint/trajectory", { kind: "hover", position_ned_m: s.position_ned_m }, "hover here");
};
$("circle").onclick = () =>
  command(
    "setpoint/trajectory",
    { kind: "circular", radius_m: Number($("radius").value), omega_rad_s: Number($("omega").value) },
    "circle",
  );
for (const id of ["arm", "disarm", "offboard"]) {
  const b = $(id);
  b.onclick = () => confirmed(b, () => command("control/vehicle", { command: id }, id));
}
requestAnimationFrame(frame);
