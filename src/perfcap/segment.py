"""Silhouettes from camera images: a background model per pixel, clean-up, and agreement
between views.

Background model (Horprasert, Harwood & Davis 1999, "A statistical approach for real-time
robust background subtraction and shadow detection"). From the empty scene's frames each
pixel gets its expected colour ``E`` and spread ``s`` (per channel). An image colour ``I``
is split into a *brightness distortion* ``alpha`` (the scale of ``E`` closest to ``I``, in
units of ``s``) and a *chromaticity distortion* ``cd = |(I - alpha E) / s|``. A shadow or a
change of the lights scales the colour (``alpha`` off 1, ``cd`` small); a person changes
it (``cd`` large) or darkens it beyond any shadow. ``cd`` is measured against its own
spread over the plate, so that flickering pixels (compression, edges) need more to fire.
A global change of the lights is divided out of ``alpha`` (the frame's median).
The spread also carries the colour change that a camera shake of ``jitter_px`` pixels
causes at an edge of the plate (``|grad E| * jitter_px``), which background differencing
otherwise reports as thin foreground along every edge of the room.

Clean-up: an opening of one pixel (scaled with the image), components smaller than
``min_area`` of the image removed, holes smaller than ``max_hole`` filled; a view whose
largest component is under ``min_person`` of the image has no subject in view.

Agreement between views (:func:`consistent_masks`): a coarse hull is carved keeping every
point that at most one view rejects. A blob of a view that this hull does not explain
(no other view sees anything there) is removed; a pixel onto which the hull projects
although this view alone says background is filled when the pixel itself leans to
foreground (its colour changed, if by less than the threshold), since every other view
says that something stands on its ray. Shadow-like pixels are not filled: under the feet
every view's hull is fat, and the floor's shadow would grow into the silhouette.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from perfcap.errors import InputError

#: Labels of :func:`classify`.
BACKGROUND, SHADOW, FOREGROUND = 0, 1, 2


@dataclass(frozen=True)
class BackgroundModel:
    """One camera's empty scene, per pixel.

    Attributes
    ----------
    mean : (h, w, 3) float32
        Expected colour (the plate's order of channels, 0-255).
    spread : (h, w, 3) float32
        Colour noise per channel (standard deviation over the plate, with a floor),
        0-255 units.
    edge : (h, w, 3) float32
        Colour change per channel that the camera's shake causes at the plate's edges
        (``jitter_px * |grad mean|``), 0-255 units: a bound added to what the noise
        allows, not a spread that the threshold multiplies.
    cd_rms : (h, w) float32
        RMS chromaticity distortion over the plate, in units of ``spread``.
    """

    mean: np.ndarray
    spread: np.ndarray
    edge: np.ndarray
    cd_rms: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` of the camera's images."""
        return self.mean.shape[:2]

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The model as NPZ entries under ``prefix``."""
        return {
            f"{prefix}.mean": self.mean,
            f"{prefix}.spread": self.spread,
            f"{prefix}.edge": self.edge,
            f"{prefix}.cd_rms": self.cd_rms,
        }

    @classmethod
    def from_arrays(cls, arrays, prefix: str) -> BackgroundModel:
        """Read back what :meth:`to_arrays` wrote."""
        keys = ("mean", "spread", "edge", "cd_rms")
        return cls(*(np.asarray(arrays[f"{prefix}.{k}"], dtype=np.float32) for k in keys))


def _distortions(mean: np.ndarray, spread: np.ndarray, image: np.ndarray) -> tuple:
    """Brightness and chromaticity distortion of ``image`` (float32) against ``mean``."""
    inv = 1.0 / spread
    e = mean * inv
    x = image * inv
    ee = np.einsum("ijk,ijk->ij", e, e)
    xe = np.einsum("ijk,ijk->ij", x, e)
    xx = np.einsum("ijk,ijk->ij", x, x)
    alpha = xe / np.maximum(ee, 1e-6)
    # |x - alpha e|^2 = |x|^2 - alpha (x . e) at the optimal alpha.
    cd = np.sqrt(np.maximum(xx - alpha * xe, 0.0))
    return alpha, cd


def learn_background(
    frames: Iterable[np.ndarray], noise_floor: float = 2.0, jitter_px: float = 0.5
) -> BackgroundModel:
    """Learn the per-pixel model from frames of the empty scene.

    Parameters
    ----------
    frames : iterable of (h, w, 3) uint8
        The plate's frames (one image is enough: the spread is then the floor and the
        edge term).
    noise_floor : float, 0-255 units
        Least colour spread (sensor and compression noise a still plate understates).
    jitter_px : float, pixels
        Camera shake between the plate and the take, turned into colour spread at edges.

    Returns
    -------
    BackgroundModel
    """
    stack = [np.asarray(f, dtype=np.float32) for f in frames]
    if not stack:
        raise InputError("background plate has no frames")
    data = np.stack(stack)
    mean = data.mean(axis=0)
    std = data.std(axis=0)
    gx = cv2.Sobel(mean, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(mean, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    edge = (jitter_px * np.sqrt(gx * gx + gy * gy)).astype(np.float32)
    spread = np.sqrt(std * std + noise_floor**2).astype(np.float32)
    cd2 = np.zeros(mean.shape[:2], dtype=np.float32)
    for frame in data:
        _, cd = _distortions(mean, spread, frame)
        cd2 += cd * cd
    # Chromaticity distortion of pure noise is about 1 in units of the spread; a
    # plate too short to show its noise must not make a pixel hair-triggered.
    cd_rms = np.maximum(np.sqrt(cd2 / len(data)), 1.0).astype(np.float32)
    return BackgroundModel(mean.astype(np.float32), spread, edge, cd_rms)


def classify(
    model: BackgroundModel,
    image: np.ndarray,
    threshold: float = 8.0,
    shadow: float = 0.45,
    highlight: float = 1.4,
) -> tuple[np.ndarray, np.ndarray]:
    """Label each pixel background, shadow (or highlight) or foreground.

    Parameters
    ----------
    model : BackgroundModel
    image : (h, w, 3) uint8
        A take's frame, channels as the plate's.
    threshold : float
        Chromaticity distortion, in RMS units of the plate, above which a pixel is
        foreground.
    shadow, highlight : float
        Range of brightness ratios (after the frame's global gain) that a shadow or a
        highlight can cause; darker or brighter is foreground.

    Returns
    -------
    labels : (h, w) uint8
        :data:`BACKGROUND`, :data:`SHADOW` or :data:`FOREGROUND`.
    score : (h, w) float32
        ``cd / (threshold * cd_rms)``: above 1 is foreground by colour.
    """
    image = np.asarray(image)
    if image.shape[:2] != model.shape:
        raise InputError(
            f"image is {image.shape[1]}x{image.shape[0]}, the background model "
            f"{model.shape[1]}x{model.shape[0]}"
        )
    # The shake's colour change at an edge is allowed on top of threshold x noise.
    spread = model.spread + model.edge / threshold
    alpha, cd = _distortions(model.mean, spread, image.astype(np.float32))
    # The lights' global change: most of a frame is background.
    alpha = alpha / max(float(np.median(alpha[::4, ::4])), 1e-6)
    score = (cd / (threshold * model.cd_rms)).astype(np.float32)
    labels = np.full(model.shape, BACKGROUND, dtype=np.uint8)
    changed = (alpha < 1.0 - (1.0 - shadow) / 4) | (alpha > 1.0 + (highlight - 1.0) / 4)
    labels[changed] = SHADOW
    labels[(score > 1.0) | (alpha < shadow) | (alpha > highlight)] = FOREGROUND
    return labels, score


def _scaled_kernel(shape: tuple[int, int]) -> np.ndarray:
    """The opening's structuring element: 3x3 at 480 lines, growing with the image."""
    radius = max(1, int(round(shape[0] / 480)))
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def fill_holes(mask: np.ndarray, max_area: float) -> np.ndarray:
    """Fill background components not touching the border and smaller than ``max_area`` px.

    Parameters
    ----------
    mask : (h, w) bool
    max_area : float, pixels

    Returns
    -------
    (h, w) bool
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    h, w = mask.shape
    x, y, bw, bh, area = stats.T
    touches = (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    fill = (~touches) & (area < max_area)
    fill[0] = False  # label 0 is the foreground itself
    return mask | fill[labels]


def components(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """8-connected foreground components: count (background included), labels, areas."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    return n, labels, stats[:, cv2.CC_STAT_AREA]


def clean_mask(
    mask: np.ndarray, min_area: float = 0.001, max_hole: float = 0.002, min_person: float = 0.005
) -> np.ndarray:
    """Open, drop small components, fill small holes; empty if no person-sized blob.

    Parameters
    ----------
    mask : (h, w) bool
        Raw foreground.
    min_area, max_hole, min_person : float
        Fractions of the image area: smallest component kept, largest hole filled,
        smallest largest-component that counts as a subject in view.

    Returns
    -------
    (h, w) bool
    """
    total = mask.size
    opened = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, _scaled_kernel(mask.shape))
    n, labels, areas = components(opened.astype(bool))
    keep = areas >= min_area * total
    keep[0] = False
    if n <= 1 or areas[1:].max() < min_person * total:
        return np.zeros_like(mask, dtype=bool)
    return fill_holes(keep[labels], max_hole * total)


@dataclass(frozen=True)
class Agreement:
    """What :func:`consistent_masks` changed in one view.

    Attributes
    ----------
    removed_blobs : int
        Components no other view supports, removed.
    removed_pixels, filled_pixels : int
    """

    removed_blobs: int
    removed_pixels: int
    filled_pixels: int


def consistent_masks(
    cameras: Sequence,
    masks: Sequence[np.ndarray],
    scores: Sequence[np.ndarray],
    voxel_size: float = 0.02,
    support: float = 0.5,
    weak: float = 0.5,
    max_hole: float = 0.002,
) -> tuple[list[np.ndarray], list[Agreement]]:
    """Make each view's silhouette agree with what the others see.

    Parameters
    ----------
    cameras : sequence of Camera
        At least 3 (with 2, every blob of one view is supported by the other's cone).
    masks : sequence of (h_i, w_i) bool
        Cleaned silhouettes.
    scores : sequence of (h_i, w_i) float
        :func:`classify`'s scores for each view.
    voxel_size : float, metres
        Edge of the hull's voxels (coarse: only blobs and holes matter here).
    support : float
        A component with less than this fraction of its pixels under the hull is removed.
    weak : float
        A pixel under the hull whose score (:func:`classify`) exceeds this is filled.
    max_hole : float
        A hole smaller than this fraction of the image is filled where it lies under the
        hull (a gap between an arm and the body is not: other views carve it).

    Returns
    -------
    masks : list of (h_i, w_i) bool
    agreement : list of Agreement
    """
    from perfcap.hull import carve_hull
    from perfcap.render import render_silhouette

    if len(cameras) < 3:
        return [np.asarray(m, dtype=bool) for m in masks], [Agreement(0, 0, 0) for _ in masks]
    hull = carve_hull(cameras, masks, voxel_size=voxel_size, tolerance=1, min_views=2)
    out, changes = [], []
    for camera, mask, score in zip(cameras, masks, scores, strict=True):
        mask = np.asarray(mask, dtype=bool)
        if hull.empty:
            under = np.zeros_like(mask)
        else:
            under = render_silhouette(camera, hull.vertices, hull.faces)
        n, comp, areas = components(mask)
        covered = np.bincount(comp[under], minlength=n)
        unsupported = covered < support * areas
        unsupported[0] = False
        removed = unsupported[comp]
        holes = fill_holes(mask, max_hole * mask.size) & ~mask
        filled = under & ~mask & ((score > weak) | holes)
        out.append((mask & ~removed) | filled)
        changes.append(
            Agreement(
                int(unsupported.sum()),
                int(np.count_nonzero(removed)),
                int(np.count_nonzero(filled)),
            )
        )
    return out, changes


def stray_blobs(mask: np.ndarray) -> int:
    """Foreground components apart from the largest one (the subject)."""
    n, _, _ = components(mask)
    return max(0, n - 2)


def segment_views(
    cameras: Sequence,
    images: Sequence[np.ndarray],
    models: Sequence[BackgroundModel],
    params: dict,
    agreeing: Sequence[bool] | None = None,
) -> tuple[list[np.ndarray], list[dict]]:
    """One frame's silhouettes in every view: classify, clean, make the views agree.

    Parameters
    ----------
    cameras : sequence of Camera
    images : sequence of (h_i, w_i, 3) uint8
        The frame in each view.
    models : sequence of BackgroundModel
        Each view's empty scene.
    params : dict
        The config's ``silhouettes`` section.
    agreeing : sequence of bool, optional
        The views that take part in the agreement step (default all); the others
        (held-out views) are only cleaned, so that nothing from the fitted views leaks
        into them.

    Returns
    -------
    masks : list of (h_i, w_i) bool
    stats : list of dict
        Per view: ``foreground`` (fraction of the image), ``stray_blobs`` before and after
        the agreement step, ``removed_blobs``, ``removed_pixels``, ``filled_pixels`` and
        ``subject`` (whether a person-sized blob is in view).
    """
    agreeing = [True] * len(cameras) if agreeing is None else list(agreeing)
    chosen = [i for i, a in enumerate(agreeing) if a]
    agree = params["consistency"] and len(chosen) >= 3
    cleanup = {k: params[k] for k in ("min_area", "max_hole", "min_person")}
    scores, masks = [], []
    for i, (model, image) in enumerate(zip(models, images, strict=True)):
        label, score = classify(
            model, image, params["threshold"], params["shadow"], params["highlight"]
        )
        scores.append(score)
        # Views that agree fill their holes only where the others see something.
        holes = 0.0 if agree and i in chosen else params["max_hole"]
        masks.append(clean_mask(label == FOREGROUND, **{**cleanup, "max_hole": holes}))
    stats = [{"stray_blobs_raw": stray_blobs(m)} for m in masks]
    if agree:
        agreed, changes = consistent_masks(
            [cameras[i] for i in chosen],
            [masks[i] for i in chosen],
            [scores[i] for i in chosen],
            voxel_size=params["consistency_voxel"],
            support=params["support"],
            weak=params["weak"],
            max_hole=params["max_hole"],
        )
        for i, mask, change in zip(chosen, agreed, changes, strict=True):
            masks[i] = clean_mask(mask, **{**cleanup, "max_hole": 0.0})
            stats[i].update(
                removed_blobs=change.removed_blobs,
                removed_pixels=change.removed_pixels,
                filled_pixels=change.filled_pixels,
            )
    for mask, entry in zip(masks, stats, strict=True):
        entry.setdefault("removed_blobs", 0)
        entry.setdefault("removed_pixels", 0)
        entry.setdefault("filled_pixels", 0)
        entry.update(
            foreground=round(float(mask.mean()), 6),
            stray_blobs=stray_blobs(mask),
            subject=bool(mask.any()),
        )
    return masks, stats


def hull_agreement(
    cameras: Sequence, masks: Sequence[np.ndarray], voxel_size: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """How well a frame's silhouettes agree: their hull, carved and projected back.

    Parameters
    ----------
    cameras : sequence of Camera
    masks : sequence of (h_i, w_i) bool
    voxel_size : float, metres

    Returns
    -------
    coverage : (n,) float
        Fraction of each view's silhouette that the projected hull covers (1: every
        other view agrees with all of it).
    inside : (n,) float
        Fraction of the projected hull inside each view's silhouette (below 1 only by
        the hull's discretisation and the views' calibration).
    """
    from perfcap.hull import carve_hull
    from perfcap.render import render_silhouette

    hull = carve_hull(cameras, masks, voxel_size=voxel_size)
    coverage, inside = [], []
    for camera, mask in zip(cameras, masks, strict=True):
        mask = np.asarray(mask, dtype=bool)
        if hull.empty:
            coverage.append(0.0 if mask.any() else 1.0)
            inside.append(1.0)
            continue
        projected = render_silhouette(camera, hull.vertices, hull.faces)
        both = np.count_nonzero(projected & mask)
        coverage.append(both / max(np.count_nonzero(mask), 1))
        inside.append(both / max(np.count_nonzero(projected), 1))
    return np.asarray(coverage), np.asarray(inside)
