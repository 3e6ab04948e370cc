"""Pictures of every mesh's body parts (resources/meshes/parts.yaml), to check the rules by eye.

Each mesh is normalized to its canonical frame as bench_keypoints prepares it (the rotation of
resources/meshes/keypoints.yaml), its faces labelled by `tritex.eval.parts`, and drawn from the side,
the front and above with one colour per part (scripts/keypoints.py's renderer).

Writes docs/parts/<category>.png. Run: .venv/bin/python scripts/parts.py [--categories fish ...]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

from keypoints import MESHES, VIEWS, draw_view  # noqa: E402


def picture(category: str, meshes: dict, out: Path) -> None:
    """Rows of meshes, three views each, faces coloured by part, a legend of the category's parts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from tritex.eval.parts import CATEGORY_PARTS

    parts = CATEGORY_PARTS[category]
    palette = {p: plt.get_cmap("tab10")(i % 10)[:3] for i, p in enumerate(parts)}
    names = sorted(meshes)
    fig, axes = plt.subplots(len(names), 3, figsize=(10, 3.1 * len(names) + 0.4))
    for row, name in enumerate(names):
        mesh, labels, label_names = meshes[name]
        colours = np.array([palette[label_names[i]] for i in labels])
        for col, view in enumerate(VIEWS):
            draw_view(axes[row, col], mesh, view, colours)
            axes[row, col].set_title(f"{name}: {view[0]}" if col == 0 else view[0], fontsize=7)
    fig.legend(handles=[Patch(color=palette[p], label=p) for p in parts], loc="upper center", ncol=len(parts), fontsize=7)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.4 / (3.1 * len(names) + 0.4)))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)


def main() -> None:
    import yaml

    from tritex.eval.parts import mesh_labels
    from tritex.geometry.stages import normalize

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--categories", nargs="+", help="only these categories (default: all)")
    a = p.parse_args()
    entries = yaml.safe_load((MESHES / "keypoints.yaml").read_text())
    by_category: dict[str, dict] = {}
    for name, e in sorted(entries.items()):
        if a.categories and e["category"] not in a.categories:
            continue
        mesh = normalize(MESHES / e["file"], (0.0, float(e["rotate_y"]), 0.0)).mesh
        labels, names = mesh_labels(MESHES / "parts.yaml", name, e["category"], mesh.vertices, mesh.faces)
        by_category.setdefault(e["category"], {})[name] = (mesh, labels, names)
        counts = np.bincount(labels, minlength=len(names))
        print(f"{name}: " + ", ".join(f"{n} {c}" for n, c in zip(names, counts)))
    for category, meshes in by_category.items():
        picture(category, meshes, REPO / "docs" / "parts" / f"{category}.png")
        print(f"-> docs/parts/{category}.png")


if __name__ == "__main__":
    main()
