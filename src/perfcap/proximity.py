"""Exact closest points on a triangle mesh, for the evaluation's surface distances.

trimesh's ``proximity.closest_point`` gives the same answer but spends most of a
per-frame evaluation job in R-tree queries (0.4 s for 5,000 points on the 27k-triangle
body) and costs a 0.25 s import in every job. Here the candidate triangles of a point
are found with one k-d tree over triangle centroids: the nearest vertex at distance
``d0`` bounds the answer, so only triangles whose centroid lies within ``d0 + r``
(``r`` the triangle's circumradius about its centroid) can hold the closest point.
The point-triangle step is Ericson's region test (Real-Time Collision Detection, 5.1.5),
vectorised.

For a few points (a rig's joints), :func:`signed_distances` needs no index: every
triangle is tested, and inside is a generalised winding number above one half (Jacobson
et al. 2013), which holds for a closed mesh and degrades gracefully for a nearly closed
one. It is what the dataset check uses on a supplied model, without trimesh's import
(0.9 s, in a job on the workflow's critical path) or scipy's.
"""

from __future__ import annotations

import numpy as np

#: Candidate (point, triangle) pairs examined at once; bounds memory to ~200 MB.
CHUNK_PAIRS = 2_000_000


def closest_on_triangles(
    points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Closest point of each triangle ``(a[i], b[i], c[i])`` to ``points[i]``.

    Parameters
    ----------
    points, a, b, c : (n, 3) float, metres

    Returns
    -------
    (n, 3) float, metres
        Degenerate triangles fall back to their closest edge or corner.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = points - a, points - b, points - c

    def dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.einsum("na,na->n", x, y)

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
        return np.divide(num, den, out=np.zeros_like(num), where=den != 0)[:, None]

    # Ericson's tests in his order: the first region that matches wins.
    cases = [
        ((d1 <= 0) & (d2 <= 0), lambda: a),
        ((d3 >= 0) & (d4 <= d3), lambda: b),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), lambda: a + ratio(d1, d1 - d3) * ab),
        ((d6 >= 0) & (d5 <= d6), lambda: c),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), lambda: a + ratio(d2, d2 - d6) * ac),
        (
            (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
            lambda: b + ratio(d4 - d3, (d4 - d3) + (d5 - d6)) * (c - b),
        ),
    ]
    total = va + vb + vc
    out = a + ratio(vb, total) * ab + ratio(vc, total) * ac
    done = np.zeros(len(points), dtype=bool)
    for mask, point in cases:
        take = mask & ~done
        if np.any(take):
            out[take] = point()[take]
        done |= take
    return out


def closest_points(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest surface point, distance and triangle of every query point.

    Parameters
    ----------
    points : (n, 3) float, metres
    vertices : (V, 3) float, metres
    faces : (F, 3) int

    Returns
    -------
    closest : (n, 3) float, metres
    distance : (n,) float, metres
    triangle : (n,) int
        Index into ``faces`` (the lowest one on ties).
    """
    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = len(points)
    if n == 0 or len(faces) == 0:
        raise ValueError("closest_points: needs query points and a mesh with faces")
    used = np.unique(faces)
    corners = vertices[faces]
    # Upper bound: the exact distance to the triangles around the nearest vertex (much
    # tighter than the distance to the vertex itself, so fewer candidates below).
    nearest = used[cKDTree(vertices[used]).query(points)[1]]
    incident = sp.csr_matrix(
        (np.ones(faces.size), (faces.ravel(), np.repeat(np.arange(len(faces)), 3))),
        shape=(len(vertices), len(faces)),
    )
    ring_query, ring = incident[nearest].nonzero()
    ring_point = closest_on_triangles(points[ring_query], *np.swapaxes(corners[ring], 0, 1))
    ring_dist = np.linalg.norm(points[ring_query] - ring_point, axis=1)
    d0 = np.full(n, np.inf)
    np.minimum.at(d0, ring_query, ring_dist)
    centroid = corners.mean(axis=1)
    radius = np.linalg.norm(corners - centroid[:, None], axis=2).max(axis=1)
    # Triangles in classes of similar size, each with its own search radius: one long
    # sliver must not widen the search around every point.
    scale = max(float(np.median(radius)), 1e-12)
    size_class = np.maximum(np.ceil(np.log2(np.maximum(radius / scale, 1.0))), 0).astype(int)
    classes = []
    for k in np.unique(size_class):
        members = np.flatnonzero(size_class == k)
        classes.append((members, cKDTree(centroid[members]), float(radius[members].max())))
    closest = np.empty((n, 3))
    distance = np.full(n, np.inf)
    triangle = np.zeros(n, dtype=np.int64)
    # A little slack so rounding never drops the triangle that holds the nearest vertex.
    slack = 1e-9 * (1.0 + d0)
    per_point = sum(
        tree.query_ball_point(points, d0 + r + slack, return_length=True) for _, tree, r in classes
    )
    order = np.argsort(per_point, kind="stable")
    cuts = np.arange(CHUNK_PAIRS, per_point.sum(), CHUNK_PAIRS)
    for rows in np.split(order, np.searchsorted(np.cumsum(per_point[order]), cuts)):
        if len(rows) == 0:
            continue
        query, tri = [], []
        for members, tree, r in classes:
            lists = tree.query_ball_point(points[rows], d0[rows] + r + slack[rows])
            lengths = np.fromiter(map(len, lists), dtype=np.int64, count=len(rows))
            if lengths.sum() == 0:
                continue
            query.append(np.repeat(rows, lengths))
            tri.append(members[np.concatenate([x for x in lists if x]).astype(np.int64)])
        query, tri = np.concatenate(query), np.concatenate(tri)
        # Only triangles that can come within d0 of the point.
        near = np.linalg.norm(points[query] - centroid[tri], axis=1) <= (
            d0[query] + radius[tri] + slack[query]
        )
        query, tri = query[near], tri[near]
        p = closest_on_triangles(points[query], *np.swapaxes(corners[tri], 0, 1))
        dist = np.linalg.norm(points[query] - p, axis=1)
        # Per query point, the smallest distance (ties: the lowest triangle index).
        pick = np.lexsort((tri, dist, query))
        first = np.ones(len(pick), dtype=bool)
        first[1:] = query[pick][1:] != query[pick][:-1]
        best = pick[first]
        q = query[best]
        closest[q], distance[q], triangle[q] = p[best], dist[best], tri[best]
    return closest, distance, triangle


def winding_numbers(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number of a triangle mesh at each point.

    The sum of the triangles' signed solid angles seen from the point over 4 pi (Van
    Oosterom and Strackee's formula): 1 inside a closed outward mesh, 0 outside, and in
    between near the holes of an open one.

    Parameters
    ----------
    points : (n, 3) float, metres
    vertices : (V, 3) float, metres
    faces : (F, 3) int

    Returns
    -------
    (n,) float
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    corners = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    out = np.empty(len(points))
    # One point at a time: (F, 3, 3) temporaries, whatever the number of points.
    for i, point in enumerate(points):
        a, b, c = np.moveaxis(corners - point, 1, 0)
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        det = np.einsum("ij,ij->i", a, np.cross(b, c))
        dots = (
            la * lb * lc
            + np.einsum("ij,ij->i", a, b) * lc
            + np.einsum("ij,ij->i", a, c) * lb
            + np.einsum("ij,ij->i", b, c) * la
        )
        out[i] = 2.0 * np.arctan2(det, dots).sum() / (4.0 * np.pi)
    return out


#: Above this many triangles (a scanned mesh), :func:`signed_distances` finds the
#: closest points through :func:`closest_points`' index instead of testing them all.
BRUTE_FORCE_FACES = 100_000


def signed_distances(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Distance of each point to a closed mesh's surface, positive inside.

    For a few points against a mesh of up to :data:`BRUTE_FORCE_FACES` triangles (a
    rig's joints on a tracking model), every triangle is tested against every point, with
    no index to build; beyond, the distances are :func:`closest_points`'.

    Parameters
    ----------
    points : (n, 3) float, metres
    vertices : (V, 3) float, metres
    faces : (F, 3) int

    Returns
    -------
    (n,) float, metres
        Positive where the winding number (:func:`winding_numbers`) is above 1/2.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) > BRUTE_FORCE_FACES:
        distance = closest_points(points, vertices, faces)[1]
    else:
        corners = np.asarray(vertices, dtype=np.float64)[faces]
        a, b, c = np.moveaxis(corners, 1, 0)
        distance = np.array(
            [
                np.linalg.norm(
                    closest_on_triangles(np.broadcast_to(p, a.shape), a, b, c) - p, axis=1
                ).min()
                for p in points
            ]
        )
    inside = winding_numbers(points, vertices, faces) > 0.5
    return np.where(inside, distance, -distance)
