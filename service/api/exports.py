"""`GET /v1/missions/{id}/export?format=…`: the mission for COLMAP, nerfstudio, a GIS (LAS, GeoJSON) or
Google Earth (KML); conversions in service.exports."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from fastapi import APIRouter, Depends, HTTPException, Query
from fastapi.responses import FileResponse
from starlette.background import BackgroundTask

from service.api.deps import AppContext, ctx, owned_mission
from service.db import Mission
from service.exports import (
    DIRECTORY_FORMATS,
    FORMATS,
    MEDIA_TYPES,
    ExportFormat,
    ExportUnavailable,
    export,
    zip_dir,
)
from service.exports.sources import mission_source

router = APIRouter(prefix="/v1", tags=["exports"])

RESPONSES = {
    200: {"description": "colmap, nerfstudio and las: a zip holding one folder; geojson and kml: one file",
          "content": {t: {} for t in sorted(set(MEDIA_TYPES.values()))}},
    404: {"description": "No such mission for this API key"},
    409: {"description": "The format needs what the mission does not have yet: frames (colmap, nerfstudio) "
                         "or a finished reconstruction (las)"},
    422: {"description": f"Unknown format: one of {', '.join(FORMATS)}"},
}


@router.get("/missions/{mission_id}/export", response_class=FileResponse, responses=RESPONSES,
            summary="Export the mission: colmap (images + text model), nerfstudio (transforms.json), las "
            "(fused cloud in WGS 84 / UTM + ENU meshes), geojson or kml (planned and flown path, photos)")
def export_mission(format: ExportFormat = Query(..., description="colmap, nerfstudio, las, geojson or kml"),
                   m: Mission = Depends(owned_mission), c: AppContext = Depends(ctx)) -> FileResponse:
    fmt = format.value
    tmp = tempfile.mkdtemp(prefix=".export-", dir=c.settings.data_dir)
    try:
        src = mission_source(c.db, c.settings.data_dir, m.id)
        folder = f"{m.id}-{fmt}"
        written = export(src, fmt, Path(tmp) / folder)
        if fmt in DIRECTORY_FORMATS:
            path, name = zip_dir(written, written.parent / f"{folder}.zip", folder), f"{folder}.zip"
        else:
            path, name = written, written.name
    except ExportUnavailable as e:
        shutil.rmtree(tmp, ignore_errors=True)
        raise HTTPException(409, str(e)) from e
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return FileResponse(path, media_type=MEDIA_TYPES[fmt], filename=name,
                        background=BackgroundTask(shutil.rmtree, tmp, ignore_errors=True))
