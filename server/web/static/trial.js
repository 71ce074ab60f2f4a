// The trial page: polls the controller every animation frame, streams it over the input
// websocket and draws the HUD from the server's status messages.
import { Controller } from "./controller.js";
import { ViewerResolution } from "./viewer_resolution.js";

const root = document.getElementById("trial");
const nextUrl = root.dataset.nextUrl;
const inputPath = root.dataset.inputUrl;
const controller = new Controller();

const el = (id) => document.getElementById(id);
const timeLeft = el("time-left");
const modeBox = el("hud-mode");
const modeLabel = el("mode-label");
const modeCount = el("mode-count");
const modeHelp = el("mode-help");
const gripperState = el("gripper-state");

// What each mode's stick does, in words (the labels name the directions: x forward, y sideways,
// z up; yaw turns the gripper, roll and pitch tilt it).
const MODE_HELP = {
  "x-y": "stick moves the gripper over the table",
  translation: "stick moves the gripper over the table",
  "z-yaw": "forward/back raises and lowers the gripper; left/right turns it",
  "rotation-translation": "forward/back raises and lowers the gripper; left/right turns it",
  "roll-pitch": "stick tilts the gripper",
  rotation: "stick tilts the gripper",
};
const subtaskList = el("subtasks");
const inputStatus = el("input-status");
const startButton = el("start-button");
const resetButton = el("reset-button");
const overlay = el("overlay");
const introCard = el("intro-card");
const introStart = el("intro-start");
const endCard = el("end-card");
const endTitle = el("end-title");
const endText = el("end-text");
const endContinue = el("end-continue");

let socket = null;
let seq = 0;
let lastSent = "";
let lastButtons = "";
let lastSentAt = 0;
let status = { state: "connecting" };
let reconnectDelay = 500;
// The server lost this trial's simulation: the page waits for the participant to try again.
let sessionLost = false;
let finished = false;

// The viewer (viser's client, usually from another origin and then in a process of its own) posts
// its keys, when it first drew the scene and how fast it draws (see viewer_probe.js).
const viewer = el("viewer");
const viewerOrigin = root.dataset.viewerOrigin;
const scene = { drawn: false, fps: null };
const resolution = new ViewerResolution(viewer.parentElement);
window.addEventListener("message", (event) => {
  if (event.source !== viewer.contentWindow || event.origin !== viewerOrigin) return;
  const message = event.data || {};
  if (message.source !== "teleop-viewer") return;
  if (message.type === "key") controller.viewerKey(message.kind, message.code, message.repeat);
  else if (message.type === "blur") controller.keys.clear();
  else if (message.type === "first-frame") {
    scene.drawn = true;
    render(status);
  } else if (message.type === "frame-rate" && Number.isFinite(message.fps)) {
    scene.fps = message.fps;
    resolution.report(message.frame_ms);
    warnIfSlow(message.frame_ms);
  }
});

// Before a trial, a computer that draws under 10 frames a second even at the smallest resolution
// is told so, rather than having its trial interrupted later.
const SLOW_FRAME_MS = 100;
const slowWarning = el("slow-warning");
function warnIfSlow(frameMs) {
  if (status.state === "running" || !Number.isFinite(frameMs)) return;
  const slow = resolution.atMinimum && frameMs > SLOW_FRAME_MS;
  slowWarning.hidden = !slow;
  if (slow) {
    slowWarning.textContent =
      `This computer draws the scene slowly (about ${Math.round(1000 / frameMs)} frames a second). ` +
      "Close other programs and browser tabs, or tell the experimenter, before you start.";
  }
}

function socketUrl(path) {
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  return `${scheme}//${location.host}${path}`;
}

function connect() {
  socket = new WebSocket(socketUrl(inputPath));
  socket.addEventListener("open", () => {
    reconnectDelay = 500;
    lastSent = "";
    lastButtons = "";
  });
  socket.addEventListener("message", (event) => {
    let message;
    try {
      message = JSON.parse(event.data);
    } catch (err) {
      return;
    }
    if (message.type === "status") render(message.status);
    else if (message.type === "goto") location.href = message.url || nextUrl;
    else if (message.type === "error") showError(message.message);
    else if (message.type === "lost") {
      sessionLost = true;
      showError(message.message, "Trial interrupted", "Try again");
    }
  });
  socket.addEventListener("close", (event) => {
    socket = null;
    if (finished || sessionLost) return;
    if (event.code === 4001) {
      showError("This study is open in another window. Close this one, or reload it to continue here.");
      return;
    }
    if (event.code === 4004) {
      location.href = nextUrl;
      return;
    }
    inputStatus.textContent = "connection lost, reconnecting…";
    inputStatus.className = "input-status bad";
    setTimeout(connect, reconnectDelay);
    reconnectDelay = Math.min(5000, reconnectDelay * 2);
  });
}

function send(now) {
  const state = controller.poll();
  const message = {
    axes: [round(state.axes[0]), round(state.axes[1])],
    trigger: round(state.trigger),
    buttons: { ...state.buttons, start: gateStart(state.buttons.start, now) },
  };
  const text = JSON.stringify(message);
  const buttons = JSON.stringify(message.buttons);
  // Button changes go at once, stick changes at most every 12 ms, and an unchanged state every
  // 30 ms: the server's watchdog stops the arm when nothing arrives for 100 ms.
  const elapsed = now - lastSentAt;
  const due = buttons !== lastButtons || (text !== lastSent && elapsed >= 12) || elapsed >= 30;
  if (socket && socket.readyState === WebSocket.OPEN && due) {
    seq += 1;
    socket.send(JSON.stringify({ seq, ...message, sent_ms: Math.max(0, Math.round(now)) }));
    lastSent = text;
    lastButtons = buttons;
    lastSentAt = now;
  }
  updateInputStatus(state);
}

// The start button: before a trial it counts once the scene is drawn; during one it finishes the
// trial only when pressed twice within CONFIRM_MS (the first press asks "Press again to finish").
const CONFIRM_MS = 3000;
let startHeld = false;
let confirmUntil = 0;
let finishing = false;
function gateStart(pressed, now) {
  const rising = pressed && !startHeld;
  startHeld = pressed;
  if (status.state !== "running") {
    finishing = false;
    return pressed && scene.drawn;
  }
  if (rising && now < confirmUntil) {
    finishing = true;
    confirmUntil = 0;
  } else if (rising) {
    confirmUntil = now + CONFIRM_MS;
    render(status);
  }
  if (!pressed) finishing = false;
  return finishing;
}

function round(v) {
  return Math.round(v * 1000) / 1000;
}

function frame(now) {
  send(now);
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
// Rendering the scene in software can slow animation frames below the watchdog's 10 Hz; a timer
// keeps the input flowing while the page is visible (browsers throttle it in hidden tabs).
setInterval(() => send(performance.now()), 40);

function updateInputStatus(state) {
  if (!socket || socket.readyState !== WebSocket.OPEN) return;
  let text;
  let ok = true;
  if (state.source === "gamepad") text = `Gamepad: ${state.name.slice(0, 40)}`;
  else if (state.source === "keyboard") text = "Keyboard";
  else {
    text = "Press a key or connect a gamepad";
    ok = false;
  }
  if (status.input_lost) {
    text += " · signal lost";
    ok = false;
  }
  if (inputStatus.textContent !== text) inputStatus.textContent = text;
  const gripper = state.trigger >= 0.5 ? "closed" : "open";
  if (gripperState.textContent !== gripper) gripperState.textContent = gripper;
  inputStatus.className = ok ? "input-status ok" : "input-status";
}

function formatTime(seconds) {
  const s = Math.max(0, Math.ceil(seconds));
  return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`;
}

function render(next) {
  status = next;
  timeLeft.textContent = formatTime(next.time_left_s ?? 0);
  if (next.n_modes > 1) {
    modeBox.hidden = false;
    modeLabel.textContent = next.mode_label || `mode ${next.mode + 1}`;
    modeHelp.textContent = MODE_HELP[next.mode_label] || "";
    modeCount.textContent = `(${next.mode + 1} of ${next.n_modes})`;
  }
  for (const item of next.subtasks || []) {
    const li = subtaskList.querySelector(`li[data-name="${CSS.escape(item.name)}"]`);
    if (li) li.classList.toggle("done", Boolean(item.done));
  }
  resetButton.disabled = next.state !== "running";
  // A trial starts only once the viewer has drawn the scene: nobody starts behind a blank view.
  const ready = next.state === "ready" && next.connected && scene.drawn;
  startButton.disabled = !(ready || next.state === "running");
  const confirming = next.state === "running" && performance.now() < confirmUntil;
  startButton.textContent = next.state !== "running" ? "Start trial" : confirming ? "Press again to finish" : "Finish early";
  startButton.classList.toggle("confirming", confirming);
  introStart.disabled = !ready;
  introStart.textContent = scene.drawn ? "Start trial" : "Loading the scene…";
  root.dataset.state = next.state;

  if (next.state === "running") {
    overlay.hidden = true;
  } else if (next.state === "ended" || (next.last_end && next.last_end.key === next.key)) {
    showEnd(next.last_end || {});
  } else {
    overlay.hidden = false;
    introCard.hidden = false;
    endCard.hidden = true;
  }
}

const END_TEXT = {
  success: ["Task complete", "Well done: you completed the task."],
  timeout: ["Time is up", "The time for this trial has run out."],
  participant: ["Trial finished", "You finished the trial."],
  aborted: ["Trial stopped", "The experimenter stopped this trial."],
};

function showEnd(end) {
  overlay.hidden = false;
  introCard.hidden = true;
  endCard.hidden = false;
  if (end.interrupted) {
    endTitle.textContent = "Trial interrupted";
    endText.textContent =
      end.interruption === "input_lost"
        ? "No input arrived for a few seconds, so the trial was stopped. It will be repeated."
        : "The trial was interrupted. It will be repeated.";
    endContinue.textContent = "Try again";
    endContinue.disabled = !end.saved && !end.error;
    endContinue.onclick = () => location.reload();
    return;
  }
  const [title, text] = END_TEXT[end.reason] || ["Trial finished", ""];
  endTitle.textContent = title;
  if (end.error) {
    endText.textContent = `${text} Saving the result failed; please tell the experimenter.`;
  } else {
    endText.textContent = end.saved ? text : `${text} Saving…`;
  }
  endContinue.textContent = "Continue";
  endContinue.disabled = !end.saved;
  endContinue.onclick = () => {
    finished = true;
    location.href = nextUrl;
  };
}

function showError(text, title = "Cannot continue here", button = "Reload") {
  overlay.hidden = false;
  introCard.hidden = true;
  endCard.hidden = false;
  endTitle.textContent = title;
  endText.textContent = text;
  endContinue.textContent = button;
  endContinue.disabled = false;
  endContinue.onclick = () => location.reload();
}

startButton.addEventListener("click", () => controller.pulse("start"));
introStart.addEventListener("click", () => controller.pulse("start"));
resetButton.addEventListener("click", () => controller.pulse("reset"));

connect();
