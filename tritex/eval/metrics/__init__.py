"""Evaluation metrics: the paper's SIFID and CLIP similarity, plus ground-truth metrics.

Images are float arrays (H, W, 3) of display sRGB values in [0, 1]; masks are boolean (H, W)
and mark the pixels covered by the mesh. Ground-truth metrics (PSNR, SSIM, colour difference,
sharpness) compare a prediction with the truth at the same pixels. Transfer has no per-pixel
truth, so it is judged by statistics: SIFID, CLIP similarity and colour-histogram distance
against renders of the source. PSNR alone rewards blur (a grey average beats a sharp colour
in the wrong place), which is why sharpness and colour statistics sit beside it.

The paper averages each metric within a category first, then across categories.

- `colour`: colour science (sRGB to CIELAB, CIEDE2000, luminance)
- `image`: weight-free image metrics (PSNR, SSIM, delta E, Lab histograms, sharpness)
- `aggregate`: the paper's category averaging
- `models`: the weighted metrics and their networks (SIFID's InceptionV3 stem, CLIP)
"""
