// The operator view: live channels over Server-Sent Events (/events), controls as JSON POSTs
// to /api/command. The server sends each channel's newest value on connect, so a reload or a
// second tab starts complete; EventSource reconnects by itself if the stream drops.
"use strict";

const STATUS_STALE_MS = 1500;   // no supervisor status for this long: the rig is not answering
const TRACE_SECONDS = 10;       // the torque plots' time window
const CLAMP_HEADROOM = 1.25;    // plot range: ±(clamp × this), so the clamp lines are visible

let config = null;              // joints, clamps, rate (the "config" channel)
let traces = [];                // per joint: [[time ms, tau], …] of the last TRACE_SECONDS
let lastStatus = null;
let lastStatusAt = 0;
let connected = false;

const $ = (id) => document.getElementById(id);

// ---- the mode banner: rig mode, or why it is unknown
function showBanner() {
  let mode, reason = "";
  if (!connected) {
    mode = "DISCONNECTED"; reason = "no connection to the viewer process (is the rig running?)";
  } else if (!lastStatus || performance.now() - lastStatusAt > STATUS_STALE_MS) {
    mode = "NOSTATUS"; reason = "no status from the supervisor: treat the rig as SAFE";
  } else {
    mode = lastStatus.mode; reason = lastStatus.reason;
  }
  const banner = $("banner");
  banner.className = "mode-" + mode;
  $("mode").textContent = mode === "NOSTATUS" ? "NO STATUS" : mode;
  $("reason").textContent = reason;
}

// ---- torque rows, built once the joints are known
function onConfig(cfg) {
  config = cfg;
  $("driver").textContent = cfg.driver;
  traces = cfg.joints.map(() => []);
  const box = $("joints");
  box.textContent = "";
  cfg.joints.forEach((name, i) => {
    const row = document.createElement("div");
    row.className = "joint";
    row.innerHTML = `<span>${name}</span><canvas id="plot-${i}" width="600" height="38"></canvas>` +
                    `<span class="value" id="tau-${i}">–</span>`;
    box.appendChild(row);
  });
}

function onTorque(t) {
  if (!config) return;
  const now = performance.now();
  t.tau.forEach((tau, i) => {
    traces[i].push([now, tau]);
    while (traces[i].length && now - traces[i][0][0] > TRACE_SECONDS * 1000) traces[i].shift();
    $("tau-" + i).textContent = tau.toFixed(3);
  });
  $("feedback-on").textContent = t.feedback_on ? "ON" : "off";
}

function drawPlots() {
  if (!config) return;
  const now = performance.now();
  config.joints.forEach((_, i) => {
    const canvas = $("plot-" + i);
    const g = canvas.getContext("2d");
    const w = canvas.width, h = canvas.height, barW = 110, plotW = w - barW - 10;
    const clamp = config.clamp_nm[i] || 1;
    const range = clamp * CLAMP_HEADROOM;
    const y = (tau) => h / 2 - (Math.max(-range, Math.min(range, tau)) / range) * (h / 2 - 2);
    g.clearRect(0, 0, w, h);
    g.fillStyle = "#15171b"; g.fillRect(0, 0, plotW, h); g.fillRect(plotW + 10, 0, barW, h);
    g.strokeStyle = "#3b404a"; g.setLineDash([]); g.beginPath();
    g.moveTo(0, h / 2); g.lineTo(plotW, h / 2); g.stroke();
    // The clamp: dashed lines on the plot, end ticks on the bar.
    g.strokeStyle = "#ff6b6b"; g.setLineDash([5, 4]); g.beginPath();
    g.moveTo(0, y(clamp)); g.lineTo(plotW, y(clamp));
    g.moveTo(0, y(-clamp)); g.lineTo(plotW, y(-clamp)); g.stroke();
    g.setLineDash([]);
    g.strokeStyle = "#4fc3f7"; g.lineWidth = 1.5; g.beginPath();
    traces[i].forEach(([t, tau], k) => {
      const x = plotW - ((now - t) / (TRACE_SECONDS * 1000)) * plotW;
      k ? g.lineTo(x, y(tau)) : g.moveTo(x, y(tau));
    });
    g.stroke(); g.lineWidth = 1;
    // The bar: the newest torque, from the centre; red once at the clamp.
    const newest = traces[i].length ? traces[i][traces[i].length - 1][1] : 0;
    const x0 = plotW + 10 + barW / 2, half = (barW / 2 - 4) / CLAMP_HEADROOM;
    const len = Math.max(-CLAMP_HEADROOM, Math.min(CLAMP_HEADROOM, newest / clamp)) * half;
    g.fillStyle = Math.abs(newest) >= clamp * 0.999 ? "#ff6b6b" : "#4fc3f7";
    g.fillRect(Math.min(x0, x0 + len), 8, Math.abs(len), h - 16);
    g.fillStyle = "#ff6b6b";
    g.fillRect(x0 - half - 1, 3, 2, h - 6); g.fillRect(x0 + half - 1, 3, 2, h - 6);
    g.fillStyle = "#9aa0a6"; g.fillRect(x0, 3, 1, h - 6);
  });
}

// ---- frames, status, episode
function onPrediction(p) {
  const img = $("frame");
  img.src = p.frame;
  img.dataset.step = p.step;
  $("frame-step").textContent = p.step;
  $("frame-latency").textContent = p.latency_ms.toFixed(1);
  $("predictor").textContent = `${p.predictor} (${p.model_id})`;
}

function onStatus(s) {
  lastStatus = s;
  lastStatusAt = performance.now();
  $("status-mode").textContent = s.mode;
  $("status-feedback").textContent = s.feedback_enabled ? "on" : "off";
  $("status-misses").textContent = s.deadline_misses;
  $("status-consecutive").textContent = s.consecutive_misses;
  $("status-p50").textContent = s.latency_p50_ms.toFixed(1);
  $("status-p99").textContent = s.latency_p99_ms.toFixed(1);
  $("status-step").textContent = s.step;
  $("status-rate").textContent = s.tick_rate_hz.toFixed(1);
  const list = $("status-processes");
  list.textContent = "";
  s.processes.forEach((p, k) => {
    const span = document.createElement("span");
    span.textContent = p.name + (p.restarts ? ` (restarted ${p.restarts}×)` : "");
    if (!p.alive) { span.className = "down"; span.textContent += " DOWN"; }
    list.append(k ? ", " : "", span);
  });
  showBanner();
}

function onEpisode(e) {
  $("episode-recording").textContent = e.recording ? "yes" + (e.episode ? ` (${e.episode})` : "") : "no";
  $("episode-label").textContent = e.label || "none yet";
  $("episode-last").textContent = e.last_event ? `${e.last_event} (from ${e.last_source})` : "none seen";
}

// ---- the stream
function connect() {
  const source = new EventSource("/events");
  const on = (name, handler) => source.addEventListener(name, (ev) => handler(JSON.parse(ev.data)));
  on("config", onConfig);
  on("prediction", onPrediction);
  on("torque", onTorque);
  on("status", onStatus);
  on("episode", onEpisode);
  source.onopen = () => { connected = true; showBanner(); };
  source.onerror = () => { connected = false; showBanner(); };
}

// ---- controls: buttons and their shortcuts (data-keys in index.html)
// A viewer bound off loopback wants its token ([viewer] token) on every command: from the
// address the supervisor prints (#token=…, never sent to the server), or asked for once.
const tokenFromAddress = new URLSearchParams(location.hash.slice(1)).get("token");
if (tokenFromAddress) sessionStorage.setItem("viewer-token", tokenFromAddress);

function commandHeaders() {
  const headers = { "Content-Type": "application/json" };
  const token = sessionStorage.getItem("viewer-token");
  if (token) headers.Authorization = `Bearer ${token}`;
  return headers;
}

async function send(command, retried = false) {
  const out = $("last-command");
  try {
    const reply = await fetch("/api/command", {
      method: "POST", headers: commandHeaders(),
      body: JSON.stringify({ command }),
    });
    if (reply.status === 401 && !retried) {
      const token = window.prompt("This operator view needs its token ([viewer] token):");
      if (token) {
        sessionStorage.setItem("viewer-token", token);
        return send(command, true);
      }
    }
    const body = await reply.json();
    out.className = body.ok ? "" : "error";
    out.textContent = body.ok ? `sent: ${body.sent}` : `refused: ${body.error}`;
  } catch (err) {
    out.className = "error";
    out.textContent = `${command} not sent: ${err}`;
  }
}

const shortcuts = {};
document.querySelectorAll("button[data-command]").forEach((button) => {
  button.addEventListener("click", () => {
    send(button.dataset.command);
    button.blur();  // a focused button would also be "clicked" by the next Space or Enter
  });
  button.dataset.keys.split(" ").forEach((key) => { shortcuts[key] = button.dataset.command; });
});

document.addEventListener("keydown", (ev) => {
  if (ev.ctrlKey || ev.altKey || ev.metaKey) return;  // leave browser shortcuts alone
  const key = ev.key === " " ? "Space" : ev.key.length === 1 ? ev.key.toLowerCase() : ev.key;
  const command = shortcuts[key];
  if (!command) return;
  ev.preventDefault();
  if (!ev.repeat) send(command);  // holding a key sends it once
});

connect();
setInterval(showBanner, 250);       // a silent supervisor must show, not just a changing one
setInterval(drawPlots, 50);
