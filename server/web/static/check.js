// The system check before consent: measures WebGL, the frame rate of a test scene drawn at the
// window's size, the window's size and whether a controller answers, then posts the measurements
// (the server judges them against the protocol's thresholds).

const form = document.getElementById("check-form");
const canvas = document.getElementById("check-canvas");
const MEASURE_MS = 2000;

const mark = (id, text) => {
  const item = document.getElementById(id);
  if (item) item.classList.add("done");
  const value = document.getElementById(text[0]);
  if (value) value.textContent = text[1];
};

// A fragment-heavy full-canvas quad: every pixel does some lighting-like arithmetic, as a scene does.
const VERTEX = "attribute vec2 p; void main() { gl_Position = vec4(p, 0.0, 1.0); }";
const FRAGMENT = `precision mediump float; uniform float t;
void main() { vec2 q = gl_FragCoord.xy * 0.01; float v = 0.0;
  for (int i = 0; i < 24; i++) { v += sin(q.x * float(i) + t) * cos(q.y * float(i) - t); }
  gl_FragColor = vec4(0.5 + 0.02 * v, 0.6, 0.7, 1.0); }`;

function context() {
  return canvas.getContext("webgl2") || canvas.getContext("webgl");
}

function program(gl) {
  const shader = (type, source) => {
    const s = gl.createShader(type);
    gl.shaderSource(s, source);
    gl.compileShader(s);
    return s;
  };
  const prog = gl.createProgram();
  gl.attachShader(prog, shader(gl.VERTEX_SHADER, VERTEX));
  gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, FRAGMENT));
  gl.linkProgram(prog);
  gl.useProgram(prog);
  gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  const at = gl.getAttribLocation(prog, "p");
  gl.enableVertexAttribArray(at);
  gl.vertexAttribPointer(at, 2, gl.FLOAT, false, 0, 0);
  return gl.getUniformLocation(prog, "t");
}

function frameRate(gl) {
  canvas.width = Math.round(window.innerWidth * 0.75);
  canvas.height = Math.round(window.innerHeight * 0.75);
  gl.viewport(0, 0, canvas.width, canvas.height);
  const time = program(gl);
  return new Promise((resolve) => {
    let frames = 0;
    const start = performance.now();
    const draw = (now) => {
      gl.uniform1f(time, now / 1000);
      gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
      frames += 1;
      if (now - start < MEASURE_MS) requestAnimationFrame(draw);
      else resolve((frames * 1000) / (now - start));
    };
    requestAnimationFrame(draw);
  });
}

function controllerAnswer() {
  return new Promise((resolve) => {
    const onKey = () => {
      window.removeEventListener("keydown", onKey);
      resolve("keyboard");
    };
    window.addEventListener("keydown", onKey);
    const poll = () => {
      const pads = navigator.getGamepads ? Array.from(navigator.getGamepads() || []) : [];
      const pressed = pads.some((pad) => pad && pad.buttons && pad.buttons.some((b) => b && b.pressed));
      if (pressed) {
        window.removeEventListener("keydown", onKey);
        resolve("gamepad");
      } else requestAnimationFrame(poll);
    };
    requestAnimationFrame(poll);
  });
}

async function run() {
  const gl = context();
  form.elements.webgl.value = gl ? "1" : "0";
  mark("check-webgl", ["", ""]);
  const fps = gl ? await frameRate(gl) : 0;
  canvas.hidden = true;
  form.elements.frame_rate_fps.value = fps.toFixed(1);
  mark("check-frames", ["frames-value", `${fps.toFixed(0)} frames a second`]);
  form.elements.window_width_px.value = String(window.innerWidth);
  form.elements.window_height_px.value = String(window.innerHeight);
  mark("check-window", ["window-value", `${window.innerWidth}×${window.innerHeight}`]);
  if (form.dataset.requireController === "1") {
    const source = await controllerAnswer();
    form.elements.controller.value = source;
    mark("check-controller", ["controller-value", source === "gamepad" ? "gamepad found" : "keyboard found"]);
  }
  form.submit();
}

run();
