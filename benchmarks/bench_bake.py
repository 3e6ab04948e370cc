"""Bake time for a 20k-face mesh at 512^2 and 1024^2, per stage, printed as a markdown table.

Run: .venv/bin/python benchmarks/bench_bake.py
Stages: xatlas (atlas for a mesh without usable UVs), raster (texel rasterisation), query (the
colour field at the texel points; an analytic numpy field here, so the network's own cost is not
included), dilate (gutter passes + quantisation). `bake_texture` is the whole call end to end.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tritex.transfer.bake import bake_texture, dilate, query_colors, rasterize_uv, xatlas_uvs  # noqa: E402
from tritex.geometry.mesh_io import load_mesh  # noqa: E402
from tritex.geometry.mesh import Mesh  # noqa: E402
import reporting  # noqa: E402  (benchmarks/reporting.py, beside this script)

MESHES = Path(__file__).resolve().parents[1] / "resources" / "meshes"


def field(points):
    return (0.5 + 0.4 * np.sin(np.asarray(points) * np.array([7.0, 9.0, 11.0]))).astype(np.float32)


def bumpy_sphere() -> Mesh:
    """An icosphere (20,480 faces) with radial bumps, so xatlas has to cut real charts."""
    s = trimesh.creation.icosphere(subdivisions=5, radius=0.5)
    v = np.asarray(s.vertices)
    r = 1.0 + 0.15 * np.sin(6 * v[:, 0]) * np.sin(5 * v[:, 1]) * np.sin(4 * v[:, 2] + 1.0)
    return Mesh(v * r[:, None], np.asarray(s.faces))


def timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def stages(mesh: Mesh, size: int, own: bool) -> dict:
    row = {}
    if own:
        atlas, row["xatlas"] = mesh, 0.0
    else:
        atlas, row["xatlas"] = timed(xatlas_uvs, mesh, size, 4)
    raster, row["raster"] = timed(rasterize_uv, atlas.uv, atlas.faces, size)
    covered = raster["face"] >= 0
    points = np.einsum("nk,nkd->nd", raster["bary"][covered], atlas.vertices[atlas.faces[raster["face"][covered]]])
    colours, row["query"] = timed(query_colors, field, points)
    image = np.zeros((size, size, 3), np.float32)
    image[covered] = colours
    _, row["dilate"] = timed(dilate, image, covered, 4)
    _, row["bake_texture"] = timed(bake_texture, mesh, field, size=size, uv_mode="own" if own else "xatlas")
    row["texels"] = int(covered.sum())
    return row


def main(argv=None):
    argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter).parse_args(argv)
    cases = [("bumpy icosphere, no UVs (xatlas)", bumpy_sphere(), False)]
    blub = load_mesh(MESHES / "fish" / "blub.glb")
    cases.append(("blub, own UVs", Mesh(blub.vertices, blub.faces, uv=blub.uv), True))
    sphere_atlas = xatlas_uvs(cases[0][1], 1024, 4)
    cases.append(("bumpy icosphere, its xatlas UVs as own", sphere_atlas, True))

    rows = []
    for name, mesh, own in cases:
        for size in (512, 1024):
            r = stages(mesh, size, own)
            rows.append({"mesh": name, "faces": len(mesh.faces), "size": size, "texels baked": r["texels"],
                         "xatlas s": "-" if own else f"{r['xatlas']:.2f}",
                         **{f"{stage} s": f"{r[stage]:.2f}" for stage in ("raster", "query", "dilate", "bake_texture")}})
    columns = list(rows[0])
    reporting.print_report("bake", [reporting.Table("bake", rows, columns, right=columns[1:])])


if __name__ == "__main__":
    main()
