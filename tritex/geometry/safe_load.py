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

from tritex.runtime.errors import MeshError, printable, warn_mesh
from tritex.geometry.gltf_header import HeaderError, base_colour_images, dangling_textures, image_sizes, instanced_faces, primitive_counts
from tritex.config.settings import Limits  # the `limits` section of the settings tree is the runtime class too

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
    """The chunks of a GLB container (views, not copies), refusing wrong magic, versions and truncation by name.

    The header's total length must be the file's: trimesh reads every chunk to the end of the file,
    so bytes past a shorter declared length would reach it without passing any cap.
    """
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
    if length < len(data):
        raise MeshError(path, f"cannot read mesh: its GLB header declares {length:,} bytes, but the file has {len(data):,}: "
                              "the bytes past the declared end would be read unchecked")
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


_COMPONENT_BYTES = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}


def _check_accessors(path, header: dict, limits: Limits) -> None:
    """Refuse accessors with nonsense counts, and more accessor data than a file of the size cap holds.

    trimesh decodes every accessor, used or not; one without a bufferView, or a sparse one, is
    allocated at its full count in zeros however few bytes the file spends on it, so the counts
    are what costs, summed over all of them.
    """
    accessors = header.get("accessors", [])
    total = 0
    for i, acc in enumerate(accessors if isinstance(accessors, list) else []):
        if not isinstance(acc, dict):
            continue
        count = acc.get("count", 0)
        if isinstance(count, bool) or not isinstance(count, int) or count < 0:
            raise MeshError(path, f"cannot read mesh: glTF accessor {i} has an invalid count {count!r}")
        sparse = acc.get("sparse")
        if sparse is not None and not (isinstance(sparse, dict) and _int(sparse.get("count")) is not None and 0 < sparse["count"] <= count):
            raise MeshError(path, f"cannot read mesh: glTF accessor {i} has an invalid sparse count (it must be 1..{count:,})")
        size = count * _COMPONENTS.get(acc.get("type"), 16) * _COMPONENT_BYTES.get(acc.get("componentType"), 4)
        if "bufferView" not in acc and size > limits.max_file_bytes:
            raise MeshError(path, f"cannot read mesh: glTF accessor {i} declares {count:,} elements with no data behind them")
        total += size
    if total > limits.max_file_bytes:
        raise MeshError(path, f"cannot read mesh: its glTF accessors declare {total / 2**20:,.0f} MB of data, over the cap of "
                              f"{limits.max_file_mb:g} MB (limits.max_file_mb)")


def _int(value) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _list(header: dict, key: str) -> list:
    value = header.get(key)
    return value if isinstance(value, list) else []


def _uri_content(uri: str, resolver: "SafeResolver"):
    """What trimesh reads for a URI: decoded bytes when it holds base64 data, else a file beside the asset
    (its real path); None where it cannot be read."""
    import base64
    import binascii

    index = uri.find("base64,")
    if index >= 0:
        try:
            return base64.b64decode(uri[index + 7 :])
        except (binascii.Error, ValueError):
            return None
    return resolver._locate(uri)[0]


def _buffer_contents(header: dict, resolver: "SafeResolver", bin_chunks: list) -> list:
    """Each glTF buffer's content, in the order trimesh assigns them: a URI's (`_uri_content`),
    else the GLB's next BIN chunk; None where there is none."""
    chunks = iter(bin_chunks)
    out = []
    for buffer in _list(header, "buffers"):
        uri = buffer.get("uri") if isinstance(buffer, dict) else None
        out.append(_uri_content(uri, resolver) if isinstance(uri, str) else next(chunks, None))
    return out


def _content_size(content) -> int | None:
    if content is None:
        return None
    return os.path.getsize(content) if isinstance(content, str) else len(content)


def _check_buffer_views(path, header: dict, contents: list) -> None:
    """Refuse buffer views that name no buffer or lie outside what it holds, and accessors that run past
    their view: trimesh would fail on them with a bare AssertionError, or read what is not there.

    `contents` (`_buffer_contents`) gives each buffer's real size; where it is unknown the declared
    byteLength counts.
    """
    buffers, views = _list(header, "buffers"), _list(header, "bufferViews")
    for i, view in enumerate(views):
        if not isinstance(view, dict):
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} is not an object")
        buffer, offset, length = _int(view.get("buffer")), _int(view.get("byteOffset", 0)), _int(view.get("byteLength"))
        if buffer is None or not 0 <= buffer < len(buffers):
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} names buffer {view.get('buffer')!r}; the file has {len(buffers)}")
        if offset is None or length is None or offset < 0 or length < 0:
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} has an invalid byteOffset {view.get('byteOffset')!r} or byteLength {view.get('byteLength')!r}")
        declared = buffers[buffer].get("byteLength") if isinstance(buffers[buffer], dict) else None
        size = _content_size(contents[buffer]) if buffer < len(contents) else None
        size = _int(declared) if size is None else size
        if size is not None and offset + length > size:
            raise MeshError(path, f"cannot read mesh: glTF bufferView {i} (bytes {offset:,}..{offset + length:,}) lies outside buffer {buffer} of {size:,} bytes")
    for i, acc in enumerate(_list(header, "accessors")):
        index = _int(acc.get("bufferView")) if isinstance(acc, dict) else None
        if index is None or not 0 <= index < len(views) or not acc.get("count"):
            continue
        item = _COMPONENTS.get(acc.get("type"), 16) * _COMPONENT_BYTES.get(acc.get("componentType"), 4)
        stride, offset = _int(views[index].get("byteStride", item)), _int(acc.get("byteOffset", 0))
        if stride is None or stride <= 0 or offset is None or offset < 0:
            raise MeshError(path, f"cannot read mesh: glTF accessor {i} has an invalid byteOffset or its bufferView {index} an invalid byteStride")
        end = offset + (acc["count"] - 1) * stride + item
        if end > views[index]["byteLength"]:
            raise MeshError(path, f"cannot read mesh: glTF accessor {i} needs {end:,} bytes of bufferView {index}, "
                                  f"which holds {views[index]['byteLength']:,}")


def _check_costs(path, header: dict, limits: Limits, image_head, merging: bool) -> None:
    """The caps a small file could dodge until decoding: faces after instancing, vertices and indices of every
    primitive, image count, texture pixels.

    Header only: node and accessor counts, and each base colour image's size from its own header.
    trimesh builds every mesh of the file, shown or not, so their vertices and indices are summed
    over all of them, against three per face of the cap.
    """
    try:
        faces = instanced_faces(header)
    except HeaderError as exc:
        raise MeshError(path, f"cannot read mesh: {exc}") from None
    cap, key = limits.max_instanced_faces, "limits.max_instanced_faces"
    if merging and limits.on_exceed == "refuse" and limits.max_faces < cap:
        cap, key = limits.max_faces, "limits.max_faces"
    if merging and faces > cap:
        raise MeshError(path, f"has {faces:,} faces once its instances are expanded, over the cap of {cap:,} ({key})")
    for what, count in zip(("vertices", "indices"), primitive_counts(header)):
        if count > 3 * cap:
            raise MeshError(path, f"its meshes declare {count:,} {what}, over the {3 * cap:,} that {cap:,} faces can use ({key})")
    images = _list(header, "images")
    if len(images) > limits.max_images:
        raise MeshError(path, f"has {len(images):,} images, over the cap of {limits.max_images:,} (limits.max_images)")
    side = limits.max_texture_size  # a bigger image is refused or downsampled to this before it is kept
    pixels = sum(w * h * min(1.0, side / max(w, h, 1)) ** 2 for w, h in image_sizes(header, base_colour_images(header), image_head))
    if pixels > limits.max_texture_pixels:
        raise MeshError(path, f"its base colour textures decode to {int(pixels):,} pixels, over the cap of {limits.max_texture_pixels:,} (limits.max_texture_pixels)")
    for problem in dangling_textures(header):
        warn_mesh(path, f"{problem}; the material is treated as untextured")


_IMAGE_HEAD = 1 << 20  # enough of an image to read its size, however much metadata comes first


def _head(content, offset: int = 0) -> bytes | None:
    """At most _IMAGE_HEAD bytes of `content` (bytes, or a file's real path) from `offset`."""
    if content is None:
        return None
    if isinstance(content, str):
        with open(content, "rb") as f:
            f.seek(offset)
            return f.read(_IMAGE_HEAD)
    return bytes(content[offset : offset + _IMAGE_HEAD])


def _image_opener(header: dict, resolver: "SafeResolver", contents: list):
    """`image_head(entry)` for _check_costs: the first bytes of an image (at most _IMAGE_HEAD), or None."""

    def image_head(entry):
        if "uri" in entry:
            return _head(_uri_content(entry["uri"], resolver)) if isinstance(entry["uri"], str) else None
        views = _list(header, "bufferViews")
        index = _int(entry.get("bufferView"))
        if index is None or not 0 <= index < len(views):
            return None
        buffer = views[index]["buffer"]
        return _head(contents[buffer], views[index].get("byteOffset", 0)) if buffer < len(contents) else None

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
        contents = _buffer_contents(header, resolver, [c for kind, c in chunks[1:] if kind == _CHUNK_BIN])
        _check_buffer_views(path, header, contents)
        _check_costs(path, header, limits, _image_opener(header, resolver, contents), merging)
        if text != chunks[0][1]:  # names were repaired: rebuild the container around the new JSON
            chunks[0] = (_CHUNK_JSON, text + b" " * (-len(text) % 4))
            data = _join_glb(chunks)
        source = {"file_obj": io.BytesIO(data), "file_type": "glb"}
    elif suffix == ".gltf":
        header, text = _parse_gltf_json(path, path.read_bytes(), limits)
        contents = _buffer_contents(header, resolver, [])
        _check_buffer_views(path, header, contents)
        _check_costs(path, header, limits, _image_opener(header, resolver, contents), merging)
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


