"""Reference meshes by name: a key's uploads and the operator's directory, never request paths. Uploads are
parsed before they are stored, and a name can only point inside those two directories."""

from __future__ import annotations

import hashlib
import io
import json
import re
from pathlib import Path

import numpy as np

from conventions.frames import atomic_write
from service.models import reference_name_error

MAX_UPLOADS_PER_KEY = 100


class ReferenceUnavailable(ValueError):
    """A reference mesh name that is malformed, unknown to this key, or not a readable mesh."""


class ReferenceNotFound(ReferenceUnavailable):
    """A well-formed name that names no mesh this key may use: neither one of its uploads nor an operator file."""


def parse_mesh(data: bytes, suffix: str):
    """An Open3D triangle mesh from a mesh file's bytes (trimesh parses: pure Python, so hostile input raises
    instead of crashing; loading from bytes gives it no resolver, so a .gltf cannot pull in other files)."""
    import open3d as o3d
    import trimesh

    try:
        tm = trimesh.load(io.BytesIO(data), file_type=suffix.lower().lstrip("."), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types on malformed files
        raise ReferenceUnavailable(f"not a readable {suffix} mesh ({type(e).__name__}: {str(e)[:120]})") from e
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise ReferenceUnavailable(f"not a triangle mesh: the {suffix} file has no faces")
    v = np.asarray(tm.vertices, dtype=np.float64)
    f = np.asarray(tm.faces, dtype=np.int32)
    if not np.isfinite(v).all() or f.min() < 0 or f.max() >= len(v):
        raise ReferenceUnavailable("the mesh has non-finite vertices or out-of-range face indices")
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))


class ReferenceQuota(Exception):
    """A key that already holds MAX_UPLOADS_PER_KEY reference meshes uploads another."""


class ReferenceMeshes:
    """Reference meshes by name: ``root/uploads/<owner>/<name>`` (PUT by that key only) shadows the operator's
    ``root/<name>``. Names are plain file names (models.reference_name_error), so nothing outside those two
    directories can be named."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def uploads(self, owner: str) -> Path:
        safe = owner if re.fullmatch(r"[A-Za-z0-9_-]{1,64}", owner) else hashlib.sha256(owner.encode()).hexdigest()
        return self.root / "uploads" / safe

    def resolve(self, owner: str, name: str) -> Path:
        if (err := reference_name_error(name)) is not None:
            raise ReferenceUnavailable(err)
        for p in (self.uploads(owner) / name, self.root / name):
            if p.is_file():
                return p
        raise ReferenceNotFound(
            f"no reference mesh named {name!r}: upload it with PUT /v1/reference-meshes/{name}, or have the "
            f"operator put it in the server's reference directory (UAVSCAN_REFERENCE_DIR); GET "
            "/v1/reference-meshes lists the available ones")

    def load(self, owner: str, name: str):
        p = self.resolve(owner, name)
        try:
            mesh = parse_mesh(p.read_bytes(), p.suffix)
        except ReferenceUnavailable as e:
            raise ReferenceUnavailable(f"reference mesh {name!r}: {e}") from e
        return mesh

    def save(self, owner: str, name: str, data: bytes) -> tuple[dict, bool]:
        """Checks and stores an upload atomically; returns (its listing entry, whether it is new)."""
        if (err := reference_name_error(name)) is not None:
            raise ReferenceUnavailable(err)
        if not data:
            raise ReferenceUnavailable("the body is empty: send the mesh file's bytes")
        mesh = parse_mesh(data, Path(name).suffix)
        path = self.uploads(owner) / name
        new = not path.is_file()
        if new and len(self._files(path.parent)) >= MAX_UPLOADS_PER_KEY:
            raise ReferenceQuota(f"this key already has {MAX_UPLOADS_PER_KEY} reference meshes: delete one "
                                       "(DELETE /v1/reference-meshes/{name}) first")
        atomic_write(path, data)
        sidecar = {"vertices": len(mesh.vertices), "triangles": len(mesh.triangles)}
        atomic_write(path.parent / f".{name}.json", json.dumps(sidecar).encode())
        return self._entry(path, "upload"), new

    def delete(self, owner: str, name: str) -> bool:
        if reference_name_error(name) is not None:
            return False
        path = self.uploads(owner) / name
        if not path.is_file():
            return False
        path.unlink()
        (path.parent / f".{name}.json").unlink(missing_ok=True)
        return True

    def listing(self, owner: str) -> list[dict]:
        own = [self._entry(p, "upload") for p in self._files(self.uploads(owner))]
        names = {e["name"] for e in own}
        return own + [self._entry(p, "operator") for p in self._files(self.root) if p.name not in names]

    @staticmethod
    def _files(d: Path) -> list[Path]:
        if not d.is_dir():
            return []
        return sorted(p for p in d.iterdir() if p.is_file() and reference_name_error(p.name) is None)

    @staticmethod
    def _entry(p: Path, source: str) -> dict:
        st = p.stat()
        out = {"name": p.name, "source": source, "bytes": st.st_size, "modified_at": st.st_mtime,
               "vertices": None, "triangles": None}
        side = p.parent / f".{p.name}.json"
        if source == "upload" and side.is_file():
            try:
                out.update({k: int(v) for k, v in json.loads(side.read_text()).items()
                            if k in ("vertices", "triangles")})
            except (ValueError, TypeError, AttributeError):
                pass
        return out
