// Reads the participant's controller: the W3C Gamepad API (standard mapping) with a keyboard
// fallback. poll() is called once per animation frame and returns the state to send.
//
// Axes are sent as the control loop expects them: axis 0 right = +1, axis 1 forward = +1. The
// Gamepad API reports the stick's "up" as -1, so the vertical axis is flipped here.

export const GAMEPAD_BUTTONS = { mode: 0, reset: 1, start: 9 }; // A, B, Start (standard mapping)
const RIGHT_TRIGGER = 7;
const LEFT_TRIGGER = 6;
const DEADZONE = 0.08;

const KEY_AXES = {
  KeyW: [0, 1], ArrowUp: [0, 1], KeyS: [0, -1], ArrowDown: [0, -1],
  KeyD: [1, 0], ArrowRight: [1, 0], KeyA: [-1, 0], ArrowLeft: [-1, 0],
};
const KEY_BUTTONS = { KeyM: "mode", KeyR: "reset", Enter: "start", NumpadEnter: "start" };

function clampUnitDisc(x, y) {
  const norm = Math.hypot(x, y);
  return norm > 1 ? [x / norm, y / norm] : [x, y];
}

function applyDeadzone(x, y) {
  const norm = Math.hypot(x, y);
  if (norm < DEADZONE) return [0, 0];
  const scale = Math.min(1, (norm - DEADZONE) / (1 - DEADZONE)) / norm;
  return [x * scale, y * scale];
}

function finite(v) {
  return typeof v === "number" && Number.isFinite(v) ? v : 0;
}

export class Controller {
  constructor() {
    this.keys = new Set();
    this.gripperToggled = false;
    this.pulses = { mode: 0, reset: 0, start: 0 };
    this.lastKeyboardAt = 0;
    this.onKeyDown = (event) => this.keyDown(event);
    this.onKeyUp = (event) => this.keyUp(event);
    this.onBlur = () => this.keys.clear();
    this.attach(window);
  }

  /** Listen to the keyboard of another window too (the scene's iframe, once it has focus). */
  attach(target) {
    target.addEventListener("keydown", this.onKeyDown);
    target.addEventListener("keyup", this.onKeyUp);
    target.addEventListener("blur", this.onBlur);
  }

  keyDown(event) {
    const tag = event.target && event.target.tagName;
    if (tag === "INPUT" || tag === "TEXTAREA" || tag === "SELECT") return;
    const code = event.code;
    if (code in KEY_AXES || code in KEY_BUTTONS || code === "Space") {
      event.preventDefault();
      this.lastKeyboardAt = performance.now();
      if (code === "Space" && !event.repeat) this.gripperToggled = !this.gripperToggled;
      this.keys.add(code);
    }
  }

  keyUp(event) {
    this.keys.delete(event.code);
  }

  /** A key the scene viewer's frame forwarded (it may be of another origin, so attach() cannot). */
  viewerKey(kind, code, repeat) {
    const event = { code: String(code), repeat: Boolean(repeat), target: null, preventDefault() {} };
    if (kind === "keydown") this.keyDown(event);
    else if (kind === "keyup") this.keyUp(event);
  }

  /** Hold a button down for `ms` milliseconds (on-screen buttons). */
  pulse(name, ms = 150) {
    this.pulses[name] = performance.now() + ms;
  }

  gamepad() {
    if (!navigator.getGamepads) return null;
    let pads;
    try {
      pads = navigator.getGamepads();
    } catch (err) {
      return null;
    }
    for (const pad of pads || []) {
      if (pad && pad.connected !== false && pad.axes && pad.axes.length >= 2) return pad;
    }
    return null;
  }

  poll() {
    const now = performance.now();
    const pad = this.gamepad();
    let axes = [0, 0];
    let trigger = this.gripperToggled ? 1 : 0;
    const buttons = { mode: false, reset: false, start: false };
    let source = this.lastKeyboardAt > 0 ? "keyboard" : "none";
    let name = "";

    if (pad) {
      source = "gamepad";
      name = pad.id || "gamepad";
      axes = applyDeadzone(finite(pad.axes[0]), -finite(pad.axes[1]));
      const button = (i) => (pad.buttons && pad.buttons[i]) || null;
      const rt = button(RIGHT_TRIGGER);
      const lt = button(LEFT_TRIGGER);
      const analog = Math.max(rt ? finite(rt.value) || (rt.pressed ? 1 : 0) : 0,
                              lt ? finite(lt.value) || (lt.pressed ? 1 : 0) : 0);
      trigger = Math.max(trigger, Math.min(1, Math.max(0, analog)));
      for (const [key, index] of Object.entries(GAMEPAD_BUTTONS)) {
        const b = button(index);
        buttons[key] = Boolean(b && (b.pressed || b.value > 0.5));
      }
    }

    let kx = 0;
    let ky = 0;
    for (const code of this.keys) {
      if (code in KEY_AXES) {
        kx += KEY_AXES[code][0];
        ky += KEY_AXES[code][1];
      }
      if (code in KEY_BUTTONS) buttons[KEY_BUTTONS[code]] = true;
    }
    kx = Math.max(-1, Math.min(1, kx));
    ky = Math.max(-1, Math.min(1, ky));
    if (kx !== 0 || ky !== 0) {
      axes = clampUnitDisc(kx, ky);
      if (!pad) source = "keyboard";
    }
    for (const key of Object.keys(this.pulses)) {
      if (this.pulses[key] > now) buttons[key] = true;
    }
    axes = clampUnitDisc(Math.max(-1, Math.min(1, axes[0])), Math.max(-1, Math.min(1, axes[1])));
    return { source, name, axes, trigger, buttons };
  }
}
