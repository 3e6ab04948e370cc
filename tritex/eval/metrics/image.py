"""Weight-free image metrics over masked pixels: PSNR, SSIM, colour difference, Lab histogram distance, sharpness."""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage, stats

from tritex.eval.metrics.colour import ciede2000, luminance, srgb_to_lab


def _check_pair(pred, gt, mask):
    pred = np.asarray(pred, np.float64)
    gt = np.asarray(gt, np.float64)
    mask = np.asarray(mask, bool)
    if pred.ndim != 3 or pred.shape[2] != 3 or pred.shape != gt.shape:
        raise ValueError(f"expected two (H, W, 3) images of one shape, got {pred.shape} and {gt.shape}")
    if mask.shape != pred.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match image shape {pred.shape[:2]}")
    if not mask.any():
        raise ValueError("mask is empty: no pixel to compare")
    return pred, gt, mask


def _check_image(img, mask):
    img = np.asarray(img, np.float64)
    mask = np.asarray(mask, bool)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got {img.shape}")
    if mask.shape != img.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match image shape {img.shape[:2]}")
    if not mask.any():
        raise ValueError("mask is empty: no pixel to compare")
    return img, mask


# ---------------------------------------------------------------------------------------------
# ground-truth metrics (weight-free)


def masked_psnr(pred, gt, mask) -> float:
    """PSNR in dB over the masked pixels and all channels, peak 1; identical images give inf."""
    pred, gt, mask = _check_pair(pred, gt, mask)
    mse = float(np.mean((pred[mask] - gt[mask]) ** 2))
    if mse == 0.0:
        return math.inf
    return 10.0 * math.log10(1.0 / mse)


def masked_ssim(pred, gt, mask, sigma: float = 1.5) -> float:
    """Mean SSIM over the masked pixels, per RGB channel then averaged.

    Gaussian window (sigma 1.5, 11 taps) as in Wang et al. 2004, with K1 = 0.01, K2 = 0.03 and
    data range 1. Local statistics are mask-normalised convolutions, so pixels outside the mask
    never enter a window: the background cannot make two renders look alike.
    """
    pred, gt, mask = _check_pair(pred, gt, mask)
    m = mask.astype(np.float64)

    def blur(x):
        return ndimage.gaussian_filter(x, sigma, mode="constant", cval=0.0, truncate=3.5)

    weight = np.maximum(blur(m), 1e-12)
    c1, c2 = 0.01**2, 0.03**2
    values = []
    for c in range(3):
        x, y = pred[..., c], gt[..., c]
        mx = blur(m * x) / weight
        my = blur(m * y) / weight
        vx = blur(m * x * x) / weight - mx * mx
        vy = blur(m * y * y) / weight - my * my
        cxy = blur(m * x * y) / weight - mx * my
        ssim_map = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))
        values.append(ssim_map[mask].mean())
    return float(np.mean(values))


def delta_e(pred, gt, mask, formula: str = "ciede2000") -> float:
    """Mean colour difference in CIELAB (D65) over the masked pixels.

    formula "ciede2000" (default) or "cie76" (Euclidean distance in Lab). About 1 is a just
    noticeable difference for CIEDE2000.
    """
    pred, gt, mask = _check_pair(pred, gt, mask)
    lab_p = srgb_to_lab(pred[mask])
    lab_g = srgb_to_lab(gt[mask])
    if formula == "ciede2000":
        return float(ciede2000(lab_p, lab_g).mean())
    if formula == "cie76":
        return float(np.linalg.norm(lab_p - lab_g, axis=-1).mean())
    raise ValueError(f"unknown delta E formula {formula!r}; use 'ciede2000' or 'cie76'")


# Fixed Lab ranges for histograms, so distances between any two images are comparable.
# They cover the sRGB gamut (a in [-86.2, 98.2], b in [-107.9, 94.5]).
_LAB_RANGE = ((0.0, 100.0), (-110.0, 110.0), (-110.0, 110.0))


def lab_histogram_distance(img_a, mask_a, img_b, mask_b, bins: int = 16, method: str = "chi2") -> float:
    """Distance between the colour distributions of two images' masked pixels, in CIELAB.

    method "chi2" (default): chi-square distance 0.5 * sum (p - q)^2 / (p + q) between the
    normalised joint L*a*b* histograms with `bins` bins per axis over fixed ranges; in [0, 1],
    0 for identical distributions, 1 for disjoint ones. The images need not share geometry or
    size, so this is the colour-statistics check for transfer (result vs source).
    method "emd": mean over L, a, b of the 1D Wasserstein distance between the channel
    distributions, in Lab units; grows with the size of a colour shift where chi2 saturates.
    """
    img_a, mask_a = _check_image(img_a, mask_a)
    img_b, mask_b = _check_image(img_b, mask_b)
    lab_a = srgb_to_lab(img_a[mask_a])
    lab_b = srgb_to_lab(img_b[mask_b])
    if method == "chi2":
        if bins < 1:
            raise ValueError(f"bins must be positive, got {bins}")
        p = np.histogramdd(lab_a, bins=bins, range=_LAB_RANGE)[0].ravel()
        q = np.histogramdd(lab_b, bins=bins, range=_LAB_RANGE)[0].ravel()
        p /= p.sum()
        q /= q.sum()
        total = p + q
        nz = total > 0
        return float(0.5 * np.sum((p[nz] - q[nz]) ** 2 / total[nz]))
    if method == "emd":
        return float(np.mean([stats.wasserstein_distance(lab_a[:, c], lab_b[:, c]) for c in range(3)]))
    raise ValueError(f"unknown histogram distance {method!r}; use 'chi2' or 'emd'")


def mean_gradient_magnitude(img, mask) -> float:
    """Mean central-difference gradient magnitude of the luma inside the mask eroded by 1 px.

    The erosion keeps the silhouette edge (mesh against background) out of the figure, and
    central differences at an eroded pixel only read pixels inside the original mask.
    """
    img, mask = _check_image(img, mask)
    inner = ndimage.binary_erosion(mask, iterations=1, border_value=0)
    if not inner.any():
        raise ValueError("mask has no interior pixel after a 1 px erosion")
    y = luminance(img)
    gy, gx = np.gradient(y)
    return float(np.hypot(gx, gy)[inner].mean())


def sharpness_ratio(pred, gt, mask) -> float:
    """Mean luma gradient magnitude of pred divided by that of gt, inside the eroded mask.

    Below 1 means the prediction is blurrier than the truth. NaN when gt is flat (no gradient),
    where the ratio has no meaning.
    """
    pred, gt, mask = _check_pair(pred, gt, mask)
    g_true = mean_gradient_magnitude(gt, mask)
    if g_true == 0.0:
        return math.nan
    return mean_gradient_magnitude(pred, mask) / g_true
