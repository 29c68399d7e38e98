"""Silhouette consistency: keep a fitted surface inside every observed silhouette.

The visual hull only bounds the body from outside, so a surface registered to it is pulled
outwards wherever the hull is loose (between the rims, and much more with few views).
The observed silhouettes say more: the true surface projects inside all of them. This
module turns that into a one-sided residual for the tracker (:mod:`perfcap.track`): a
model vertex on a rim (its normal nearly perpendicular to the viewing ray) that projects
outside a silhouette is pulled back, in metres, by its pixel distance to the silhouette
divided by the image-space rate at which it moves. Vertices inside every silhouette
cost nothing, which keeps foreground blobs (which only enlarge a silhouette) harmless;
the rim test keeps holes in the middle of a silhouette from pulling front-facing
surface sideways. Vertices projecting outside the image are left alone: a subject partly
out of a camera's field of view is not evidence against them.

The distance fields are computed once per frame from the masks with OpenCV's exact
Euclidean distance transform, on the silhouette's bounding box plus a margin.

The opposite direction, for registration (:mod:`perfcap.register`), where the model's
shape is still unknown and may be too thin: :func:`uncovered_residuals` pulls the model's
own outline out to the observed silhouette's outer contour wherever that contour is not
covered by the rendered model. Together the two terms are a two-sided contour distance.
That pull also follows a blob out of the body; :func:`hull_consistent` clears the
silhouette pixels the other views' visual hull does not explain, for the registration's
free-form refinement.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field as dataclass_field

import numpy as np

#: A vertex is on a rim in a view when ``|n . ray| <`` this (within ~24 degrees of tangent).
RIM_COSINE = 0.4

#: The continuous silhouette boundary lies half a pixel from the centres of the outside
#: pixels next to it, where the pixel-centre distance transform reads 1.
BOUNDARY_OFFSET_PX = 0.5


#: Distance-field gradients shorter than this (unit away from ridges) are not trusted.
MIN_GRADIENT = 0.5


@dataclass(frozen=True)
class DistanceField:
    """Distance to one view's silhouette, in pixels, over a crop of the image.

    Attributes
    ----------
    camera : perfcap.cameras.Camera
    origin : (2,) int
        ``(x0, y0)``: pixel ``(u, v)`` is at ``channels[:, v - y0, u - x0]``.
    channels : (3, h, w) float32
        Distance in pixels from each pixel centre to the nearest silhouette pixel centre
        (0 inside), then its derivatives along ``u`` and ``v``.
    contour : (n, 2) float
        The silhouette's outer contour pixels (:func:`outer_contour`), image coordinates.
    """

    camera: object
    origin: np.ndarray
    channels: np.ndarray
    contour: np.ndarray = dataclass_field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def distance(self) -> np.ndarray:
        """``(h, w)`` distance in pixels."""
        return self.channels[0]


def distance_field(camera, mask: np.ndarray, margin: float = 0.1) -> DistanceField | None:
    """The distance field of one silhouette.

    Parameters
    ----------
    camera : perfcap.cameras.Camera
    mask : (H, W) bool
        Observed silhouette.
    margin : float
        Crop margin around the silhouette's bounding box, as a fraction of the image's
        larger side (beyond the crop, distances are extrapolated from its border).

    Returns
    -------
    DistanceField or None
        None for an empty silhouette (nothing to stay inside).
    """
    import cv2

    mask = np.asarray(mask, dtype=bool)
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        return None
    pad = int(np.ceil(margin * max(mask.shape)))
    y0, y1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, mask.shape[0])
    x0, x1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, mask.shape[1])
    outside = (~mask[y0:y1, x0:x1]).astype(np.uint8)
    distance = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    gv, gu = np.gradient(distance)
    origin = np.array([x0, y0])
    return DistanceField(
        camera=camera,
        origin=origin,
        channels=np.stack([distance, gu, gv]),
        contour=outer_contour(outside == 0) + origin,
    )


def projection_jacobian(camera, points: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Derivative of a camera's pixel coordinates w.r.t. world points.

    Central differences of :meth:`perfcap.cameras.Camera.project`, so exact for any lens
    model (distortion included) to the step's second order.

    Parameters
    ----------
    camera : perfcap.cameras.Camera
    points : (n, 3) float, metres
    depth : (n,) float, metres
        Their depths (sets the step, 1e-4 of the depth).

    Returns
    -------
    (n, 2, 3) float
        Pixels per metre.
    """
    h = 1e-4 * np.asarray(depth, dtype=np.float64)
    n = len(points)
    # The six displaced copies of the points, (+x, +y, +z, -x, -y, -z), in one projection.
    steps = np.concatenate([np.eye(3), -np.eye(3)])
    shifted = points[None, :, :] + steps[:, None, :] * h[None, :, None]
    pixels = camera.project(shifted.reshape(-1, 3))[0].reshape(6, n, 2)
    # (3, n, 2) differences -> (n, 2, 3)
    return ((pixels[:3] - pixels[3:]) / (2.0 * h[None, :, None])).transpose(1, 2, 0)


def outer_contour(mask: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """Pixels on the outer boundary of a silhouette's components (holes left out).

    Parameters
    ----------
    mask : (H, W) bool
    spacing : float
        Keep about one contour pixel per ``spacing`` pixels of length.

    Returns
    -------
    (n, 2) float
        ``(u, v)`` of boundary pixels (inside the silhouette).
    """
    import cv2

    contours, _ = cv2.findContours(
        np.ascontiguousarray(mask, dtype=np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    if not contours:
        return np.zeros((0, 2))
    points = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    step = max(int(round(spacing)), 1)
    return points[::step]


def distance_fields(cameras: Sequence, masks: Sequence) -> list[DistanceField]:
    """Distance fields of every usable view (missing and empty silhouettes skipped)."""
    fields = []
    for camera, mask in zip(cameras, masks, strict=True):
        if mask is not None:
            field = distance_field(camera, mask)
            if field is not None:
                fields.append(field)
    return fields


def sample(field: DistanceField, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outside distance and its image gradient at sub-pixel positions.

    Parameters
    ----------
    field : DistanceField
    pixels : (n, 2) float
        ``(u, v)``.

    Returns
    -------
    distance : (n,) float, pixels
        Bilinear; beyond the crop, the border value plus the distance to the border.
    gradient : (n, 2) float
    """
    h, w = field.distance.shape
    local = pixels - field.origin
    inside = np.clip(local, 0.0, [w - 1, h - 1])
    # Bilinear weights computed once for the three channels.
    base = np.minimum(np.floor(inside).astype(np.intp), [max(w - 2, 0), max(h - 2, 0)])
    fu, fv = (inside - base).T
    x0, y0 = base.T
    # Flat indices of the four corners (a crop one pixel wide or high repeats its edge).
    dx, dy = int(w > 1), (w if h > 1 else 0)
    corner = y0 * w + x0
    flat = field.channels.reshape(3, -1)
    values = (
        flat.take(corner, axis=1) * ((1 - fu) * (1 - fv))
        + flat.take(corner + dx, axis=1) * (fu * (1 - fv))
        + flat.take(corner + dy, axis=1) * ((1 - fu) * fv)
        + flat.take(corner + dx + dy, axis=1) * (fu * fv)
    )
    distance = values[0] + np.linalg.norm(local - inside, axis=1)
    gradient = values[1:].T.copy()
    beyond = np.any(local != inside, axis=1)
    # Off the crop the gradient is the direction back to it.
    away = local[beyond] - inside[beyond]
    gradient[beyond] = away / np.maximum(np.linalg.norm(away, axis=1), 1e-12)[:, None]
    return distance, gradient


def rim_vertices(
    camera, positions: np.ndarray, normals: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The vertices seen edge-on from ``camera``, with a smooth rim weight.

    Returns
    -------
    index : (m,) int
        Vertices with ``|n . ray| < RIM_COSINE``.
    weight : (m,) float
        ``(1 - (cos / RIM_COSINE)^2)^2``: 1 exactly edge-on, falling smoothly to 0 at
        the threshold, so that a vertex turning in or out of the rim set does not make
        the energy jump (the EM would otherwise chatter instead of converging).
    """
    ray = positions - camera.centre
    ray /= np.maximum(np.linalg.norm(ray, axis=1), 1e-12)[:, None]
    cos = np.abs(np.einsum("na,na->n", ray, normals))
    index = np.flatnonzero(cos < RIM_COSINE)
    return index, (1.0 - (cos[index] / RIM_COSINE) ** 2) ** 2


def outside_residuals(
    fields: Sequence[DistanceField],
    positions: np.ndarray,
    normals: np.ndarray,
    scale_px: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Linearised silhouette residuals of the rim vertices outside a silhouette.

    For a rim vertex ``x`` projecting to ``u(x)`` with outside distance ``rho(x) =
    D(u(x)) - 0.5`` pixels, the gradient ``dr/dx = J_u^T grad D`` (``J_u`` by central
    differences of the camera's projection, distortion included) gives the metric
    residual ``s = rho / |dr/dx|`` along the unit direction ``m = (dr/dx) / |dr/dx|``:
    moving ``x`` by ``-s m`` puts it on the silhouette boundary to first order.

    Parameters
    ----------
    fields : sequence of DistanceField
    positions : (V, 3) float, metres
        Predicted vertices.
    normals : (V, 3) float
        Their unit normals.
    scale_px : float
        Scale of the Cauchy weight ``1 / (1 + (rho / scale_px)^2)`` applied on top of the
        rim weight: a vertex several pixels outside is more likely in a silhouette hole
        or on a finger the segmentation lost than a few pixels off, and the hull data
        already corrects gross errors. Without it small patches chatter between the two
        terms instead of converging.

    Returns
    -------
    vertex : (m,) int
        Vertex of each residual (a vertex may appear once per view).
    offset : (m,) float, metres
        ``s > 0``.
    direction : (m, 3) float
        ``m``.
    weight : (m,) float
        Rim weights (:func:`rim_vertices`) times the Cauchy weights.
    rim_weight : float
        Total rim weight of the (vertex, view) pairs examined, inside or not: the
        residuals' normaliser.
    """
    vertex, offset, direction, weights = [], [], [], []
    rim_weight = 0.0
    for field in fields:
        camera = field.camera
        rim, w = rim_vertices(camera, positions, normals)
        if len(rim) == 0:
            continue
        x = positions[rim]
        pixels, depth = camera.project(x)
        # Beyond the image the view says nothing (the subject may leave its field of view).
        size = np.array([camera.width, camera.height])
        front = (depth > 0) & np.all((pixels >= -0.5) & (pixels <= size - 0.5), axis=1)
        rim, x, pixels, w = rim[front], x[front], pixels[front], w[front]
        rim_weight += float(w.sum())
        dist, grad = sample(field, pixels)
        rho = dist - BOUNDARY_OFFSET_PX
        out = rho > 0
        if not np.any(out):
            continue
        # On the distance field's ridges (between two limbs) the central-difference
        # gradient is short and its direction arbitrary: no reliable way back there.
        length = np.linalg.norm(grad, axis=1)
        out &= length > MIN_GRADIENT
        if not np.any(out):
            continue
        rim, x, rho, w = rim[out], x[out], rho[out], w[out]
        grad = grad[out] / length[out, None]
        jac = projection_jacobian(camera, x, depth[front][out])
        dr = np.einsum("nia,ni->na", jac, grad)
        rate = np.linalg.norm(dr, axis=1)
        ok = rate > 1e-9  # J_u^T g is ~ focal / depth for a unit g off the ray
        vertex.append(rim[ok])
        offset.append(rho[ok] / rate[ok])
        direction.append(dr[ok] / rate[ok, None])
        weights.append(w[ok] / (1.0 + (rho[ok] / scale_px) ** 2))
    if not vertex:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0), rim_weight
    return (
        np.concatenate(vertex),
        np.concatenate(offset),
        np.concatenate(direction),
        np.concatenate(weights),
        rim_weight,
    )


def uncovered_pairs(
    cameras: Sequence,
    contours: Sequence[np.ndarray],
    positions: np.ndarray,
    normals: np.ndarray,
    faces: np.ndarray,
    gate_px: float = 50.0,
    sign: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Observed contour pixels the rendered model leaves uncovered, each paired with the
    nearest model vertex on the rendered outline (a rim vertex within a pixel of the
    rendering's boundary) in that view.

    Parameters
    ----------
    cameras : sequence of Camera
    contours : sequence of (n_i, 2) float
        Observed outer contours (:func:`outer_contour`), one per camera.
    positions : (V, 3) float, metres
    normals : (V, 3) float
    faces : (F, 3) int
        The model's triangles, for its rendering.
    gate_px : float
        Pairs farther apart are dropped (a foreground blob far from the subject).
    sign : int
        :func:`perfcap.hull.winding` of the mesh: when it is closed (+1 or -1), only
        the triangles facing each camera are drawn (the same silhouette, half the work).

    Returns
    -------
    vertex : (m,) int
    view : (m,) int
        Index of the pair's camera.
    target : (m, 2) float
        The uncovered contour pixel ``(u, v)``.
    """
    from scipy.spatial import cKDTree

    from perfcap.render import face_planes, front_faces, render_silhouette

    planes = face_planes(positions, faces) if sign else None
    out = ([], [], [])
    for k, (camera, contour) in enumerate(zip(cameras, contours, strict=True)):
        if len(contour) == 0:
            continue
        drawn = faces[front_faces(camera, planes, sign)] if sign else faces
        rendered = render_silhouette(camera, positions, drawn)
        ci = contour.astype(np.intp)
        uncovered = contour[~rendered[ci[:, 1], ci[:, 0]]]
        if len(uncovered) == 0:
            continue
        rim, _ = rim_vertices(camera, positions, normals)
        pixels, depth = camera.project(positions[rim])
        size = np.array([camera.width, camera.height])
        ok = (depth > 0) & np.all((pixels >= 0) & (pixels <= size - 1), axis=1)
        rim, pixels = rim[ok], pixels[ok]
        if len(rim) == 0:
            continue
        # On the outline: within a pixel of the rendering's boundary, i.e. its 3x3
        # neighbourhood holds both drawn and undrawn pixels (read at the rim only).
        pi = np.rint(pixels).astype(np.intp)
        du, dv = np.meshgrid(np.arange(-1, 2), np.arange(-1, 2))
        nu = np.clip(pi[:, 0, None] + du.ravel(), 0, camera.width - 1)
        nv = np.clip(pi[:, 1, None] + dv.ravel(), 0, camera.height - 1)
        window = rendered[nv, nu]
        on_outline = window.any(axis=1) & ~window.all(axis=1)
        rim, pixels = rim[on_outline], pixels[on_outline]
        if len(rim) == 0:
            continue
        dist, nearest = cKDTree(pixels).query(uncovered, distance_upper_bound=gate_px)
        hit = np.isfinite(dist) & (dist > 1e-9)
        out[0].append(rim[nearest[hit]])
        out[1].append(np.full(int(hit.sum()), k))
        out[2].append(uncovered[hit])
    if not out[0]:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2))
    return tuple(np.concatenate(x) for x in out)


def paired_residuals(
    cameras: Sequence,
    vertex: np.ndarray,
    view: np.ndarray,
    target: np.ndarray,
    positions: np.ndarray,
    scale_px: float = 2.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linearised residuals of (vertex, contour pixel) pairs at the current positions.

    The pixel offset ``e = u(x) - p`` becomes the metric residual ``s + m . dx`` with
    ``s = |e| / |J_u^T g|`` and ``m = J_u^T g / |J_u^T g|`` (``g = e / |e|``): moving the
    vertex by ``-s m`` brings its projection onto ``p`` to first order. Weighted by
    ``1 / (1 + (|e| / scale_px)^2)``.

    Returns
    -------
    vertex, offset (metres), direction (unit), weight : arrays of the kept pairs
    """
    out = ([], [], [], [])
    for k, camera in enumerate(cameras):
        sel = np.flatnonzero(view == k)
        if len(sel) == 0:
            continue
        x = positions[vertex[sel]]
        pixels, depth = camera.project(x)
        e = pixels - target[sel]
        dist = np.linalg.norm(e, axis=1)
        ok = (dist > 1e-9) & (depth > 0)
        sel, x, e, dist, depth = sel[ok], x[ok], e[ok], dist[ok], depth[ok]
        g = e / dist[:, None]
        dr = np.einsum("nia,ni->na", projection_jacobian(camera, x, depth), g)
        rate = np.linalg.norm(dr, axis=1)
        ok = rate > 1e-9
        out[0].append(vertex[sel][ok])
        out[1].append(dist[ok] / rate[ok])
        out[2].append(dr[ok] / rate[ok, None])
        out[3].append(1.0 / (1.0 + (dist[ok] / scale_px) ** 2))
    if not out[0]:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0)
    return tuple(np.concatenate(x) for x in out)


def uncovered_residuals(
    cameras: Sequence,
    contours: Sequence[np.ndarray],
    positions: np.ndarray,
    normals: np.ndarray,
    faces: np.ndarray,
    scale_px: float = 2.0,
    gate_px: float = 50.0,
    sign: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linearised residuals pulling the model's outline out to uncovered silhouette contour.

    :func:`uncovered_pairs` (``sign``: the mesh's winding, to draw only the faces toward
    each camera) then :func:`paired_residuals`: every observed outer-contour pixel that
    the rendered model does not cover pulls the nearest vertex of the rendered outline
    toward it.

    Returns
    -------
    vertex : (m,) int
    offset : (m,) float, metres
    direction : (m, 3) float
    weight : (m,) float
    """
    pairs = uncovered_pairs(cameras, contours, positions, normals, faces, gate_px, sign)
    return paired_residuals(cameras, *pairs, positions, scale_px)


def contour_terms(
    fields: Sequence[DistanceField],
    positions: np.ndarray,
    normals: np.ndarray,
    faces: np.ndarray,
    scale_px: float = 2.0,
    gate_px: float = 50.0,
    uncovered_weight: float = 1.0,
    sign: int = 0,
) -> list[tuple[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """The two-sided contour residuals of a posed mesh: :func:`outside_residuals` and
    :func:`uncovered_residuals`, each normalised to a mean.

    Each side is a mean over everything it examined (satisfied pairs count as zeros):
    the outside term over the rim (vertex, view) pairs, the uncovered term over the
    observed contour pixels. Both energies are then mean squared contour distances in
    m^2, comparable between datasets with different camera counts and resolutions.

    Parameters
    ----------
    fields : sequence of DistanceField
        The silhouettes, each with its camera and outer contour.
    positions : (V, 3) float, metres
    normals : (V, 3) float
    faces : (F, 3) int
    scale_px : float
        Cauchy scale of both sides, pixels.
    gate_px : float
        Farthest uncovered contour pixel paired with the outline.
    uncovered_weight : float
        Weight of the uncovered side relative to the outside one.
    sign : int
        :func:`perfcap.hull.winding` of the mesh (0: not known to be closed): a closed
        mesh is rendered from the faces toward each camera only.

    Returns
    -------
    list of (name, (vertex, offset, direction, weight))
        ``outside`` then ``uncovered``; offsets in metres, directions unit.
    """
    v, s, m, w, rim_weight = outside_residuals(fields, positions, normals, scale_px)
    cameras = [f.camera for f in fields]
    contours = [f.contour for f in fields]
    v2, s2, m2, w2 = uncovered_residuals(
        cameras, contours, positions, normals, faces, scale_px, gate_px, sign
    )
    n_contour = sum(len(c) for c in contours)
    return [
        ("outside", (v, s, m, w / max(rim_weight, 1e-12))),
        ("uncovered", (v2, s2, m2, uncovered_weight * w2 / max(n_contour, 1))),
    ]


def hull_consistent(
    camera,
    mask: np.ndarray,
    hull_vertices: np.ndarray,
    hull_faces: np.ndarray,
    voxel_size: float,
    sign: int = 0,
    planes: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """A silhouette without the pixels that no shape seen by the other views explains.

    Every view's silhouette of the true surface lies inside the visual hull's projection
    into that view (the hull contains the surface); the hull of clean silhouettes projects
    onto each of them up to its voxels. Silhouette pixels farther than one voxel from
    the hull's projection are inconsistent with the other views: a foreground blob, a
    shadow, a segmentation error seen by one camera only. Holes the hull's projection has
    inside (a tunnel another view's hole carved, seen along it) are filled first.

    The other way round it cannot tell: a part one view's silhouette lost (a bite out of
    its outline, an occluder, a limb outside its image) is carved out of an exact hull,
    and so cleared from every other view too (a 30 px bite out of one of 4 views' outline
    clears about 90 pixels from two others). A hull carved with a tolerance of one view
    (``hull.tolerance: 1``) keeps such parts, but then only what two other views
    contradict is cleared: on 4 views, none of the blobs of
    ``tests/test_silhouette.py``'s.

    The video silhouettes stage has its own agreement step
    (:func:`perfcap.segment.consistent_masks`): it removes whole components that a hull
    carved with a tolerance of one view hardly covers and fills holes under it, before
    any hull is carved; this one clears pixels, blobs attached to the body included, of
    silhouettes from any source, against the frame's own hull.

    Parameters
    ----------
    camera : perfcap.cameras.Camera
    mask : (H, W) bool
        Observed silhouette.
    hull_vertices : (V, 3) float, metres
    hull_faces : (F, 3) int
        The frame's visual hull, carved from this view among others.
    voxel_size : float, metres
        The hull's voxel; its projection at the hull's median depth (at least one pixel)
        is the distance tolerated.
    sign : int
        :func:`perfcap.hull.winding` of the hull when known (+1 for
        :func:`perfcap.hull.carve_hull`'s): only its camera-facing triangles are then
        drawn (for a closed mesh either set covers the outline; an open one needs 0).
        0: all of them.
    planes : (normals, corners), optional
        :func:`perfcap.render.face_planes` of the hull, if already made (they are the
        same for every view).

    Returns
    -------
    (H, W) bool
        ``mask`` with the inconsistent pixels cleared (a subset of it).
    """
    import cv2
    from scipy import ndimage

    from perfcap.render import face_planes, front_faces, render_silhouette

    mask = np.asarray(mask, dtype=bool)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0 or len(hull_faces) == 0:
        return mask
    depth = camera.to_camera(np.asarray(hull_vertices, dtype=np.float64))[:, 2]
    depth = float(np.median(depth[depth > 0])) if np.any(depth > 0) else np.inf
    tolerance = max(1.0, float(voxel_size) * float(camera.K[0, 0]) / depth)
    if not np.isfinite(tolerance):
        tolerance = 1.0
    # Only the silhouette's box matters (grown so that a hole at its edge stays a hole).
    pad = int(np.ceil(tolerance)) + 2
    y0, y1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, mask.shape[0])
    x0, x1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, mask.shape[1])
    faces = np.asarray(hull_faces)
    if sign:
        planes = face_planes(hull_vertices, faces) if planes is None else planes
        faces = faces[front_faces(camera, planes, sign)]
    projected = render_silhouette(camera, hull_vertices, faces)[y0:y1, x0:x1]
    projected = ndimage.binary_fill_holes(projected)
    distance = cv2.distanceTransform((~projected).astype(np.uint8), cv2.DIST_L2, 5)
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = mask[y0:y1, x0:x1] & (distance <= tolerance)
    return out


def consistent_fields(
    cameras: Sequence,
    masks: Sequence,
    hull_vertices: np.ndarray,
    hull_faces: np.ndarray,
    voxel_size: float,
    sign: int = 0,
) -> list[DistanceField]:
    """:func:`distance_fields` of the silhouettes made :func:`hull_consistent` (``sign``
    as there)."""
    from perfcap.render import face_planes

    hull_vertices = np.asarray(hull_vertices, dtype=np.float64)
    planes = face_planes(hull_vertices, np.asarray(hull_faces)) if sign else None
    fields = []
    for camera, mask in zip(cameras, masks, strict=True):
        if mask is not None:
            kept = hull_consistent(
                camera, mask, hull_vertices, hull_faces, voxel_size, sign, planes
            )
            field = distance_field(camera, kept)
            if field is not None:
                fields.append(field)
    return fields
