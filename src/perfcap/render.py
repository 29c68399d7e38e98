"""Silhouette rendering, silhouette overlap error and silhouette noise models.

Rendering
---------
:func:`render_silhouette` projects a triangle mesh into a :class:`~perfcap.cameras.Camera`
and returns a boolean mask: a pixel is foreground when its *centre* (integer ``(u, v)``,
OpenCV convention, docs/conventions.md, "Conventions") lies inside or on the edge of at least one
projected triangle (closed triangles, so no cracks open along shared edges).

The rasteriser is exact under that rule (up to floating-point rounding of the edge
crossings) and fully vectorised: every triangle is split into two trapezoids, each cut
into one horizontal span per pixel row it covers; each span's first and last covered
pixel centre comes from its two edge lines, and all spans are written at once. A body of
27k triangles renders into 1024x768 in about 14 ms (``benchmarks/bench_render.py``).
OpenCV's ``fillPoly`` was measured and rejected: it fills all polygons of one call with
the even-odd rule (overlapping front and back faces cancel into holes) and covers pixels
whose centres lie up to about a pixel outside the polygon.

Approximations, on purpose:

- Triangles with any vertex at depth ``<= near`` (default :data:`NEAR_PLANE`) are dropped,
  not clipped. Bodies are metres from the cameras, so this only matters for meshes that
  reach behind a camera.
- With lens distortion the *vertices* are projected through the distortion model and the
  triangles are filled with straight edges. Body-mesh triangles span a few pixels, over
  which the curvature of a distorted edge is far below a pixel.
- Past the radius where radial distortion stops being monotonic the model folds back into
  the image; triangles with a vertex beyond it (see :func:`distortion_valid_radius`) are
  dropped, as they lie far outside the image anyway.

Noise models
------------
Pure functions on boolean masks, each driven by a strength and a
:class:`numpy.random.Generator`: :func:`boundary_noise`, :func:`add_holes`,
:func:`add_blobs`, :func:`add_occluder`. A dropped view is represented by ``None`` in the
list returned by :func:`apply_noise`; the dataset writer skips writing that silhouette.
:func:`apply_noise` seeds every (frame, camera, model) with its own generator, so any
frame can be regenerated on its own, and a static occluder depends on the camera only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from perfcap.cameras import Camera
from perfcap.errors import InputError

NEAR_PLANE = 1e-3
"""Default near plane, metres: triangles with a vertex at depth ``<=`` this are dropped."""

# Stream tags that keep the generators of the noise models independent, so that turning
# one model on or off never changes the random draws of another.
_STREAM_BOUNDARY = 1
_STREAM_HOLES = 2
_STREAM_BLOBS = 3
_STREAM_OCCLUDER = 4


# ---------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------


def distortion_valid_radius(dist: np.ndarray) -> float:
    """Largest undistorted normalised radius over which radial distortion is monotonic.

    The radial model ``r_d = r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` increases with ``r`` while
    ``1 + 3 k1 r^2 + 5 k2 r^4 + 7 k3 r^6 > 0``; beyond the first root it folds back and
    maps far-away points into the image. Tangential terms are ignored (they are small).

    Parameters
    ----------
    dist : (5,) float
        OpenCV distortion ``[k1, k2, p1, p2, k3]``.

    Returns
    -------
    float
        Radius in normalised image units (``inf`` if the model never folds).
    """
    k1, k2, _, _, k3 = np.asarray(dist, dtype=np.float64).reshape(5)
    # Polynomial in s = r^2, highest power first; strip leading zeros for np.roots.
    coefficients = np.trim_zeros(np.array([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]), "f")
    if len(coefficients) < 2:
        return float("inf")
    roots = np.roots(coefficients)
    real = roots[np.abs(roots.imag) <= 1e-12 * np.maximum(1.0, np.abs(roots))].real
    positive = real[real > 0.0]
    return float(np.sqrt(positive.min())) if len(positive) else float("inf")


def project_triangles(
    camera: Camera, vertices: np.ndarray, faces: np.ndarray, near: float = NEAR_PLANE
) -> np.ndarray:
    """Project the usable triangles of a mesh to pixel coordinates.

    Parameters
    ----------
    camera : Camera
        The view.
    vertices : (V, 3) float, metres
        World positions.
    faces : (F, 3) int
        Vertex indices per triangle.
    near : float, metres
        Triangles with any vertex at depth ``<= near`` are dropped.

    Returns
    -------
    (T, 3, 2) float
        ``(u, v)`` pixel coordinates of the ``T <= F`` kept triangles' corners.
    """
    vertices, faces = _check_mesh(vertices, faces)
    pixels, depth = camera.project(vertices)
    ok = depth > near
    if camera.has_distortion:
        radius = distortion_valid_radius(camera.dist)
        if np.isfinite(radius):
            xc = camera.to_camera(vertices)
            safe = np.where(ok, depth, 1.0)
            r2 = (xc[:, 0] ** 2 + xc[:, 1] ** 2) / safe**2
            ok &= r2 < radius**2
    ok &= np.all(np.isfinite(pixels), axis=1)
    keep = np.all(ok[faces], axis=1)
    return pixels[faces[keep]]


def rasterise_triangles(triangles: np.ndarray, height: int, width: int) -> np.ndarray:
    """Coverage mask of 2-D triangles under the closed pixel-centre rule.

    Pixel ``(u, v)`` (centre at integer coordinates) is set when the point ``(u, v)``
    lies inside or on the boundary of any triangle. Triangles may be in either winding
    order, overlap, or extend outside the image; zero-area triangles cover nothing.
    Edge crossings are exact up to floating-point rounding (far below 1e-6 px for
    practical triangles), and a shared edge gets bit-identical crossings in both of its
    triangles, so no cracks open along it.

    Parameters
    ----------
    triangles : (T, 3, 2) float
        Corner ``(u, v)`` pixel coordinates.
    height, width : int
        Image size in pixels.

    Returns
    -------
    (height, width) bool
    """
    rows, first, last = _triangle_spans(np.asarray(triangles, dtype=np.float64), height, width)
    lengths = last - first + 1
    # Filling covered pixels directly costs the total span length, the difference image
    # costs the image size: small triangles favour the first, large or deeply overlapping
    # ones (e.g. a camera close to the surface) the second.
    if lengths.sum() <= height * width:
        return _fill_spans_direct(rows, first, lengths, height, width)
    return _fill_spans_cumsum(rows, first, last, height, width)


def _triangle_spans(
    triangles: np.ndarray, height: int, width: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Covered pixel-centre runs of triangles, one per (triangle, image row).

    Each triangle, corners sorted by ``v`` into a (top), b, c (bottom), is split at
    b's height into a top and a bottom trapezoid, each bounded left and right by one
    edge line ``u = offset + slope * v``: the long edge a-c on one side, a-b or b-c on
    the other. Row ``v`` belongs to the top part when ``v < v_b`` and to the bottom part
    when ``v >= v_b``, except for a flat bottom (``v_b == v_c``), whose last row goes to
    the top part, so horizontal edges are never evaluated.

    Parameters
    ----------
    triangles : (T, 3, 2) float
        Corner ``(u, v)`` pixel coordinates.
    height, width : int
        Image size in pixels.

    Returns
    -------
    rows, first, last : (S,) int
        Image row, first and last covered column (inclusive, within the image) of each
        non-empty span.
    """
    tri = triangles.reshape(-1, 3, 2)
    ua, va, ub, vb, uc, vc = _sort_by_v(*(tri[:, i, j] for i in range(3) for j in range(2)))
    # cross < 0 <=> b lies right of a-c, i.e. the long edge is the left side.
    cross = (uc - ua) * (vb - va) - (ub - ua) * (vc - va)
    keep = (cross != 0.0) & (np.ceil(va) <= height - 1.0) & (np.floor(vc) >= 0.0)
    keep &= (np.maximum(np.maximum(ua, ub), uc) >= 0.0) & (
        np.minimum(np.minimum(ua, ub), uc) <= width - 1.0
    )
    ua, va, ub, vb, uc, vc, cross = (x[keep] for x in (ua, va, ub, vb, uc, vc, cross))

    # Edge lines, always parametrised from the endpoint of smaller v, so that both
    # triangles sharing an edge compute the same offset and slope bit for bit. Horizontal
    # edges get a dummy line; they are never evaluated.
    long_left = cross < 0.0
    long_edge = _edge_line(ua, va, uc, vc)
    flat_bottom = vb == vc
    top = _trapezoids(
        np.ceil(va),
        np.where(flat_bottom, np.floor(vb), np.ceil(vb) - 1.0),
        long_edge,
        _edge_line(ua, va, ub, vb),
        long_left,
        height,
    )
    bottom_lo = np.ceil(vb)
    bottom = _trapezoids(
        bottom_lo,
        np.where(flat_bottom, bottom_lo - 1.0, np.floor(vc)),
        long_edge,
        _edge_line(ub, vb, uc, vc),
        long_left,
        height,
    )
    table = np.concatenate([top[0], bottom[0]], axis=1)
    lo = np.concatenate([top[1], bottom[1]])
    counts = np.concatenate([top[2], bottom[2]])

    # One span per (trapezoid, row); np.repeat streams the table contiguously. The
    # arithmetic is in place: on small triangles every span is about one pixel, so the
    # cost is memory traffic.
    per_span = np.repeat(table, counts, axis=1)
    n = int(counts.sum())
    rows = np.repeat(lo - (np.cumsum(counts) - counts), counts)
    rows += np.arange(n, dtype=np.float64)
    left, right = per_span[1], per_span[3]
    left *= rows
    left += per_span[0]
    right *= rows
    right += per_span[2]
    np.ceil(left, out=left)
    np.floor(right, out=right)
    np.maximum(left, 0.0, out=left)
    np.minimum(right, width - 1.0, out=right)
    covered = left <= right
    return (
        rows[covered].astype(np.int64),
        left[covered].astype(np.int64),
        right[covered].astype(np.int64),
    )


def _sort_by_v(
    ua: np.ndarray, va: np.ndarray, ub: np.ndarray, vb: np.ndarray, uc: np.ndarray, vc: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Sort three corners per triangle by ``v`` (a 3-element sorting network).

    Parameters
    ----------
    ua, va, ub, vb, uc, vc : (T,) float
        Corner coordinates.

    Returns
    -------
    tuple of six (T,) float
        The same, reordered so that ``va <= vb <= vc``.
    """

    def swap(
        u0: np.ndarray, v0: np.ndarray, u1: np.ndarray, v1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        flip = v1 < v0
        return (
            np.where(flip, u1, u0),
            np.where(flip, v1, v0),
            np.where(flip, u0, u1),
            np.where(flip, v0, v1),
        )

    ua, va, ub, vb = swap(ua, va, ub, vb)
    ub, vb, uc, vc = swap(ub, vb, uc, vc)
    ua, va, ub, vb = swap(ua, va, ub, vb)
    return ua, va, ub, vb, uc, vc


def _trapezoids(
    lo: np.ndarray,
    hi: np.ndarray,
    long_edge: tuple[np.ndarray, np.ndarray],
    short_edge: tuple[np.ndarray, np.ndarray],
    long_left: np.ndarray,
    height: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Non-empty trapezoids clipped to the image rows.

    Parameters
    ----------
    lo, hi : (T,) float
        First and last row (integral values, unclipped).
    long_edge, short_edge : ((T,) float, (T,) float)
        ``(offset, slope)`` of the two bounding edge lines.
    long_left : (T,) bool
        Whether the long edge is the left bound.
    height : int
        Image height.

    Returns
    -------
    table : (4, N) float
        Left offset, left slope, right offset, right slope of the ``N`` kept trapezoids.
    lo : (N,) float
        First row.
    counts : (N,) int
        Number of rows.
    """
    lo = np.maximum(lo, 0.0)
    counts = (np.minimum(hi, height - 1.0) - lo + 1.0).astype(np.int64)
    idx = np.flatnonzero(counts > 0)
    left = long_left[idx]
    (long_off, long_slope), (short_off, short_slope) = (
        (off[idx], slope[idx]) for off, slope in (long_edge, short_edge)
    )
    table = np.empty((4, len(idx)))
    table[0] = np.where(left, long_off, short_off)
    table[1] = np.where(left, long_slope, short_slope)
    table[2] = np.where(left, short_off, long_off)
    table[3] = np.where(left, short_slope, long_slope)
    return table, lo[idx], counts[idx]


def _edge_line(
    u0: np.ndarray, v0: np.ndarray, u1: np.ndarray, v1: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Edge line ``u = offset + slope * v`` through ``(u0, v0)`` and ``(u1, v1)``, ``v0 <= v1``.

    Returns ``(offset, slope)`` arrays; zero for horizontal edges (never evaluated).
    """
    dv = v1 - v0
    flat = dv == 0.0
    slope = np.where(flat, 0.0, (u1 - u0) / np.where(flat, 1.0, dv))
    return u0 - slope * v0, slope


def _fill_spans_direct(
    rows: np.ndarray, first: np.ndarray, lengths: np.ndarray, height: int, width: int
) -> np.ndarray:
    """Mask with the pixels of every span set, writing each covered pixel."""
    mask = np.zeros(height * width, dtype=bool)
    starts = rows * width + first
    offsets = np.cumsum(lengths) - lengths
    mask[np.repeat(starts - offsets, lengths) + np.arange(lengths.sum())] = True
    return mask.reshape(height, width)


def _fill_spans_cumsum(
    rows: np.ndarray, first: np.ndarray, last: np.ndarray, height: int, width: int
) -> np.ndarray:
    """Mask with the pixels of every span set, through a difference image.

    +1 at a span's first pixel and -1 just after its last; a row-wise running sum then
    counts the spans covering each pixel.
    """
    stride = width + 1
    size = height * stride
    marks = np.bincount(rows * stride + first, minlength=size)
    marks -= np.bincount(rows * stride + last + 1, minlength=size)
    coverage = np.cumsum(marks.reshape(height, stride), axis=1)
    return coverage[:, :width] > 0


def face_planes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unnormalised normals (by the winding) and first corners of the triangles.

    Returns
    -------
    normals : (F, 3) float
    corners : (F, 3) float, metres
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return np.cross(b - a, c - a), a


def front_faces(camera: Camera, planes: tuple[np.ndarray, np.ndarray], sign: int) -> np.ndarray:
    """Triangles of a closed mesh whose outer side faces the camera.

    A closed surface's silhouette is the union of its front-facing triangles alone (every
    ray into the volume enters through one), so a silhouette needs only about half of them.

    Parameters
    ----------
    camera : Camera
    planes : (normals, corners)
        :func:`face_planes` of the mesh.
    sign : int
        :func:`perfcap.hull.winding` of the mesh (+1 or -1).

    Returns
    -------
    (F,) bool
    """
    normals, corners = planes
    return sign * np.einsum("fa,fa->f", normals, corners - camera.centre) < 0.0


def render_silhouette(
    camera: Camera, vertices: np.ndarray, faces: np.ndarray, near: float = NEAR_PLANE
) -> np.ndarray:
    """Render the silhouette of a triangle mesh in one view.

    A pixel is foreground when its centre lies inside (or on an edge of) a projected
    triangle. Triangles with a vertex at depth ``<= near`` are dropped; with distortion,
    vertices are distorted and edges drawn straight (see the module docstring).

    Parameters
    ----------
    camera : Camera
        The view; the mask has its ``height`` and ``width``.
    vertices : (V, 3) float, metres
        World positions.
    faces : (F, 3) int
        Vertex indices per triangle.
    near : float, metres
        Near plane.

    Returns
    -------
    (height, width) bool
        Foreground mask.
    """
    triangles = project_triangles(camera, vertices, faces, near)
    return rasterise_triangles(triangles, int(camera.height), int(camera.width))


def render_silhouettes(
    cameras: Sequence[Camera], vertices: np.ndarray, faces: np.ndarray, near: float = NEAR_PLANE
) -> list[np.ndarray]:
    """Render a mesh's silhouette in every view.

    Parameters
    ----------
    cameras : sequence of Camera
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    near : float, metres

    Returns
    -------
    list of (height_i, width_i) bool
        One mask per camera, in order.
    """
    return [render_silhouette(camera, vertices, faces, near) for camera in cameras]


def overlap_error(rendered: np.ndarray, observed: np.ndarray) -> float:
    """Silhouette overlap error ``|rendered XOR observed| / |observed|`` in percent.

    docs/conventions.md, "Metrics". An empty observed silhouette gives ``nan`` (the error is
    undefined there), so that per-frame means over views can use ``np.nanmean`` and a view
    in which the subject is absent does not stop an evaluation.

    Parameters
    ----------
    rendered : (H, W) bool
        Mask rendered from the fit.
    observed : (H, W) bool
        Input silhouette.

    Returns
    -------
    float
        Error in percent (may exceed 100), or ``nan`` if ``observed`` is empty.
    """
    rendered = np.asarray(rendered, dtype=bool)
    observed = np.asarray(observed, dtype=bool)
    if rendered.shape != observed.shape:
        raise ValueError(
            f"overlap_error: rendered mask {rendered.shape} and observed {observed.shape} differ"
        )
    total = np.count_nonzero(observed)
    if total == 0:
        return float("nan")
    return 100.0 * np.count_nonzero(rendered ^ observed) / total


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert a mesh: ``(V, 3)`` float64 vertices, ``(F, 3)`` int64 faces."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if faces.size == 0:
        return vertices, np.zeros((0, 3), dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an (F, 3) integer array, got {faces.shape} {faces.dtype}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"faces index vertices outside 0..{len(vertices) - 1}")
    return vertices, faces.astype(np.int64, copy=False)


# ---------------------------------------------------------------------------------------
# Noise models
# ---------------------------------------------------------------------------------------


def smooth_random_field(
    shape: tuple[int, int], correlation_px: float, rng: np.random.Generator
) -> np.ndarray:
    """A smooth random field with values in ``[-1, 1]``.

    White noise on a coarse grid of spacing ``correlation_px`` is upsampled bicubically
    (much cheaper than blurring a full-resolution field), scaled to a standard deviation
    of one half and clipped, so the field uses the whole range but rarely saturates.

    Parameters
    ----------
    shape : (int, int)
        ``(height, width)`` in pixels.
    correlation_px : float, pixels
        Distance over which the field changes appreciably.
    rng : numpy.random.Generator

    Returns
    -------
    (height, width) float
    """
    height, width = shape
    step = max(float(correlation_px), 1.0)
    coarse = rng.standard_normal((int(np.ceil(height / step)) + 1, int(np.ceil(width / step)) + 1))
    field = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    std = field.std()
    if std > 0:
        field = field / (2.0 * std)
    return np.clip(field, -1.0, 1.0)


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """Signed distance of pixel centres to the mask boundary, in pixels.

    The boundary is taken half-way between a foreground and a background pixel centre:
    a foreground pixel gets ``d - 0.5`` (``d`` = Euclidean distance to the nearest
    background pixel centre), a background pixel ``-(d - 0.5)`` with ``d`` the distance
    to the nearest foreground centre. Positive inside.

    Parameters
    ----------
    mask : (H, W) bool
        Must contain both foreground and background.

    Returns
    -------
    (H, W) float32, pixels
    """
    m = mask.astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(mask, inside - 0.5, 0.5 - outside)


def boundary_noise(
    mask: np.ndarray, pixels: float, rng: np.random.Generator, correlation_px: float = 12.0
) -> np.ndarray:
    """Randomly erode and dilate a silhouette boundary by up to ``pixels``.

    The boundary is moved by ``pixels * f`` along its normal, with ``f`` a smooth random
    field in ``[-1, 1]`` (:func:`smooth_random_field`): the new mask is
    ``signed_distance(mask) + pixels * f > 0``. Only pixels whose centre lies within
    ``pixels`` of the old boundary change, i.e. within ``pixels + 0.5`` of a pixel centre
    of the other class. Spatial variation mimics segmentation that bleeds in some places
    and bites in others.

    Parameters
    ----------
    mask : (H, W) bool
    pixels : float, pixels
        Largest boundary displacement; 0 returns a copy.
    rng : numpy.random.Generator
    correlation_px : float, pixels
        Length scale of the variation along the boundary.

    Returns
    -------
    (H, W) bool
    """
    mask = _as_mask(mask)
    if pixels <= 0 or mask.all() or not mask.any():
        return mask.copy()
    field = smooth_random_field(mask.shape, correlation_px, rng)
    return signed_distance(mask) + pixels * field > 0


def _discs(shape: tuple[int, int], centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Union of discs (pixel centres within ``radius`` of a centre).

    Parameters
    ----------
    shape : (int, int)
        ``(height, width)``.
    centres : (n, 2) int
        ``(v, u)`` disc centres (row, column).
    radii : (n,) float, pixels

    Returns
    -------
    (height, width) bool
    """
    out = np.zeros(shape, dtype=bool)
    # A handful of discs per mask: each is drawn in its own bounding box.
    for (cv, cu), r in zip(centres, radii, strict=True):
        k = int(np.floor(r))
        v0, v1 = max(cv - k, 0), min(cv + k + 1, shape[0])
        u0, u1 = max(cu - k, 0), min(cu + k + 1, shape[1])
        dv = np.arange(v0, v1)[:, None] - cv
        du = np.arange(u0, u1)[None, :] - cu
        out[v0:v1, u0:u1] |= dv * dv + du * du <= r * r
    return out


def _random_discs(
    shape: tuple[int, int],
    candidates: np.ndarray,
    count: int,
    radius_px: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Discs centred on ``count`` random candidate pixels, radii in ``[r/2, r]``."""
    flat = np.flatnonzero(candidates)
    picks = flat[rng.integers(0, len(flat), size=count)]
    centres = np.column_stack(np.unravel_index(picks, shape))
    radii = rng.uniform(0.5 * radius_px, radius_px, size=count)
    return _discs(shape, centres, radii)


def add_holes(
    mask: np.ndarray, count: int, radius_px: float, rng: np.random.Generator
) -> np.ndarray:
    """Punch ``count`` disc-shaped holes of missing data into the silhouette.

    Hole centres are uniform over the foreground pixels; radii are uniform in
    ``[radius_px / 2, radius_px]``. Only foreground pixels are removed, each hole removes
    at least its centre pixel.

    Parameters
    ----------
    mask : (H, W) bool
    count : int
        Number of holes; 0 returns a copy.
    radius_px : float, pixels
        Largest hole radius; 0 returns a copy.
    rng : numpy.random.Generator

    Returns
    -------
    (H, W) bool
    """
    mask = _as_mask(mask)
    if count <= 0 or radius_px <= 0 or not mask.any():
        return mask.copy()
    return mask & ~_random_discs(mask.shape, mask, int(count), radius_px, rng)


def add_blobs(
    mask: np.ndarray,
    count: int,
    radius_px: float,
    rng: np.random.Generator,
    margin_radii: float = 3.0,
) -> np.ndarray:
    """Add ``count`` false-foreground disc blobs near the silhouette.

    Blob centres are uniform over the *background* pixels inside the silhouette's
    bounding box grown by ``margin_radii * radius_px`` (clipped to the image), so that
    every blob adds foreground and lies where it can carve phantom volume into a visual
    hull. Radii are uniform in ``[radius_px / 2, radius_px]``. Only pixels are added.

    Parameters
    ----------
    mask : (H, W) bool
    count : int
        Number of blobs; 0 returns a copy (as does an empty or full mask).
    radius_px : float, pixels
        Largest blob radius; 0 returns a copy.
    rng : numpy.random.Generator
    margin_radii : float
        Growth of the bounding box, in blob radii.

    Returns
    -------
    (H, W) bool
    """
    mask = _as_mask(mask)
    if count <= 0 or radius_px <= 0 or not mask.any() or mask.all():
        return mask.copy()
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    grow = int(np.ceil(margin_radii * radius_px))
    v0, v1 = max(rows[0] - grow, 0), min(rows[-1] + grow + 1, mask.shape[0])
    u0, u1 = max(cols[0] - grow, 0), min(cols[-1] + grow + 1, mask.shape[1])
    candidates = np.zeros_like(mask)
    candidates[v0:v1, u0:u1] = ~mask[v0:v1, u0:u1]
    if not candidates.any():
        return mask.copy()
    return mask | _random_discs(mask.shape, candidates, int(count), radius_px, rng)


def occluder_box(
    shape: tuple[int, int], box_fraction: float, rng: np.random.Generator
) -> tuple[int, int, int, int]:
    """Geometry of a static rectangular occluder.

    The box is ``box_fraction`` of the image height tall and of its width wide, with its
    centre uniform over the central half of the image (cameras of a rig look at the
    capture volume, so that is where it can hide the subject). For the occluder to be
    static, pass a generator seeded by the camera only, never by the frame (as
    :func:`apply_noise` does).

    Parameters
    ----------
    shape : (int, int)
        ``(height, width)`` in pixels.
    box_fraction : float
        Side lengths as a fraction of the image sides, in ``[0, 1]``.
    rng : numpy.random.Generator

    Returns
    -------
    (v0, v1, u0, u1) : int
        Half-open pixel ranges ``mask[v0:v1, u0:u1]``.
    """
    height, width = shape
    bh = int(round(box_fraction * height))
    bw = int(round(box_fraction * width))
    cv, cu = rng.uniform(0.25, 0.75, size=2) * (height, width)
    v0 = int(np.clip(round(cv - bh / 2), 0, height - bh))
    u0 = int(np.clip(round(cu - bw / 2), 0, width - bw))
    return v0, v0 + bh, u0, u0 + bw


def add_occluder(mask: np.ndarray, box_fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Remove the foreground behind a static rectangular occluder.

    See :func:`occluder_box` for the geometry and for how to keep the occluder the same
    across the frames of a view (seed ``rng`` by the camera, not the frame).

    Parameters
    ----------
    mask : (H, W) bool
    box_fraction : float
        Box sides as a fraction of the image sides; 0 returns a copy.
    rng : numpy.random.Generator

    Returns
    -------
    (H, W) bool
    """
    mask = _as_mask(mask)
    out = mask.copy()
    if box_fraction <= 0:
        return out
    v0, v1, u0, u1 = occluder_box(mask.shape, box_fraction, rng)
    out[v0:v1, u0:u1] = False
    return out


@dataclass(frozen=True)
class NoiseConfig:
    """Strengths of the silhouette noise models; every default turns its model off.

    Attributes
    ----------
    boundary_px : float, pixels
        Largest boundary displacement of :func:`boundary_noise`.
    boundary_correlation_px : float, pixels
        Length scale of the boundary displacement along the contour.
    holes : int
        Holes per mask (:func:`add_holes`).
    hole_radius_px : float, pixels
        Largest hole radius.
    blobs : int
        False-foreground blobs per mask (:func:`add_blobs`).
    blob_radius_px : float, pixels
        Largest blob radius.
    occluder_fraction : float
        Occluder box sides as a fraction of the image sides (:func:`add_occluder`).
    occluder_views : tuple of int
        Camera indices (positions in the mask list) that get a static occluder.
    dropped_views : tuple of int
        Camera indices whose silhouettes are dropped (``None``, not written).
    seed : int
        Base seed, non-negative.
    """

    boundary_px: float = 0.0
    boundary_correlation_px: float = 12.0
    holes: int = 0
    hole_radius_px: float = 8.0
    blobs: int = 0
    blob_radius_px: float = 8.0
    occluder_fraction: float = 0.0
    occluder_views: tuple[int, ...] = field(default_factory=tuple)
    dropped_views: tuple[int, ...] = field(default_factory=tuple)
    seed: int = 0

    def __post_init__(self) -> None:
        for name in (
            "boundary_px",
            "boundary_correlation_px",
            "holes",
            "hole_radius_px",
            "blobs",
            "blob_radius_px",
            "occluder_fraction",
            "seed",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise InputError(f"noise.{name} must be a number, got {value!r}")
            if not np.isfinite(value) or value < 0:
                raise InputError(f"noise.{name} must be finite and >= 0, got {value!r}")
        for name in ("holes", "blobs", "seed"):
            if int(getattr(self, name)) != getattr(self, name):
                raise InputError(f"noise.{name} must be an integer, got {getattr(self, name)!r}")
        if self.occluder_fraction > 1:
            raise InputError(f"noise.occluder_fraction must be <= 1, got {self.occluder_fraction}")
        for name in ("occluder_views", "dropped_views"):
            views = tuple(int(i) for i in getattr(self, name))
            if any(i < 0 for i in views):
                raise InputError(f"noise.{name} must hold camera indices >= 0, got {views}")
            object.__setattr__(self, name, views)


def apply_noise(
    masks: Sequence[np.ndarray], config: NoiseConfig, frame: int, rng_seed: int | None = None
) -> list[np.ndarray | None]:
    """Apply all configured noise models to the masks of one frame, reproducibly.

    Order: static occluder (part of the scene), then the segmentation errors
    boundary noise, holes and blobs; dropped views become ``None``. Each model of camera
    ``c`` draws from ``np.random.default_rng([seed, model, frame, c])`` and the occluder
    from ``np.random.default_rng([seed, model, 0, c])`` (no frame: the same box in every
    frame of the view), so any frame is regenerated independently of the others and of
    which other models are switched on.

    Parameters
    ----------
    masks : sequence of (H_c, W_c) bool
        Clean silhouettes of one frame, one per camera, in camera order.
    config : NoiseConfig
        Strengths and views; view indices beyond ``len(masks)`` are ignored.
    frame : int
        Frame number, non-negative.
    rng_seed : int, optional
        Overrides ``config.seed``.

    Returns
    -------
    list of (H_c, W_c) bool or None
        Noisy masks; ``None`` for a dropped view (the writer skips it).
    """
    seed = int(config.seed if rng_seed is None else rng_seed)
    if frame < 0 or seed < 0:
        raise ValueError(f"apply_noise: frame and seed must be >= 0, got {frame}, {seed}")

    def rng(stream: int, cam: int, frame_key: int = frame) -> np.random.Generator:
        return np.random.default_rng([seed, stream, int(frame_key), cam])

    out: list[np.ndarray | None] = []
    for cam, mask in enumerate(masks):
        if cam in config.dropped_views:
            out.append(None)
            continue
        m = _as_mask(mask).copy()
        if cam in config.occluder_views:
            m = add_occluder(m, config.occluder_fraction, rng(_STREAM_OCCLUDER, cam, 0))
        m = boundary_noise(
            m, config.boundary_px, rng(_STREAM_BOUNDARY, cam), config.boundary_correlation_px
        )
        m = add_holes(m, int(config.holes), config.hole_radius_px, rng(_STREAM_HOLES, cam))
        m = add_blobs(m, int(config.blobs), config.blob_radius_px, rng(_STREAM_BLOBS, cam))
        out.append(m)
    return out


def _as_mask(mask: np.ndarray) -> np.ndarray:
    """A 2-D boolean view of ``mask`` (raises ``ValueError`` for other shapes)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.ndim != 2:
        raise ValueError(f"a mask must be 2-D, got shape {mask.shape}")
    return mask
