"""Reference meshes (for reconstruction metrics): upload one under a name, list the names a key may use."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Path, Request, Response
from fastapi.concurrency import run_in_threadpool

from service.api.deps import AppContext, ctx, owner
from service.api.errors import unprocessable
from service.models import (
    MESH_SUFFIXES,
    REFERENCE_NAME_PATTERN,
    ReferenceMeshList,
    ReferenceMeshOut,
    reference_name_error,
)
from service.references import ReferenceMeshes, ReferenceQuota, ReferenceUnavailable

router = APIRouter(prefix="/v1", tags=["reference meshes"])
_NAME = Path(..., max_length=128, json_schema_extra={"pattern": REFERENCE_NAME_PATTERN},
             description=f"Plain file name with a mesh suffix ({', '.join(MESH_SUFFIXES)}); the suffix says "
             "the format.")


def references(c: AppContext) -> ReferenceMeshes:
    return c.recon.references


def check_reference(c: AppContext, who: str, name: str | None, loc: tuple) -> None:
    """422 naming ``loc`` unless ``name`` resolves for this key (the mission/job would otherwise fail later)."""
    if name is None:
        return
    try:
        references(c).resolve(who, name)
    except ReferenceUnavailable as e:
        raise unprocessable(loc, f"{loc[-1]}: {e}") from e


@router.put("/reference-meshes/{name}", response_model=ReferenceMeshOut, status_code=201,
            summary="Upload (or replace) a reference mesh of this key: the raw file as the body",
            openapi_extra={"requestBody": {"required": True, "content": {"application/octet-stream": {
                "schema": {"type": "string", "format": "binary"}}}}},
            responses={200: {"description": "Replaced", "model": ReferenceMeshOut},
                       409: {"description": "This key holds the most uploads allowed"},
                       413: {"description": "Larger than UAVSCAN_MAX_UPLOAD_BYTES"},
                       422: {"description": "Bad name, or not a readable non-empty triangle mesh"}})
async def put_reference(request: Request, response: Response, name: str = _NAME, who: str = Depends(owner),
                        c: AppContext = Depends(ctx)) -> dict:
    data = await request.body()  # the app's BodyLimit has already answered 413 beyond max_upload_bytes
    if len(data) > c.settings.max_upload_bytes:
        raise HTTPException(413, f"reference mesh exceeds the {c.settings.max_upload_bytes}-byte limit")
    if (err := reference_name_error(name)) is not None:
        raise unprocessable(("path", "name"), f"name: {err}")
    try:
        entry, new = await run_in_threadpool(references(c).save, who, name, data)
    except ReferenceUnavailable as e:
        raise unprocessable(("body",), f"body: {e}") from e
    except ReferenceQuota as e:
        raise HTTPException(409, str(e)) from e
    response.status_code = 201 if new else 200
    return entry


@router.get("/reference-meshes", response_model=ReferenceMeshList,
            summary="Reference meshes this key may name: its uploads and the operator's")
def list_references(who: str = Depends(owner), c: AppContext = Depends(ctx)) -> dict:
    return {"meshes": references(c).listing(who)}


@router.delete("/reference-meshes/{name}", status_code=204,
               responses={404: {"description": "No such upload for this API key"}},
               summary="Delete one of this key's uploaded reference meshes")
def delete_reference(name: str = _NAME, who: str = Depends(owner), c: AppContext = Depends(ctx)) -> Response:
    if not references(c).delete(who, name):
        raise HTTPException(404, f"this key has no uploaded reference mesh {name!r}")
    return Response(status_code=204)
