"""Copy a shipped agent archive with updated metadata (held-out score, training command)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

from agents.agent_file import METADATA, WEIGHTS, read_metadata


def copy_with_metadata(src: str | Path, dst: str | Path, changes: dict[str, Any]) -> Path:
    """Copy an agent archive to ``dst`` with its metadata updated by ``changes``; the weights are
    copied byte for byte and the result is validated by :func:`read_metadata`."""
    meta = {**read_metadata(src), **changes}
    with zipfile.ZipFile(src) as zf:
        weights = zf.read(WEIGHTS)
    out = Path(dst)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(METADATA, json.dumps(meta, indent=2, allow_nan=False))
        zf.writestr(WEIGHTS, weights)
    read_metadata(tmp)  # validates the new metadata
    tmp.replace(out)
    return out
