"""The numbers behind the pictures: attention maps and their mass on object masks, and the
geometry of task embeddings (PCA, cosine similarity, nearest known task). numpy only, so
each is checked on points and maps built by hand."""

from __future__ import annotations

import numpy as np

from cortexmt.viz import VizError


def normalise(values: np.ndarray) -> np.ndarray:
    """``values`` mapped linearly onto [0, 1] (min to 0, max to 1), per array: the paper's
    maps are compared by where attention goes, not by how much there is in all. A constant
    map becomes zeros."""
    values = np.asarray(values, dtype=np.float64)
    low, high = values.min(), values.max()
    return np.zeros_like(values) if high == low else (values - low) / (high - low)


def patch_coverage(mask: np.ndarray, grid: int) -> np.ndarray:
    """``(grid, grid)``: the fraction of each patch's pixels inside ``mask`` ``(H, W)``,
    H = W = ``grid`` x patch size (the encoder's input, pixel for pixel)."""
    height, width = mask.shape
    if height != width or height % grid:
        raise VizError(f"a {height}x{width} mask does not split into {grid}x{grid} patches")
    patch = height // grid
    return mask.reshape(grid, patch, grid, patch).mean(axis=(1, 3))


def mass_share(mass: np.ndarray, mask: np.ndarray) -> float:
    """The share of attention ``mass`` ``(grid, grid)`` (over patch keys, non-negative) that
    falls on ``mask``'s pixels, a patch's mass spread evenly over its pixels. Uniform
    attention gives the mask's area share (:func:`area_share`), the level to beat."""
    mass = np.asarray(mass, dtype=np.float64)
    total = mass.sum()
    if total <= 0:
        raise VizError("an attention map with no mass")
    return float((mass * patch_coverage(mask, mass.shape[0])).sum() / total)


def area_share(mask: np.ndarray) -> float:
    return float(np.asarray(mask, dtype=bool).mean())


def upsample(grid_map: np.ndarray, size: int) -> np.ndarray:
    """A ``(grid, grid)`` map drawn over a ``size`` px frame (bilinear, for the overlay only;
    the measurement spreads each patch evenly, :func:`mass_share`)."""
    from PIL import Image

    image = Image.fromarray(np.asarray(grid_map, dtype=np.float32), mode="F")
    return np.asarray(image.resize((size, size), Image.Resampling.BILINEAR), dtype=np.float64)


def mean_and_error(groups: list[list[float]]) -> tuple[float, float | None]:
    """Mean over every value, and the standard error of the groups' means (frames of one
    episode are alike, so episodes, not frames, are the independent draws); ``None`` for
    fewer than two groups."""
    flat = [v for group in groups for v in group]
    means = np.asarray([np.mean(g) for g in groups])
    error = float(means.std(ddof=1) / np.sqrt(len(means))) if len(means) > 1 else None
    return float(np.mean(flat)), error


def pca_2d(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 2)`` coordinates of ``points`` ``(n, d)`` on their first two principal axes
    (centred, by SVD) and the share of variance each axis explains."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or len(points) < 2:
        raise VizError(f"PCA needs at least two points, got an array of shape {points.shape}")
    centred = points - points.mean(axis=0)
    _, singular, axes = np.linalg.svd(centred, full_matrices=False)
    if len(singular) < 2:  # one dimension: pad with a zero axis
        singular = np.append(singular, 0.0)
        axes = np.vstack([axes, np.zeros_like(axes)])
    variance = singular**2
    explained = variance[:2] / variance.sum() if variance.sum() > 0 else np.zeros(2)
    return centred @ axes[:2].T, explained


def cosine_similarity(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """``(len(a), len(b))`` cosines between rows (``b`` defaults to ``a``)."""
    a = np.asarray(a, dtype=np.float64)
    b = a if b is None else np.asarray(b, dtype=np.float64)

    def unit(x: np.ndarray) -> np.ndarray:
        norms = np.linalg.norm(x, axis=1, keepdims=True)
        if np.any(norms == 0):
            raise VizError("a zero embedding has no direction (cosine similarity undefined)")
        return x / norms

    return unit(a) @ unit(b).T


def nearest(queries: np.ndarray, references: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each query row, the index of the most cosine-similar reference row and that cosine."""
    similarity = cosine_similarity(queries, references)
    index = similarity.argmax(axis=1)
    return index, similarity[np.arange(len(index)), index]
