// The dashboard's script. On every page: copy buttons (data-copy) and forms that ask first
// (data-confirm). The live view of a participant's session and the demonstration recorder poll a
// status URL; the recorder also streams the experimenter's controller.
import { Controller } from "./controller.js";

async function copy(button) {
  const value = button.dataset.copy;
  try {
    await navigator.clipboard.writeText(value);
  } catch (err) {
    // Without the clipboard API (a page not served over https): copy through a selection.
    const area = document.createElement("textarea");
    area.value = value;
    document.body.appendChild(area);
    area.select();
    document.execCommand("copy");
    area.remove();
  }
  const label = button.textContent;
  button.textContent = "Copied";
  setTimeout(() => { button.textContent = label; }, 1500);
}
for (const button of document.querySelectorAll("button[data-copy]")) {
  button.addEventListener("click", () => copy(button));
}
for (const form of document.querySelectorAll("form[data-confirm]")) {
  form.addEventListener("submit", (event) => {
    if (!window.confirm(form.dataset.confirm)) event.preventDefault();
  });
}

// The overview's sessions monitor reloads its table.
const SESSIONS_REFRESH_MS = 3000;
async function refreshSessions() {
  const section = document.getElementById("sessions");
  try {
    const response = await fetch(section.dataset.refreshUrl, { cache: "no-store", credentials: "same-origin" });
    if (response.ok) section.outerHTML = await response.text();
  } catch (err) {
    /* the next refresh retries */
  }
}
if (document.getElementById("sessions")) setInterval(refreshSessions, SESSIONS_REFRESH_MS);

const root = document.getElementById("live") || document.getElementById("demos");
const statusUrl = root ? root.dataset.statusUrl : null;

function text(value) {
  if (value === null || value === undefined) return "–";
  if (typeof value === "number") return Number.isInteger(value) ? String(value) : value.toFixed(2);
  if (typeof value === "boolean") return value ? "yes" : "no";
  return String(value);
}

// pick_place → "Pick place" (the names of tasks and subtasks as the experimenter reads them).
function words(name) {
  if (!name) return "–";
  const spaced = String(name).replace(/_/g, " ");
  return spaced.charAt(0).toUpperCase() + spaced.slice(1);
}

function seconds(value) {
  return value === null || value === undefined ? "–" : `${Math.max(0, Math.round(value))} s`;
}

function fill(listId, values) {
  const list = document.getElementById(listId);
  if (!list) return;
  for (const dd of list.querySelectorAll("dd[data-key]")) {
    const key = dd.dataset.key;
    if (key in values) dd.textContent = values[key];
  }
}

async function poll() {
  try {
    const response = await fetch(statusUrl, { cache: "no-store", credentials: "same-origin" });
    const s = await response.json();
    const subtasks = (s.subtasks || []).map((t) => `${words(t.name)}${t.done ? " ✓" : ""}`).join(", ");
    fill("status", {
      state: text(s.state), step: text(s.step), label: text(s.label), map: text(s.map), task: words(s.task),
      time_left_s: seconds(s.time_left_s), mode_label: text(s.mode_label), subtasks: subtasks || "–",
      connected: text(s.connected), episodes: text(s.episodes), successful: text(s.successful),
      discarded: text(s.discarded),
    });
    const i = s.input || {};
    const buttons = ["mode", "reset", "start"].filter((b) => i[b]).join(" ") || "none";
    fill("input", {
      axes: i.axes ? i.axes.map((v) => v.toFixed(2)).join(", ") : "–", trigger: text(i.trigger), buttons,
      age_s: i.age_s === null || i.age_s === undefined ? "no input" : `${(i.age_s * 1000).toFixed(0)} ms`,
      watchdog_trips: text(i.watchdog_trips),
    });
    const l = s.loop || {};
    fill("loop", {
      real_time_factor: l.real_time_factor === null || l.real_time_factor === undefined
        ? "–" : `${(l.real_time_factor * 100).toFixed(0)} % of real time`,
      missed: text(l.missed),
      stream_ms: l.stream_ms === null || l.stream_ms === undefined ? "–" : `${l.stream_ms.toFixed(2)} ms`,
    });
    // Abort and Reset act on a running trial only.
    for (const button of document.querySelectorAll("[data-while-running]")) button.disabled = s.state !== "running";
  } catch (err) {
    /* the next poll retries */
  }
}
if (statusUrl) {
  setInterval(poll, 250);
  poll();
}

async function control(action) {
  const out = document.getElementById("control-result");
  const response = await fetch(`${root.dataset.controlUrl}/${action}`, { method: "POST", credentials: "same-origin" });
  const body = await response.json();
  if (out) out.textContent = response.ok ? `${action}: done` : `${action}: ${body.detail}`;
}
const abort = document.getElementById("abort-button");
if (abort) abort.addEventListener("click", () => control("abort"));
const reset = document.getElementById("reset-button");
if (reset) reset.addEventListener("click", () => control("reset"));

// The recorder: stream the experimenter's controller like a participant's.
if (root && root.dataset.inputUrl) {
  const controller = new Controller();
  const viewer = document.getElementById("viewer");
  viewer.addEventListener("load", () => {
    try {
      controller.attach(viewer.contentWindow);
    } catch (err) {
      /* keys work when the page has focus */
    }
  });
  const status = document.getElementById("input-status");
  let socket = null;
  let seq = 0;
  const connect = () => {
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    socket = new WebSocket(`${scheme}//${location.host}${root.dataset.inputUrl}`);
    socket.addEventListener("close", () => setTimeout(connect, 1000));
  };
  connect();
  const send = () => {
    const s = controller.poll();
    if (socket && socket.readyState === WebSocket.OPEN) {
      seq += 1;
      socket.send(JSON.stringify({ seq, axes: s.axes, trigger: s.trigger, buttons: s.buttons }));
    }
    status.textContent = s.source === "none" ? "press a key or connect a gamepad" : s.source;
  };
  const frame = () => {
    send();
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
  setInterval(send, 40);
}
