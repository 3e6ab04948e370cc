"""Evaluation: render ground truth and a result from the same fixed views and score them.

The paper's protocol renders source and result from 10 fixed views and compares their
appearance (SIFID, CLIP). Where a ground truth exists (self-transfer, deformed copies of a
source) we also score pixel-aligned metrics: masked PSNR, SSIM and CIEDE2000, plus the two
guards against rewarding blur: sharpness relative to ground truth and the colour-histogram
distance to the source.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tritex.render.cameras import eval_views
from tritex.geometry.mesh import Mesh
from tritex.eval.metrics.image import delta_e, lab_histogram_distance, masked_psnr, masked_ssim, sharpness_ratio
from tritex.render.images import RayCaster, albedo, gbuffer
from tritex.config.settings import CPU


@dataclass
class ViewSet:
    """Ground-truth renders of one textured mesh and the surface points behind each pixel."""

    images: np.ndarray  # (N, H, W, 3)
    masks: np.ndarray  # (N, H, W)
    points: list[np.ndarray]  # per view, (M_i, 3) points of the masked pixels


def view_set(mesh: Mesh, size: int = 256, cameras=None) -> ViewSet:
    cameras = eval_views(size) if cameras is None else cameras
    caster = RayCaster(mesh)
    images, masks, points = [], [], []
    for cam in cameras:
        g = gbuffer(caster, cam)
        img = np.ones(g.mask.shape + (3,), np.float32)
        if mesh.has_appearance:
            img[g.mask] = albedo(mesh, g.face[g.mask], g.bary[g.mask])
        images.append(img)
        masks.append(g.mask)
        points.append(g.points[g.mask])
    return ViewSet(np.stack(images), np.stack(masks), points)


def field_images(views: ViewSet, color_fn) -> np.ndarray:
    """A colour field evaluated at the ground truth's pixels (white background)."""
    out = np.ones_like(views.images)
    for i, pts in enumerate(views.points):
        if len(pts):
            out[i][views.masks[i]] = color_fn(pts)
    return out


def pooled(images: np.ndarray, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All views side by side, so image-level metrics see every view at once."""
    return np.concatenate(list(images), axis=1), np.concatenate(list(masks), axis=1)


def score(pred: np.ndarray, gt: np.ndarray, masks: np.ndarray, source_images=None, source_masks=None) -> dict:
    """Pixel-aligned metrics over views (pred, gt: (N, H, W, 3); masks: (N, H, W))."""
    p, m = pooled(pred, masks)
    g, _ = pooled(gt, masks)
    out = {
        "psnr": masked_psnr(p, g, m),
        "ssim": float(np.mean([masked_ssim(pred[i], gt[i], masks[i]) for i in range(len(pred)) if masks[i].any()])),
        "delta_e": delta_e(p, g, m),
        "sharpness": sharpness_ratio(p, g, m),
    }
    if source_images is not None:
        s, sm = pooled(source_images, source_masks)
        out["hist_to_source"] = lab_histogram_distance(p, m, s, sm)
        out["hist_gt_to_source"] = lab_histogram_distance(g, m, s, sm)
    return out


def evaluate_field(gt_mesh: Mesh, color_fn, size: int = 256, source_views: ViewSet | None = None) -> dict:
    """Score a colour field against a textured ground truth from the 10 evaluation views."""
    views = view_set(gt_mesh, size)
    pred = field_images(views, color_fn)
    if source_views is None:
        return score(pred, views.images, views.masks)
    return score(pred, views.images, views.masks, source_views.images, source_views.masks)


# ---------------------------------------------------------------------------------------------
# the evaluation stage: one JSON per (category, source, target) pair, then a table


def in_frame(mesh: Mesh, frame: np.ndarray | None) -> Mesh:
    """A result or ground truth (written in the target's original frame) moved to its normalized frame."""
    from tritex.geometry.stages import transformed

    return mesh if frame is None else transformed(mesh, frame)


def evaluate_pair(
    source_glb,
    result_glb,
    frame: np.ndarray | None = None,
    gt_glb=None,
    size: int = CPU.evaluation.size,
    inception_weights: str = CPU.evaluation.inception_weights,
    clip_weights: str = CPU.evaluation.clip_weights,
    device: str = "cpu",
) -> dict:
    """The paper's protocol on one pair: source and result from the same 10 views, plus GT metrics.

    The source is its normalized GLB; the result and the optional ground truth are in the
    target's original frame and are brought back with `frame`, the target's normalization matrix
    (`tritex.geometry.stages.read_transform` of its JSON, read by the caller before this module's imports).
    """
    from tritex.geometry.mesh_io import load_mesh

    if frame is not None and np.shape(frame) != (4, 4):  # a caller that hands the JSON's path fails here, not in the renderer
        raise TypeError(f"frame must be the target's 4x4 normalization matrix (read_transform of its JSON), got {type(frame).__name__}")
    source = view_set(load_mesh(source_glb), size)
    result = view_set(in_frame(load_mesh(result_glb), frame), size)
    p, pm = pooled(result.images, result.masks)
    s, sm = pooled(source.images, source.masks)
    row = {"hist_to_source": lab_histogram_distance(p, pm, s, sm)}
    if inception_weights:
        from tritex.eval.metrics.models import load_inception_stem, sifid_views

        stem = load_inception_stem(inception_weights, device=device)
        row["sifid"] = sifid_views(list(source.images), list(result.images), stem, list(source.masks), list(result.masks))
    if clip_weights:
        from tritex.eval.metrics.models import clip_similarity_views, load_clip

        clip = load_clip(clip_weights, device=device)
        row["clip"] = clip_similarity_views(list(source.images), list(result.images), clip, list(source.masks), list(result.masks))
    if gt_glb:
        gt = view_set(in_frame(load_mesh(gt_glb), frame), size)
        # GT metrics compare the result's colours on the ground truth's pixels: same geometry, same cameras.
        both = gt.masks & result.masks
        row |= score(result.images, gt.images, both)
    return row


METRIC_COLUMNS = ("psnr", "ssim", "delta_e", "sharpness", "hist_to_source", "sifid", "clip")


def read_pair_scores(path) -> dict:
    """One evaluate-pair JSON, checked: the pair's four names are strings and every score is a number."""
    from tritex.runtime.errors import MeshError
    from tritex.runtime.json_file import read_json

    row = read_json(path, dict, "pair scores")
    for key in ("category", "source", "target", "method"):
        if not isinstance(row.get(key), str):
            raise MeshError(path, f"pair scores: '{key}' must be a string, found {type(row.get(key)).__name__}")
    for key in METRIC_COLUMNS:
        if key in row and (isinstance(row[key], bool) or not isinstance(row[key], (int, float))):
            raise MeshError(path, f"pair scores: '{key}' must be a number, found {type(row[key]).__name__}")
    return row


def write_table(rows: list[dict], metrics_csv, summary_csv) -> dict:
    """metrics.csv (one row per pair) and summary.csv (per category, then the mean over categories)."""
    import csv
    import io

    from tritex.runtime.atomic import write_bytes_atomic
    from tritex.eval.metrics.protocol import average_by_category

    keys = [k for k in METRIC_COLUMNS if any(k in r for r in rows)]
    head = ["category", "source", "target", "method"]
    # one order whatever order the pair files came in (per-target jobs or chunks)
    rows = sorted(rows, key=lambda r: (str(r.get("method", "network")), *(str(r.get(k, "")) for k in head[:3])))

    def to_csv(records, columns) -> bytes:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        for r in records:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
        return buf.getvalue().encode()

    write_bytes_atomic(metrics_csv, to_csv(rows, head + keys))
    summary_rows = []
    methods = sorted({r.get("method", "network") for r in rows})
    for method in methods:
        subset = [r for r in rows if r.get("method", "network") == method]
        present = [k for k in keys if any(k in r for r in subset)]
        avg = average_by_category(subset, present)
        for cat, values in sorted(avg["per_category"].items()):
            summary_rows.append({"category": cat, "method": method, "pairs": values.get("n")} | {k: values.get(k) for k in present})
        summary_rows.append({"category": "ALL (mean of categories)", "method": method, "pairs": len(subset)} | avg["overall"])
    write_bytes_atomic(summary_csv, to_csv(summary_rows, ["category", "method", "pairs"] + keys))
    return {"rows": rows, "summary": summary_rows}


def markdown_table(rows: list[dict], columns) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return "" if v is None else str(v)

    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    out += ["| " + " | ".join(fmt(r.get(c)) for c in columns) + " |" for r in rows]
    return "\n".join(out) + "\n"
