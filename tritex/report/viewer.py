"""The interactive part of the gallery: Google's `<model-viewer>` and the GLB files it shows.

Everything the page needs is copied beside it, so it opens offline and from disk. Chromium
refuses `fetch()` of file:// URLs, and `<model-viewer>` loads models with fetch, so a GLB cannot
be shown by its path from a page opened from disk. Each GLB is therefore written as a small
classic script (`models/NAME.js`) that hands its bytes (base64) to the page; `gallery.js` loads it
when a viewer scrolls into view, gives the viewer a Blob URL, and frees both when it scrolls away.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
from pathlib import Path

from tritex.runtime.atomic import atomic_path, write_bytes_atomic

from tritex.runtime.errors import MeshError

MODEL_VIEWER_DIR = Path(__file__).resolve().parents[2] / "tools" / "model-viewer"
# The UMD build bundles three.js and runs as a classic script: module scripts are blocked on file://.
MODEL_VIEWER_JS = MODEL_VIEWER_DIR / "node_modules" / "@google" / "model-viewer" / "dist" / "model-viewer-umd.min.js"
PAGE_JS = Path(__file__).with_name("gallery.js")


class ViewerMissing(RuntimeError):
    """The `<model-viewer>` npm package is not installed."""


def install_scripts(out_dir) -> list[str]:
    """Copy model-viewer and the page's own script into `out_dir/js/`; their paths relative to `out_dir`."""
    if not MODEL_VIEWER_JS.is_file():
        raise ViewerMissing(f"{MODEL_VIEWER_JS} not found: run scripts/setup.sh (npm ci in {MODEL_VIEWER_DIR})")
    refs = []
    for src in (MODEL_VIEWER_JS, PAGE_JS):
        dest = Path(out_dir) / "js" / src.name
        with atomic_path(dest) as tmp:
            shutil.copyfile(src, tmp)
        refs.append(f"js/{src.name}")
    return refs


def model_key(index: int, path: Path) -> str:
    """A unique, URL- and JS-safe name for one GLB of the page."""
    parts = [re.sub(r"[^A-Za-z0-9_-]+", "_", p) for p in path.with_suffix("").parts[-3:]]
    return f"m{index:03d}_" + "_".join(p.strip("_") for p in parts if p.strip("_"))[:80]


def _as_glb(path: Path) -> bytes:
    """Any other mesh or scene file (a .gltf with its buffers, OBJ, ...) as one binary glTF."""
    import trimesh

    try:
        return trimesh.load(path).export(file_type="glb")
    except Exception as exc:
        raise MeshError(path, f"cannot be shown in the gallery's viewer: {exc}") from exc


def write_payload(glb, out_dir, key: str) -> str:
    """Write `out_dir/models/{key}.js`, the GLB's bytes wrapped for the page; its path relative to `out_dir`."""
    glb = Path(glb)
    if not glb.is_file():
        raise MeshError(glb, "model for the gallery not found")
    data = glb.read_bytes()
    if data[:4] != b"glTF":
        data = _as_glb(glb)
    script = f"tritexModel({json.dumps(key)}, \"{base64.b64encode(data).decode('ascii')}\");\n"
    write_bytes_atomic(Path(out_dir) / "models" / f"{key}.js", script.encode("ascii"))
    return f"models/{key}.js"


LOCAL_REF = re.compile(r'\b(src|href|data-payload)="((?:img|models|js)/[^"]+)"')
MIME = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".js": "text/javascript"}


def standalone_page(index_html, out_html) -> Path:
    """One file holding the whole gallery: every picture, script and model payload that
    index.html refers to beside it, as data: URIs. For `snakemake --report`, which embeds single files."""
    index_html = Path(index_html)
    root = index_html.parent

    def inline(match: re.Match) -> str:
        path = root / match.group(2)
        mime = MIME.get(path.suffix.lower(), "application/octet-stream")
        return f'{match.group(1)}="data:{mime};base64,{base64.b64encode(path.read_bytes()).decode("ascii")}"'

    out_html = Path(out_html)
    write_bytes_atomic(out_html, LOCAL_REF.sub(inline, index_html.read_text(encoding="utf-8")).encode("utf-8"))
    return out_html
