"""Reference meshes (for reconstruction metrics): upload one under a name, list the names a key may use."""

from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Path, Request, Response
from fastapi.concurrency import run_in_threadpool

from service.api.deps import AppContext, ctx, owner
from service.api.errors import public, unprocessable
from service.models import (
    MESH_SUFFIXES,
    REFERENCE_NAME_PATTERN,
    ReferenceMeshList,
    ReferenceMeshOut,
    reference_name_error,
)
from service.references import ReferenceMeshes, ReferenceNotFound, ReferenceQuota, ReferenceUnavailable

router = APIRouter(prefix="/v1", tags=["reference meshes"])
MESH_BODY = ("The mesh file's bytes, in the format the name's suffix says (a .gltf embeds its buffers): a non-empty "
             "triangle mesh with finite vertices. JSON Schema can only say binary: a body that does not parse as "
             "such a mesh is a 422 naming `body`.")
_NAME = Path(..., max_length=128, json_schema_extra={"pattern": REFERENCE_NAME_PATTERN},
             description=f"Plain file name with a mesh suffix ({', '.join(MESH_SUFFIXES)}); the suffix says "
             "the format.")


def references(c: AppContext) -> ReferenceMeshes:
    return c.recon.references


# the answer where a request names a reference mesh this key cannot use: the named resource does not exist (its
# name is well formed, or the schema's pattern would have answered 422)
REFERENCE_NOT_FOUND = {"description": "`reference_mesh` names no mesh this key may use (none of its uploads, no "
                       "operator file): `detail` is a list of one {loc, msg, type: \"not_found\"} naming the field "
                       "(GET /v1/reference-meshes lists the names that exist)"}


def check_reference(c: AppContext, who: str, name: str | None, loc: tuple) -> None:
    """Refuses a request whose ``name`` does not resolve for this key (the mission/job would otherwise fail
    later): 404 naming ``loc`` when no such mesh exists for it, 422 when the name is malformed."""
    if name is None:
        return
    try:
        references(c).resolve(who, name)
    except ReferenceNotFound as e:
        raise HTTPException(404, detail=[{"loc": list(loc), "msg": public(f"{loc[-1]}: {e}"),
                                          "type": "not_found"}]) from e
    except ReferenceUnavailable as e:
        raise unprocessable(loc, f"{loc[-1]}: {e}") from e


@router.put("/reference-meshes/{name}", response_model=ReferenceMeshOut, status_code=201,
            summary="Upload (or replace) a reference mesh of this key: the raw file as the body",
            openapi_extra={"requestBody": {"required": True, "description": MESH_BODY, "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}},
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
