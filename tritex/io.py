"""Mesh I/O: any supported format in, one `Mesh` with its appearance out; GLB out; atomic writes.

Every stage passes meshes between files as GLB. In memory a mesh is plain arrays, so the
renderer, the feature backends and the baker work on numpy and never on trimesh visuals.

Colour convention (glTF's): a surface point's base colour is
    factor[material] * texture[material](uv) * vertex_colour
where the texture is sRGB-encoded and the factor and vertex colours are linear. `tritex.render`
turns that into display (sRGB) values; see `albedo`.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import logging
import os
import re
import struct
import tempfile
import urllib.parse
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .gltf_header import HeaderError, base_colour_images, dangling_textures, image_sizes, instanced_faces

SUPPORTED_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".off")


class MeshError(ValueError):
    """Bad input: the message is one line that names the file and the problem."""

    def __init__(self, path, problem: str):
        try:
            self.path = os.fsdecode(path)
        except TypeError:
            self.path = str(path)
        self.problem = problem
        super().__init__(f"{display_path(path)}: {_printable(str(problem))}")


class WriteError(OSError):
    """An output could not be written (disk full, read-only, no permission): one line naming the file."""

    def __init__(self, path, problem: str, code: int | None = None):
        super().__init__(f"{display_path(path)}: cannot write: {problem}")
        self.errno = code
        self.path = os.fsdecode(path)
        self.problem = problem


_WRITE_PROBLEMS = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
}


def _write_error(path, exc: BaseException) -> WriteError | None:
    """The WriteError naming `path` for an OSError about the disk (full, read-only, no permission)."""
    if isinstance(exc, WriteError) or not isinstance(exc, OSError) or exc.errno not in _WRITE_PROBLEMS:
        return None
    return WriteError(path, _WRITE_PROBLEMS[exc.errno], exc.errno)


@dataclass
class Material:
    """A glTF-style base colour: an optional sRGB texture times a linear RGBA factor."""

    image: np.ndarray | None = None  # (H, W, 3 or 4) uint8, sRGB
    factor: np.ndarray = field(default_factory=lambda: np.ones(4, np.float32))
    name: str = ""


@dataclass
class Mesh:
    """One triangle mesh with per-face materials, optional UVs and optional vertex colours."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray | None = None  # (V, 2) float32, trimesh/OpenGL convention: v up, row = (1 - v) * H
    colors: np.ndarray | None = None  # (V, 4) float32 linear RGBA in [0, 1]
    face_material: np.ndarray | None = None  # (F,) int32 index into materials
    materials: list[Material] = field(default_factory=list)

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.face_material is None:
            self.face_material = np.zeros(len(self.faces), np.int32)
        if not self.materials:
            self.materials = [Material()]

    @property
    def has_appearance(self) -> bool:
        """True when the surface carries colour information beyond one plain white material."""
        if self.colors is not None:
            return True
        for m in self.materials:
            if m.image is not None and self.uv is not None:
                return True
            if not np.allclose(m.factor[:3], 1.0):
                return True
        return False

    @property
    def has_texture(self) -> bool:
        return self.uv is not None and any(m.image is not None for m in self.materials)

    def copy(self) -> "Mesh":
        return Mesh(
            self.vertices.copy(),
            self.faces.copy(),
            None if self.uv is None else self.uv.copy(),
            None if self.colors is None else self.colors.copy(),
            self.face_material.copy(),
            list(self.materials),
        )

    def bare(self) -> "Mesh":
        """The same geometry with no appearance: what the model sees of a target."""
        return Mesh(self.vertices.copy(), self.faces.copy())

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


# ---------------------------------------------------------------------------------------------
# atomic writes


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path beside `path`; rename it over `path` only if the block succeeds.

    A crash or an exception leaves no file under the final name, and never a truncated one.
    """
    path = Path(path)
    tmp = _temp_beside(path, suffix)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        error = _failure(path, tmp, exc)
        if error is exc:
            raise
        raise error from None


def _temp_beside(path: Path, suffix: str | None = None) -> str:
    """A new hidden temporary file beside `path` (its folder made if need be), with the umask's mode."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix, dir=path.parent
        )
    except OSError as exc:
        error = _write_error(path, exc)
        if error is None:
            raise
        raise error from None
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    return tmp


def _failure(path: Path, tmp, exc: BaseException) -> BaseException:
    """What to raise for `exc` while writing `path` through `tmp`: a WriteError naming `path` for disk errors."""
    # An error about another file opened meanwhile (an unreadable input) stays as it is.
    other_file = isinstance(exc, OSError) and exc.filename not in (None, tmp)
    return (None if other_file else _write_error(path, exc)) or exc


def _umask() -> int:
    """The process umask (read without changing it for longer than the call)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def write_json_atomic(path, obj) -> None:
    write_bytes_atomic(path, json_bytes(obj))


def write_files_together(items: list[tuple[object, bytes]]) -> None:
    """Write (path, bytes) outputs that belong together, such as a mesh and its transform.

    Each goes to a temporary file first; they are renamed into place, in order, only once every
    one is written, so a failure on one never leaves another new beside an old partner, and a
    kill leaves only hidden temporary files. An error names the output it happened on.
    """
    temps: list[str] = []
    path, tmp = None, None
    try:
        for path, data in items:
            tmp = _temp_beside(Path(path))
            temps.append(tmp)
            Path(tmp).write_bytes(data)
        for tmp, (path, _) in zip(temps, items):
            os.replace(tmp, path)
    except BaseException as exc:
        for leftover in temps:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(leftover)
        error = _failure(Path(path), tmp, exc)
        if error is exc:
            raise
        raise error from None


# ---------------------------------------------------------------------------------------------
# reading files safely: limits, referenced files, GLB containers, quiet loaders


class MeshWarning(UserWarning):
    """Input that loads, but not entirely: a texture left out, a name repaired, a mesh decimated."""


@dataclass(frozen=True)
class Limits:
    """Caps on what one input file may cost to load; `on_exceed` says whether to refuse or reduce.

    "simplify" decimates geometry-only meshes to `max_faces` (fast-simplification) and downsamples
    textures to `max_texture_size`; a mesh whose appearance decimation would drop is still refused.
    """

    max_faces: int = 1_000_000
    max_texture_size: int = 8192
    max_file_mb: float = 512.0
    on_exceed: str = "refuse"  # or "simplify"
    # Checked from the glTF header before anything is parsed, whatever `on_exceed` says: a small
    # file can name one big image many times, or one mesh in many instances.
    max_texture_pixels: int = 8192 * 8192  # decoded base colour pixels, all textures of the asset together
    max_images: int = 256
    max_instanced_faces: int = 4_000_000  # faces once every instance is expanded

    def __post_init__(self):
        if self.on_exceed not in ("refuse", "simplify"):
            raise ValueError(f"limits.on_exceed must be 'refuse' or 'simplify', got {self.on_exceed!r}")
        for name in ("max_faces", "max_texture_size", "max_file_mb", "max_texture_pixels", "max_images", "max_instanced_faces"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"limits.{name} must be a positive number, got {value!r}")
        if self.max_faces < 4:
            raise ValueError(f"limits.max_faces must be at least 4, got {self.max_faces}")

    @property
    def max_file_bytes(self) -> int:
        return int(self.max_file_mb * 2**20)


def display_path(path) -> str:
    """A path as one printable line: undecodable bytes as \\xNN, control characters escaped."""
    try:
        raw = os.fsencode(path)
    except TypeError:
        return _printable(str(path))
    return _printable(raw.decode("utf-8", "backslashreplace"))


def _printable(text: str) -> str:
    text = text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _warn(path, problem: str) -> None:
    warnings.warn(MeshWarning(f"{display_path(path)}: {_printable(problem)}"), stacklevel=3)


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
            self.problems.append(f"{_printable(str(name))!r} {reason}")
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
        _warn(path, f"glTF JSON is not valid UTF-8 (byte 0x{raw[exc.start]:02x} at offset {exc.start}); invalid bytes in names were replaced")
        raw = None
    try:
        header = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise MeshError(path, f"cannot read mesh: glTF JSON is invalid ({_printable(str(exc))})") from None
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
        _warn(path, f"{problem}; the material is treated as untextured")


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
class _Loaded:
    scene: object  # trimesh.Scene
    header: dict | None  # the glTF JSON, for glTF/GLB input
    resolver: SafeResolver


def _load_trimesh(path: Path, limits: Limits, merging: bool = True) -> _Loaded:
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
        raise MeshError(path, f"cannot read mesh ({type(exc).__name__}: {_printable(msg)})") from None
    return _Loaded(scene, header, resolver)


def load_trimesh_scene(path, limits: Limits | None = None):
    """The file as a trimesh Scene, loaded under `limits` and the safe resolver (for scene-graph work)."""
    path = Path(os.fsdecode(path))
    loaded = _load_trimesh(path, limits or Limits(), merging=False)
    for problem in loaded.resolver.problems:
        _warn(path, f"referenced file {problem}; not loaded")
    return loaded.scene


# ---------------------------------------------------------------------------------------------
# loading


def _texture_array(image, path, label: str, limits: Limits) -> np.ndarray | None:
    """Decode a lazily opened texture within `limits`; None (with a warning) when its data is broken."""
    from PIL import Image

    if not hasattr(image, "convert"):
        array = np.asarray(image) if isinstance(image, np.ndarray) else None
        if array is None or array.ndim not in (2, 3) or array.dtype.kind not in "uif":
            _warn(path, f"{label} is not an image; the material is treated as untextured")
            return None
        image = Image.fromarray(np.clip(array, 0, 255).astype(np.uint8))
    width, height = image.size
    cap = limits.max_texture_size
    over = max(width, height) > cap
    if over and limits.on_exceed != "simplify":
        raise MeshError(path, f"{label} is {width}x{height}, over the cap of {cap} (limits.max_texture_size)")
    bomb = Image.MAX_IMAGE_PIXELS
    if over and bomb is not None and width * height > bomb:
        raise MeshError(path, f"{label} is {width}x{height}, too large to decode for downsampling ({width * height:,} pixels, over PIL's MAX_IMAGE_PIXELS of {bomb:,})")
    try:
        if over:
            image = image.copy()
            image.thumbnail((cap, cap), Image.Resampling.LANCZOS)
            _warn(path, f"{label} downsampled from {width}x{height} to {image.size[0]}x{image.size[1]} (limits.max_texture_size)")
        array = np.asarray(image.convert("RGBA"), np.uint8)
    except Exception as exc:  # PIL raises OSError, ValueError, SyntaxError... on broken image data
        _warn(path, f"{label} could not be decoded ({type(exc).__name__}: {exc}); the material is treated as untextured")
        return None
    return array


def _is_placeholder(mat) -> bool:
    """trimesh gives UVs without a (readable) material a 2x2 grey stand-in texture: that is no appearance."""
    from trimesh.visual.material import color_image

    image = getattr(mat, "image", None)
    if getattr(image, "size", None) != (2, 2) or not hasattr(image, "convert"):
        return False
    return np.array_equal(np.asarray(image.convert("RGBA")), np.asarray(color_image()))


_UNDECODED = object()  # in `seen`: an image trimesh delivered that no material with UVs has decoded yet


def _material_from_visual(visual, path="<mesh>", limits: Limits | None = None, seen: dict | None = None) -> tuple[Material, np.ndarray | None]:
    """Material and per-vertex UVs of one trimesh TextureVisuals.

    `seen` maps the ids of the images trimesh delivered to their decoded arrays, so the caller can
    tell which ones it lost, and an image shown by many instances or materials is decoded once.
    """
    import trimesh

    mat = visual.material
    uv = None if visual.uv is None else np.asarray(visual.uv, np.float32)
    image = None
    factor = np.ones(4, np.float32)
    if isinstance(mat, trimesh.visual.material.PBRMaterial):
        image = mat.baseColorTexture
        if mat.baseColorFactor is not None:
            factor = np.asarray(mat.baseColorFactor, np.float32).reshape(-1)[:4] / 255.0
            if factor.size == 3:
                factor = np.append(factor, 1.0).astype(np.float32)
    elif mat is not None and not _is_placeholder(mat):
        image = getattr(mat, "image", None)
        diffuse = getattr(mat, "diffuse", None)
        if image is None and diffuse is not None:
            factor = np.asarray(diffuse, np.float32).reshape(-1)[:4] / 255.0
    name = str(getattr(mat, "name", "") or "")
    seen = {} if seen is None else seen
    if image is not None:
        seen.setdefault(id(image), _UNDECODED)
    if image is not None and uv is not None:
        if seen[id(image)] is _UNDECODED:
            label = f"texture of material {_printable(name)!r}" if name else "base colour texture"
            seen[id(image)] = _texture_array(image, path, label, limits or Limits())
        image = seen[id(image)]
    else:
        image = None
    return Material(image=image, factor=factor, name=name), uv


def _piece_from_trimesh(geom, path="<mesh>", limits: Limits | None = None, seen: dict | None = None) -> tuple[Mesh, str]:
    """Convert one trimesh.Trimesh into a Mesh and the name of its appearance kind."""
    visual = geom.visual
    kind = getattr(visual, "kind", None)
    verts = np.asarray(geom.vertices, np.float64)
    faces = np.asarray(geom.faces, np.int64)
    if kind == "texture":
        mat, uv = _material_from_visual(visual, path, limits, seen)
        if uv is not None and uv.shape != (len(verts), 2):
            _warn(path, f"UVs of shape {uv.shape} do not match {len(verts)} vertices; the material is treated as untextured")
            uv, mat.image = None, None
        colors = None
        return Mesh(verts, faces, uv=uv, colors=colors, materials=[mat]), (
            "texture" if mat.image is not None else "factor"
        )
    if kind == "vertex":
        colors = np.asarray(visual.vertex_colors, np.float32)[:, :4] / 255.0
        return Mesh(verts, faces, colors=colors), "vertex"
    if kind == "face":
        fc = np.asarray(visual.face_colors, np.float32)[:, :4] / 255.0
        # Face colours become vertex colours on unshared corners, which keeps them exact.
        verts = verts[faces.reshape(-1)]
        colors = np.repeat(fc, 3, axis=0)
        faces = np.arange(len(verts)).reshape(-1, 3)
        return Mesh(verts, faces, colors=colors), "vertex"
    return Mesh(verts, faces), "none"


def merge(pieces: list[Mesh]) -> Mesh:
    """Concatenate meshes into one, keeping every piece's materials, UVs and vertex colours.

    Materials that are the same (one decoded image, factor and name) become one, so the instances
    of a mesh do not each bring their own copy into the merged mesh and every file written from it.
    """
    if len(pieces) == 1:
        return pieces[0]
    any_uv = any(p.uv is not None for p in pieces)
    any_col = any(p.colors is not None for p in pieces)
    verts, faces, uvs, cols, fmat, mats = [], [], [], [], [], []
    index: dict[tuple, int] = {}
    offset = 0
    for p in pieces:
        verts.append(p.vertices)
        faces.append(p.faces + offset)
        if any_uv:
            uvs.append(p.uv if p.uv is not None else np.zeros((len(p.vertices), 2), np.float32))
        if any_col:
            cols.append(p.colors if p.colors is not None else np.ones((len(p.vertices), 4), np.float32))
        remap = []
        for m in p.materials:
            key = (id(m.image), np.asarray(m.factor, np.float32).tobytes(), m.name)
            if key not in index:
                index[key] = len(mats)
                mats.append(m)
            remap.append(index[key])
        fmat.append(np.asarray(remap, np.int32)[p.face_material])
        offset += len(p.vertices)
    return Mesh(
        np.concatenate(verts),
        np.concatenate(faces),
        np.concatenate(uvs).astype(np.float32) if any_uv else None,
        np.concatenate(cols).astype(np.float32) if any_col else None,
        np.concatenate(fmat).astype(np.int32),
        mats,
    )


def _check_geometry(path, geom, name) -> None:
    """Refuse what no stage can use: positions that are not 3D, faces that are not triangles or point nowhere."""
    vertices, faces = np.asarray(geom.vertices), np.asarray(geom.faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(path, f"cannot read mesh: {_printable(str(name))!r} has positions of shape {vertices.shape} and faces of shape {faces.shape}")
    if faces.dtype.kind not in "iu":
        raise MeshError(path, f"cannot read mesh: {_printable(str(name))!r} has face indices of type {faces.dtype}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(geom.vertices)):
        bad = int(faces.max()) if faces.max() >= len(geom.vertices) else int(faces.min())
        raise MeshError(path, f"face indices out of range in {_printable(str(name))!r}: index {bad} with {len(geom.vertices)} vertices")


def load_mesh(path, limits: Limits | None = None) -> Mesh:
    """Load GLB/glTF, OBJ (+MTL, textures), PLY or OFF as one mesh in the file's world frame.

    Scene node transforms are applied; every piece keeps its own appearance. Raises MeshError
    with a one-line message on unreadable or hostile input and on input over `limits`; what
    loads only in part (a texture missing or refused, a name repaired) gives a MeshWarning.
    """
    import trimesh

    limits = limits or Limits()
    path = Path(os.fsdecode(path))
    loaded = _load_trimesh(path, limits)
    scene = loaded.scene
    instances = []
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry[geom_name]
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces) > 0:
            instances.append((transform, geom_name, geom))
    if not instances:
        raise MeshError(path, "contains no triangles (no faces, only points, lines or empty primitives)")
    for name in dict.fromkeys(n for _, n, _ in instances):
        _check_geometry(path, scene.geometry[name], name)
    total = sum(len(geom.faces) for _, _, geom in instances)
    over = f"has {total:,} faces, over the cap of {limits.max_faces:,} (limits.max_faces)"
    if total > limits.max_faces and limits.on_exceed != "simplify":
        raise MeshError(path, over)

    seen: dict = {}
    pieces = []
    for transform, _, geom in instances:
        try:
            piece, _ = _piece_from_trimesh(geom, path, limits, seen)
        except MeshError:
            raise
        except (ValueError, IndexError, TypeError, AttributeError) as exc:  # trimesh passes odd glTF values on as-is
            raise MeshError(path, f"cannot read mesh ({type(exc).__name__}: {_printable(str(exc).splitlines()[0] if str(exc) else '')})") from None
        piece.vertices = trimesh.transform_points(piece.vertices, transform)
        if np.linalg.det(transform[:3, :3]) < 0:
            piece.faces = piece.faces[:, ::-1].copy()
        pieces.append(piece)
    mesh = merge(pieces)
    _report_lost_textures(path, loaded, seen)
    if not np.all(np.isfinite(mesh.vertices)):
        bad = int((~np.isfinite(mesh.vertices)).any(axis=1).sum())
        raise MeshError(path, f"{bad} vertices have NaN or infinite coordinates")
    if total > limits.max_faces:
        mesh = _decimate(path, mesh, limits, over)
    return mesh


def _report_lost_textures(path, loaded: _Loaded, seen: dict) -> None:
    """Warn once about base colour textures trimesh left out and files the resolver refused."""
    problems = loaded.resolver.problems
    expected = len(base_colour_images(loaded.header)) if loaded.header is not None else 0
    lost = max(0, expected - len(seen))
    if lost:
        why = "; ".join(f"referenced file {p}" for p in problems) or "image data could not be decoded"
        _warn(path, f"{lost} of {expected} base colour textures not loaded ({why}); their materials are treated as untextured")
    elif problems:
        _warn(path, f"referenced file {'; '.join(problems)}; not loaded")


def _decimate(path, mesh: Mesh, limits: Limits, over: str) -> Mesh:
    """on_exceed="simplify": decimate geometry-only meshes to the cap; refuse where appearance would be lost."""
    from .mesh import simplify

    if mesh.has_appearance:
        what = "UV texture" if mesh.has_texture else "vertex colours" if mesh.colors is not None else "material colours"
        raise MeshError(path, f"{over}; decimating it would drop its {what}, so it is refused (decimate it beforehand or raise the cap)")
    out = simplify(mesh, limits.max_faces)
    _warn(path, f"{over}; decimated to {len(out.faces):,} faces")
    return out


# ---------------------------------------------------------------------------------------------
# writing


def to_trimesh_scene(mesh: Mesh):
    """A trimesh Scene with one geometry per material, ready for GLB export.

    Textures use a PBR material with the stored factor, never SimpleMaterial, whose default
    40 % grey diffuse would darken them.
    """
    import trimesh
    from PIL import Image

    scene = trimesh.Scene()
    for mi, mat in enumerate(mesh.materials):
        sel = np.flatnonzero(mesh.face_material == mi)
        if sel.size == 0:
            continue
        used, inverse = np.unique(mesh.faces[sel].reshape(-1), return_inverse=True)
        faces = inverse.reshape(-1, 3)
        verts = mesh.vertices[used]
        if mat.image is not None and mesh.uv is not None:
            pbr = trimesh.visual.material.PBRMaterial(
                baseColorTexture=Image.fromarray(mat.image),
                baseColorFactor=np.round(mat.factor * 255).astype(np.uint8),
                metallicFactor=0.0,
                roughnessFactor=1.0,
                name=mat.name or f"material_{mi}",
            )
            visual = trimesh.visual.TextureVisuals(uv=mesh.uv[used], material=pbr)
        elif mesh.colors is not None:
            visual = trimesh.visual.ColorVisuals(
                vertex_colors=np.clip(np.round(mesh.colors[used] * mesh_factor(mat) * 255), 0, 255).astype(np.uint8)
            )
        else:
            pbr = trimesh.visual.material.PBRMaterial(
                baseColorFactor=np.round(mat.factor * 255).astype(np.uint8),
                metallicFactor=0.0,
                roughnessFactor=1.0,
                name=mat.name or f"material_{mi}",
            )
            # Keep the target's own UVs (TEXCOORD_0) so baking can use them instead of a new atlas.
            uv = None if mesh.uv is None else mesh.uv[used]
            visual = trimesh.visual.TextureVisuals(uv=uv, material=pbr)
        geom = trimesh.Trimesh(verts, faces, visual=visual, process=False)
        scene.add_geometry(geom, geom_name=f"part_{mi}", node_name=f"part_{mi}")
    return scene


def mesh_factor(mat: Material) -> np.ndarray:
    return np.asarray(mat.factor, np.float32).reshape(1, 4)


def glb_bytes(mesh: Mesh) -> bytes:
    return to_trimesh_scene(mesh).export(file_type="glb")


def save_glb(mesh: Mesh, path) -> None:
    """Write `mesh` as GLB atomically."""
    write_bytes_atomic(path, glb_bytes(mesh))
