"""Report pictures (feature PCA figure, turntables, scene views) and the static HTML gallery."""

import shutil
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from tritex.features import FeatureConfig, feature_attrs
from tritex.features.store import write_features
from tritex.runtime.errors import MeshError
from tritex.geometry.mesh_io import load_mesh
from tritex.report.gallery import (
    asset_sheet,
    build_gallery,
    feature_picture,
    framed_views,
    scene_views,
    turntable,
)

from conftest import shared_mesh

WHITE = 250  # preview background is pure white; anything darker in some channel is the mesh


def _foreground(image: np.ndarray) -> np.ndarray:
    return (image < WHITE).any(axis=2)


@pytest.fixture(scope="module")
def fish3_path():
    return shared_mesh("fish/quaternius_fish3.glb")


def test_framed_views_keep_every_vertex_inside(fish3_path):
    v = load_mesh(fish3_path).vertices * 7.0 + np.array([3.0, -2.0, 5.0])  # any frame, any scale
    cams = framed_views(v, [(20, 0), (20, 90), (60, 200)], 96, 64)
    distances = {round(float(np.linalg.norm(c.position - c.target)), 9) for c in cams}
    assert len(distances) == 1  # one distance for all views, so sizes compare
    for cam in cams:
        px, depth = cam.project(v)
        assert (depth > 0).all()
        assert (px[:, 0] >= 0).all() and (px[:, 0] <= 96).all()
        assert (px[:, 1] >= 0).all() and (px[:, 1] <= 64).all()
    # The tightest view is filled: the object spans most of one image axis there.
    spans = []
    for cam in cams:
        px, _ = cam.project(v)
        spans.append(max(np.ptp(px[:, 0]) / 96, np.ptp(px[:, 1]) / 64))
    assert max(spans) > 0.65


def test_feature_picture_shows_pca_colours_on_the_mesh(tmp_path, fish3_path):
    mesh = load_mesh(fish3_path)
    v = mesh.vertices
    rng = np.random.default_rng(0)
    # Features that vary along the fish: coordinates mixed into 12 dims plus a little noise.
    coords = (v - v.mean(0)) / np.ptp(v, axis=0).max()
    features = np.concatenate([coords @ rng.normal(size=(3, 12)), 0.01 * rng.normal(size=(len(v), 4))], axis=1)
    h5 = tmp_path / "fish3.h5"
    write_features(h5, features, v, mesh.faces, feature_attrs(FeatureConfig()))

    out = tmp_path / "pics" / "fish3_pca.png"
    returned = feature_picture(h5, out, size=96)
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (96, 3 * 96, 3)
    assert np.array_equal(image, returned)
    assert not list(out.parent.glob(".*"))  # no temporary file left beside it
    for k in range(3):
        tile = image[:, 96 * k : 96 * (k + 1)]
        fg = _foreground(tile)
        assert fg.mean() > 0.03, f"view {k} is blank"
        assert not fg[0].any() and not fg[-1].any()  # framed with a margin
    # Colours vary across the mesh: along the fish (side view) the hues differ by a lot.
    side = image[:, 96:192].astype(float)
    fg = _foreground(side)
    colours = side[fg]
    assert colours.std(axis=0).max() > 20
    cols = np.nonzero(fg)[1]
    front_half = side[fg & (np.arange(96)[None, :] < np.median(cols))].mean(0)
    back_half = side[fg & (np.arange(96)[None, :] >= np.median(cols))].mean(0)
    assert np.abs(front_half - back_half).max() > 15


def test_feature_picture_rejects_a_missing_file(tmp_path):
    with pytest.raises(MeshError, match="missing.h5"):
        feature_picture(tmp_path / "missing.h5", tmp_path / "x.png", size=32)


def test_asset_sheet_is_a_four_view_turntable_of_a_real_mesh(tmp_path, fish3_path):
    out = tmp_path / "fish3.png"
    size = 64
    returned = asset_sheet(fish3_path, out, size=size)
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (size, 4 * size, 3)
    assert np.array_equal(image, returned)
    tiles = [image[:, size * k : size * (k + 1)] for k in range(4)]
    areas = [_foreground(t).mean() for t in tiles]
    assert min(areas) > 0.01
    # Azimuth 0 looks at the fish's nose (+Z), 90 at its flank: the flank covers far more.
    assert areas[1] > 2 * areas[0] and areas[3] > 2 * areas[2]
    # Left and right flanks are mirror images of each other.
    assert abs(areas[1] - areas[3]) < 0.2 * areas[1]
    # The clownfish's vertex colours come through (orange: red well above blue).
    flank = tiles[1][_foreground(tiles[1])].astype(float)
    assert ((flank[:, 0] - flank[:, 2]) > 60).mean() > 0.2


def test_turntable_view_count_and_labels(fish3_path):
    mesh = load_mesh(fish3_path)
    plain = turntable(mesh, size=48, views=3)
    labelled = turntable(mesh, size=48, views=3, labels=True)
    assert plain.shape == labelled.shape == (48, 144, 3)
    assert not np.array_equal(plain, labelled)
    with pytest.raises(ValueError, match="views"):
        turntable(mesh, size=48, views=0)


def test_asset_sheet_rejects_a_broken_file(tmp_path):
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"not a glb")
    with pytest.raises(MeshError, match="broken.glb"):
        asset_sheet(bad, tmp_path / "out.png", size=32)
    assert not (tmp_path / "out.png").exists()


def _two_node_scene(path: Path) -> None:
    """A red box and a blue sphere, each at the origin in its own geometry, placed 3 units to the
    left and right by their node transforms."""
    scene = trimesh.Scene()
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    box.visual.face_colors = [220, 20, 20, 255]
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.6)
    ball.visual.face_colors = [20, 20, 220, 255]
    scene.add_geometry(box, node_name="left", geom_name="box", transform=trimesh.transformations.translation_matrix([-3, 0, 0]))
    scene.add_geometry(ball, node_name="right", geom_name="ball", transform=trimesh.transformations.translation_matrix([3, 0, 0]))
    path.write_bytes(scene.export(file_type="glb"))


def test_scene_views_keeps_node_transforms(tmp_path):
    glb = tmp_path / "scene.glb"
    _two_node_scene(glb)
    out = tmp_path / "scene.png"
    size = 96
    returned = scene_views(glb, out, size=size)
    image = np.asarray(Image.open(out).convert("RGB"))
    assert image.shape == (size, 2 * size, 3)
    assert np.array_equal(image, returned)
    for k in range(2):
        tile = image[:, size * k : size * (k + 1)].astype(int)
        red = (tile[..., 0] - tile[..., 2]) > 60
        blue = (tile[..., 2] - tile[..., 0]) > 60
        assert red.sum() > 20 and blue.sum() > 20, f"view {k} misses a part"
        # The parts sit 6 units apart: their blobs are far apart in the picture, not stacked.
        gap = abs(np.nonzero(red)[1].mean() - np.nonzero(blue)[1].mean())
        assert gap > size / 4
    # The second view looks from the back: left and right swap.
    front, back = image[:, :size].astype(int), image[:, size:].astype(int)
    side = [np.nonzero((t[..., 0] - t[..., 2]) > 60)[1].mean() < np.nonzero((t[..., 2] - t[..., 0]) > 60)[1].mean() for t in (front, back)]
    assert side[0] != side[1]


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.srcs, self.hrefs, self.tags = [], [], []

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = dict(attrs)
        if tag == "img":
            self.srcs.append(a["src"])
        if tag in ("a", "link") and "href" in a:
            self.hrefs.append(a["href"])


def _png(path: Path, colour) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.full((8, 12, 3), colour, np.uint8)).save(path)
    return path


def test_build_gallery_is_relative_escaped_and_movable(tmp_path, monkeypatch):
    src = tmp_path / "src"
    a = _png(src / "fish" / "sheet.png", 10)
    b = _png(src / "other" / "sheet.png", 200)  # same file name, other folder: must not collide
    c = _png(src / "odd name & <x>.png", 90)
    monkeypatch.chdir(tmp_path)
    sections = [
        {
            "title": "<b>x</b>",
            "text": "source & targets\n\nsecond paragraph <i>",
            "images": [{"path": str(a), "caption": "source <b>x</b>"}, {"path": b}, {"path": "src/odd name & <x>.png", "caption": "rel"}],
        },
        {
            "title": "Metrics",
            "table": [{"pair": "a<b", "psnr": 21.83456, "steps": 1800}, {"pair": "c", "sifid": 0.2, "psnr": None}],
        },
    ]
    out = tmp_path / "results" / "report"
    index = build_gallery(out, sections)
    assert index == out / "index.html"
    page = index.read_text(encoding="utf-8")

    refs = _Refs()
    refs.feed(page)
    assert len(refs.srcs) == 3 and len(set(refs.srcs)) == 3
    for ref in refs.srcs + refs.hrefs:
        if ref.startswith("#"):
            continue
        assert not ref.startswith("/") and ":" not in ref, ref
        assert (out / ref).is_file(), ref
    copied = [np.asarray(Image.open(out / s)) for s in refs.srcs]
    assert [int(im[0, 0, 0]) for im in copied] == [10, 200, 90]  # each image is its own file

    # Text is escaped everywhere; the odd markup never becomes a tag.
    assert "<b>x</b>" not in page and "&lt;b&gt;x&lt;/b&gt;" in page
    assert "second paragraph &lt;i&gt;" in page and "source &amp; targets" in page
    assert "b" not in refs.tags and "i" not in refs.tags
    assert "script" not in refs.tags and "http" not in page
    # The table: union of columns in first-seen order, numbers formatted, empty cells blank.
    assert "<th>pair</th><th>psnr</th><th>steps</th><th>sifid</th>" in page
    assert "<td>a&lt;b</td>" in page and ">21.83<" in page and ">1800<" in page and ">0.2<" in page
    assert refs.tags.count("tr") == 3 and refs.tags.count("td") == 8

    # Move the results elsewhere and delete the sources: the gallery still resolves.
    moved = tmp_path / "elsewhere"
    shutil.move(str(out), str(moved))
    shutil.rmtree(src)
    for ref in refs.srcs:
        assert (moved / ref).is_file()

    # Rebuilding in place with the copies as sources works (no self-copy error).
    again = build_gallery(moved, [{"title": "t", "images": [{"path": moved / refs.srcs[0]}]}])
    assert again.is_file()


def test_build_gallery_rejects_bad_sections(tmp_path):
    with pytest.raises(MeshError, match="nope.png"):
        build_gallery(tmp_path, [{"title": "t", "images": [{"path": tmp_path / "nope.png"}]}])
    with pytest.raises(ValueError, match="unknown keys"):
        build_gallery(tmp_path, [{"title": "t", "imgs": []}])
    with pytest.raises(ValueError, match="title"):
        build_gallery(tmp_path, [{"text": "no title"}])
    with pytest.raises(ValueError, match="table"):
        build_gallery(tmp_path, [{"title": "t", "table": ["row"]}])
    assert not (tmp_path / "index.html").exists()


class _Viewers(HTMLParser):
    """Rows of the gallery: each row's model-viewer attributes, picture classes and score rows."""

    def __init__(self):
        super().__init__()
        self.rows, self.checkboxes, self.scripts = [], [], []
        self._in_scores = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "div" and a.get("class") == "row":
            self.rows.append({"viewers": [], "pictures": [], "scores": []})
        elif tag == "model-viewer":
            self.rows[-1]["viewers"].append(a)
        elif tag == "figure" and (a.get("class") or "").startswith("pic "):
            self.rows[-1]["pictures"].append(a["class"].split()[1].removeprefix("pic-"))
        elif tag == "table" and a.get("class") == "scores":
            self._in_scores = True
        elif tag == "tr" and self._in_scores:
            self.rows[-1]["scores"].append([])
        elif tag == "input":
            self.checkboxes.append(a["id"])
        elif tag == "script":
            self.scripts.append(a["src"])

    def handle_endtag(self, tag):
        if tag == "table":
            self._in_scores = False

    def handle_data(self, data):
        if self._in_scores and self.rows[-1]["scores"] and data.strip():
            self.rows[-1]["scores"][-1].append(data.strip())


def _payload_bytes(js: Path) -> tuple[str, bytes]:
    import base64
    import re

    m = re.fullmatch(r'tritexModel\("([^"]+)", "([A-Za-z0-9+/=]+)"\);\n', js.read_text())
    assert m, js
    return m.group(1), base64.b64decode(m.group(2))


def test_gallery_rows_show_every_method_scores_and_toggles(tmp_path, monkeypatch):
    """The layout the workflow writes with `transfer.compare` and the fmap correspondence pictures
    (made up here: this branch's workflow runs one method)."""
    from conftest import DEMO

    from tritex.report.viewer import standalone_page

    monkeypatch.chdir(tmp_path)
    source = DEMO / "fish" / "blub.glb"
    methods = ("network", "nn", "fmap")
    glbs = {}
    for t, mesh in (("shark", "shark.glb"), ("clownfish", "clownfish.glb")):
        for m in methods:
            glbs[t, m] = tmp_path / "results" / ("transfer" if m == "network" else f"compare/{m}") / "fish" / "blub" / f"{t}.glb"
            glbs[t, m].parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(DEMO / "fish" / mesh, glbs[t, m])

    def pictures(t):
        return [
            {"path": _png(tmp_path / "sheets" / f"{t}.png", 30), "caption": f"blub -> {t}", "toggle": "static"},
            {"path": _png(tmp_path / "maps" / f"{t}.png", 60), "caption": "correspondence", "toggle": "map"},
            {"path": _png(tmp_path / "features" / f"{t}.png", 90), "caption": f"{t}: feature PCA", "toggle": "pca"},
        ]

    rows = [
        {"label": f"blub -> {t}", "pair": ["fish", "blub", t],
         "models": [{"path": str(source), "caption": "source blub"}]
         + [{"path": str(glbs[t, m]), "caption": f"{t} ({m})", "method": m} for m in methods],
         "pictures": pictures(t)}
        for t in ("shark", "clownfish")
    ]
    metrics = [{"category": "fish", "source": "blub", "target": "shark", "method": m, "psnr": str(20 + i), "ssim": "0.812345"}
               for i, m in enumerate(methods)]
    metrics.append({"category": "fish", "source": "blub", "target": "clownfish", "method": "network", "psnr": "nan", "ssim": ""})
    out = tmp_path / "results" / "report"
    index = build_gallery(out, [{"title": "Category fish", "rows": rows, "images": []}], metrics=metrics)
    page = index.read_text()
    parsed = _Viewers()
    parsed.feed(page)

    assert parsed.scripts == ["js/model-viewer-umd.min.js", "js/gallery.js"]
    assert all((out / s).stat().st_size > 1000 for s in parsed.scripts)
    assert "customElements.define" in (out / "js" / "model-viewer-umd.min.js").read_text()
    assert parsed.checkboxes == ["t0-static", "t0-map", "t0-pca"]
    for kind in ("static", "map", "pca"):
        assert f"#s0:has(#t0-{kind}:checked) .pic-{kind} {{ display: block; }}" in page

    shark, clown = parsed.rows
    assert [v["alt"] for v in shark["viewers"]] == ["source blub", "shark (network)", "shark (nn)", "shark (fmap)"]
    assert shark["pictures"] == ["static", "map", "pca"]
    # Every viewer's payload decodes to the very GLB it stands for; the shared source is written once.
    expected = [source] + [glbs["shark", m] for m in methods]
    for viewer, glb in zip(shark["viewers"], expected):
        key, data = _payload_bytes(out / viewer["data-payload"])
        assert key == viewer["data-model"] and data == glb.read_bytes()
        assert "src" not in viewer  # lazy: the page gives it its model when it scrolls into view
    assert shark["viewers"][0]["data-model"] == clown["viewers"][0]["data-model"]
    assert len(list((out / "models").glob("*.js"))) == 1 + 2 * len(methods)
    # Each row carries its own pair's scores, one line per method.
    assert shark["scores"] == [["method", "psnr", "ssim"], ["network", "20", "0.8123"], ["nn", "21", "0.8123"], ["fmap", "22", "0.8123"]]
    assert clown["scores"] == [["method", "psnr", "ssim"], ["network", "nan"]]

    # The single-file page for `snakemake --report` refers to nothing beside it.
    single = standalone_page(index, tmp_path / "single.html").read_text()
    assert 'src="img/' not in single and 'data-payload="models/' not in single and 'src="js/' not in single
    assert single.count('data-payload="data:text/javascript;base64,') == 2 * 4


def test_gallery_rejects_bad_rows(tmp_path):
    glb = tmp_path / "a.glb"
    glb.write_bytes(b"glTF")
    with pytest.raises(ValueError, match="unknown keys"):
        build_gallery(tmp_path, [{"title": "t", "rows": [{"label": "r", "modles": []}]}])
    with pytest.raises(ValueError, match="toggle"):
        build_gallery(tmp_path, [{"title": "t", "rows": [{"label": "r", "pictures": [{"path": "x.png", "toggle": "uv"}]}]}])
    with pytest.raises(ValueError, match="pair"):
        build_gallery(tmp_path, [{"title": "t", "rows": [{"label": "r", "pair": ["fish", "blub"]}]}])
    with pytest.raises(MeshError, match="missing.glb"):
        build_gallery(tmp_path, [{"title": "t", "rows": [{"label": "r", "models": [{"path": tmp_path / "missing.glb"}]}]}])
    assert not (tmp_path / "index.html").exists()
