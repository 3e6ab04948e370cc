"""Screenshot a run's report (RUN_DIR/results/report/index.html) in headless Chromium, for the README.

    python scripts/screenshot_report.py [RUN_DIR] [--out docs/report.png] [--section 1] [--width 1180] [--height 1000]

RUN_DIR is a folder a demo run finished in (default: the checkout root, after `snakemake --cores 2`).
Chromium is started as tests/test_clients.py starts it (Debian's chromium and chromium-driver through
selenium, headless, WebGL on SwiftShader, nothing fetched), the page is opened from file://, every
`<model-viewer>` of the chosen section (default: the first category) is scrolled into view until it
reports `data-state="loaded"`, and the window is shot with that section at its top. The PNG is written
atomically (a temporary file beside it, then renamed), cut under the last row of viewers that fits the window
and palette-quantized to stay small.
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # run from a checkout as `python scripts/...`

from tritex.report.browser import chromium, missing_tools, wait_loaded  # noqa: E402
from tritex.runtime.atomic import write_bytes_atomic  # noqa: E402


def _small_png(png: bytes, colours: int, bottom: int | None = None) -> bytes:
    """The screenshot, cut at `bottom` pixels, as a palette PNG (far smaller than Chromium's RGBA one)."""
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    if bottom and bottom < image.height:
        image = image.crop((0, 0, image.width, bottom))
    out = io.BytesIO()
    image.quantize(colors=colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(out, "PNG", optimize=True)
    return out.getvalue()


def screenshot(index: Path, out: Path, section: int = 1, width: int = 1180, height: int = 1000, colours: int = 256) -> Path:
    missing = missing_tools()
    if missing:
        raise SystemExit(f"screenshot_report: {', '.join(missing)} missing: scripts/setup.sh installs Debian's chromium and chromium-driver")
    with chromium("--hide-scrollbars", f"--window-size={width},{height}") as driver:
        driver.set_window_size(width, height)
        driver.get(index.as_uri())
        sections = driver.find_elements("css selector", "section")
        if not sections:
            raise SystemExit(f"screenshot_report: {index}: no section to show")
        target = sections[min(section, len(sections) - 1)]
        viewers = target.find_elements("css selector", "model-viewer")
        # Each viewer gets its model only near the screen: bring every one of the section into view first.
        for viewer in viewers:
            driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", viewer)
            state = wait_loaded(driver, viewer)
            if state != "loaded":
                print(f"screenshot_report: a viewer ended {state!r}: {viewer.get_attribute('data-payload')}", file=sys.stderr)
        driver.execute_script("arguments[0].scrollIntoView({block: 'start'}); window.scrollBy(0, -12)", target)
        time.sleep(1)
        for viewer in viewers:  # those back in view after the scroll load again
            if viewer.is_displayed() and driver.execute_script(
                    "const r = arguments[0].getBoundingClientRect(); return r.bottom > 0 && r.top < innerHeight", viewer):
                wait_loaded(driver, viewer)
        time.sleep(2)  # let the last frames draw
        png = driver.get_screenshot_as_png()
        # Cut the picture under the last row of viewers of the section that is whole on the screen.
        bottom = driver.execute_script(
            "const rows = Array.from(arguments[0].querySelectorAll('.viewers'), r => r.getBoundingClientRect())"
            ".filter(r => r.top >= 0 && r.bottom <= innerHeight); "
            "return rows.length ? Math.ceil(rows[rows.length - 1].bottom * devicePixelRatio) + 8 : null", target)
    write_bytes_atomic(out, _small_png(png, colours, bottom))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", nargs="?", default=str(REPO), help="folder of a finished run (default: the checkout root)")
    p.add_argument("--out", default="docs/report.png", help="PNG to write (default: docs/report.png)")
    p.add_argument("--section", type=int, default=1, help="which <section> to show at the top: 0 scenes, 1 the first category (default)")
    p.add_argument("--width", type=int, default=1180)
    p.add_argument("--height", type=int, default=1000)
    p.add_argument("--colours", type=int, default=256, help="palette size of the PNG (default 256)")
    a = p.parse_args(argv)
    index = Path(a.run_dir).resolve() / "results" / "report" / "index.html"
    if not index.is_file():
        print(f"screenshot_report: {index}: no report; run the workflow there first (snakemake --cores 2)", file=sys.stderr)
        return 1
    out = screenshot(index, Path(a.out), a.section, a.width, a.height, a.colours)
    print(f"screenshot_report: {out} ({out.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
