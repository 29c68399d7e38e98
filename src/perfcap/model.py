"""The reference model prepared for tracking: patches, blending and bone binding.

The model stage turns the reference mesh, its skeleton and its part labels into
everything the tracker needs that does not change from frame to frame
(DESIGN.md section 6, ALGORITHM.md "Patches" and "Bone binding"):

- **Patches**: a partition of the vertices into ``Np`` connected cells (about 200
  by default). Method, all deterministic:

  1. *Regions.* With ``respect_parts`` (the default) the edge graph is cut where the
     two ends of an edge have different part labels, so every patch lies in one rigid
     part. Islands of a part smaller than half a patch are merged into the neighbouring
     region they share most edges with (they would make tiny patches), as are the
     smallest regions while there are more regions than patches.
  2. *Seats.* Each region gets patches in proportion to its vertex count (largest
     remainder, at least one).
  3. *Seeds.* Geodesic farthest-point sampling inside each region, starting from the
     vertex farthest from the region's centroid; distances are edge hops (see below).
  4. *Cells.* Graph Voronoi cells by multi-source Dijkstra (``min_only=True``): a
     shortest-path forest, so every cell is connected.
  5. *Lloyd.* ``lloyd_iterations`` times: move each seed to the vertex of its cell
     nearest the cell's mean, recompute the cells.
  6. *Balance.* Voronoi cells alone are not even: extremities and part boundaries
     leave slivers (max/min vertex count 3.2-24 after 5 Lloyd steps on the built-in
     body, over 50-500 patches). So, until max/min <= 2 or 30 steps without progress:
     merge the smallest cell into its smallest neighbour of the same region, and split
     the largest cell into two equal halves (a two-seed weighted Voronoi between the
     ends of a long geodesic of the cell, offset at the median of the distance
     difference; still a shortest-path forest, so both halves are connected). This
     keeps the count, so exactly ``n_patches`` patches come out, with max/min <= 2.33
     for every count 50-500 on all three built-in builds, in 0.1-0.5 s.

  *Why hops, not metric edge lengths.* The built-in tracking body is a decimation
  whose vertex density differs 3.5x between parts (1700 vertices/m^2 on the thighs,
  5800 on the head and forearms+hands). Metric geodesics give cells of about equal
  area, so their vertex counts follow the density (coefficient of variation of the
  sizes 0.35-0.55 after Lloyd, before balancing) where hops give about equal vertex
  counts (0.24-0.37). A patch's cost and its say in the data term follow its vertices,
  and the balancing then has less to repair.

  *Why ``respect_parts=True``.* Measured with ``benchmarks/bench_model.py --sweep`` on
  the built-in body for 50-500 patches: the sizes are as even either way (largest
  max/min 2.33 with the cut, 2.14 without; coefficient of variation 0.19-0.23 and
  0.19-0.22), but without the cut 3-11% of the vertices sit in a patch whose majority
  part is not theirs (part purity 0.89-0.97), against none with it (1.000). A patch
  spanning a joint is one rigid transform over two moving parts, is bound to one bone
  only, and is competed for by the targets of both parts after the partition; with the
  cut every patch belongs to exactly one part and one bone. Label islands from noisy
  skinning are absorbed (step 1), so purity then stays near, not at, 1.

- **Blending**: vertex v of patch i blends its own patch and the neighbours k of i with
  weights ``exp(-|v0 - c_k|^2 / (S e)^2)`` normalised to 1, where ``e`` is the mean edge
  length and ``S`` the patch radius in edges: the mean over patches of the largest
  geodesic (metric, inside the patch) distance from the patch's seed, divided by ``e``.
- **Bone binding**: the patch's joint ``a`` (majority part of its vertices) and child
  ``b`` (the only child, or for pelvis and neck the child nearest the patch centre),
  ``gamma = ((c - j_b) . (j_a - j_b)) / |j_a - j_b|^2`` (not clamped), foot
  ``f = gamma j_a + (1 - gamma) j_b``, ``beta0 = f - c`` and
  ``kappa = exp(-(gamma - 0.5)^2 / (2 * 0.16^2))`` normalised to sum 1 over the patches
  of each bone (same ``(a, b)``).

``results/<ds>/model.npz`` keys (float arrays float32 on disk, float64 in memory;
integer arrays int32 on disk, int64 in memory; no pickle):

=========================== ============= =============================================
key                         shape         meaning
=========================== ============= =============================================
format_version              ()            :data:`FORMAT_VERSION`
vertices                    (V, 3)        reference vertices, metres (first frame)
faces                       (F, 3)        triangles
joints                      (15, 3)       reference joints, metres, canonical order
labels                      (V,)          part of each vertex (non-leaf joint index)
skin_weights                (V, 15)       skinning weights (only when the dataset has them)
vertex_patch                (V,)          patch of each vertex
patch_seeds                 (Np,)         seed vertex of each patch
patch_centres               (Np, 3)       mean of each patch's vertices, metres
patch_adjacency_indptr      (Np + 1,)     CSR of the symmetric patch adjacency (patches
patch_adjacency_indices     (nnz,)        joined by a mesh edge; no diagonal; data = 1)
blend_indptr                (V + 1,)      CSR (V, Np) of the vertex blending weights:
blend_indices               (nnzb,)       own patch and its neighbours, rows summing to 1
blend_data                  (nnzb,)
mean_edge                   ()            mean edge length e, metres
patch_radius                ()            S, patch radius in edges
patch_joint                 (Np,)         joint a of each patch's bone (its part)
patch_child                 (Np,)         child joint b of each patch's bone
patch_purity                (Np,)         fraction of the patch's vertices in its part
gamma                       (Np,)         bone coordinate of the centre (0 at b, 1 at a)
beta0                       (Np, 3)       foot of the centre on the bone minus the centre
kappa                       (Np,)         bone-term weight, sums to 1 per bone
part_joints                 (10,)         :data:`perfcap.skeleton.PART_JOINTS`
part_adjacency              (10, 10)      bool, parts sharing a mesh edge (no diagonal),
                                          rows and columns in ``part_joints`` order
respect_parts               ()            bool, option used
lloyd_iterations            ()            option used
seed                        ()            option used
=========================== ============= =============================================
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from perfcap.errors import InputError
from perfcap.io import load_npz, save_npz
from perfcap.skeleton import CHILDREN, JOINT_NAMES, N_JOINTS, PART_JOINTS

FORMAT_VERSION = 1
DEFAULT_PATCHES = 200
DEFAULT_LLOYD_ITERATIONS = 5
KAPPA_WIDTH = 0.16
"""Standard deviation of the Gaussian in gamma that gives kappa (ALGORITHM.md)."""
BALANCE_GOAL = 2.0
"""Balancing stops once the largest patch has at most this many times the smallest's
vertices (the promise is 3; the margin absorbs integer granularity at ~10 vertices)."""
BALANCE_STALL = 30
"""Balancing stops after this many merge/split steps without a better max/min."""
BONE_MIN_EDGES = 0.01
"""A bone shorter than this fraction of the mean edge length counts as zero length."""


@dataclass(frozen=True, eq=False)
class TrackingModel:
    """The reference model prepared for tracking (see the module docstring).

    Attributes
    ----------
    vertices : (V, 3) float64, metres
        Reference vertices.
    faces : (F, 3) int64
    joints : (15, 3) float64, metres
        Reference joints in canonical order.
    labels : (V,) int64
        Part of each vertex as its non-leaf joint index.
    skin_weights : (V, 15) float64 or None
        Skinning weights, when the dataset gives them.
    vertex_patch : (V,) int64
        Patch index of each vertex.
    patch_seeds : (Np,) int64
        Seed vertex of each patch (its geodesic centre after Lloyd steps).
    patch_centres : (Np, 3) float64, metres
        Mean of each patch's vertices.
    patch_adjacency : (Np, Np) scipy.sparse.csr_matrix, float64
        Symmetric, data 1 where a mesh edge joins two patches, empty diagonal.
    blend_weights : (V, Np) scipy.sparse.csr_matrix, float64
        Row v holds the weights of v's own patch and that patch's neighbours; rows sum
        to 1. Entries may underflow to 0 but the pattern is always own + neighbours.
    mean_edge : float, metres
        Mean edge length ``e``.
    patch_radius : float, edges
        ``S``: mean geodesic patch radius in units of ``e``.
    patch_joint : (Np,) int64
        Joint ``a`` of each patch's bone: the majority part of its vertices.
    patch_child : (Np,) int64
        Child joint ``b`` of each patch's bone.
    patch_purity : (Np,) float64
        Fraction of each patch's vertices whose part is ``patch_joint``.
    gamma : (Np,) float64
        Projection of the centre on the bone: 0 at ``b``, 1 at ``a``, not clamped.
    beta0 : (Np, 3) float64, metres
        Foot of that projection minus the centre.
    kappa : (Np,) float64
        Bone-term weight, a Gaussian in gamma around 0.5, summing to 1 per bone.
    part_adjacency : (10, 10) bool
        Parts (in :data:`~perfcap.skeleton.PART_JOINTS` order) whose vertices share a
        mesh edge; the diagonal is False.
    respect_parts : bool
    lloyd_iterations : int
    seed : int
        Options the patches were built with.
    """

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    labels: np.ndarray
    skin_weights: np.ndarray | None
    vertex_patch: np.ndarray
    patch_seeds: np.ndarray
    patch_centres: np.ndarray
    patch_adjacency: sp.csr_matrix
    blend_weights: sp.csr_matrix
    mean_edge: float
    patch_radius: float
    patch_joint: np.ndarray
    patch_child: np.ndarray
    patch_purity: np.ndarray
    gamma: np.ndarray
    beta0: np.ndarray
    kappa: np.ndarray
    part_adjacency: np.ndarray
    respect_parts: bool
    lloyd_iterations: int
    seed: int

    @property
    def n_vertices(self) -> int:
        """Number of reference vertices ``V``."""
        return len(self.vertices)

    @property
    def n_patches(self) -> int:
        """Number of patches ``Np``."""
        return len(self.patch_centres)

    @property
    def patch_sizes(self) -> np.ndarray:
        """(Np,) int: number of vertices of each patch."""
        return np.bincount(self.vertex_patch, minlength=self.n_patches)

    @property
    def part_joints(self) -> np.ndarray:
        """(10,) int: the joint naming each row/column of :attr:`part_adjacency`."""
        return np.asarray(PART_JOINTS, dtype=np.int64)


# --------------------------------------------------------------------------- graph


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges of a triangle mesh.

    Parameters
    ----------
    faces : (F, 3) int

    Returns
    -------
    (E, 2) int64
        ``edges[:, 0] < edges[:, 1]``, sorted lexicographically.
    """
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    e = e[e[:, 0] != e[:, 1]]  # degenerate faces contribute no edge
    return np.unique(e, axis=0)


def mean_edge_length(vertices: np.ndarray, edges: np.ndarray) -> float:
    """Mean length of a mesh's edges.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    edges : (E, 2) int
        From :func:`mesh_edges`.

    Returns
    -------
    float, metres
    """
    return float(np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1).mean())


def edge_graph(n_vertices: int, edges: np.ndarray, weights: np.ndarray) -> sp.csr_matrix:
    """Symmetric sparse graph of weighted edges.

    Parameters
    ----------
    n_vertices : int
    edges : (E, 2) int
    weights : (E,) float, > 0
        Explicit zeros would be dropped by scipy, so callers keep weights positive.

    Returns
    -------
    (V, V) csr_matrix
    """
    w = np.asarray(weights, dtype=np.float64)
    rows = np.concatenate([edges[:, 0], edges[:, 1]])
    cols = np.concatenate([edges[:, 1], edges[:, 0]])
    return sp.csr_matrix((np.concatenate([w, w]), (rows, cols)), shape=(n_vertices,) * 2)


def _label_graph(n: int, a: np.ndarray, b: np.ndarray) -> sp.csr_matrix:
    """Symmetric 0/1 adjacency between labels from the label pairs of crossing edges."""
    rows, cols = np.concatenate([a, b]), np.concatenate([b, a])
    g = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    g.data[:] = 1.0  # duplicates were summed
    return g


# --------------------------------------------------------------------------- patches


def part_regions(
    n_vertices: int,
    edges: np.ndarray,
    labels: np.ndarray,
    min_size: float,
    max_regions: int,
) -> np.ndarray:
    """Connected single-part regions of the mesh, with tiny islands merged away.

    Parameters
    ----------
    n_vertices : int
    edges : (E, 2) int
        Mesh edges; the mesh is one connected component.
    labels : (V,) int
        Part of each vertex.
    min_size : float
        Regions with fewer vertices are merged into the neighbouring region they share
        the most edges with (smallest first).
    max_regions : int
        The smallest regions are merged the same way while there are more.

    Returns
    -------
    (V,) int64
        Region index of each vertex, ``0 .. R-1``.
    """
    same = labels[edges[:, 0]] == labels[edges[:, 1]]
    g = edge_graph(n_vertices, edges[same], np.ones(int(same.sum())))
    _, region = connected_components(g, directed=False)
    # One merge per pass; the number of passes is the number of islands, small.
    while True:
        sizes = np.bincount(region)
        alive = np.flatnonzero(sizes)
        if len(alive) <= 1:
            break
        smallest = alive[np.argmin(sizes[alive])]
        if sizes[smallest] >= min_size and len(alive) <= max_regions:
            break
        ra, rb = region[edges[:, 0]], region[edges[:, 1]]
        out = (ra == smallest) & (rb != smallest)
        inn = (rb == smallest) & (ra != smallest)
        touching = np.bincount(np.concatenate([rb[out], ra[inn]]), minlength=len(sizes))
        region[region == smallest] = int(np.argmax(touching))
    return np.unique(region, return_inverse=True)[1].astype(np.int64)


def allocate_patches(sizes: np.ndarray, n_patches: int) -> np.ndarray:
    """Share patches between regions in proportion to their sizes (largest remainder).

    Parameters
    ----------
    sizes : (R,) int
        Vertex count of each region, all > 0.
    n_patches : int
        At least ``R`` and at most ``sizes.sum()``.

    Returns
    -------
    (R,) int64
        Patches per region: at least 1, at most the region's size, summing to
        ``n_patches``.
    """
    sizes = np.asarray(sizes, dtype=np.float64)
    quota = n_patches * sizes / sizes.sum()
    k = np.maximum(np.floor(quota), 1).astype(np.int64)
    while k.sum() > n_patches:  # only when the minimum of 1 over-allocated
        over = np.where(k > 1, k - quota, -np.inf)
        k[np.argmax(over)] -= 1
    order = np.argsort(-(quota - k), kind="stable")
    k[order[: n_patches - k.sum()]] += 1
    return k


def farthest_point_seeds(
    graph: sp.csr_matrix,
    vertices: np.ndarray,
    region: np.ndarray,
    counts: np.ndarray,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Geodesic farthest-point seeds, ``counts[r]`` of them inside each region.

    Parameters
    ----------
    graph : (V, V) csr_matrix
        Edge graph with no edge between regions.
    vertices : (V, 3) float, metres
    region : (V,) int
    counts : (R,) int
        Seeds per region.
    rng : numpy.random.Generator, optional
        Draws each region's first seed; by default it is the region's vertex farthest
        from the region's centroid.

    Returns
    -------
    (sum(counts),) int64
        Seed vertices, region by region in the order they were picked.
    """
    seeds: list[int] = []
    for r, k in enumerate(counts):
        members = np.flatnonzero(region == r)
        if rng is None:
            offset = vertices[members] - vertices[members].mean(axis=0)
            current = int(members[np.argmax(np.einsum("ij,ij->i", offset, offset))])
        else:
            current = int(rng.choice(members))
        dist = np.full(len(vertices), -np.inf)  # never pick outside the region
        dist[members] = np.inf
        for i in range(int(k)):
            if i:
                current = int(np.argmax(dist))
            seeds.append(current)
            # Vertices farther than the current maximum cannot get closer: stop there.
            radius = dist[members].max()
            d = dijkstra(graph, directed=False, indices=current, limit=radius)
            np.minimum(dist, d, out=dist)
    return np.asarray(seeds, dtype=np.int64)


def graph_voronoi(graph: sp.csr_matrix, seeds: np.ndarray) -> np.ndarray:
    """Voronoi cells of seeds on a graph (multi-source Dijkstra).

    Parameters
    ----------
    graph : (V, V) csr_matrix
        Every vertex must be reachable from some seed.
    seeds : (Np,) int
        Distinct vertices.

    Returns
    -------
    (V,) int64
        Index into ``seeds`` of the cell of each vertex. Cells are shortest-path trees
        rooted at their seed, hence connected.
    """
    _, _, source = dijkstra(
        graph, directed=False, indices=seeds, min_only=True, return_predecessors=True
    )
    lookup = np.full(graph.shape[0], -1, dtype=np.int64)
    lookup[seeds] = np.arange(len(seeds))
    return lookup[source]


def weighted_voronoi(graph: sp.csr_matrix, seeds: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Additively weighted graph Voronoi cells: v joins argmin_k offsets_k + d(seed_k, v).

    Each seed gets a virtual root joined to it by an edge of its offset (shifted to be
    positive), so the cells are still a shortest-path forest and stay connected.

    Parameters
    ----------
    graph : (V, V) csr_matrix
    seeds : (k,) int
    offsets : (k,) float
        In the graph's distance units.

    Returns
    -------
    (V,) int64
        Index into ``seeds`` of each vertex's cell (-1 where unreachable).
    """
    n, k = graph.shape[0], len(seeds)
    g = graph.tocoo()
    roots = n + np.arange(k)
    rows = np.concatenate([g.row, roots])
    cols = np.concatenate([g.col, seeds])
    shift = 1.0 - float(np.min(offsets))  # strictly positive root edges
    w = np.concatenate([g.data, np.asarray(offsets, dtype=np.float64) + shift])
    big = sp.csr_matrix((w, (rows, cols)), shape=(n + k, n + k))
    _, _, source = dijkstra(
        big, directed=True, indices=roots, min_only=True, return_predecessors=True
    )
    cell = source[:n].astype(np.int64) - n
    cell[source[:n] < 0] = -1
    return cell


def lloyd_seeds(vertices: np.ndarray, cell: np.ndarray, n_cells: int) -> np.ndarray:
    """The vertex of each cell nearest to the cell's mean (one Lloyd update).

    Parameters
    ----------
    vertices : (V, 3) float, metres
    cell : (V,) int
        Cell of each vertex, every cell non-empty.
    n_cells : int

    Returns
    -------
    (n_cells,) int64
        New seed vertex of each cell, inside the cell.
    """
    sizes = np.bincount(cell, minlength=n_cells)
    mean = np.zeros((n_cells, 3))
    np.add.at(mean, cell, vertices)
    mean /= sizes[:, None]
    offset = vertices - mean[cell]
    d2 = np.einsum("ij,ij->i", offset, offset)
    order = np.lexsort((d2, cell))  # by cell, nearest first
    return order[np.searchsorted(cell[order], np.arange(n_cells))].astype(np.int64)


def bisect_cell(graph: sp.csr_matrix) -> np.ndarray | None:
    """Split a connected graph into two connected halves of equal size.

    The two ends of a long geodesic (farthest from an arbitrary vertex, then farthest
    from that) seed a weighted Voronoi whose offset is the median of ``d_a - d_b``.

    Parameters
    ----------
    graph : (m, m) csr_matrix
        Connected, with continuous (metric) edge weights so that the median splits
        exactly.

    Returns
    -------
    (m,) int64 or None
        0 / 1 side of each vertex, or None when the graph cannot be split (one vertex).
    """
    d0 = dijkstra(graph, directed=False, indices=0)
    a = int(np.argmax(d0))
    da = dijkstra(graph, directed=False, indices=a)
    b = int(np.argmax(da))
    if a == b:
        return None
    db = dijkstra(graph, directed=False, indices=b)
    for offset in (float(np.median(da - db)), 0.0):
        side = weighted_voronoi(graph, np.array([a, b]), np.array([0.0, offset]))
        if 0 < side.sum() < len(side):
            return side
    return None


def balance_cells(
    hop_graph: sp.csr_matrix,
    metric_graph: sp.csr_matrix,
    cell: np.ndarray,
    n_cells: int,
    goal: float = BALANCE_GOAL,
    stall: int = BALANCE_STALL,
) -> np.ndarray:
    """Even out cell sizes by merging the smallest cell and halving the largest.

    Each step merges the smallest cell that has a neighbour into its smallest
    neighbour and splits the (then) largest cell with :func:`bisect_cell`, reusing the
    freed index, so the number of cells is kept and every cell stays connected.
    Neighbours are taken in ``hop_graph``, so cells never cross a region cut.

    Parameters
    ----------
    hop_graph : (V, V) csr_matrix
        Edge graph (region cuts applied).
    metric_graph : (V, V) csr_matrix
        The same edges weighted by length (for exact halving).
    cell : (V,) int
        Initial connected cells, all non-empty.
    n_cells : int
    goal : float
        Stop when max/min size is at most this.
    stall : int
        Stop after this many steps without improving max/min; the best is returned.

    Returns
    -------
    (V,) int64
        Balanced cells.
    """
    cell = cell.astype(np.int64, copy=True)
    g = hop_graph.tocoo()
    best_ratio, best, since = np.inf, cell.copy(), 0
    # At most a few dozen steps in practice (``stall`` bounds the tail); 4 n is a cap.
    for _ in range(4 * n_cells):
        sizes = np.bincount(cell, minlength=n_cells)
        ratio = sizes.max() / sizes.min()
        if ratio < best_ratio:
            best_ratio, best, since = ratio, cell.copy(), 0
        else:
            since += 1
        if ratio <= goal or since > stall:
            break
        ca, cb = cell[g.row], cell[g.col]
        cross = ca != cb
        adj = _label_graph(n_cells, ca[cross], cb[cross])
        mergeable = np.flatnonzero(np.diff(adj.indptr) > 0)
        if len(mergeable) == 0:
            break
        small = int(mergeable[np.argmin(sizes[mergeable])])
        neighbours = adj.indices[adj.indptr[small] : adj.indptr[small + 1]]
        into = int(neighbours[np.argmin(sizes[neighbours])])
        trial = cell.copy()
        trial[trial == small] = into
        sizes[into] += sizes[small]
        sizes[small] = 0
        large = int(np.argmax(sizes))
        members = np.flatnonzero(trial == large)
        side = bisect_cell(metric_graph[members][:, members])
        if side is None:
            break
        trial[members[side == 1]] = small
        cell = trial
    return best


def patch_cells(
    vertices: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    n_patches: int = DEFAULT_PATCHES,
    respect_parts: bool = True,
    lloyd_iterations: int = DEFAULT_LLOYD_ITERATIONS,
    seed: int = 0,
    balance: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Partition the mesh into connected patches (method in the module docstring).

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
        A single connected component.
    labels : (V,) int
        Part of each vertex.
    n_patches : int
        Number of patches, 1..V; exactly this many come out.
    respect_parts : bool
        Keep every patch inside one part (cut the graph at part boundaries).
    lloyd_iterations : int
        Lloyd steps after the farthest-point seeding.
    seed : int
        0: each region's first seed is its vertex farthest from its centroid; any other
        value draws it with ``numpy.random.default_rng(seed)`` (a different but
        reproducible patching).
    balance : bool
        Run the merge/split balancing (off only to measure its effect).

    Returns
    -------
    vertex_patch : (V,) int64
        Patch of each vertex.
    seeds : (Np,) int64
        A central vertex of each patch (nearest to the patch's mean).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    n = len(vertices)
    edges = mesh_edges(faces)
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    # Coincident vertices would make zero-weight edges, which scipy drops.
    length = np.maximum(length, 1e-9 * length.mean())
    if respect_parts:
        region = part_regions(n, edges, labels, 0.5 * n / n_patches, n_patches)
    else:
        region = np.zeros(n, dtype=np.int64)
    inside = region[edges[:, 0]] == region[edges[:, 1]]
    hops = edge_graph(n, edges[inside], np.ones(int(inside.sum())))
    counts = allocate_patches(np.bincount(region), n_patches)
    rng = np.random.default_rng(seed) if seed else None
    seeds = farthest_point_seeds(hops, vertices, region, counts, rng)
    cell = graph_voronoi(hops, seeds)
    for _ in range(lloyd_iterations):
        seeds = lloyd_seeds(vertices, cell, n_patches)
        cell = graph_voronoi(hops, seeds)
    if balance:
        metric = edge_graph(n, edges[inside], length[inside])
        cell = balance_cells(hops, metric, cell, n_patches)
    return cell, lloyd_seeds(vertices, cell, n_patches)


# --------------------------------------------------------------------------- per patch


def patch_centres(vertices: np.ndarray, vertex_patch: np.ndarray, n_patches: int) -> np.ndarray:
    """Mean of each patch's vertices.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    vertex_patch : (V,) int
    n_patches : int

    Returns
    -------
    (Np, 3) float64, metres
    """
    sums = np.zeros((n_patches, 3))
    np.add.at(sums, vertex_patch, vertices)
    return sums / np.bincount(vertex_patch, minlength=n_patches)[:, None]


def patch_adjacency(edges: np.ndarray, vertex_patch: np.ndarray, n_patches: int) -> sp.csr_matrix:
    """Patches joined by a mesh edge.

    Parameters
    ----------
    edges : (E, 2) int
    vertex_patch : (V,) int
    n_patches : int

    Returns
    -------
    (Np, Np) csr_matrix, float64
        Symmetric, data 1, empty diagonal, sorted indices.
    """
    pa, pb = vertex_patch[edges[:, 0]], vertex_patch[edges[:, 1]]
    cross = pa != pb
    adj = _label_graph(n_patches, pa[cross], pb[cross])
    adj.sort_indices()
    return adj


def patch_radius(
    vertices: np.ndarray,
    edges: np.ndarray,
    vertex_patch: np.ndarray,
    seeds: np.ndarray,
    mean_edge: float,
) -> float:
    """Mean geodesic patch radius in edges (``S``).

    The radius of a patch is the largest metric geodesic distance, along edges inside
    the patch, from its seed to its vertices.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    edges : (E, 2) int
    vertex_patch : (V,) int
    seeds : (Np,) int
        A central vertex of each patch.
    mean_edge : float, metres

    Returns
    -------
    float
        Mean radius divided by ``mean_edge``, at least 1.
    """
    inside = vertex_patch[edges[:, 0]] == vertex_patch[edges[:, 1]]
    e = edges[inside]
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    g = edge_graph(len(vertices), e, np.maximum(length, 1e-9 * mean_edge))
    # Patches are disconnected from each other here, so min_only gives the own seed.
    dist = dijkstra(g, directed=False, indices=seeds, min_only=True)
    radius = np.zeros(len(seeds))
    np.maximum.at(radius, vertex_patch, dist)
    # Single-vertex patches have radius 0, yet still reach half way to their neighbours;
    # one edge keeps the blending width finite.
    return float(max(radius.mean() / mean_edge, 1.0))


def blend_weights(
    vertices: np.ndarray,
    vertex_patch: np.ndarray,
    centres: np.ndarray,
    adjacency: sp.csr_matrix,
    width: float,
) -> sp.csr_matrix:
    """Vertex blending weights over the own patch and its neighbours.

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Reference vertices ``v0``.
    vertex_patch : (V,) int
    centres : (Np, 3) float, metres
    adjacency : (Np, Np) csr_matrix
        Patch adjacency.
    width : float, metres
        ``S e``: weights are ``exp(-|v0 - c_k|^2 / width^2)``.

    Returns
    -------
    (V, Np) csr_matrix, float64
        Sorted indices; each row holds the own patch and its neighbours and sums to 1.
    """
    n, n_patches = len(vertices), len(centres)
    own = sp.csr_matrix((np.ones(n), (np.arange(n), vertex_patch)), shape=(n, n_patches))
    pattern = (own @ (adjacency + sp.identity(n_patches, format="csr"))).tocsr()
    pattern.sort_indices()
    rows = np.repeat(np.arange(n), np.diff(pattern.indptr))
    cols = pattern.indices
    offset = vertices[rows] - centres[cols]
    logw = -np.einsum("ij,ij->i", offset, offset) / width**2
    # Normalise in log space so that far neighbours cannot underflow a whole row.
    starts = pattern.indptr[:-1]
    logw -= np.maximum.reduceat(logw, starts)[rows]
    w = np.exp(logw)
    w /= np.add.reduceat(w, starts)[rows]
    return sp.csr_matrix((w, cols.copy(), pattern.indptr.copy()), shape=(n, n_patches))


def patch_joints(
    labels: np.ndarray, vertex_patch: np.ndarray, n_patches: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each patch's part by majority vote of its vertices' labels.

    Parameters
    ----------
    labels : (V,) int
        Part of each vertex (joint index).
    vertex_patch : (V,) int
    n_patches : int

    Returns
    -------
    joint : (Np,) int64
        Majority part (ties go to the lower joint index).
    purity : (Np,) float64
        Fraction of the patch's vertices in that part.
    """
    votes = np.bincount(vertex_patch * N_JOINTS + labels, minlength=n_patches * N_JOINTS).reshape(
        n_patches, N_JOINTS
    )
    joint = np.argmax(votes, axis=1)
    purity = votes[np.arange(n_patches), joint] / votes.sum(axis=1)
    return joint.astype(np.int64), purity


def bone_children(patch_joint: np.ndarray, centres: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """The child joint ending each patch's bone.

    A part joint with one child uses it; pelvis and neck (several children) use the
    child nearest the patch centre.

    Parameters
    ----------
    patch_joint : (Np,) int
        Non-leaf joint of each patch.
    centres : (Np, 3) float, metres
    joints : (15, 3) float, metres

    Returns
    -------
    (Np,) int64
    """
    child = np.full(len(patch_joint), -1, dtype=np.int64)
    for j in PART_JOINTS:  # 10 joints
        mine = np.flatnonzero(patch_joint == j)
        kids = np.asarray(CHILDREN[j], dtype=np.int64)
        d = np.linalg.norm(centres[mine, None, :] - joints[kids][None, :, :], axis=2)
        child[mine] = kids[np.argmin(d, axis=1)]
    return child


def bone_binding(
    centres: np.ndarray,
    joints: np.ndarray,
    patch_joint: np.ndarray,
    patch_child: np.ndarray,
    width: float = KAPPA_WIDTH,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bind each patch to its bone (ALGORITHM.md "Bone binding").

    Parameters
    ----------
    centres : (Np, 3) float, metres
        Patch centres ``c_k`` in the reference pose.
    joints : (15, 3) float, metres
        Reference joints.
    patch_joint, patch_child : (Np,) int
        Bone ``a -> b`` of each patch; bones must have non-zero length.
    width : float
        Standard deviation of kappa's Gaussian in gamma.

    Returns
    -------
    gamma : (Np,) float64
        ``((c - j_b) . (j_a - j_b)) / |j_a - j_b|^2``: 1 at ``a``, 0 at ``b``.
    beta0 : (Np, 3) float64, metres
        ``gamma j_a + (1 - gamma) j_b - c``.
    kappa : (Np,) float64
        ``exp(-(gamma - 0.5)^2 / (2 width^2))``, normalised to sum 1 per bone.
    """
    ja, jb = joints[patch_joint], joints[patch_child]
    bone = ja - jb
    gamma = np.einsum("ij,ij->i", centres - jb, bone) / np.einsum("ij,ij->i", bone, bone)
    beta0 = gamma[:, None] * ja + (1.0 - gamma[:, None]) * jb - centres
    kappa = np.exp(-((gamma - 0.5) ** 2) / (2.0 * width**2))
    return gamma, beta0, normalise_per_bone(kappa, patch_joint, patch_child)


def normalise_per_bone(
    values: np.ndarray, patch_joint: np.ndarray, patch_child: np.ndarray
) -> np.ndarray:
    """Scale values so that each bone's patches sum to 1.

    Parameters
    ----------
    values : (Np,) float, >= 0
    patch_joint, patch_child : (Np,) int

    Returns
    -------
    (Np,) float64
        A bone whose values are all 0 (far from mid-bone) gets equal shares.
    """
    bone = np.unique(patch_joint * N_JOINTS + patch_child, return_inverse=True)[1]
    total = np.bincount(bone, weights=values)
    count = np.bincount(bone)
    safe = total[bone] > 0
    return np.where(safe, values / np.where(safe, total[bone], 1.0), 1.0 / count[bone])


def part_adjacency(edges: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Parts whose vertices share a mesh edge.

    Parameters
    ----------
    edges : (E, 2) int
    labels : (V,) int
        Part of each vertex (joint index).

    Returns
    -------
    (10, 10) bool
        Rows and columns in :data:`~perfcap.skeleton.PART_JOINTS` order; symmetric,
        diagonal False.
    """
    index = np.full(N_JOINTS, -1, dtype=np.int64)
    index[list(PART_JOINTS)] = np.arange(len(PART_JOINTS))
    la, lb = index[labels[edges[:, 0]]], index[labels[edges[:, 1]]]
    out = np.zeros((len(PART_JOINTS),) * 2, dtype=bool)
    cross = la != lb
    out[la[cross], lb[cross]] = True
    out[lb[cross], la[cross]] = True
    return out


# --------------------------------------------------------------------------- build


def _names(source: str | os.PathLike | None) -> dict[str, str]:
    """What to call the mesh, skeleton and labels in error messages."""
    if source is None:
        return {
            "mesh": "reference mesh",
            "skeleton": "reference skeleton",
            "skinning": "reference skinning",
        }
    root = Path(source)
    return {
        "mesh": str(root / "mesh.ply"),
        "skeleton": str(root / "skeleton.json"),
        "skinning": str(root / "skinning.npz"),
    }


def _check_inputs(
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    labels: np.ndarray,
    skin_weights: np.ndarray | None,
    n_patches: int,
    lloyd_iterations: int,
    names: dict[str, str],
) -> np.ndarray:
    """Raise one-line :class:`InputError` for bad model inputs; return the mesh edges."""
    mesh, skel, skin = names["mesh"], names["skeleton"], names["skinning"]
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
        raise InputError(f"{mesh}: vertices must have shape (V >= 3, 3), got {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{mesh}: non-finite vertex coordinates")
    n = len(vertices)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise InputError(f"{mesh}: faces must have shape (F >= 1, 3), got {faces.shape}")
    if faces.min() < 0 or faces.max() >= n:
        bad = int(faces.min()) if faces.min() < 0 else int(faces.max())
        raise InputError(f"{mesh}: faces index vertex {bad} but the mesh has {n} vertices")
    if joints.shape != (N_JOINTS, 3) or not np.all(np.isfinite(joints)):
        raise InputError(f"{skel}: joints must be finite with shape ({N_JOINTS}, 3)")
    if labels.shape != (n,):
        raise InputError(f"{skin}: labels must have shape ({n},), got {labels.shape}")
    if not np.all(np.isin(labels, PART_JOINTS)):
        raise InputError(f"{skin}: labels must be non-leaf joint indices {list(PART_JOINTS)}")
    if skin_weights is not None and skin_weights.shape != (n, N_JOINTS):
        raise InputError(
            f"{skin}: weights must have shape ({n}, {N_JOINTS}), got {skin_weights.shape}"
        )
    if not 1 <= n_patches <= n:
        raise InputError(
            f"{mesh}: n_patches={n_patches} must be between 1 and the mesh's {n} vertices"
        )
    if lloyd_iterations < 0:
        raise InputError(f"{mesh}: lloyd_iterations={lloyd_iterations} must be >= 0")
    edges = mesh_edges(faces)
    graph = edge_graph(n, edges, np.ones(len(edges)))
    n_comp = connected_components(graph, directed=False)[0]
    if n_comp != 1:
        raise InputError(
            f"{mesh}: mesh has {n_comp} connected components (counting unused vertices); "
            "the reference model must be a single piece"
        )
    mean_edge = mean_edge_length(vertices, edges)
    for a in np.unique(labels):  # parts without vertices have no patch, hence no bone
        for b in CHILDREN[a]:
            if np.linalg.norm(joints[a] - joints[b]) <= BONE_MIN_EDGES * mean_edge:
                raise InputError(
                    f"{skel}: bone {JOINT_NAMES[a]} -> {JOINT_NAMES[b]} has zero length "
                    f"(joint {JOINT_NAMES[b]} coincides with {JOINT_NAMES[a]})"
                )
    return edges


def build_model(
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    labels: np.ndarray,
    skin_weights: np.ndarray | None = None,
    n_patches: int = DEFAULT_PATCHES,
    respect_parts: bool = True,
    lloyd_iterations: int = DEFAULT_LLOYD_ITERATIONS,
    seed: int = 0,
    source: str | os.PathLike | None = None,
) -> TrackingModel:
    """Prepare the reference model for tracking.

    Parameters
    ----------
    vertices : (V, 3) float, metres
        Reference mesh at the first frame; one connected component.
    faces : (F, 3) int
    joints : (15, 3) float, metres
        Canonical joint order.
    labels : (V,) int
        Part of each vertex (a non-leaf joint index).
    skin_weights : (V, 15) float, optional
        Kept in the model for stages that skin (articulated baseline).
    n_patches : int
        Number of patches, 1..V (about 200 suits a ~5000-vertex body; 50-500 keep
        patch sizes within a factor 2-3 of each other).
    respect_parts : bool
        Keep each patch inside one body part (default; see the module docstring).
    lloyd_iterations : int
        Lloyd steps of the seeds.
    seed : int
        0 for the default deterministic seeding, other values for another reproducible
        patching (see :func:`patch_cells`).
    source : path-like, optional
        The ``model/`` folder the inputs came from, named in error messages.

    Returns
    -------
    TrackingModel

    Raises
    ------
    InputError
        Bad shapes, faces indexing missing vertices, a mesh in several pieces,
        ``n_patches`` outside ``[1, V]`` or a zero-length bone.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    joints = np.asarray(joints, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if skin_weights is not None:
        skin_weights = np.asarray(skin_weights, dtype=np.float64)
    n_patches, lloyd_iterations, seed = int(n_patches), int(lloyd_iterations), int(seed)
    edges = _check_inputs(
        vertices,
        faces,
        joints,
        labels,
        skin_weights,
        n_patches,
        lloyd_iterations,
        _names(source),
    )
    vertex_patch, seeds = patch_cells(
        vertices, faces, labels, n_patches, respect_parts, lloyd_iterations, seed
    )
    mean_edge = mean_edge_length(vertices, edges)
    centres = patch_centres(vertices, vertex_patch, n_patches)
    adjacency = patch_adjacency(edges, vertex_patch, n_patches)
    radius = patch_radius(vertices, edges, vertex_patch, seeds, mean_edge)
    blend = blend_weights(vertices, vertex_patch, centres, adjacency, radius * mean_edge)
    joint, purity = patch_joints(labels, vertex_patch, n_patches)
    child = bone_children(joint, centres, joints)
    gamma, beta0, kappa = bone_binding(centres, joints, joint, child)
    return TrackingModel(
        vertices=vertices,
        faces=faces,
        joints=joints,
        labels=labels,
        skin_weights=skin_weights,
        vertex_patch=vertex_patch,
        patch_seeds=seeds,
        patch_centres=centres,
        patch_adjacency=adjacency,
        blend_weights=blend,
        mean_edge=mean_edge,
        patch_radius=radius,
        patch_joint=joint,
        patch_child=child,
        patch_purity=purity,
        gamma=gamma,
        beta0=beta0,
        kappa=kappa,
        part_adjacency=part_adjacency(edges, labels),
        respect_parts=bool(respect_parts),
        lloyd_iterations=lloyd_iterations,
        seed=seed,
    )


def model_from_dataset(dataset, model_dir=None, **options) -> TrackingModel:
    """Build the tracking model of a dataset's reference model.

    Parameters
    ----------
    dataset : perfcap.dataset.Dataset
        The dataset, whose own ``model/`` folder is used by default.
    model_dir : path-like, optional
        A model folder in the same layout (a registered model) used instead. (The
        workflow passes one only for a dataset without a model: a supplied model wins.)
    **options
        ``n_patches``, ``respect_parts``, ``lloyd_iterations``, ``seed`` of
        :func:`build_model`.

    Returns
    -------
    TrackingModel
    """
    from perfcap.dataset import read_model

    if model_dir is not None:
        source = Path(model_dir)
        ref = read_model(source)
    elif dataset.has_model():
        source = Path(dataset.root) / "model"
        ref = dataset.model()
    else:
        raise InputError(f"{Path(dataset.root) / 'model'}: no reference model (mesh.ply)")
    return build_model(
        ref.vertices,
        ref.faces,
        ref.joints,
        ref.labels,
        skin_weights=ref.weights,
        source=source,
        **options,
    )


# --------------------------------------------------------------------------- files

_REQUIRED = (
    "format_version",
    "vertices",
    "faces",
    "joints",
    "labels",
    "vertex_patch",
    "patch_seeds",
    "patch_centres",
    "patch_adjacency_indptr",
    "patch_adjacency_indices",
    "blend_indptr",
    "blend_indices",
    "blend_data",
    "mean_edge",
    "patch_radius",
    "patch_joint",
    "patch_child",
    "patch_purity",
    "gamma",
    "beta0",
    "kappa",
    "part_joints",
    "part_adjacency",
    "respect_parts",
    "lloyd_iterations",
    "seed",
)


def save_model(path: str | os.PathLike, model: TrackingModel) -> None:
    """Write a tracking model to NPZ (keys in the module docstring), atomically.

    Parameters
    ----------
    path : path-like
        Destination, e.g. ``results/<ds>/model.npz``.
    model : TrackingModel
    """
    f32, i32 = np.float32, np.int32
    arrays = {
        "format_version": np.asarray(FORMAT_VERSION, dtype=i32),
        "vertices": model.vertices.astype(f32),
        "faces": model.faces.astype(i32),
        "joints": model.joints.astype(f32),
        "labels": model.labels.astype(i32),
        "vertex_patch": model.vertex_patch.astype(i32),
        "patch_seeds": model.patch_seeds.astype(i32),
        "patch_centres": model.patch_centres.astype(f32),
        "patch_adjacency_indptr": model.patch_adjacency.indptr.astype(i32),
        "patch_adjacency_indices": model.patch_adjacency.indices.astype(i32),
        "blend_indptr": model.blend_weights.indptr.astype(i32),
        "blend_indices": model.blend_weights.indices.astype(i32),
        "blend_data": model.blend_weights.data.astype(f32),
        "mean_edge": np.asarray(model.mean_edge, dtype=f32),
        "patch_radius": np.asarray(model.patch_radius, dtype=f32),
        "patch_joint": model.patch_joint.astype(i32),
        "patch_child": model.patch_child.astype(i32),
        "patch_purity": model.patch_purity.astype(f32),
        "gamma": model.gamma.astype(f32),
        "beta0": model.beta0.astype(f32),
        "kappa": model.kappa.astype(f32),
        "part_joints": model.part_joints.astype(i32),
        "part_adjacency": model.part_adjacency.astype(bool),
        "respect_parts": np.asarray(model.respect_parts, dtype=bool),
        "lloyd_iterations": np.asarray(model.lloyd_iterations, dtype=i32),
        "seed": np.asarray(model.seed, dtype=np.int64),
    }
    if model.skin_weights is not None:
        arrays["skin_weights"] = model.skin_weights.astype(f32)
    save_npz(path, arrays)


def _csr(
    path: Path,
    name: str,
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray | None,
    shape: tuple[int, int],
) -> sp.csr_matrix:
    """Rebuild a CSR matrix from stored arrays, checking their consistency."""
    rows, cols = shape
    indptr, indices = indptr.astype(np.int64), indices.astype(np.int64)
    if (
        indptr.shape != (rows + 1,)
        or indptr[0] != 0
        or np.any(np.diff(indptr) < 0)
        or indptr[-1] != len(indices)
        or (len(indices) and (indices.min() < 0 or indices.max() >= cols))
        or (data is not None and data.shape != indices.shape)
    ):
        raise InputError(f"{path}: {name} is not a valid ({rows}, {cols}) CSR matrix")
    values = np.ones(len(indices)) if data is None else data.astype(np.float64)
    return sp.csr_matrix((values, indices, indptr), shape=shape)


def load_model(path: str | os.PathLike) -> TrackingModel:
    """Read a tracking model written by :func:`save_model`.

    Floats come back as float64; blend rows and kappa are renormalised so that they
    sum to 1 to float64 rounding (float32 storage leaves ~1e-7).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    TrackingModel

    Raises
    ------
    InputError
        Missing file or key, wrong format version, or arrays of inconsistent shapes,
        naming the file.
    """
    path = Path(path)
    a = load_npz(path, required=_REQUIRED)
    version = int(a["format_version"])
    if version != FORMAT_VERSION:
        raise InputError(
            f"{path}: model format_version {version} is not supported (expected "
            f"{FORMAT_VERSION}); rerun the model stage"
        )
    n = len(a["vertices"])
    n_patches = len(a["patch_centres"])
    expected = {
        "vertices": (n, 3),
        "joints": (N_JOINTS, 3),
        "labels": (n,),
        "vertex_patch": (n,),
        "patch_seeds": (n_patches,),
        "patch_centres": (n_patches, 3),
        "patch_joint": (n_patches,),
        "patch_child": (n_patches,),
        "patch_purity": (n_patches,),
        "gamma": (n_patches,),
        "beta0": (n_patches, 3),
        "kappa": (n_patches,),
        "part_joints": (len(PART_JOINTS),),
        "part_adjacency": (len(PART_JOINTS),) * 2,
        "mean_edge": (),
        "patch_radius": (),
    }
    if "skin_weights" in a:
        expected["skin_weights"] = (n, N_JOINTS)
    for key, shape in expected.items():
        if a[key].shape != shape:
            raise InputError(f"{path}: {key} must have shape {shape}, got {a[key].shape}")
        if a[key].dtype.kind == "f" and not np.all(np.isfinite(a[key])):
            raise InputError(f"{path}: {key} has non-finite values")
    faces = a["faces"].astype(np.int64)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= n:
        raise InputError(f"{path}: faces must have shape (F, 3) and index the {n} vertices")
    vertex_patch = a["vertex_patch"].astype(np.int64)
    if n_patches == 0 or vertex_patch.min() < 0 or vertex_patch.max() >= n_patches:
        raise InputError(f"{path}: vertex_patch must index the {n_patches} patches")
    if not np.array_equal(a["part_joints"], PART_JOINTS):
        raise InputError(f"{path}: part_joints must be {list(PART_JOINTS)}")
    for key in ("labels", "patch_joint"):
        if not np.all(np.isin(a[key], PART_JOINTS)):
            raise InputError(f"{path}: {key} must be non-leaf joint indices {list(PART_JOINTS)}")
    adjacency = _csr(
        path,
        "patch adjacency",
        a["patch_adjacency_indptr"],
        a["patch_adjacency_indices"],
        None,
        (n_patches, n_patches),
    )
    blend = _csr(
        path,
        "blend weights",
        a["blend_indptr"],
        a["blend_indices"],
        a["blend_data"],
        (n, n_patches),
    )
    row_sum = np.asarray(blend.sum(axis=1)).ravel()
    if np.any(row_sum <= 0):
        raise InputError(f"{path}: blend weights have an empty row")
    blend.data /= np.repeat(row_sum, np.diff(blend.indptr))
    joint, child = a["patch_joint"].astype(np.int64), a["patch_child"].astype(np.int64)
    skin = a["skin_weights"].astype(np.float64) if "skin_weights" in a else None
    return TrackingModel(
        vertices=a["vertices"].astype(np.float64),
        faces=faces,
        joints=a["joints"].astype(np.float64),
        labels=a["labels"].astype(np.int64),
        skin_weights=skin,
        vertex_patch=vertex_patch,
        patch_seeds=a["patch_seeds"].astype(np.int64),
        patch_centres=a["patch_centres"].astype(np.float64),
        patch_adjacency=adjacency,
        blend_weights=blend,
        mean_edge=float(a["mean_edge"]),
        patch_radius=float(a["patch_radius"]),
        patch_joint=joint,
        patch_child=child,
        patch_purity=a["patch_purity"].astype(np.float64),
        gamma=a["gamma"].astype(np.float64),
        beta0=a["beta0"].astype(np.float64),
        kappa=normalise_per_bone(a["kappa"].astype(np.float64), joint, child),
        part_adjacency=a["part_adjacency"].astype(bool),
        respect_parts=bool(a["respect_parts"]),
        lloyd_iterations=int(a["lloyd_iterations"]),
        seed=int(a["seed"]),
    )
