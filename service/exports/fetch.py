"""A client's side of the export route: every format of a mission fetched into a folder (`uavscan demo`
writes them beside report.html this way)."""

from __future__ import annotations

import io
import shutil
import zipfile
from pathlib import Path, PurePosixPath

from service.exports.base import DIRECTORY_FORMATS, FORMATS


def unpack(content: bytes, dest: Path) -> Path:
    """A zip from the route (one top folder) unpacked into ``dest`` without that folder."""
    dest = Path(dest)
    shutil.rmtree(dest, ignore_errors=True)
    with zipfile.ZipFile(io.BytesIO(content)) as z:
        for info in z.infolist():
            parts = PurePosixPath(info.filename).parts[1:]
            if not parts or info.is_dir():
                continue
            if any(p in ("..", "") for p in parts) or PurePosixPath(info.filename).is_absolute():
                raise ValueError(f"unsafe path in the export zip: {info.filename!r}")
            target = dest.joinpath(*parts)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(z.read(info))
    return dest


def fetch_all(client, mission_id: str, out: Path) -> dict[str, str]:
    """{format: what was written, relative to ``out``, or why not}: colmap/, nerfstudio/, las/ unpacked,
    mission.geojson and mission.kml as files. ``client`` is an httpx.Client on the service."""
    out = Path(out)
    written: dict[str, str] = {}
    for fmt in FORMATS:
        r = client.get(f"/v1/missions/{mission_id}/export", params={"format": fmt})
        if r.status_code != 200:
            written[fmt] = f"unavailable ({r.status_code}): {r.text[:200]}"
        elif fmt in DIRECTORY_FORMATS:
            unpack(r.content, out / fmt)
            written[fmt] = f"{fmt}/"
        else:
            (out / f"mission.{fmt}").write_bytes(r.content)
            written[fmt] = f"mission.{fmt}"
    return written
