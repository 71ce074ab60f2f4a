// The controls page: a live check that the gamepad or keyboard is recognised.
import { Controller } from "./controller.js";

const controller = new Controller();
const dot = document.getElementById("stick-dot");
const source = document.getElementById("input-source");
const gripper = document.getElementById("input-gripper");
const button = document.getElementById("input-button");

function frame() {
  const state = controller.poll();
  dot.style.transform = `translate(${state.axes[0] * 40}px, ${-state.axes[1] * 40}px)`;
  source.textContent =
    state.source === "gamepad" ? `gamepad (${state.name.slice(0, 40)})` : state.source === "keyboard" ? "keyboard" : "none yet";
  gripper.textContent = state.trigger > 0.5 ? "closed" : "open";
  for (const [name, held] of Object.entries(state.buttons)) {
    if (held) button.textContent = name;
  }
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
