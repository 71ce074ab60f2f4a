"""Benchmark of the participant's trial page in headless Chromium: input rate beside a drawing viewer.

The whole web application runs (app factory, uvicorn, the live session in its own process, the
viewer proxy); a headless Debian Chromium opens a participant's trial page at a given window size
with the scene *visible*, starts the trial with a simulated gamepad and sweeps the stick so that
the arm moves all the time (every pose frame asks the viewer to draw). Over the measured window it
counts

* the input messages that reached the server (the session's input counter), in [1/s];
* the frames the viewer drew (animation frames of the viewer's document in which WebGL issued at
  least one draw call), in [1/s].

Both are counted in the same window, so their ratio to the targets (input >= 25 Hz, viewer >= 10
frames/s) is not skewed by the rest of the machine changing between two runs. With
``viewer="same-origin"`` the viewer is served from the page's own origin (one renderer process for
both), the arrangement before the viewer moved to a site of its own.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from server.live.measure import load_average

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

#: Replaces the Gamepad API with one standard-mapping pad driven through ``window.__pad``.
FAKE_GAMEPAD = """
(() => {
  const buttons = Array.from({length: 17}, () => ({pressed: false, touched: false, value: 0}));
  const pad = {id: "Simulated gamepad (STANDARD GAMEPAD)", index: 0, connected: true, mapping: "standard",
               timestamp: 0, axes: [0, 0, 0, 0], buttons, vibrationActuator: null};
  window.__pad = {
    pad,
    setAxes(x, y) { pad.axes[0] = x; pad.axes[1] = y; pad.timestamp = performance.now(); },
    setButton(i, pressed, value) {
      pad.buttons[i] = {pressed, touched: pressed, value: value === undefined ? (pressed ? 1 : 0) : value};
      pad.timestamp = performance.now();
    },
  };
  Object.defineProperty(Navigator.prototype, "getGamepads", {
    configurable: true, value: function () { return [pad, null, null, null]; },
  });
})();
"""

#: Counts, in every frame of the page, the animation frames in which WebGL drew something
#: (``window.__drawnFrames``); independent of the project's own viewer instrumentation.
DRAWN_FRAME_COUNTER = """
(() => {
  let draws = 0;
  window.__drawnFrames = 0;
  for (const proto of [globalThis.WebGL2RenderingContext, globalThis.WebGLRenderingContext]) {
    if (!proto) continue;
    for (const name of ["drawElements", "drawArrays", "drawElementsInstanced", "drawArraysInstanced",
                        "drawRangeElements"]) {
      const original = proto.prototype[name];
      if (!original) continue;
      proto.prototype[name] = function (...args) { draws += 1; return original.apply(this, args); };
    }
  }
  let seen = 0;
  const tick = () => {
    if (draws !== seen) { window.__drawnFrames += 1; seen = draws; }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
})();
"""

VIEWPORTS = {"1280x800": (1280, 800), "900x600": (900, 600)}


@contextlib.contextmanager
def chromium() -> Iterator[Any]:
    """A headless Debian Chromium driven by Playwright."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def viewer_frame(page) -> Any:
    """The page's scene-viewer frame (the iframe whose URL ends in ``/viewer/...``)."""
    for frame in page.frames:
        if "/viewer/" in frame.url:
            return frame
    raise LookupError("the page has no viewer frame")


def wait_until(predicate, *, timeout_s: float = 10.0, interval_s: float = 0.05, message: str = "condition"):
    """Poll ``predicate`` until it returns a truthy value; that value is returned.

    Raises:
        AssertionError: Not truthy within ``timeout_s`` (the message names what was awaited).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {message}")
        time.sleep(interval_s)


def measure_page(page, session, *, seconds: float) -> dict[str, float]:
    """Input messages at the server and viewer frames drawn per second over ``seconds``, with the
    stick sweeping a circle (the trial must be running)."""
    import math

    viewer = viewer_frame(page)
    messages0, frames0 = session.input.messages, viewer.evaluate("window.__drawnFrames")
    started = time.monotonic()
    while (elapsed := time.monotonic() - started) < seconds:
        angle = 1.5 * elapsed
        page.evaluate(f"window.__pad.setAxes({0.7 * math.cos(angle):.3f}, {0.7 * math.sin(angle):.3f})")
        time.sleep(0.2)
    elapsed = time.monotonic() - started
    messages, frames = session.input.messages - messages0, viewer.evaluate("window.__drawnFrames") - frames0
    page.evaluate("window.__pad.setAxes(0, 0)")
    return {"input_hz": messages / elapsed, "viewer_fps": frames / elapsed, "window_s": elapsed}


def open_trial(browser, url: str, viewport: tuple[int, int], session_of, *, timeout_s: float = 120.0):
    """A new page on a participant's trial at ``url``, with the trial started; returns (context,
    page, session)."""
    width, height = viewport
    context = browser.new_context(viewport={"width": width, "height": height})
    context.add_init_script(FAKE_GAMEPAD)
    context.add_init_script(DRAWN_FRAME_COUNTER)
    context.set_default_timeout(timeout_s * 1000)
    page = context.new_page()
    page.goto(url)
    session = session_of()
    wait_until(lambda: session.viewer_clients() > 0, timeout_s=timeout_s, message="the viewer to connect")
    wait_until(lambda: page.evaluate("!document.getElementById('intro-start').disabled"),
               timeout_s=timeout_s, message="Start to be enabled")
    page.evaluate("window.__pad.setButton(9, true)")
    wait_until(lambda: session.snapshot().state == "running", timeout_s=30, message="the trial to start")
    page.evaluate("window.__pad.setButton(9, false)")
    return context, page, session


def trial_page_rates(
    *,
    viewport: str = "1280x800",
    seconds: float = 10.0,
    warmup_s: float = 3.0,
    viewer: Literal["own-site", "same-origin"] = "own-site",
    task: str = "pick_place",
) -> dict[str, Any]:
    """Input rate and viewer frame rate of one participant's trial page (see the module docstring)."""
    from server.bench.live import _serve, _stop
    from server.services.enrolment import participant_by_token

    served = _serve(1, task=task, max_sessions=1, same_origin_viewer=viewer == "same-origin")
    try:
        token = served.tokens[0]

        def session_of():
            with served.app.state.session_factory() as db:
                participant_id = participant_by_token(db, token).id
            binding = wait_until(lambda: served.app.state.web.binding(participant_id),
                                 timeout_s=60, message="a live session")
            return binding.session

        with chromium() as browser:
            context, page, session = open_trial(browser, f"{served.url}/p/{token}", VIEWPORTS[viewport], session_of)
            try:
                measure_page(page, session, seconds=warmup_s)
                rates = measure_page(page, session, seconds=seconds)
                out_of_process = viewer_out_of_process(browser)
                scale = float(page.evaluate("document.querySelector('.viewer').dataset.scale || 1"))
            finally:
                context.close()
    finally:
        _stop(served)
    return {
        "viewport": viewport,
        "viewer": viewer,
        **{key: round(value, 2) for key, value in rates.items()},
        "viewer_out_of_process": out_of_process,
        "viewer_scale": scale,
        "load_average_1min": load_average(),
    }


def viewer_out_of_process(browser) -> bool:
    """Whether Chromium runs the viewer's frame in a renderer process of its own: an out-of-process
    iframe is a DevTools target of type ``iframe``; a frame sharing its page's process is none."""
    cdp = browser.new_browser_cdp_session()
    try:
        targets = cdp.send("Target.getTargets")["targetInfos"]
    finally:
        cdp.detach()
    return any(t["type"] == "iframe" and "/viewer/" in t["url"] for t in targets)
