"""Templates, static files and the security headers of the web pages.

Templates are Jinja2 with autoescaping; the static files (JS, CSS) are a fixed list served from
memory with a content hash in their URL, so browsers cache them until they change.
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import re
from importlib import resources
from typing import Annotated
from urllib.parse import parse_qs

from fastapi import HTTPException, Path, Request, Response
from fastapi.responses import HTMLResponse
from markupsafe import Markup, escape

from server.live.proxy import viewer_html
from server.security import same_origin
from server.storage.tables import MAX_ROW_ID

STATIC_FILES = {
    "style.css": "text/css; charset=utf-8",
    "controller.js": "text/javascript; charset=utf-8",
    "trial.js": "text/javascript; charset=utf-8",
    "viewer_resolution.js": "text/javascript; charset=utf-8",
    "instructions.js": "text/javascript; charset=utf-8",
    "survey.js": "text/javascript; charset=utf-8",
    "check.js": "text/javascript; charset=utf-8",
    "live.js": "text/javascript; charset=utf-8",
    "builder.js": "text/javascript; charset=utf-8",
}
STATIC_PREFIX = "/static/web"

#: A row id in a page's path: a larger number names no row and is refused with 422, not looked up.
RowId = Annotated[int, Path(ge=1, le=MAX_ROW_ID)]


async def read_form(request: Request, *, max_bytes: int, max_fields: int) -> dict[str, str]:
    """A posted form's fields (the last value of a repeated one); {} for a body over ``max_bytes``.

    Raises:
        HTTPException: 400 when the form has more than ``max_fields`` fields.
    """
    body = await request.body()
    if len(body) > max_bytes:
        return {}
    try:
        parsed = parse_qs(body.decode("utf-8", errors="replace"), keep_blank_values=True, max_num_fields=max_fields)
    except ValueError:
        raise HTTPException(status_code=400, detail=f"the form has more than {max_fields} fields") from None
    return {key: values[-1] for key, values in parsed.items()}

#: Participant and dashboard pages: no third-party anything; the scene iframe comes from this
#: server, under its own origin or the viewer's (see :mod:`server.web.viewer_origin`).
PAGE_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
    "connect-src 'self'; frame-src 'self'{frame_src}; frame-ancestors 'none'; form-action 'self'; "
    "base-uri 'none'; object-src 'none'"
)
#: viser's client is one HTML file with inline scripts, a WebAssembly decoder and blob workers.
VIEWER_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:; "
    "worker-src 'self' blob:; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
    "connect-src 'self' data: blob:; font-src 'self' data:; frame-ancestors 'self'{framers}; object-src 'none'"
)


@functools.lru_cache(maxsize=None)
def static_bytes(name: str) -> bytes:
    return resources.files("server.web").joinpath("static", name).read_bytes()


@functools.lru_cache(maxsize=None)
def static_version(name: str) -> str:
    return hashlib.sha256(static_bytes(name)).hexdigest()[:12]


def static_url(name: str) -> str:
    return f"{STATIC_PREFIX}/{name}?v={static_version(name)}"


def static_response(name: str) -> Response:
    """One of :data:`STATIC_FILES`; 404 for anything else."""
    media_type = STATIC_FILES.get(name)
    if media_type is None:
        raise HTTPException(404, "not found")
    return Response(
        static_bytes(name),
        media_type=media_type,
        headers={"Cache-Control": "public, max-age=31536000, immutable", "X-Content-Type-Options": "nosniff"},
    )


def paragraphs(text: str) -> Markup:
    """Plain text as HTML paragraphs: blank lines separate paragraphs, everything is escaped."""
    blocks = [b.strip() for b in re.split(r"\n\s*\n", text or "") if b.strip()]
    return Markup("".join(f"<p>{escape(' '.join(b.split()))}</p>" for b in blocks))


def pretty(name: str) -> str:
    """``put_back`` → ``Put back``."""
    text = str(name).replace("_", " ").strip()
    return text[:1].upper() + text[1:]


@functools.lru_cache(maxsize=1)
def _environment():
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader("server.web", "templates"),
        autoescape=jinja2.select_autoescape(["html"], default_for_string=True, default=True),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["paragraphs"] = paragraphs
    env.filters["pretty"] = pretty
    env.globals["static"] = static_url
    return env


def render(name: str, *, status_code: int = 200, frame_origin: str | None = None, **context) -> HTMLResponse:
    """Render a template as a page with the project's security headers; ``frame_origin`` is one
    more origin the page may frame (the scene viewer's)."""
    html = _environment().get_template(name).render(**context)
    return HTMLResponse(html, status_code=status_code, headers=page_headers(frame_origin))


def _csp_sources(origins) -> str:
    return "".join(f" {origin}" for origin in origins)


def page_headers(frame_origin: str | None = None) -> dict[str, str]:
    return {
        "Content-Security-Policy": PAGE_CSP.format(frame_src=_csp_sources([frame_origin] if frame_origin else [])),
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "same-origin",
        "Cache-Control": "no-store",
    }


def origin_allowed(request: Request, public_base_url: str | None) -> bool:
    """Whether a request's ``Origin`` header names this server (its own host, or the public URL).

    Browsers send ``Origin`` on every websocket handshake and on cross-site form posts; a request
    without one (a non-browser client) is allowed only for plain HTTP posts, never for websockets.
    """
    origin = request.headers.get("origin")
    is_websocket = request.scope.get("type") == "websocket"
    if origin is None:
        return not is_websocket
    return same_origin(origin, request.headers.get("host", ""), public_base_url)


@functools.lru_cache(maxsize=1)
def probed_viewer_html() -> tuple[bytes, bytes]:
    """:func:`~server.live.proxy.viewer_html` with ``viewer_probe.js`` inlined (the viewer may be
    of another origin than its page, whose scripts then cannot reach into it): (raw, gzipped)."""
    raw = viewer_html()[0]
    script = b"<script>" + static_bytes("viewer_probe.js") + b"</script>"
    head_end = raw.find(b"</head>")
    raw = raw[:head_end] + script + raw[head_end:] if head_end >= 0 else raw
    return raw, gzip.compress(raw, compresslevel=6)


def viewer_response(request: Request, framers: list[str] = ()) -> Response:
    """viser's client page (gzipped when the browser accepts it), for every scene viewer; pages of
    ``framers`` (origins) may frame it besides this origin's own."""
    raw, gzipped = probed_viewer_html()
    headers = {
        "Content-Security-Policy": VIEWER_CSP.format(framers=_csp_sources(framers)),
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "same-origin",
        "Cache-Control": "private, max-age=3600",
    }
    if "gzip" in request.headers.get("accept-encoding", ""):
        return Response(gzipped, media_type="text/html; charset=utf-8", headers={**headers, "Content-Encoding": "gzip"})
    return Response(raw, media_type="text/html; charset=utf-8", headers=headers)
