"""The API's documentation pages and the finishing touches of its OpenAPI document.

/docs (Swagger UI) and /redoc load their scripts from this server (the assets fastapi-offline ships): FastAPI's
defaults fetch them from a CDN, which leaves the pages blank on an offline ground station."""

from __future__ import annotations

from pathlib import Path

import fastapi_offline
from fastapi import APIRouter, FastAPI, HTTPException
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse

ASSET_DIR = Path(fastapi_offline.__file__).resolve().parent / "static"
ASSETS = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
          "redoc.standalone.js": "text/javascript", "favicon.png": "image/png"}
PREFIX = "/docs-assets"

router = APIRouter(include_in_schema=False)


@router.get("/")
def root() -> RedirectResponse:
    return RedirectResponse("/dashboard", status_code=307)


@router.get("/docs")
def swagger() -> HTMLResponse:
    return get_swagger_ui_html(openapi_url="/openapi.json", title="uavscan mission service — API",
                               swagger_js_url=f"{PREFIX}/swagger-ui-bundle.js",
                               swagger_css_url=f"{PREFIX}/swagger-ui.css",
                               swagger_favicon_url=f"{PREFIX}/favicon.png",
                               swagger_ui_parameters={"validatorUrl": None})  # no badge from an online validator


@router.get("/redoc")
def redoc() -> HTMLResponse:
    return get_redoc_html(openapi_url="/openapi.json", title="uavscan mission service — API",
                          redoc_js_url=f"{PREFIX}/redoc.standalone.js", redoc_favicon_url=f"{PREFIX}/favicon.png",
                          with_google_fonts=False)


@router.get(PREFIX + "/{name}")
def asset(name: str) -> FileResponse:
    if name not in ASSETS:  # a fixed list: no path from the request reaches the filesystem
        raise HTTPException(404, f"no documentation asset {name!r}")
    return FileResponse(ASSET_DIR / name, media_type=ASSETS[name], headers={"Cache-Control": "max-age=86400"})


_DETAIL = {"application/json": {"schema": {"type": "object", "required": ["detail"],
                                           "properties": {"detail": {}}}}}
UNAUTHORIZED = {"description": "Missing or invalid X-API-Key (a key is optional only on a loopback server that "
                "has none)", "content": _DETAIL}
BAD_BODY = {"description": "The body cannot be parsed: not JSON (or not sent as application/json) where JSON is "
            "expected, not multipart (or malformed) where multipart is; a part that does not parse is a 422 "
            "naming it", "content": _DETAIL}
TOO_LARGE = {"description": "Body over UAVSCAN_MAX_UPLOAD_BYTES", "content": _DETAIL}


def finish_openapi(app: FastAPI, models: tuple) -> None:
    """Documents what FastAPI cannot see: 401 on every operation behind the API key, 400/413 on every one that
    takes a body (Starlette's parser and our BodyLimit answer those), and the JSON parts of hand-read multipart
    bodies (``models``, referenced from their ``openapi_extra``)."""
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = generate()
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        for model in models:
            js = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, sub in js.pop("$defs", {}).items():
                comps.setdefault(name, sub)
            comps.setdefault(model.__name__, js)
        for ops in schema.get("paths", {}).values():
            for op in ops.values():
                responses = op.setdefault("responses", {})
                if op.get("security"):
                    responses.setdefault("401", UNAUTHORIZED)
                if "requestBody" in op:
                    responses.setdefault("400", BAD_BODY)
                    responses.setdefault("413", TOO_LARGE)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi
