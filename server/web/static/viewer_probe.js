// Runs inside the scene viewer's frame (viser's client), which lives in a browser process of its
// own when it comes from another site than its page. It tells the page when the scene was first
// drawn and how many frames a second it draws, and forwards the keys pressed while the viewer has
// the focus (the page cannot listen to another origin's window).
(() => {
  if (window.parent === window) return;
  const parentOrigin = (location.ancestorOrigins && location.ancestorOrigins[0]) || "*";
  const post = (message) => window.parent.postMessage({ source: "teleop-viewer", ...message }, parentOrigin);

  // A frame "drew" when WebGL issued a draw call during it. The scene's geometry is all instanced
  // batches (see server/live/geometry.py), so the first instanced draw is the first frame that
  // shows the scene; viser's empty canvas issues plain draws only.
  let draws = 0;
  let instancedDraws = 0;
  for (const api of [globalThis.WebGL2RenderingContext, globalThis.WebGLRenderingContext]) {
    if (!api) continue;
    for (const name of ["drawElements", "drawArrays", "drawElementsInstanced", "drawArraysInstanced"]) {
      const original = api.prototype[name];
      if (!original) continue;
      const instanced = name.endsWith("Instanced");
      api.prototype[name] = function (...args) {
        draws += 1;
        if (instanced) instancedDraws += 1;
        return original.apply(this, args);
      };
    }
  }

  // Every second: the frames drawn per second, and the median time of a frame while the viewer
  // draws continuously (two animation frames in a row that both drew), in [ms]; null when it drew
  // no two frames in a row (the scene stood still: viser draws only on change).
  const REPORT_MS = 1000;
  let seen = 0;
  let drawn = 0;
  let lastTick = null;
  let lastDrew = false;
  let intervals = [];
  let firstSent = false;
  let windowStart = performance.now();
  const median = (values) => {
    const sorted = [...values].sort((a, b) => a - b);
    return sorted[Math.floor(sorted.length / 2)];
  };
  const tick = (now) => {
    const drew = draws !== seen;
    if (drew) {
      seen = draws;
      drawn += 1;
      if (lastDrew && lastTick !== null) intervals.push(now - lastTick);
      if (!firstSent && instancedDraws > 0) {
        firstSent = true;
        post({ type: "first-frame" });
      }
    }
    lastTick = now;
    lastDrew = drew;
    if (now - windowStart >= REPORT_MS) {
      const frameMs = intervals.length >= 2 ? median(intervals) : null;
      post({ type: "frame-rate", fps: (drawn * 1000) / (now - windowStart), frame_ms: frameMs });
      drawn = 0;
      intervals = [];
      windowStart = now;
    }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);

  // The keys are the participant's controls, not viser's keyboard camera (W A S D would move the
  // view): they go to the page and no further here.
  for (const kind of ["keydown", "keyup"]) {
    window.addEventListener(
      kind,
      (event) => {
        post({ type: "key", kind, code: event.code, repeat: event.repeat });
        event.stopImmediatePropagation();
        event.preventDefault();
      },
      { capture: true },
    );
  }
  window.addEventListener("blur", () => post({ type: "blur" }));
})();
