"""The report and the GLBs as people open them: the gallery in headless Chromium (from file://, as a
person double-clicks it), and every GLB a run writes imported into Blender and rendered.

Both use one tiny workflow run (the helpers of test_workflow.py) made once for this module.
"""

import base64
import io
import json
import os
import shutil
import struct
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from selenium.webdriver import ActionChains

from conftest import REPO, run_snakemake
from test_workflow import TINY, tiny_project
from tritex.report.browser import chromium as browser_session
from tritex.report.browser import missing_tools, wait_loaded

# A workflow run and a browser: about 95 s on an idle Xeon, so these run with the slow tests.
pytestmark = pytest.mark.slow

BLENDER = shutil.which("blender")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    work = tmp_path_factory.mktemp("clients")
    tiny_project(work, targets=("shark", "pig"))
    run_snakemake(work, "--cores", "2", "--configfile", str(work / "config.yaml"))
    return work


# ---------------------------------------------------------------------------------------------
# the gallery in a real browser


def chromium(*extra_flags):
    """Headless Chromium (`tritex.report.browser`) in the report's window size; yields the driver."""
    missing = missing_tools()
    if missing:
        pytest.fail(f"{', '.join(missing)} missing: scripts/setup.sh installs Debian's chromium and chromium-driver")
    with browser_session("--window-size=1400,700", *extra_flags, browser_log=True) as driver:
        yield driver


@pytest.fixture(scope="module")
def browser():
    yield from chromium()


def _states(driver) -> list[str]:
    return driver.execute_script("return Array.from(document.querySelectorAll('model-viewer'), v => v.dataset.state || '')")


def _variance_inside(png: bytes) -> float:
    """Variance of the grey levels in the frame's inner part (border and background trimmed away)."""
    image = np.asarray(Image.open(io.BytesIO(png)).convert("L"), float)
    h, w = image.shape
    return float(image[h // 8 : -h // 8, w // 8 : -w // 8].var())


def test_gallery_in_chromium(run_dir, browser):
    t0 = time.time()
    index = run_dir / "results" / "report" / "index.html"
    page = index.read_text()
    assert "http://" not in page and "https://" not in page  # nothing from the network
    browser.get(index.as_uri())
    viewers = browser.find_elements("css selector", "model-viewer")
    # scenes: before + after; fish: two rows of source + the fmap result + the network result (compare)
    assert len(viewers) == 2 + 2 * 3
    assert browser.execute_script("return !!customElements.get('model-viewer')")

    # Lazy: the last row is far below the first screen and has not been given its model yet.
    time.sleep(2)
    assert _states(browser)[-1] == ""
    for viewer in viewers:
        browser.execute_script("arguments[0].scrollIntoView({block: 'center'})", viewer)
        assert wait_loaded(browser, viewer) == "loaded", viewer.get_attribute("data-payload")
    # Scrolled away again, the viewers at the top let their models go.
    browser.execute_script("window.scrollTo(0, document.body.scrollHeight)")
    time.sleep(1)
    top = viewers[0]
    assert top.get_attribute("data-state") == "idle"
    assert browser.execute_script("return arguments[0].src === null && !arguments[0].loaded", top)

    # Scores of the pair from metrics.csv sit beside its viewers.
    row = browser.find_elements("css selector", ".row")[1]
    assert "clownfish -> pig" in row.text or "clownfish -> shark" in row.text
    score_cells = row.find_elements("css selector", "table.scores td")
    assert score_cells and any(c.text.replace(".", "", 1).isdigit() for c in score_cells)

    # Turning one viewer turns the others of its row.
    fish_row = browser.find_elements("css selector", ".row")[1]
    first, second, third = fish_row.find_elements("css selector", "model-viewer")
    browser.execute_script("arguments[0].scrollIntoView({block: 'center'})", first)
    assert wait_loaded(browser, first) == wait_loaded(browser, second) == wait_loaded(browser, third) == "loaded"
    orbit = "return arguments[0].getCameraOrbit().theta"
    before = browser.execute_script(orbit, second)
    ActionChains(browser).move_to_element(first).click_and_hold().move_by_offset(120, 0).release().perform()
    time.sleep(1)
    after = browser.execute_script(orbit, second)
    assert abs(after - before) > 0.2
    assert abs(after - browser.execute_script(orbit, first)) < 1e-3
    assert abs(browser.execute_script(orbit, third) - after) < 1e-3

    # The feature-PCA toggle shows the hidden pictures, and only those.
    pca = fish_row.find_elements("css selector", ".pic-pca")
    assert pca and not any(p.is_displayed() for p in pca)
    fish_section = browser.find_element("css selector", "section:has(.pic-pca)")
    fish_section.find_element("xpath", ".//label[contains(., 'feature PCA')]").click()
    assert all(p.is_displayed() for p in pca)
    assert not any(p.is_displayed() for p in fish_row.find_elements("css selector", ".pic-static"))

    # A textured result is drawn: its viewer's pixels vary (a blank or failed canvas is flat).
    shot = second.screenshot_as_png
    assert _variance_inside(shot) > 50, "the result's viewer looks blank"

    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not errors, errors

    browser.set_window_size(1400, 1250)  # the category's two rows in one picture
    browser.execute_script("arguments[0].scrollIntoView({block: 'start'})", fish_section)
    time.sleep(1)
    for viewer in fish_section.find_elements("css selector", "model-viewer"):
        assert wait_loaded(browser, viewer) == "loaded"
    time.sleep(1)
    out = os.environ.get("TRITEX_GALLERY_SCREENSHOT")  # e.g. results/clients.png (docs/report.png: scripts/screenshot_report.py)
    if out:
        browser.save_screenshot(str(REPO / out))
    print(f"browser check: {time.time() - t0:.1f} s")


def test_gallery_without_webgl_shows_the_static_pictures(run_dir):
    for driver in chromium("--disable-webgl"):
        driver.get((run_dir / "results" / "report" / "index.html").as_uri())
        time.sleep(1)
        assert "static-only" in driver.find_element("css selector", "body").get_attribute("class")
        static = driver.find_elements("css selector", ".pic-static")
        assert static and all(p.is_displayed() for p in static)
        assert not any(p.is_displayed() for p in driver.find_elements("css selector", ".pic-pca"))


def test_standalone_gallery_for_snakemake_report(run_dir, browser):
    """gallery.html, the single-file page `snakemake --report` embeds, loads its viewers too."""
    page = run_dir / "results" / "report" / "gallery.html"
    text = page.read_text()
    assert 'src="img/' not in text and 'data-payload="models/' not in text and 'src="js/' not in text
    browser.get(page.as_uri())
    viewer = browser.find_elements("css selector", "model-viewer")[2]
    browser.execute_script("arguments[0].scrollIntoView({block: 'center'})", viewer)
    assert wait_loaded(browser, viewer) == "loaded"
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]

    run_snakemake(run_dir, "--report", str(run_dir / "report.html"), "--configfile", str(run_dir / "config.yaml"))
    # The report embeds the page itself (as a base64 data URI), not just its name.
    head = base64.b64encode(page.read_bytes()[:3000]).decode()
    assert head in (run_dir / "report.html").read_text()


def test_hundred_targets_load_only_what_is_in_view(run_dir, browser, tmp_path):
    """A category of 100 targets: viewers get their model only near the screen and let it go
    after, so the models held stay a screenful however long the page."""
    from tritex.report.gallery import build_gallery

    result = next((run_dir / "results" / "transfer").rglob("*.glb"))
    source = run_dir / "results" / "normalized" / "clownfish.glb"
    rows = []
    for k in range(100):
        copy = tmp_path / "targets" / f"t{k:03d}.glb"  # distinct files: no payload is shared
        copy.parent.mkdir(exist_ok=True)
        shutil.copy(result, copy)
        rows.append({"label": f"clownfish -> t{k:03d}", "models": [{"path": source}, {"path": copy}]})
    index = build_gallery(tmp_path / "report", [{"title": "Category many", "rows": rows}])
    browser.get(index.as_uri())
    held = "return Array.from(document.querySelectorAll('model-viewer')).filter(v => v.src || v.loaded).length"
    time.sleep(2)
    at_top = browser.execute_script(held)
    assert 2 <= at_top <= 12
    most = at_top
    for y in range(0, browser.execute_script("return document.body.scrollHeight"), 600):
        browser.execute_script("window.scrollTo(0, arguments[0])", y)
        time.sleep(0.1)
        most = max(most, browser.execute_script(held))
    assert most <= 16
    print(f"100 targets: {at_top} viewers hold a model at the top, at most {most} while scrolling")
    last = browser.find_elements("css selector", "model-viewer")[-1]
    assert wait_loaded(browser, last) == "loaded"
    assert browser.execute_script("return document.querySelectorAll('script[id^=payload-]').length") == 0
    assert not [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]


# ---------------------------------------------------------------------------------------------
# every GLB in Blender


def _gltf_nodes(glb: Path) -> dict:
    """Node name -> parent name (None for roots), read from the GLB's own JSON chunk."""
    data = glb.read_bytes()
    (length,) = struct.unpack("<I", data[12:16])
    nodes = json.loads(data[20 : 20 + length])["nodes"]
    parent = {c: nodes[i]["name"] for i, n in enumerate(nodes) for c in n.get("children", [])}
    return {n["name"]: parent.get(i) for i, n in enumerate(nodes)}


def test_every_glb_in_blender(run_dir, tmp_path):
    if BLENDER is None:
        pytest.fail("blender missing: scripts/setup.sh installs Debian's blender")
    t0 = time.time()
    res = run_dir / "results"
    glbs = sorted(res.rglob("*.glb"))
    results = sorted((res / "transfer").rglob("*.glb"))
    scene = res / "scenes" / "farm.glb"
    assert len(results) == 2 and scene in glbs
    out_json, out_png = tmp_path / "blender.json", tmp_path / "render.png"
    cmd = [BLENDER, "-b", "--factory-startup", "--python", str(REPO / "tests" / "blender_import.py"), "--",
           str(out_json), str(out_png), str(results[0]), *map(str, glbs)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0 and out_json.is_file(), proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Traceback" not in proc.stdout + proc.stderr, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = json.loads(out_json.read_text())
    assert sorted(report) == sorted(map(str, glbs))  # every GLB imported
    for path, objects in report.items():
        assert any(o["type"] == "MESH" and o["faces"] > 0 for o in objects), path

    bake = TINY["bake"]["size"]
    textured = {str(p): [o for o in report[str(p)] if o["type"] == "MESH"] for p in results}
    plan = json.loads((res / "scenes" / "farm" / "plan.json").read_text())
    stylized = {n for part in plan["parts"] for n in part["nodes"]}
    textured[str(scene)] = [o for o in report[str(scene)] if o["name"] in stylized]
    assert len(textured[str(scene)]) == len(stylized) > 0
    for path, meshes in textured.items():
        for mesh in meshes:
            assert mesh["uv_layers"] >= 1, (path, mesh)
            assert [m.get("base_color_from") for m in mesh["materials"]] == ["TEX_IMAGE"], (path, mesh)
            assert mesh["materials"][0]["image_size"] == [bake, bake], (path, mesh)

    # The stylized scene has the input's node names and hierarchy, and keeps them through Blender's importer.
    expected = _gltf_nodes(Path(plan["scene"]))
    assert len(expected) > 5 and _gltf_nodes(scene) == expected
    assert {o["name"]: o["parent"] for o in report[str(scene)]} == expected

    image = np.asarray(Image.open(out_png).convert("RGB"), float)
    background = image[0, 0]
    foreground = np.abs(image - background).max(axis=2) > 30
    assert foreground.mean() > 0.03, "the Cycles render of a result is blank"
    assert image[foreground].std(axis=0).max() > 3  # shaded, not a flat silhouette
    print(f"blender check: {time.time() - t0:.1f} s for {len(glbs)} GLBs")
