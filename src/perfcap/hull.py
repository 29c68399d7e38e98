"""Visual hull: the silhouettes of one frame to an oriented surface mesh.

Algorithm
---------
The hull is the zero level set of a signed *occupancy function* ``f(X)`` (metres,
positive inside), carved hierarchically and meshed by marching cubes:

1. **Per-view signed distance.** Each silhouette gets a signed distance transform
   (``cv2.distanceTransform``, 5x5 chamfer, pixels, positive inside; the contour lies
   half-way between a foreground and a background pixel centre), computed only over
   the silhouette's bounding box grown by a margin, and only from foreground where
   the carving box projects (anything else cannot be explained by the hull). Outside
   that crop it is extended by a continuous bound that never makes a point nearer to
   the silhouette than it is.
2. **Votes.** In view ``i`` a point projects to ``s_i`` pixels from the contour and
   ``beta_i`` pixels from the image border (positive inside the image). With
   ``outside_policy='no_vote'`` (default) ``a_i = max(s_i, -beta_i)``: a point outside
   the image is positive, i.e. the view does not carve it; with ``'carve'``
   ``a_i = min(s_i, beta_i)``: the image border acts as a silhouette contour.
   ``b_i = min(s_i, beta_i)`` says whether the view *sees the point inside its
   silhouette*. Pixels become metres through ``depth / focal`` so that views are
   comparable. Points behind a camera, or beyond the radius where its lens model
   folds back into the image, are unseen by it.
3. **Occupancy.** ``f = min(a_(k+1), b_[m], box)``: ``a_(k+1)`` is the (k+1)-th smallest
   ``a_i`` (a point may lie outside the silhouettes of ``k = tolerance`` views),
   ``b_[m]`` the ``m``-th largest ``b_i`` (at least ``m = min_views`` views must see it
   inside their silhouette) and ``box`` the signed distance to the bounding box (the
   hull is closed by planar caps where the box cuts the subject). With ``k = 0`` and
   every point seen by all views, ``f`` is the minimum over views.
4. **Hierarchy.** A cubic grid over the box starts with cells of ``voxel_size * 2**L``
   (about 16 along the longest side). A cell is *decided* in a view when the sign of
   ``a_i`` (and ``b_i``) cannot change over it: ``|a_i(centre)|`` exceeds the exact
   angular radius of the cell's circumscribed sphere, projected to pixels (times a
   bound on the lens distortion's magnification), plus a slack covering the nearest-
   pixel lookup, bilinear interpolation and the chamfer's error. Counting views that
   decide a cell inside or outside decides the order statistics, so whole cells are
   kept or carved; only undecided cells are split into 8. Work grows with the surface
   area, never with the volume.
5. **Surface.** ``f`` is evaluated (bilinear lookups, float32) only at the fine grid
   nodes of the undecided cells of the last level (cells of two voxels), and marching
   cubes (``skimage``, Lewiner, masked to those cubes) extracts ``f = 0``. Every
   decided cell has one sign on all its corners, so no surface crosses an unmasked
   cube and the mesh is closed. Each vertex is then moved along its grid edge to the
   zero of ``f`` itself (regula falsi), not of its linear interpolation: ``f`` bends
   inside a voxel where the cones of two views meet and on thin parts. Faces are
   wound counter-clockwise seen from outside; vertex normals are area-weighted face
   normals, hence outward. Vertices are unique.

Measured (``benchmarks/bench_hull.py``, one core): 8 views at 1600x1200 and 1 cm take
about 0.2 s per frame, 40k vertices for the crane subject.

Bounding volume
---------------
Unless a ``box`` is given, it is the bounding box of the intersection of the cones
through the views' silhouette bounding boxes (the extent of the polytope's vertices). With
``no_vote``, a side of a silhouette's bounding box that touches the image border does
not constrain (the subject may continue outside that view), and an empty silhouette
constrains nothing. With a tolerance ``k``, the box is the union over the subsets of
views that leave ``k`` views out (or over view pairs, when there are fewer of those).

Views and errors
----------------
A ``None`` mask is a missing view: the hull is carved from the others and
:attr:`HullResult.views_used` records which ones took part. Fewer usable views than
``max(2, min_views)`` raises :class:`~perfcap.errors.InputError` naming the frame (one
view bounds no volume). An empty hull (e.g. the subject out of view, or silhouettes
that do not intersect) is a valid result with :attr:`HullResult.empty` set, zero
vertices, and writes a PLY that reads back.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
import numbers
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from math import comb

import cv2
import numpy as np

from perfcap.cameras import Camera, distort, pixels_to_normalised, undistort
from perfcap.errors import InputError
from perfcap.io import read_mesh, read_mesh_comments, write_mesh
from perfcap.render import distortion_valid_radius

OUTSIDE_POLICIES = ("no_vote", "carve")
COARSE_CELLS = 16
"""Cells along the longest side of the box at the coarsest level."""
LOOKUP_SLACK_PX = 1.5
"""Pixels added to a cell's projected radius before a view decides it: the nearest-pixel
lookup at the centre is within 0.71 px of the exact value and bilinear evaluation at the
corners within another 0.71 px (the distance transform is 1-Lipschitz)."""
CHAMFER_ERROR = 0.025
"""Bound on the relative error of OpenCV's 5x5 chamfer distance (measured: within 2%);
decisions demand this much more distance."""
BOX_MARGIN_VOXELS = 2
"""Voxels added around an automatic box so that its walls never form the surface."""
NEAR = 1e-3
"""Metres: points closer to a camera's plane than this are treated as unseen by it."""
CHUNK = 1 << 17
"""Points per vectorised batch; bounds the memory of the per-view arrays."""
NUDGE = 1e-3
"""Node values within this fraction of a voxel of 0 are moved off it, so marching cubes
never places a vertex on a grid node (which would duplicate vertices)."""
REFINE_STEPS = 2
"""Regula falsi steps that move each vertex to the occupancy's zero along its edge."""
COMMENT_KEY = "perfcap_hull"
"""Prefix of the PLY comment line that holds the hull's metadata as JSON."""

_CORNERS = np.array(list(itertools.product((0, 1), repeat=3)), dtype=np.int64)
_NODES_3 = np.array(list(itertools.product((0, 1, 2), repeat=3)), dtype=np.int64)
_BOX_EDGES = [
    (i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(_CORNERS[i] != _CORNERS[j]) == 1
]


@dataclass(frozen=True)
class HullResult:
    """The visual hull of one frame.

    Attributes
    ----------
    vertices : (n, 3) float64, metres
        Surface vertices, all distinct.
    faces : (m, 3) int64
        Triangles, counter-clockwise seen from outside; the mesh is closed.
    normals : (n, 3) float64
        Unit outward vertex normals.
    views_used : tuple of str
        Names of the cameras whose silhouettes carved the hull.
    views_missing : tuple of str
        Names of the cameras without a silhouette (``None`` mask).
    empty : bool
        Whether the hull is empty (then ``vertices`` and ``faces`` have no rows).
    voxel_size : float, metres
        Edge of the finest voxel.
    box : (2, 3) float, metres
        Lower and upper corner of the carved box.
    stats : dict
        Counts and timings (JSON-serialisable): see :func:`carve_hull`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    views_used: tuple[str, ...]
    views_missing: tuple[str, ...]
    empty: bool
    voxel_size: float
    box: np.ndarray
    stats: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SilhouetteView:
    """A camera with the signed distance transform of its silhouette, ready for lookups.

    Attributes
    ----------
    camera : Camera
    sdf : (hc, wc) float32, pixels, or None
        Signed distance to the silhouette contour over a crop of the image, positive
        inside. None for a mask without contour (all background or all foreground).
    offset : (2,) int
        ``(u0, v0)``: pixel of the image at ``sdf[0, 0]``.
    constant : float, pixels
        The signed distance everywhere when ``sdf`` is None.
    no_vote : bool
        Outside policy: ``True`` when a point outside the image is not carved.
    """

    camera: Camera
    sdf: np.ndarray | None
    offset: tuple[int, int]
    constant: float
    no_vote: bool

    @property
    def focal(self) -> float:
        """Focal length (pixels) that converts image distances to metres at a depth."""
        return float(np.sqrt(self.camera.K[0, 0] * self.camera.K[1, 1]))

    @property
    def focal_max(self) -> float:
        """Largest stretch of the intrinsic matrix (pixels per normalised unit)."""
        K = self.camera.K
        return float(max(K[0, 0] + abs(K[0, 1]), K[1, 1]))

    @property
    def valid_radius(self) -> float:
        """Normalised radius beyond which the distortion model folds back (inf if never)."""
        if not self.camera.has_distortion:
            return float("inf")
        return distortion_valid_radius(self.camera.dist)


# ---------------------------------------------------------------------------------------
# Per-view signed distances
# ---------------------------------------------------------------------------------------


def silhouette_sdf(
    mask: np.ndarray, margin_px: int, region: tuple[int, int, int, int] | None = None
) -> tuple[np.ndarray | None, tuple[int, int], float]:
    """Signed distance transform of a silhouette over its bounding box plus a margin.

    The contour lies half-way between foreground and background pixel centres: a
    foreground pixel gets ``d - 0.5`` (``d``: distance to the nearest background pixel
    centre), a background pixel ``0.5 - d`` (``d``: to the nearest foreground centre).
    ``d`` is OpenCV's 5x5 chamfer distance, three times faster than the exact one: 1
    exact, sqrt(2) and sqrt(5) (the steps that place the surface) within 2%, and within
    :data:`CHAMFER_ERROR` of Euclidean at any range. Beyond the image border nothing is
    known, so the border is not a contour (OpenCV ignores the outside of the array).

    Parameters
    ----------
    mask : (H, W) bool
    margin_px : int
        Pixels kept around the silhouette's bounding box (clipped to the image).
    region : (u0, u1, v0, v1), optional
        Half-open pixel ranges outside which foreground is ignored (where nothing in
        the carving box projects; it cannot be explained and would only enlarge the
        transform).

    Returns
    -------
    sdf : (hc, wc) float32, pixels, or None
        None when the mask is all background or all foreground.
    offset : (u0, v0) int
        Image pixel of ``sdf[0, 0]``.
    constant : float, pixels
        For an ``sdf`` of None: ``-(H + W)`` for an empty mask, ``H + W`` for a full one
        (farther than any pixel from the missing contour).
    """
    height, width = mask.shape
    ru0, ru1, rv0, rv1 = (0, width, 0, height) if region is None else region
    inner = np.ascontiguousarray(mask[rv0:rv1, ru0:ru1]).view(np.uint8)
    u, v, w, h = cv2.boundingRect(inner) if inner.size else (0, 0, 0, 0)
    if w == 0:
        return None, (0, 0), -float(height + width)
    margin = max(int(margin_px), 1)
    v0, v1 = max(rv0 + v - margin, 0), min(rv0 + v + h + margin, height)
    u0, u1 = max(ru0 + u - margin, 0), min(ru0 + u + w + margin, width)
    crop = np.zeros((v1 - v0, u1 - u0), dtype=np.uint8)
    # Only the region's foreground, within the crop.
    cv0, cv1 = max(v0, rv0), min(v1, rv1)
    cu0, cu1 = max(u0, ru0), min(u1, ru1)
    crop[cv0 - v0 : cv1 - v0, cu0 - u0 : cu1 - u0] = mask[cv0:cv1, cu0:cu1]
    if crop.all():
        return None, (0, 0), float(height + width)
    if min(crop.shape) < 2:  # bilinear lookups need 2 x 2 (a 1-pixel-wide image)
        pad = ((0, max(2 - crop.shape[0], 0)), (0, max(2 - crop.shape[1], 0)))
        crop = np.pad(crop, pad, "edge")
    inside = cv2.distanceTransform(crop, cv2.DIST_L2, cv2.DIST_MASK_5)
    outside = cv2.distanceTransform(1 - crop, cv2.DIST_L2, cv2.DIST_MASK_5)
    # One of the two is zero at every pixel: d_in - 0.5 inside, 0.5 - d_out outside.
    inside -= outside
    inside += 0.5
    inside -= crop
    return inside, (int(u0), int(v0)), 0.0


def box_region(camera: Camera, box: np.ndarray, margin_px: int) -> tuple[int, int, int, int] | None:
    """Pixel rectangle that contains the projection of a box, grown by a margin.

    Parameters
    ----------
    camera : Camera
    box : (2, 3) float, metres
    margin_px : int

    Returns
    -------
    (u0, u1, v0, v1) int or None
        Half-open pixel ranges clipped to the image; None (the whole image) when part
        of the box lies behind the camera or where the lens model folds.
    """
    # With distortion a box edge projects to a curve: sample the edges.
    t = np.linspace(0.0, 1.0, 17 if camera.has_distortion else 2)
    ends = box[_CORNERS, [0, 1, 2]]
    points = np.concatenate([ends[i] + t[:, None] * (ends[j] - ends[i]) for i, j in _BOX_EDGES])
    xc = camera.to_camera(points)
    if np.any(xc[:, 2] <= NEAR):
        return None
    radius = distortion_valid_radius(camera.dist) if camera.has_distortion else np.inf
    xn = xc[:, :2] / xc[:, 2:]
    if np.any(np.einsum("ij,ij->i", xn, xn) >= radius * radius):
        return None
    u, v = _to_pixels(camera, xn[:, 0], xn[:, 1])
    u0 = int(np.clip(np.floor(u.min()) - margin_px, 0, camera.width))
    u1 = int(np.clip(np.ceil(u.max()) + margin_px + 1, 0, camera.width))
    v0 = int(np.clip(np.floor(v.min()) - margin_px, 0, camera.height))
    v1 = int(np.clip(np.ceil(v.max()) + margin_px + 1, 0, camera.height))
    return u0, u1, v0, v1


def prepare_view(
    camera: Camera,
    mask: np.ndarray,
    margin_px: int,
    outside_policy: str = "no_vote",
    region: tuple[int, int, int, int] | None = None,
) -> SilhouetteView:
    """Precompute what a view needs for carving.

    Parameters
    ----------
    camera : Camera
    mask : (height, width) bool
    margin_px : int
        Crop margin of the distance transform (see :func:`silhouette_sdf`).
    outside_policy : {'no_vote', 'carve'}
    region : (u0, u1, v0, v1), optional
        Where foreground counts (see :func:`silhouette_sdf`, :func:`box_region`).

    Returns
    -------
    SilhouetteView
    """
    sdf, offset, constant = silhouette_sdf(np.asarray(mask, dtype=bool), margin_px, region)
    return SilhouetteView(camera, sdf, offset, constant, outside_policy == "no_vote")


def sample_sdf(view: SilhouetteView, u: np.ndarray, v: np.ndarray, bilinear: bool) -> np.ndarray:
    """Signed distance to the silhouette contour at image points.

    Outside the crop the value is extended from the nearest crop point ``q`` at
    distance ``d``: ``-hypot(s(q), d)`` where ``s(q) < 0`` (the silhouette lies inside
    the crop, so this never makes a point nearer to it than it is) and ``s(q) - d``
    where ``s(q) >= 0`` (only at the image border, beyond which the value is not used
    for a decision). Both are continuous.

    Parameters
    ----------
    view : SilhouetteView
    u, v : (n,) float
        Image coordinates, pixels.
    bilinear : bool
        Bilinear interpolation (smooth, for surface placement) or nearest pixel (for
        decisions).

    Returns
    -------
    (n,) float, pixels
        Positive inside the silhouette.
    """
    if view.sdf is None or len(u) == 0:
        return np.full(len(u), view.constant, dtype=u.dtype)
    hc, wc = view.sdf.shape
    cu = u - view.offset[0]
    cv = v - view.offset[1]
    inside_crop = cu.min() >= 0 and cv.min() >= 0 and cu.max() <= wc - 1 and cv.max() <= hc - 1
    if inside_crop:  # the usual case for surface nodes: no clipping to do
        uq, vq = cu, cv
    else:
        uq = np.clip(cu, 0.0, wc - 1.0)
        vq = np.clip(cv, 0.0, hc - 1.0)
    flat = view.sdf.ravel()
    if bilinear:
        # The crop is at least 2 x 2; floors stay in the coordinates' dtype so that
        # float32 input keeps float32 arithmetic.
        i0 = np.minimum(np.floor(uq), wc - 2)
        j0 = np.minimum(np.floor(vq), hc - 2)
        fu = uq - i0
        fv = vq - j0
        index = j0.astype(np.int32) * wc + i0.astype(np.int32)
        s00 = np.take(flat, index)
        s01 = np.take(flat, index + 1)
        index += wc
        s10 = np.take(flat, index)
        s11 = np.take(flat, index + 1)
        top = s00 + (s01 - s00) * fu
        s = top + (s10 + (s11 - s10) * fu - top) * fv
    else:
        index = (vq + 0.5).astype(np.int64) * wc + (uq + 0.5).astype(np.int64)
        s = np.take(flat, index).astype(u.dtype)
    if inside_crop:
        return s
    out = np.flatnonzero((cu != uq) | (cv != vq))
    if len(out):
        d = np.hypot(cu[out] - uq[out], cv[out] - vq[out])
        so = s[out]
        s[out] = np.where(so >= 0.0, so - d, -np.hypot(so, d))
    return s


def border_distance(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    """Signed distance to the image rectangle ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``.

    Parameters
    ----------
    u, v : (n,) float
        Image coordinates, pixels.
    width, height : int

    Returns
    -------
    (n,) float, pixels
        Positive inside the image.
    """
    beta = np.minimum(np.minimum(u, (width - 1) - u), np.minimum(v, (height - 1) - v))
    beta += 0.5
    out = np.flatnonzero(beta < 0.0)
    if len(out):
        uo, vo = u[out], v[out]
        ex = np.maximum(np.maximum(-0.5 - uo, uo - (width - 0.5)), 0.0)
        ey = np.maximum(np.maximum(-0.5 - vo, vo - (height - 0.5)), 0.0)
        beta[out] = -np.hypot(ex, ey)
    return beta


def _to_pixels(camera: Camera, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ideal normalised coordinates to pixels, through the lens distortion."""
    if camera.has_distortion:
        xy = distort(np.column_stack([x, y]), camera.dist).astype(x.dtype)
        x, y = xy[:, 0], xy[:, 1]
    K = camera.K.astype(x.dtype)
    return K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]


def _votes(view: SilhouetteView, s: np.ndarray, beta: np.ndarray) -> tuple:
    """``a`` (carving) and ``b`` (seen inside) terms of a view, same units as ``s``."""
    b = np.minimum(s, beta)
    a = np.maximum(s, -beta) if view.no_vote else b.copy()
    return a, b


def _border_is_moot(view: SilhouetteView, u: np.ndarray, v: np.ndarray, s: np.ndarray) -> bool:
    """Whether the image border changes no vote: every point lies in the crop and nearer
    to the contour than the crop is to the border (then ``a = b = s``)."""
    if view.sdf is None or len(s) == 0:
        return False
    hc, wc = view.sdf.shape
    u0, v0 = view.offset
    cam = view.camera
    gap = min(u0, v0, cam.width - (u0 + wc), cam.height - (v0 + hc)) + 0.5
    if gap <= 0.5 or max(-float(s.min()), float(s.max())) >= gap:
        return False
    return bool(
        u.min() >= u0 and v.min() >= v0 and u.max() <= u0 + wc - 1 and v.max() <= v0 + hc - 1
    )


def view_values(view: SilhouetteView, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A view's terms of the occupancy function at points, in metres.

    Computed in the precision of ``points``: float32 (0.3 micrometre at 5 m, 1e-4 px)
    halves the memory traffic of the surface evaluation, which dominates carving.

    Parameters
    ----------
    view : SilhouetteView
    points : (n, 3) float32 or float64, metres

    Returns
    -------
    a : (n,) float, metres
        Positive unless the view carves the point (see the module docstring).
    b : (n,) float, metres
        Positive where the view sees the point inside its silhouette.
    """
    return _view_values(view, np.ascontiguousarray(np.asarray(points).T))


def _view_values(view: SilhouetteView, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`view_values` on coordinate rows ``(3, n)``.

    Rows rather than an ``(n, 3) @ (3, 3)`` product, which numpy runs several times
    slower; coefficients in the rows' dtype so that float32 stays float32.
    """
    cam = view.camera
    X, Y, Z = rows
    R = cam.R.astype(rows.dtype)
    t = cam.t.astype(rows.dtype)
    z = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
    valid = z > NEAR
    inverse = 1.0 / np.where(valid, z, 1.0)
    x = (R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]) * inverse
    y = (R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]) * inverse
    radius = view.valid_radius
    if np.isfinite(radius):
        valid &= x * x + y * y < radius * radius
        x = np.where(valid, x, 0.0)
        y = np.where(valid, y, 0.0)
    u, v = _to_pixels(cam, x, y)
    s = sample_sdf(view, u, v, bilinear=True)
    if _border_is_moot(view, u, v, s):
        a, b = s, s.copy()
    else:
        a, b = _votes(view, s, border_distance(u, v, cam.width, cam.height))
    to_metres = z / view.focal
    a *= to_metres
    b *= to_metres
    if not valid.all():
        # Unseen points (behind the camera, or where the lens model folds): a fixed value
        # far outside any carving band, with the sign of the policy.
        far = 1e3
        a[~valid] = far if view.no_vote else -far
        b[~valid] = -far
    return a, b


def _distortion_gain(dist: np.ndarray, radii: Sequence[np.ndarray]) -> np.ndarray:
    """Bound on the distortion map's stretch over radial ranges given by sample radii."""
    k1, k2, p1, p2, k3 = dist
    gain = np.zeros_like(radii[0])
    for r in radii:
        r2 = r * r
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        slope = 1.0 + r2 * (3.0 * k1 + r2 * (5.0 * k2 + r2 * 7.0 * k3))
        gain = np.maximum(gain, np.maximum(np.abs(radial), np.abs(slope)))
    return 1.05 * gain + 6.0 * (abs(p1) + abs(p2)) * radii[-1]


def view_decisions(
    view: SilhouetteView, centres: np.ndarray, rho: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where a view decides the sign of its terms over whole cells.

    A cell is the ball of radius ``rho`` around its centre. Seen from the camera it
    spans a cone of half-angle ``alpha = asin(rho / |c|)`` around a ray at ``theta``
    from the optical axis, i.e. at most ``tan(theta + alpha) - tan(theta)`` normalised
    units from the centre's projection, times the lens distortion's stretch.

    Parameters
    ----------
    view : SilhouetteView
    centres : (n, 3) float, metres
        Cell centres.
    rho : float, metres
        Radius of the cells' circumscribed spheres.

    Returns
    -------
    pos_a, neg_a, pos_b, neg_b : (n,) bool
        Whether ``a`` (resp. ``b``) is positive (negative) everywhere in the cell.
    """
    cam = view.camera
    X, Y, Z = np.asarray(centres, dtype=np.float64).T
    R, t = cam.R, cam.t
    xc0 = R[0, 0] * X + R[0, 1] * Y + R[0, 2] * Z + t[0]
    xc1 = R[1, 0] * X + R[1, 1] * Y + R[1, 2] * Z + t[1]
    z = R[2, 0] * X + R[2, 1] * Y + R[2, 2] * Z + t[2]
    lateral = np.hypot(xc0, xc1)
    distance = np.maximum(np.hypot(lateral, z), 1e-12)
    sin_a = np.minimum(rho / distance, 1.0)
    cos_a = np.sqrt(1.0 - sin_a * sin_a)
    cos_t, sin_t = z / distance, lateral / distance
    cos_far = cos_t * cos_a - sin_t * sin_a  # cos(theta + alpha)
    cos_near = cos_t * cos_a + sin_t * sin_a  # cos(theta - alpha)
    # The whole cell in front of the camera, within 85 degrees of the optical axis (the
    # projected radius grows without bound towards 90 degrees).
    certain = (cos_far > 0.087) & (z > NEAR + rho)
    unseen = (cos_near < 0.0) | (z + rho < NEAR)  # the whole cell behind the camera plane
    inverse = 1.0 / np.where(certain, z, 1.0)
    tan_t = lateral * inverse
    tan_far = (sin_t * cos_a + cos_t * sin_a) / np.where(certain, cos_far, 1.0)
    r_norm = tan_far - tan_t
    x = np.where(certain, xc0 * inverse, 0.0)
    y = np.where(certain, xc1 * inverse, 0.0)
    radius = view.valid_radius
    if np.isfinite(radius):
        sin_near = sin_t * cos_a - cos_t * sin_a
        tan_near = np.where(sin_near > 0, sin_near / np.maximum(cos_near, 1e-12), 0.0)
        unseen |= certain & (tan_near > radius)
        certain &= tan_far < radius
        r_norm = r_norm * _distortion_gain(cam.dist, (tan_t, tan_near, tan_far))
        x = np.where(certain, x, 0.0)
        y = np.where(certain, y, 0.0)
    u, v = _to_pixels(cam, x, y)
    r_px = view.focal_max * r_norm
    s = sample_sdf(view, u, v, bilinear=False)
    if view.sdf is not None:
        # The extension beyond the crop changes by up to sqrt(2) px per pixel.
        hc, wc = view.sdf.shape
        cu = u - view.offset[0]
        cv = v - view.offset[1]
        outside_crop = (cu < 0) | (cu > wc - 1) | (cv < 0) | (cv > hc - 1)
        r_px[outside_crop] *= np.sqrt(2.0)
    r_px += LOOKUP_SLACK_PX
    r_px *= 1.0 + CHAMFER_ERROR
    a, b = _votes(view, s, border_distance(u, v, cam.width, cam.height))
    pos_a = certain & (a > r_px)
    neg_a = certain & (a < -r_px)
    pos_b = certain & (b > r_px)
    neg_b = certain & (b < -r_px)
    if view.no_vote:
        pos_a |= unseen
    else:
        neg_a |= unseen
    neg_b |= unseen
    return pos_a, neg_a, pos_b, neg_b


def box_distance(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Signed distance to an axis-aligned box, metres, positive inside.

    Parameters
    ----------
    points : (n, 3) float, metres
    box : (2, 3) float, metres
        Lower and upper corners.

    Returns
    -------
    (n,) float, metres
    """
    rows = np.asarray(points).T
    lo = box[0].astype(rows.dtype)
    hi = box[1].astype(rows.dtype)
    # Per coordinate row: numpy reduces short trailing axes slowly.
    d = np.minimum(rows[0] - lo[0], hi[0] - rows[0])
    for axis in (1, 2):
        np.minimum(d, rows[axis] - lo[axis], out=d)
        np.minimum(d, hi[axis] - rows[axis], out=d)
    out = np.flatnonzero(d < 0.0)
    if len(out):
        p = rows[:, out].T
        excess = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        d[out] = -np.sqrt(np.einsum("ij,ij->i", excess, excess))
    return d


# ---------------------------------------------------------------------------------------
# Occupancy and cell classification
# ---------------------------------------------------------------------------------------


def _order_statistics(a: np.ndarray, b: np.ndarray, tolerance: int, min_views: int) -> np.ndarray:
    """``min((k+1)-th smallest of a, m-th largest of b)`` over the views (axis 0)."""
    n = a.shape[0]
    if min_views > n:
        return np.full(a.shape[1], -np.inf)
    if tolerance >= n:
        f = np.full(a.shape[1], np.inf)
    elif tolerance == 0:
        f = a.min(axis=0)
    else:
        f = np.partition(a, tolerance, axis=0)[tolerance]
    # The m-th largest b is below f only where fewer than m views have b >= f; usually
    # (every view sees the point) none, so the partial sort runs on a few columns.
    low = np.flatnonzero(np.count_nonzero(b >= f, axis=0) < min_views)
    if len(low):
        f2 = -np.partition(-b[:, low], min_views - 1, axis=0)[min_views - 1]
        f[low] = np.minimum(f[low], f2)
    return f


def occupancy(
    views: Sequence[SilhouetteView],
    points: np.ndarray,
    tolerance: int = 0,
    min_views: int = 2,
    box: np.ndarray | None = None,
) -> np.ndarray:
    """The hull's occupancy function at points (see the module docstring).

    Parameters
    ----------
    views : sequence of SilhouetteView
    points : (n, 3) float, metres
    tolerance : int
        Views in which a point may lie outside the silhouette.
    min_views : int
        Views that must see a point inside their silhouette.
    box : (2, 3) float, metres, optional
        Carving box; points outside it are outside the hull.

    Returns
    -------
    (n,) float32, metres
        Positive inside the hull; roughly the distance to its surface near it.
    """
    points = np.asarray(points).reshape(-1, 3)
    out = np.empty(len(points), dtype=np.float32)
    for start in range(0, len(points), CHUNK):
        chunk = points[start : start + CHUNK].astype(np.float32)
        rows = np.ascontiguousarray(chunk.T)
        a = np.empty((len(views), len(chunk)), dtype=np.float32)
        b = np.empty_like(a)
        for i, view in enumerate(views):
            a[i], b[i] = _view_values(view, rows)
        f = _order_statistics(a, b, tolerance, min_views)
        if box is not None:
            f = np.minimum(f, box_distance(chunk, box.astype(np.float32)))
        out[start : start + CHUNK] = f
    return out


def classify_cells(
    views: Sequence[SilhouetteView],
    centres: np.ndarray,
    rho: float,
    tolerance: int,
    min_views: int,
    box: np.ndarray,
) -> np.ndarray:
    """Decide cells as wholly inside, wholly outside or undecided.

    The (k+1)-th smallest ``a`` is positive over a cell when at most ``k`` views fail
    to decide ``a`` positive, and negative when ``k + 1`` views decide it negative; the
    ``m``-th largest ``b`` is positive when ``m`` views decide it positive and negative
    when fewer than ``m`` views fail to decide it negative.

    Parameters
    ----------
    views : sequence of SilhouetteView
    centres : (n, 3) float, metres
    rho : float, metres
        Radius of the cells' circumscribed spheres.
    tolerance, min_views : int
        As in :func:`occupancy`.
    box : (2, 3) float, metres

    Returns
    -------
    (n,) int8
        1 inside, -1 outside, 0 undecided.
    """
    status = np.empty(len(centres), dtype=np.int8)
    for start in range(0, len(centres), CHUNK):
        chunk = centres[start : start + CHUNK]
        not_pos_a = np.zeros(len(chunk), dtype=np.int32)
        neg_a = np.zeros_like(not_pos_a)
        pos_b = np.zeros_like(not_pos_a)
        not_neg_b = np.zeros_like(not_pos_a)
        for view in views:
            pa, na, pb, nb = view_decisions(view, chunk, rho)
            not_pos_a += ~pa
            neg_a += na
            pos_b += pb
            not_neg_b += ~nb
        d_box = box_distance(chunk, box)
        inside = (not_pos_a <= tolerance) & (pos_b >= min_views) & (d_box > rho)
        outside = (neg_a > tolerance) | (not_neg_b < min_views) | (d_box < -rho)
        status[start : start + CHUNK] = np.where(inside, 1, np.where(outside, -1, 0))
    return status


# ---------------------------------------------------------------------------------------
# Bounding volume
# ---------------------------------------------------------------------------------------


def _silhouette_halfspaces(
    camera: Camera, mask: np.ndarray, no_vote: bool
) -> tuple[np.ndarray, np.ndarray] | None:
    """Half-spaces ``A X <= b`` of the cone through a silhouette's bounding box.

    Returns None when the view does not constrain the box (an empty silhouette or one
    touching all four image borders, under ``no_vote``); an infeasible pair of
    half-spaces for an empty silhouette under ``carve``.
    """
    height, width = mask.shape
    rows = np.flatnonzero(mask.any(axis=1))
    forward = np.concatenate([-camera.R[2], [camera.t[2] - NEAR]])  # depth >= NEAR
    if len(rows) == 0:
        if no_vote:
            return None
        return np.array([forward[:3], -forward[:3]]), np.array([-1.0, -1.0])
    cols = np.flatnonzero(mask.any(axis=0))
    u0, u1, v0, v1 = cols[0] - 0.5, cols[-1] + 0.5, rows[0] - 0.5, rows[-1] + 0.5
    sides = {
        "left": not (no_vote and cols[0] == 0),
        "right": not (no_vote and cols[-1] == width - 1),
        "top": not (no_vote and rows[0] == 0),
        "bottom": not (no_vote and rows[-1] == height - 1),
    }
    if not any(sides.values()):
        return None
    # The rectangle's outline, undistorted: its normalised bounding box contains the
    # undistorted silhouette (a margin of a pixel covers the sampling of the outline).
    t = np.linspace(0.0, 1.0, 33)
    outline = np.concatenate(
        [
            np.column_stack([u0 + (u1 - u0) * t, np.full_like(t, v0)]),
            np.column_stack([u0 + (u1 - u0) * t, np.full_like(t, v1)]),
            np.column_stack([np.full_like(t, u0), v0 + (v1 - v0) * t]),
            np.column_stack([np.full_like(t, u1), v0 + (v1 - v0) * t]),
        ]
    )
    xn = pixels_to_normalised(outline, camera.K)
    if camera.has_distortion:
        xn = undistort(xn, camera.dist)
    pad = 1.0 / min(camera.K[0, 0], camera.K[1, 1])
    x0, y0 = xn.min(axis=0) - pad
    x1, y1 = xn.max(axis=0) + pad
    # Camera-frame half-spaces n . x_cam >= 0, with x_cam = R X + t.
    normals = []
    if sides["left"]:
        normals.append([1.0, 0.0, -x0])
    if sides["right"]:
        normals.append([-1.0, 0.0, x1])
    if sides["top"]:
        normals.append([0.0, 1.0, -y0])
    if sides["bottom"]:
        normals.append([0.0, -1.0, y1])
    n = np.array(normals)
    A = np.vstack([-(n @ camera.R), forward[:3]])
    b = np.concatenate([n @ camera.t, [forward[3]]])
    return A, b


def _polytope_box(A: np.ndarray, b: np.ndarray, bounds: np.ndarray) -> np.ndarray | None:
    """Bounding box of ``{X : A X <= b}`` within ``bounds``, from the polytope's vertices.

    The extent of a bounded polytope along an axis is reached at a vertex, and a vertex
    is where three of its planes meet: every triple of planes is solved at once and the
    points inside all half-spaces are kept. (Six linear programmes give the same box, but
    importing scipy.optimize costs a hull job more than carving the hull.)

    Parameters
    ----------
    A : (m, 3) float
    b : (m,) float
        Half-spaces ``A X <= b``, metres.
    bounds : (2, 3) float, metres
        The box the polytope is clipped to.

    Returns
    -------
    (2, 3) float, metres, or None when the polytope is empty.
    """
    planes = np.vstack([A, np.eye(3), -np.eye(3)])
    offsets = np.concatenate([b, bounds[1], -bounds[0]])
    norms = np.linalg.norm(planes, axis=1)
    keep = norms > 0
    if np.any(offsets[~keep] < 0):
        return None  # 0 . X <= negative: nothing satisfies it
    planes, offsets = planes[keep] / norms[keep, None], offsets[keep] / norms[keep]
    triples = np.fromiter(
        itertools.combinations(range(len(planes)), 3), dtype=np.dtype((np.intp, 3))
    )
    M = planes[triples]
    solvable = np.abs(np.linalg.det(M)) > 1e-9
    M, rhs = M[solvable], offsets[triples[solvable]]
    vertices = np.linalg.solve(M, rhs[..., None])[..., 0]
    scale = 1.0 + float(np.abs(bounds).max())
    inside = np.all(vertices @ planes.T <= offsets + 1e-9 * scale, axis=1)
    if not inside.any():
        return None
    vertices = vertices[inside]
    return np.array([vertices.min(axis=0), vertices.max(axis=0)])


def automatic_box(
    cameras: Sequence[Camera],
    masks: Sequence[np.ndarray],
    tolerance: int = 0,
    outside_policy: str = "no_vote",
    min_views: int = 2,
) -> np.ndarray | None:
    """Bounding box of the volume the silhouettes can carve (module docstring).

    Parameters
    ----------
    cameras : sequence of Camera
        The usable views.
    masks : sequence of (height, width) bool
        Their silhouettes.
    tolerance : int
        Views a point may lie outside of.
    outside_policy : {'no_vote', 'carve'}
    min_views : int
        Views that must see a point inside their silhouette.

    Returns
    -------
    (2, 3) float, metres, or None
        None when the cones do not intersect (the hull is empty).
    """
    centres = np.array([c.centre for c in cameras])
    lo, hi = centres.min(axis=0), centres.max(axis=0)
    # A bound for views that constrain too little: the rig grown by its own size (at
    # least a metre, for cameras clustered in one place).
    grow = max(float((hi - lo).max()), 1.0)
    bounds = np.array([lo - grow, hi + grow])
    no_vote = outside_policy == "no_vote"
    cones = [_silhouette_halfspaces(c, m, no_vote) for c, m in zip(cameras, masks, strict=True)]
    cones = [c for c in cones if c is not None]
    n = len(cones)
    # A kept point lies in at least n - k cones (all but the tolerated views) and in
    # min_views of them (seen inside that many silhouettes).
    size = min(max(n - tolerance, min_views), n)
    if size <= 0:
        return bounds
    if size >= 2 and comb(n, 2) < comb(n, size):
        size = 2  # every point in `size` cones is in two of them: a superset, fewer polytopes
    boxes = []
    for subset in itertools.combinations(range(n), size):
        A = np.vstack([cones[i][0] for i in subset])
        b = np.concatenate([cones[i][1] for i in subset])
        found = _polytope_box(A, b, bounds)
        if found is not None:
            boxes.append(found)
    if not boxes:
        return None
    boxes = np.array(boxes)
    return np.array([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])


# ---------------------------------------------------------------------------------------
# Carving and surface extraction
# ---------------------------------------------------------------------------------------


def _check_inputs(
    cameras: Sequence[Camera],
    masks: Sequence[np.ndarray | None],
    voxel_size: float,
    box: np.ndarray | None,
    tolerance: int,
    min_views: int,
    outside_policy: str,
    where: str,
) -> tuple[list[int], np.ndarray | None]:
    """Validate carve_hull's arguments; return the usable view indices and the box."""
    if len(cameras) != len(masks):
        raise InputError(f"{where}: {len(cameras)} cameras but {len(masks)} silhouettes")
    if outside_policy not in OUTSIDE_POLICIES:
        raise InputError(
            f"hull: outside_policy must be one of {', '.join(OUTSIDE_POLICIES)}, "
            f"got {outside_policy!r}"
        )
    real = isinstance(voxel_size, numbers.Real) and not isinstance(voxel_size, bool)
    if not (real and math.isfinite(voxel_size) and voxel_size > 0):
        raise InputError(f"hull: voxel_size must be positive metres, got {voxel_size!r}")
    for name, value, least in (("tolerance", tolerance, 0), ("min_views", min_views, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
            raise InputError(f"hull: {name} must be an integer >= {least}, got {value!r}")
    usable = []
    for i, (cam, mask) in enumerate(zip(cameras, masks, strict=True)):
        if mask is None:
            continue
        shape = np.shape(mask)
        if shape != (cam.height, cam.width):
            size = f"{shape[1]}x{shape[0]}" if len(shape) == 2 else f"of shape {shape}"
            raise InputError(
                f"{where}: camera {cam.name}: silhouette is {size}, "
                f"expected {cam.width}x{cam.height}"
            )
        usable.append(i)
    needed = max(2, int(min_views))
    if len(usable) < needed:
        names = ", ".join(cameras[i].name for i in usable) or "none"
        raise InputError(
            f"{where}: {len(usable)} usable view(s) ({names}); the visual hull needs at "
            f"least {needed}"
        )
    if box is not None:
        box = np.asarray(box, dtype=np.float64)
        if box.shape != (2, 3) or not np.all(np.isfinite(box)) or np.any(box[1] <= box[0]):
            raise InputError("hull: box must be [[x0, y0, z0], [x1, y1, z1]] with x0 < x1, ...")
    return usable, box


def _grid(box: np.ndarray, voxel_size: float) -> tuple[np.ndarray, int, np.ndarray]:
    """Origin, number of levels and coarse cell counts of a grid covering the box."""
    extent = box[1] - box[0]
    levels = max(1, math.ceil(math.log2(max(extent.max() / voxel_size / COARSE_CELLS, 1.0))))
    coarse = voxel_size * 2**levels
    # One voxel more on each side than the box, so its walls lie inside the grid.
    counts = np.ceil((extent + 2 * voxel_size) / coarse).astype(np.int64)
    origin = box[0] - (counts * coarse - extent) / 2.0
    return origin, levels, counts


def _empty_result(
    names: tuple[str, ...], missing: tuple[str, ...], voxel_size: float, box, stats: dict
) -> HullResult:
    stats.update(vertices=0, faces=0, volume_m3=0.0)
    return HullResult(
        np.zeros((0, 3)),
        np.zeros((0, 3), dtype=np.int64),
        np.zeros((0, 3)),
        names,
        missing,
        True,
        float(voxel_size),
        np.zeros((2, 3)) if box is None else np.asarray(box, dtype=np.float64),
        stats,
    )


def carve_hull(
    cameras: Sequence[Camera],
    masks: Sequence[np.ndarray | None],
    voxel_size: float = 0.01,
    box: np.ndarray | None = None,
    tolerance: int = 0,
    min_views: int = 2,
    outside_policy: str = "no_vote",
    frame: int | None = None,
) -> HullResult:
    """Visual hull of one frame as a closed surface mesh with outward normals.

    Parameters
    ----------
    cameras : sequence of Camera
    masks : sequence of (height, width) bool or None
        One silhouette per camera; None for a missing view.
    voxel_size : float, metres
        Edge of the finest voxel.
    box : (2, 3) float, metres, optional
        ``[lower, upper]`` corners of the volume to carve; found from the cameras and
        silhouettes when omitted. Where it cuts the subject the hull is capped by its
        walls.
    tolerance : int
        Views in which a point may lie outside the silhouette and still be kept (``k``:
        robustness to occluders and holes; 0 is the exact visual hull).
    min_views : int
        Views that must see a point inside their silhouette (matters when some views
        do not see it, see ``outside_policy``).
    outside_policy : {'no_vote', 'carve'}
        For points that project outside an image: the view does not vote, or carves.
    frame : int, optional
        Frame number, for error messages and the stats.

    Returns
    -------
    HullResult
        ``stats`` holds ``views``, ``levels``, ``cells_evaluated``, ``band_cubes``,
        ``band_nodes``, ``vertices``, ``faces``, ``volume_m3``, ``clipped_vertices``
        (on the box walls), ``box_auto`` and seconds per phase (``seconds_*``).

    Raises
    ------
    InputError
        Mismatched inputs, bad parameters, or fewer than ``max(2, min_views)`` usable
        views (the message names the frame).
    """
    start = time.perf_counter()
    where = "hull" if frame is None else f"hull: frame {frame}"
    usable, box = _check_inputs(
        cameras, masks, voxel_size, box, tolerance, min_views, outside_policy, where
    )
    h = float(voxel_size)
    names = tuple(cameras[i].name for i in usable)
    missing = tuple(c.name for c, m in zip(cameras, masks, strict=True) if m is None)
    cams = [cameras[i] for i in usable]
    bool_masks = [np.asarray(masks[i], dtype=bool) for i in usable]
    stats: dict = {"frame": frame, "views": len(usable), "box_auto": box is None}
    # A point must be seen inside min_views silhouettes: with fewer non-empty ones the
    # hull is empty, whatever the box.
    if sum(bool(m.any()) for m in bool_masks) < min_views:
        stats["seconds_total"] = time.perf_counter() - start
        return _empty_result(names, missing, h, box, stats)
    if box is None:
        box = automatic_box(cams, bool_masks, tolerance, outside_policy, min_views)
        if box is not None:
            box = box + np.array([[-1.0], [1.0]]) * BOX_MARGIN_VOXELS * h
    stats["seconds_box"] = time.perf_counter() - start
    if box is None:
        stats["seconds_total"] = time.perf_counter() - start
        return _empty_result(names, missing, h, None, stats)

    t0 = time.perf_counter()
    views = prepare_views(cams, bool_masks, h, box, outside_policy)
    stats["seconds_sdf"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    origin, levels, counts = _grid(box, h)
    cells = np.stack(np.meshgrid(*[np.arange(n) for n in counts], indexing="ij"), -1)
    cells = cells.reshape(-1, 3)
    evaluated = 0
    for level in range(levels, 0, -1):
        size = h * 2**level
        status = classify_cells(
            views, origin + (cells + 0.5) * size, size * np.sqrt(3) / 2, tolerance, min_views, box
        )
        evaluated += len(cells)
        cells = cells[status == 0]
        if level > 1:
            cells = (2 * cells[:, None, :] + _CORNERS[None]).reshape(-1, 3)
    stats.update(levels=levels, cells_evaluated=evaluated)
    stats["seconds_carve"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    mesh = _extract_surface(views, cells, origin, h, tolerance, min_views, box, stats)
    stats["seconds_surface"] = time.perf_counter() - t0
    if mesh is None:
        stats["seconds_total"] = time.perf_counter() - start
        return _empty_result(names, missing, h, box, stats)
    vertices, faces = mesh
    normals = vertex_normals(vertices, faces)
    clipped = box_distance(vertices, box) < 0.25 * h
    stats.update(
        vertices=len(vertices),
        faces=len(faces),
        volume_m3=float(mesh_volume(vertices, faces)),
        clipped_vertices=int(np.count_nonzero(clipped)),
    )
    stats["seconds_total"] = time.perf_counter() - start
    return HullResult(vertices, faces, normals, names, missing, False, h, box, stats)


def prepare_views(
    cameras: Sequence[Camera],
    masks: Sequence[np.ndarray],
    voxel_size: float,
    box: np.ndarray,
    outside_policy: str = "no_vote",
) -> list[SilhouetteView]:
    """The views of a frame ready for :func:`occupancy`, as :func:`carve_hull` makes them.

    Parameters
    ----------
    cameras : sequence of Camera
    masks : sequence of (height, width) bool
        One silhouette per camera (no missing views).
    voxel_size : float, metres
        Sets the distance transform's margin.
    box : (2, 3) float, metres
        Carving box: foreground where nothing of it projects is ignored.
    outside_policy : {'no_vote', 'carve'}

    Returns
    -------
    list of SilhouetteView
    """
    views = []
    for camera, mask in zip(cameras, masks, strict=True):
        margin = _crop_margin(camera, box, voxel_size)
        region = box_region(camera, box, margin)
        views.append(prepare_view(camera, mask, margin, outside_policy, region))
    return views


def _crop_margin(camera: Camera, box: np.ndarray, voxel_size: float) -> int:
    """Pixels of distance transform kept around a silhouette.

    Surface nodes lie in undecided cells of two voxels, within twice such a cell's
    projected radius (plus the lookup slack) of the contour; the nearest box corner
    bounds that radius from above.
    """
    corners = np.array(list(itertools.product(*box.T)))
    depth = max(float(camera.to_camera(corners)[:, 2].min()), voxel_size)
    focal = max(camera.K[0, 0], camera.K[1, 1])
    return int(math.ceil(2.0 * np.sqrt(3.0) * voxel_size * focal / depth + LOOKUP_SLACK_PX)) + 2


def _extract_surface(
    views: Sequence[SilhouetteView],
    cells: np.ndarray,
    origin: np.ndarray,
    h: float,
    tolerance: int,
    min_views: int,
    box: np.ndarray,
    stats: dict,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Marching cubes over the fine nodes of the undecided two-voxel cells.

    Parameters
    ----------
    cells : (n, 3) int
        Undecided cells of the last level (two voxels wide), grid indices.
    origin : (3,) float, metres
        Grid origin; fine node ``i`` is at ``origin + i * h``.

    Returns
    -------
    (vertices (V, 3) float, metres, faces (F, 3) int) or None when there is no surface.
    """
    from skimage.measure import marching_cubes

    stats.update(band_cubes=0, band_nodes=0)
    if len(cells) == 0:
        return None
    # A dense block of nodes around the band, one cube of padding on each side; only
    # the band's nodes are evaluated, the rest stay outside.
    first = 2 * cells
    lo = first.min(axis=0) - 1
    local = first - lo
    shape = tuple(int(n) for n in local.max(axis=0) + 4)
    strides = np.array([shape[1] * shape[2], shape[2], 1])
    base = local @ strides
    # One offset at a time: the band's nodes without a (27 x cells) index array.
    node_mask = np.zeros(shape, dtype=bool)
    for offset in _NODES_3 @ strides:
        node_mask.ravel()[base + offset] = True
    flat = np.flatnonzero(node_mask)
    del node_mask
    volume = np.full(shape, -h, dtype=np.float32)
    corner = origin + lo * h
    for start in range(0, len(flat), CHUNK):
        chunk = flat[start : start + CHUNK]
        nodes = np.column_stack(np.unravel_index(chunk, shape))
        volume.ravel()[chunk] = occupancy(views, corner + nodes * h, tolerance, min_views, box)
    values = volume.ravel()[flat]
    eps = NUDGE * h
    volume.ravel()[flat] = np.where(np.abs(values) < eps, np.where(values > 0, eps, -eps), values)
    stats.update(band_cubes=8 * len(cells), band_nodes=len(flat))
    if not np.any(values > 0):
        return None
    # skimage visits the cube that ends at node (i, j, k) when mask[i, j, k] is set.
    cube_mask = np.zeros(shape, dtype=bool)
    for offset in (_CORNERS + 1) @ strides:
        cube_mask.ravel()[base + offset] = True
    verts, faces, _, _ = marching_cubes(
        volume, 0.0, gradient_direction="ascent", mask=cube_mask, method="lewiner"
    )
    if len(faces) == 0:
        return None
    verts = _refine_on_edges(views, verts, volume, corner, h, tolerance, min_views, box)
    return _weld(origin + (verts + lo) * h, faces.astype(np.int64))


def _refine_on_edges(
    views: Sequence[SilhouetteView],
    verts: np.ndarray,
    volume: np.ndarray,
    origin: np.ndarray,
    h: float,
    tolerance: int,
    min_views: int,
    box: np.ndarray,
) -> np.ndarray:
    """Move marching-cubes vertices to the zero of the occupancy along their grid edge.

    Marching cubes interpolates linearly between the edge's end values; the occupancy
    is a minimum over views and bends inside a voxel (at creases between the cones of
    two views, on thin parts), which places vertices up to a few percent of a voxel
    inside the surface. :data:`REFINE_STEPS` steps of regula falsi on the bracketing
    edge find the zero. Vertices inside a cube (some Lewiner cases) are left alone.

    Parameters
    ----------
    verts : (V, 3) float
        Vertices in node-index coordinates of ``volume``.
    volume : (A, B, C) float32
        Occupancy at the nodes (metres).
    origin : (3,) float, metres
        Position of node (0, 0, 0).

    Returns
    -------
    (V, 3) float64
        Refined vertices, node-index coordinates.
    """
    verts = verts.astype(np.float64)
    fractional = np.abs(verts - np.round(verts)) > 1e-6
    on_edge = np.flatnonzero(fractional.sum(axis=1) == 1)
    if len(on_edge) == 0:
        return verts
    axis = np.argmax(fractional[on_edge], axis=1)
    start = np.floor(verts[on_edge]).astype(np.int64)
    step = np.eye(3, dtype=np.int64)[axis]
    f_lo = volume[tuple(start.T)].astype(np.float64)
    f_hi = volume[tuple((start + step).T)].astype(np.float64)
    t_lo = np.zeros(len(on_edge))
    t_hi = np.ones(len(on_edge))
    t = verts[on_edge, axis] - start[np.arange(len(on_edge)), axis]
    for _ in range(REFINE_STEPS):
        f = occupancy(views, origin + (start + t[:, None] * step) * h, tolerance, min_views, box)
        low_side = (f > 0) == (f_lo > 0)
        t_lo = np.where(low_side, t, t_lo)
        f_lo = np.where(low_side, f, f_lo)
        t_hi = np.where(low_side, t_hi, t)
        f_hi = np.where(low_side, f_hi, f)
        # Opposite signs at the ends, so the secant's zero lies inside the bracket.
        t = t_lo + (t_hi - t_lo) * f_lo / (f_lo - f_hi)
    t = np.clip(t, NUDGE, 1.0 - NUDGE)
    verts[on_edge, axis] = start[np.arange(len(on_edge)), axis] + t
    return verts


def _weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge coincident vertices, drop degenerate faces and unreferenced vertices.

    Values are kept off the grid nodes, so marching cubes should give none; this is a
    cheap guarantee (one sort) rather than a repair that is expected to run.
    """
    order = np.lexsort(vertices.T[::-1])
    ordered = vertices[order]
    repeat = np.all(ordered[1:] == ordered[:-1], axis=1)
    if repeat.any():
        group = np.concatenate([[0], np.cumsum(~repeat)])
        inverse = np.empty(len(vertices), dtype=np.int64)
        inverse[order] = group
        vertices = ordered[np.concatenate([[True], ~repeat])]
        faces = inverse[faces]
        good = (
            (faces[:, 0] != faces[:, 1])
            & (faces[:, 1] != faces[:, 2])
            & (faces[:, 0] != faces[:, 2])
        )
        faces = faces[good]
    used = np.zeros(len(vertices), dtype=bool)
    used[faces.ravel()] = True
    if not used.all():
        remap = np.cumsum(used) - 1
        vertices, faces = vertices[used], remap[faces]
    return vertices, faces


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals of a consistently wound mesh.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
        Counter-clockwise seen from the side the normals should point to.

    Returns
    -------
    (V, 3) float
        Unit normals (zero for a vertex whose faces cancel out).
    """
    tri = vertices[faces]
    face_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # 2 x area
    index = faces.ravel()
    normals = np.column_stack(
        [
            np.bincount(index, np.repeat(face_normals[:, axis], 3), minlength=len(vertices))
            for axis in range(3)
        ]
    )
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(length > 0, length, 1.0)


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume enclosed by a closed triangle mesh (positive when wound outward).

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int

    Returns
    -------
    float, cubic metres
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def winding(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Orientation of a closed triangle mesh: +1 wound outward, -1 inward, 0 not closed.

    A mesh is closed when every edge is shared by exactly two triangles, in opposite
    directions; its orientation is the sign of its signed volume.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int

    Returns
    -------
    int
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if len(faces) == 0 or not _closed(faces.tobytes()):
        return 0
    return int(np.sign(mesh_volume(vertices, faces)))


@functools.lru_cache(maxsize=16)
def _closed(faces_bytes: bytes) -> bool:
    """Whether every edge of the ``(F, 3)`` int64 faces is shared by exactly two
    triangles in opposite directions; cached by topology, which a fit poses and shapes
    hundreds of times (6 ms for 10,000 faces)."""
    faces = np.frombuffer(faces_bytes, dtype=np.int64).reshape(-1, 3)
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n = int(faces.max()) + 1
    forward = np.unique(directed[:, 0] * n + directed[:, 1])
    backward = np.unique(directed[:, 1] * n + directed[:, 0])
    # Closed and consistently wound: each directed edge once, and its reverse present.
    return len(forward) == len(directed) and bool(np.array_equal(forward, backward))


# ---------------------------------------------------------------------------------------
# Files
# ---------------------------------------------------------------------------------------


def hull_metadata(result: HullResult) -> dict:
    """The JSON metadata stored with a hull: everything but the arrays."""
    return {
        "voxel_size": result.voxel_size,
        "views_used": list(result.views_used),
        "views_missing": list(result.views_missing),
        "empty": bool(result.empty),
        "box": np.asarray(result.box, dtype=np.float64).tolist(),
        # Wall-clock times go to the log, not the file: the same inputs give the same
        # file, bit for bit.
        "stats": {k: v for k, v in result.stats.items() if not k.startswith("seconds")},
    }


def write_hull(path: str | os.PathLike, result: HullResult) -> None:
    """Write a hull as a binary PLY with normals; metadata go in a comment line.

    Parameters
    ----------
    path : path-like
        Destination ``.ply`` (written atomically).
    result : HullResult
    """
    meta = json.dumps(hull_metadata(result), separators=(",", ":"), default=_json_default)
    write_mesh(
        path, result.vertices, result.faces, result.normals, comments=[f"{COMMENT_KEY} {meta}"]
    )


def _json_default(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def read_hull(path: str | os.PathLike) -> HullResult:
    """Read a hull written by :func:`write_hull` (or any PLY mesh, with defaults).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    HullResult
        Vertices and normals in float64 (stored as float32). For a PLY without hull
        metadata: no views, ``voxel_size`` nan, ``empty`` when it has no vertices, and
        normals computed from the faces when absent.
    """
    vertices, faces, normals = read_mesh(path)
    meta: dict = {}
    for line in read_mesh_comments(path):
        if line.startswith(COMMENT_KEY + " "):
            try:
                meta = json.loads(line[len(COMMENT_KEY) + 1 :])
            except json.JSONDecodeError as exc:
                raise InputError(f"{path}: unreadable hull metadata ({exc})") from None
    if normals is None:
        normals = vertex_normals(vertices, faces) if len(faces) else np.zeros((len(vertices), 3))
    box = np.asarray(meta.get("box", np.zeros((2, 3))), dtype=np.float64).reshape(2, 3)
    return HullResult(
        vertices,
        faces,
        normals,
        tuple(meta.get("views_used", ())),
        tuple(meta.get("views_missing", ())),
        bool(meta.get("empty", len(vertices) == 0)),
        float(meta.get("voxel_size", float("nan"))),
        box,
        dict(meta.get("stats", {})),
    )
