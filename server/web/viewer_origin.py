"""Where a participant's scene viewer is served from, and which pages may frame it.

Chromium runs a frame of another *site* (scheme + registrable domain, the port ignored) in a
renderer process of its own; a frame of the same site shares its page's main thread. Drawing the
scene in software then holds the page's timers and animation frames for as long as a frame takes,
and the controller input, sent from the page, stalls with it. So the trial page loads its viewer
from :attr:`~server.core.config.Settings.viewer_base_url`, the same server under a name of another
site; when that is not set, the two loopback names swap (a page on ``127.0.0.1`` gets its viewer
from ``localhost`` and the reverse), which are different sites.

The viewer's URL carries the participant's token exactly as before, so it is checked the same
way; only the pages' Content-Security-Policy changes: the trial page may frame that one origin,
and the viewer may be framed by the participant pages' origins.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from server.core.config import Settings

#: The two names of the loopback interface that browsers treat as different sites.
LOOPBACK_TWINS = {"127.0.0.1": "localhost", "localhost": "127.0.0.1"}


def origin_of(url: str) -> str:
    """``scheme://host[:port]`` of an absolute URL."""
    parts = urlsplit(url)
    return f"{parts.scheme}://{parts.netloc}"


def page_origin(request) -> str:
    """The origin a request was addressed to, as its browser sees it (scheme and ``Host``)."""
    return f"{request.url.scheme}://{request.headers.get('host', request.url.netloc)}"


def _twin(origin: str) -> str | None:
    """``origin`` with its loopback host name swapped; None for any other host."""
    parts = urlsplit(origin)
    twin = LOOPBACK_TWINS.get(parts.hostname or "")
    if twin is None:
        return None
    port = f":{parts.port}" if parts.port else ""
    return f"{parts.scheme}://{twin}{port}"


def viewer_origin(settings: Settings, page_origin: str) -> str:
    """The origin a page at ``page_origin`` loads its participant's viewer from."""
    if settings.viewer_base_url:
        return origin_of(settings.viewer_base_url)
    return _twin(page_origin) or page_origin


def viewer_framers(settings: Settings, viewer_origin_: str) -> list[str]:
    """The page origins that may frame a viewer served at ``viewer_origin_``: the participant
    pages' public origin, and the loopback twin of the viewer's own."""
    origins = [origin_of(settings.base_url)]
    twin = _twin(viewer_origin_)
    if twin is not None and twin not in origins:
        origins.append(twin)
    return [o for o in origins if o != viewer_origin_]
