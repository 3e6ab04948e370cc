"""Reading untrusted mesh files safely: caps on what a file may cost, referenced files only from
the asset's own folder, GLB containers and glTF headers checked before trimesh parses anything.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import re
import struct
import urllib.parse
import warnings
from dataclasses import dataclass
from pathlib import Path

from .errors import MeshError, printable, warn_mesh
from .gltf_header import HeaderError, base_colour_images, dangling_textures, image_sizes, instanced_faces
from .settings import Limits  # the `limits` section of the settings tree is the runtime class too

SUPPORTED_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".off")


_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


class SafeResolver:
    """Serves the files an asset references (textures, buffers, MTL) only from inside its own folder.

    trimesh's default resolver would follow `../..` paths; here every name is refused unless its
    real path (symlinks resolved) lies inside the folder: URLs and any other scheme, absolute
    paths, escapes and oversized files never get read. Refusals are kept in `problems`.
    """

    def __init__(self, folder, max_bytes: int):
        self.root = os.path.realpath(folder)
        self.max_bytes = max_bytes
        self.problems: list[str] = []

    def _locate(self, name: str) -> tuple[str | None, str]:
        raw = str(name).strip()
        if not raw:
            return None, "is empty"
        if _SCHEME.match(raw):
            return None, "is a URL or drive path; only files beside the asset are read"
        for candidate in dict.fromkeys((raw, urllib.parse.unquote(raw))):
            if "\x00" in candidate:
                return None, "contains a NUL byte"
            if os.path.isabs(candidate):
                return None, "is an absolute path; only files beside the asset are read"
            real = os.path.realpath(os.path.join(self.root, candidate))
            if os.path.commonpath([real, self.root]) != self.root:
                return None, "points outside the asset's folder"
            if os.path.isfile(real):
                size = os.path.getsize(real)
                if size > self.max_bytes:
                    return None, f"is {size / 2**20:.1f} MB, over the cap of {self.max_bytes / 2**20:g} MB (limits.max_file_mb)"
                return real, ""
        return None, "not found"

    def get(self, name):
        real, reason = self._locate(name)
        if real is None:
            self.problems.append(f"{printable(str(name))!r} {reason}")
            raise FileNotFoundError(f"{name!r} {reason}")
        with open(real, "rb") as f:
            return f.read()

    def __getitem__(self, name):
        return self.get(name)

    def keys(self):
        return iter(())

    def __contains__(self, name) -> bool:
        return False

    def namespaced(self, namespace: str) -> "SafeResolver":
        return self  # names stay relative to the asset's folder, never to a folder the file chose

    def write(self, name, data):
        raise PermissionError("loading never writes referenced files")


@contextlib.contextmanager
def _quiet_loaders():
    """Silence trimesh's log and library warnings during a load: our MeshError/MeshWarning says it once.

    PIL's decompression-bomb check is lifted too: images open lazily (header only) and
    `_texture_array` (which runs after this block) checks their size against Limits, and
    against PIL's own limit before downsampling, so nothing oversized is ever decoded.
    """
    import PIL.Image

    logger = logging.getLogger("trimesh")
    level, bomb = logger.level, PIL.Image.MAX_IMAGE_PIXELS
    logger.setLevel(logging.CRITICAL + 1)
    PIL.Image.MAX_IMAGE_PIXELS = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)
        PIL.Image.MAX_IMAGE_PIXELS = bomb


_GLB_MAGIC, _CHUNK_JSON, _CHUNK_BIN = b"glTF", 0x4E4F534A, 0x004E4942
_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _split_glb(path, data: bytes) -> list[tuple[int, memoryview]]:
    """The chunks of a GLB container (views, not copies), refusing wrong magic, versions and truncation by name."""
    if data[:4] != _GLB_MAGIC:
        # Through a link the bytes are another file's content: name the problem, not what it holds.
        found = "the file it links to does not start with" if os.path.islink(path) else f"magic bytes {data[:4]!r}, expected"
        raise MeshError(path, f"cannot read mesh: not a GLB file ({found} {_GLB_MAGIC!r})")
    if len(data) < 20:
        raise MeshError(path, f"cannot read mesh: truncated GLB: {len(data)} bytes, shorter than its 20-byte header")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise MeshError(path, f"cannot read mesh: GLB version {version}; only glTF 2.0 is supported")
    if length > len(data):
        raise MeshError(path, f"cannot read mesh: truncated GLB: its header declares {length:,} bytes, the file has {len(data):,}")
    chunks, offset, view = [], 12, memoryview(data)
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", data, offset)
        if offset + 8 + size > length:
            raise MeshError(path, f"cannot read mesh: truncated GLB: chunk {len(chunks)} declares {size:,} bytes past the end of the file")
        chunks.append((kind, view[offset + 8 : offset + 8 + size]))
        offset += 8 + size
    if not chunks or chunks[0][0] != _CHUNK_JSON:
        raise MeshError(path, "cannot read mesh: GLB does not start with a JSON chunk")
    return chunks


def _join_glb(chunks: list[tuple[int, bytes]]) -> bytes:
    body = b"".join(struct.pack("<II", len(c), k) + bytes(c) for k, c in chunks)
    return struct.pack("<4sII", _GLB_MAGIC, 2, 12 + len(body)) + body


def _parse_gltf_json(path, raw: bytes, limits: Limits) -> tuple[dict, bytes]:
    """The glTF JSON as a dict and as UTF-8 bytes for trimesh (invalid bytes replaced, with a warning)."""
    raw = raw.removeprefix(b"\xef\xbb\xbf")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        text = raw.decode("utf-8", "replace")
        warn_mesh(path, f"glTF JSON is not valid UTF-8 (byte 0x{raw[exc.start]:02x} at offset {exc.start}); invalid bytes in names were replaced")
        raw = None
    try:
        header = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise MeshError(path, f"cannot read mesh: glTF JSON is invalid ({printable(str(exc))})") from None
    if not isinstance(header, dict):
        raise MeshError(path, "cannot read mesh: glTF JSON is not an object")
    _check_accessors(path, header, limits)
    if raw is None:
        raw = json.dumps(header).encode()
    return header, raw


def _check_accessors(path, header: dict, limits: Limits) -> None:
    """Refuse accessors with nonsense counts; a bufferless one would allocate its count in zeros."""
    accessors = header.get("accessors", [])
    for i, acc in enumerate(accessors if isinstance(accessors, list) else []):
        if not isinstance(acc, dict):
            continue
        count = acc.get("count", 0)
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise MeshError(path, f"cannot read mesh: glTF accessor {i} has an invalid count {count!r}")
        if "bufferView" not in acc and count * _COMPONENTS.get(acc.get("type"), 16) * 4 > limits.max_file_bytes:
            raise MeshError(path, f"cannot read mesh: glTF accessor {i} declares {count:,} elements with no data behind them")


def _int(value) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _check_buffer_views(path, header: dict, buffer_sizes: dict) -> None:
    """Refuse buffer views that name no buffer or lie outside it; `buffer_sizes` has the bytes each holds."""
    buffers = header.get("buffers") if isinstance(header.get("buffers"), list) else []
    views = header.get("bufferViews") if isinstance(header.get("bufferViews"), list) else []
    for i, view in enumerate(views):
        if not isinstance(view, dict):
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} is not an object")
        buffer, offset, length = _int(view.get("buffer")), _int(view.get("byteOffset", 0)), _int(view.get("byteLength"))
        if buffer is None or not 0 <= buffer < len(buffers):
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} names buffer {view.get('buffer')!r}; the file has {len(buffers)}")
        if offset is None or length is None or offset < 0 or length < 0:
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} has an invalid byteOffset {view.get('byteOffset')!r} or byteLength {view.get('byteLength')!r}")
        declared = buffers[buffer].get("byteLength") if isinstance(buffers[buffer], dict) else None
        size = buffer_sizes.get(buffer, _int(declared))
        if size is not None and offset + length > size:
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} (bytes {offset:,}..{offset + length:,}) lies outside buffer {buffer} of {size:,} bytes")


def _check_costs(path, header: dict, limits: Limits, image_head, merging: bool) -> None:
    """The caps a small file could dodge until decoding: faces after instancing, image count, texture pixels.

    Header only: node and accessor counts, and each base colour image's size from its own header.
    """
    try:
        faces = instanced_faces(header)
    except HeaderError as exc:
        raise MeshError(path, f"cannot read mesh: {exc}") from None
    cap, key = limits.max_instanced_faces, "limits.max_instanced_faces"
    if limits.on_exceed == "refuse" and limits.max_faces < cap:
        cap, key = limits.max_faces, "limits.max_faces"
    if merging and faces > cap:
        raise MeshError(path, f"has {faces:,} faces once its instances are expanded, over the cap of {cap:,} ({key})")
    images = header.get("images") if isinstance(header.get("images"), list) else []
    if len(images) > limits.max_images:
        raise MeshError(path, f"has {len(images):,} images, over the cap of {limits.max_images:,} (limits.max_images)")
    side = limits.max_texture_size  # a bigger image is refused or downsampled to this before it is kept
    pixels = sum(w * h * min(1.0, side / max(w, h, 1)) ** 2 for w, h in image_sizes(header, base_colour_images(header), image_head))
    if pixels > limits.max_texture_pixels:
        raise MeshError(path, f"its base colour textures decode to {int(pixels):,} pixels, over the cap of {limits.max_texture_pixels:,} (limits.max_texture_pixels)")
    for problem in dangling_textures(header):
        warn_mesh(path, f"{problem}; the material is treated as untextured")


_IMAGE_HEAD = 1 << 20  # enough of an image to read its size, however much metadata comes first


def _image_opener(header: dict, resolver: "SafeResolver", glb_bin: memoryview | None):
    """`image_head(entry)` for _check_costs: the first bytes of an image (at most _IMAGE_HEAD), or None."""
    import base64

    def head_of_file(uri, offset=0):
        if not isinstance(uri, str):
            return None
        if uri.startswith("data:"):
            try:
                return base64.b64decode(uri.split(",", 1)[1])[offset : offset + _IMAGE_HEAD]
            except (ValueError, IndexError):
                return None
        real, _ = resolver._locate(uri)
        if real is None:
            return None
        with open(real, "rb") as f:
            f.seek(offset)
            return f.read(_IMAGE_HEAD)

    def image_head(entry):
        if "uri" in entry:
            return head_of_file(entry["uri"])
        views, buffers = header.get("bufferViews") or [], header.get("buffers") or []
        index = _int(entry.get("bufferView"))
        if index is None or not 0 <= index < len(views):
            return None
        offset, buffer = views[index].get("byteOffset", 0), views[index]["buffer"]
        if isinstance(buffers[buffer], dict) and "uri" in buffers[buffer]:
            return head_of_file(buffers[buffer]["uri"], offset)
        return None if glb_bin is None or buffer != 0 else bytes(glb_bin[offset : offset + _IMAGE_HEAD])

    return image_head


@dataclass
class Loaded:
    scene: object  # trimesh.Scene
    header: dict | None  # the glTF JSON, for glTF/GLB input
    resolver: SafeResolver


def load_trimesh(path: Path, limits: Limits, merging: bool = True) -> Loaded:
    """Checks that need no parsing, then trimesh with a safe resolver and quiet logs.

    `merging`: the caller expands every instance into one mesh, so faces after instancing count.
    """
    import trimesh

    if not path.exists():
        raise MeshError(path, "file not found")
    if not path.is_file():
        raise MeshError(path, "not a regular file")
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise MeshError(path, f"unsupported format {path.suffix!r} (supported: {', '.join(SUPPORTED_SUFFIXES)})")
    size = path.stat().st_size
    if size == 0:
        raise MeshError(path, "file is empty")
    if size > limits.max_file_bytes:
        raise MeshError(path, f"file is {size / 2**20:,.1f} MB, over the cap of {limits.max_file_mb:g} MB (limits.max_file_mb)")
    resolver = SafeResolver(path.parent, limits.max_file_bytes)
    header = None
    if suffix == ".glb":
        data = path.read_bytes()
        chunks = _split_glb(path, data)
        header, text = _parse_gltf_json(path, bytes(chunks[0][1]), limits)
        glb_bin = chunks[1][1] if len(chunks) > 1 and chunks[1][0] == _CHUNK_BIN else None
        _check_buffer_views(path, header, {} if glb_bin is None else {0: len(glb_bin)})
        _check_costs(path, header, limits, _image_opener(header, resolver, glb_bin), merging)
        if text != chunks[0][1]:  # names were repaired: rebuild the container around the new JSON
            chunks[0] = (_CHUNK_JSON, text + b" " * (-len(text) % 4))
            data = _join_glb(chunks)
        source = {"file_obj": io.BytesIO(data), "file_type": "glb"}
    elif suffix == ".gltf":
        header, text = _parse_gltf_json(path, path.read_bytes(), limits)
        _check_buffer_views(path, header, {})
        _check_costs(path, header, limits, _image_opener(header, resolver, None), merging)
        source = {"file_obj": io.BytesIO(text), "file_type": "gltf"}
    else:
        source = {"file_obj": str(path)}
    try:
        with _quiet_loaders():
            scene = trimesh.load(**source, resolver=resolver, force="scene", process=False)
    except Exception as exc:  # trimesh raises many types on corrupt input
        if resolver.problems:
            raise MeshError(path, f"cannot read mesh: referenced file {'; '.join(resolver.problems)}") from None
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MeshError(path, f"cannot read mesh ({type(exc).__name__}: {printable(msg)})") from None
    return Loaded(scene, header, resolver)


