"""``/docs``: the API's Swagger UI, in development only, from files shipped in the package.

FastAPI's own ``docs_url`` page loads Swagger UI from a CDN, which an offline or filtered machine
cannot reach; this page loads the same UI from :mod:`server.api` (``swagger_ui/``, see its
README) and asks nothing of the network (no validator badge, a shipped favicon).
"""

from __future__ import annotations

from importlib import resources

from fastapi import APIRouter, HTTPException
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, Response

DOCS_PATH = "/docs"
ASSETS_PATH = f"{DOCS_PATH}/assets"

#: The shipped files the page loads, with their media types; any other name is 404.
ASSETS = {
    "swagger-ui-bundle.js": "text/javascript; charset=utf-8",
    "swagger-ui.css": "text/css; charset=utf-8",
    "favicon-32x32.png": "image/png",
}


def docs_router(openapi_url: str, title: str) -> APIRouter:
    """The page and its assets (mounted by :func:`server.api.app.create_app` in development)."""
    router = APIRouter(include_in_schema=False)

    @router.get(DOCS_PATH)
    def docs_page() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=openapi_url,
            title=f"{title}: API",
            swagger_js_url=f"{ASSETS_PATH}/swagger-ui-bundle.js",
            swagger_css_url=f"{ASSETS_PATH}/swagger-ui.css",
            swagger_favicon_url=f"{ASSETS_PATH}/favicon-32x32.png",
            swagger_ui_parameters={"validatorUrl": None},
        )

    @router.get(ASSETS_PATH + "/{name}")
    def docs_asset(name: str) -> Response:
        media_type = ASSETS.get(name)
        if media_type is None:
            raise HTTPException(404, "not found")
        data = resources.files("server.api").joinpath("swagger_ui", name).read_bytes()
        return Response(data, media_type=media_type,
                        headers={"Cache-Control": "public, max-age=86400", "X-Content-Type-Options": "nosniff"})

    return router
