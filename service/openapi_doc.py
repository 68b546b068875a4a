"""The committed OpenAPI document: `python -m service.openapi_doc` rewrites openapi/openapi.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

PATH = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def current() -> str:
    from service.app import create_app

    return json.dumps(create_app().openapi(), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":
    PATH.parent.mkdir(parents=True, exist_ok=True)
    PATH.write_text(current())
    sys.stdout.write(f"wrote {PATH}\n")
