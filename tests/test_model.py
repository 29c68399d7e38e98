"""The tracking model: patches, adjacency, blending, bone binding, files and errors."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from perfcap.body import load_body
from perfcap.config import section_defaults
from perfcap.dataset import open_dataset
from perfcap.errors import InputError
from perfcap.io import load_npz, save_npz
from perfcap.model import (
    TrackingModel,
    build_model,
    load_model,
    mesh_edges,
    model_from_dataset,
    save_model,
)
from perfcap.skeleton import CHILDREN, N_JOINTS, PART_JOINTS
from perfcap.synth import write_synthetic_dataset


@pytest.fixture(scope="module")
def body():
    return load_body("average", "track")


@pytest.fixture(scope="module")
def model(body) -> TrackingModel:
    return build_model(body.vertices, body.faces, body.joints, body.labels, body.weights)


def cylinder(rings: int = 41, around: int = 24, length: float = 0.4, radius: float = 0.05):
    """An open tube along z from 0 to ``length``: vertices (rings*around, 3), faces."""
    z = np.linspace(0.0, length, rings)
    t = np.linspace(0.0, 2 * np.pi, around, endpoint=False)
    zz, tt = np.meshgrid(z, t, indexing="ij")
    vertices = np.column_stack(
        [radius * np.cos(tt).ravel(), radius * np.sin(tt).ravel(), zz.ravel()]
    )
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(around), indexing="ij")
    a = (i * around + j).ravel()
    b = (i * around + (j + 1) % around).ravel()
    c, d = a + around, b + around
    faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    return vertices, faces


def shin_joints(length: float = 0.4) -> np.ndarray:
    """Joints for a tube labelled as the left shin: knee at the top, ankle at z=0.

    The other joints all sit at the origin: their parts have no vertices, so their
    zero-length bones must not matter.
    """
    joints = np.zeros((N_JOINTS, 3))
    joints[10] = [0.0, 0.0, length]  # knee_l
    joints[11] = [0.0, 0.0, 0.0]  # ankle_l
    return joints


# --------------------------------------------------------------------------- patches


@pytest.mark.parametrize("n_patches", [50, 200, 500])
def test_patches_partition_connected_even(body, n_patches):
    m = build_model(body.vertices, body.faces, body.joints, body.labels, n_patches=n_patches)
    V = len(body.vertices)
    # Every vertex in exactly one patch, every patch used.
    assert m.vertex_patch.shape == (V,)
    assert abs(m.n_patches - n_patches) <= 0.1 * n_patches
    sizes = np.bincount(m.vertex_patch, minlength=m.n_patches)
    assert sizes.sum() == V and sizes.min() > 0 and len(sizes) == m.n_patches
    assert sizes.max() <= 3 * sizes.min()
    # Each patch's induced subgraph is one component: cut every edge between patches
    # and count components, which must equal the number of patches.
    e = mesh_edges(body.faces)
    inside = m.vertex_patch[e[:, 0]] == m.vertex_patch[e[:, 1]]
    g = sp.coo_matrix((np.ones(inside.sum()), (e[inside, 0], e[inside, 1])), shape=(V, V))
    n_comp, comp = connected_components(g, directed=False)
    assert n_comp == m.n_patches
    # ... and no patch holds two components (distinct (patch, component) pairs).
    assert len(np.unique(m.vertex_patch * n_comp + comp)) == m.n_patches
    # Seeds lie in their own patch; with the part cut every patch is pure.
    assert np.array_equal(m.vertex_patch[m.patch_seeds], np.arange(m.n_patches))
    assert np.all(m.patch_purity == 1.0)
    assert np.array_equal(m.labels[m.patch_seeds], m.patch_joint)


def test_deterministic(body, model):
    again = build_model(body.vertices, body.faces, body.joints, body.labels, body.weights)
    assert np.array_equal(again.vertex_patch, model.vertex_patch)
    assert np.array_equal(again.patch_seeds, model.patch_seeds)
    assert np.array_equal(again.blend_weights.toarray(), model.blend_weights.toarray())
    assert np.array_equal(again.kappa, model.kappa)
    assert again.patch_radius == model.patch_radius


def test_other_seed_changes_patching_reproducibly(body, model):
    a = build_model(body.vertices, body.faces, body.joints, body.labels, seed=7)
    b = build_model(body.vertices, body.faces, body.joints, body.labels, seed=7)
    assert np.array_equal(a.vertex_patch, b.vertex_patch)
    assert not np.array_equal(a.vertex_patch, model.vertex_patch)


def test_without_part_cut_patches_straddle_parts(body, model):
    free = build_model(body.vertices, body.faces, body.joints, body.labels, respect_parts=False)
    assert free.n_patches == 200
    assert free.patch_purity.min() < 1.0
    sizes = free.patch_sizes
    assert sizes.max() <= 3 * sizes.min()
    assert not free.respect_parts and model.respect_parts


def test_patch_centres_are_vertex_means(body, model):
    k = 17
    members = model.vertex_patch == k
    assert np.allclose(model.patch_centres[k], body.vertices[members].mean(axis=0))
    assert model.mean_edge == pytest.approx(0.0202, abs=5e-4)
    # ~25 vertices per patch: a radius of a few edges, like Cagniart's S = 4 hops.
    assert 2.0 < model.patch_radius < 6.0


# --------------------------------------------------------------------------- adjacency


def test_adjacency_symmetric_and_matches_edges(body, model):
    A = model.patch_adjacency
    assert A.shape == (model.n_patches,) * 2
    assert (A != A.T).nnz == 0
    assert A.diagonal().sum() == 0
    e = mesh_edges(body.faces)
    pa, pb = model.vertex_patch[e[:, 0]], model.vertex_patch[e[:, 1]]
    cross = pa != pb
    expected = {(int(a), int(b)) for a, b in zip(pa[cross], pb[cross], strict=True)}
    expected |= {(b, a) for a, b in expected}
    rows, cols = A.nonzero()
    assert set(zip(rows.tolist(), cols.tolist(), strict=True)) == expected


def test_part_adjacency(model):
    P = model.part_adjacency
    index = {j: i for i, j in enumerate(PART_JOINTS)}
    assert P.shape == (10, 10) and P.dtype == bool
    assert np.array_equal(P, P.T) and not P.diagonal().any()
    assert P[index[0], index[9]] and P[index[9], index[10]] and P[index[3], index[4]]
    assert not P[index[9], index[12]] and not P[index[1], index[4]]


# --------------------------------------------------------------------------- blending


def test_blend_weights_rows_and_support(model):
    W = model.blend_weights
    assert W.shape == (model.n_vertices, model.n_patches)
    assert np.allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    allowed = sp.csr_matrix(
        (np.ones(model.n_vertices), (np.arange(model.n_vertices), model.vertex_patch)),
        shape=W.shape,
    ) @ (model.patch_adjacency + sp.identity(model.n_patches))
    rows, cols = W.nonzero()
    assert np.all(np.asarray(allowed[rows, cols]).ravel() > 0)
    own = np.asarray(W[np.arange(model.n_vertices), model.vertex_patch]).ravel()
    assert own.min() > 0
    # The own patch dominates on average (its centre is the nearest).
    assert np.mean(own >= W.max(axis=1).toarray().ravel() - 1e-12) > 0.5


# --------------------------------------------------------------------------- bones


def test_bone_children(model):
    for joint, child, centre in zip(
        model.patch_joint, model.patch_child, model.patch_centres, strict=True
    ):
        kids = CHILDREN[joint]
        assert child in kids
        if len(kids) > 1:
            d = np.linalg.norm(model.joints[list(kids)] - centre, axis=1)
            assert child == kids[int(np.argmin(d))]


def test_kappa_sums_to_one_per_bone(model):
    bone = model.patch_joint * N_JOINTS + model.patch_child
    for b in np.unique(bone):
        assert model.kappa[bone == b].sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all(model.kappa > 0)


def test_beta0_is_foot_minus_centre(model):
    ja, jb = model.joints[model.patch_joint], model.joints[model.patch_child]
    foot = model.patch_centres + model.beta0
    assert np.allclose(foot, model.gamma[:, None] * ja + (1 - model.gamma[:, None]) * jb)
    # The foot is the orthogonal projection: beta0 is perpendicular to the bone.
    assert np.allclose(np.einsum("ij,ij->i", model.beta0, ja - jb), 0.0, atol=1e-12)


def test_gamma_and_kappa_on_a_tube():
    vertices, faces = cylinder()
    labels = np.full(len(vertices), 10)
    m = build_model(vertices, faces, shin_joints(), labels, n_patches=40)
    assert np.all(m.patch_joint == 10) and np.all(m.patch_child == 11)
    # gamma is the centre's height over the bone length: 0 at the ankle, 1 at the knee.
    assert np.allclose(m.gamma, m.patch_centres[:, 2] / 0.4)
    mid = int(np.argmin(np.abs(m.patch_centres[:, 2] - 0.2)))
    assert m.gamma[mid] == pytest.approx(0.5, abs=0.05)
    assert m.kappa[mid] >= m.kappa.max() - 1e-3 * m.kappa.max()
    assert m.kappa[np.argmin(m.gamma)] < 0.05 * m.kappa[mid]
    assert m.kappa.sum() == pytest.approx(1.0)
    assert m.skin_weights is None


# --------------------------------------------------------------------------- files


def test_save_load_round_trip(tmp_path, model):
    path = tmp_path / "model.npz"
    save_model(path, model)
    raw = load_npz(path)
    assert raw["vertices"].dtype == np.float32 and raw["blend_data"].dtype == np.float32
    assert "labels" in raw and "skin_weights" in raw
    back = load_model(path)
    assert back.vertices.dtype == np.float64
    assert np.allclose(back.vertices, model.vertices, atol=1e-6)
    assert np.array_equal(back.faces, model.faces)
    assert np.array_equal(back.labels, model.labels)
    assert np.array_equal(back.vertex_patch, model.vertex_patch)
    assert np.array_equal(back.patch_seeds, model.patch_seeds)
    assert np.array_equal(back.patch_joint, model.patch_joint)
    assert np.array_equal(back.patch_child, model.patch_child)
    assert np.array_equal(back.part_adjacency, model.part_adjacency)
    assert (back.patch_adjacency != model.patch_adjacency).nnz == 0
    assert np.allclose(back.blend_weights.toarray(), model.blend_weights.toarray(), atol=1e-6)
    assert np.allclose(np.asarray(back.blend_weights.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    for key in ("patch_centres", "gamma", "beta0", "kappa", "joints", "skin_weights"):
        assert np.allclose(getattr(back, key), getattr(model, key), atol=1e-6), key
    assert back.mean_edge == pytest.approx(model.mean_edge, rel=1e-6)
    assert back.patch_radius == pytest.approx(model.patch_radius, rel=1e-6)
    assert (back.respect_parts, back.lloyd_iterations, back.seed) == (True, 5, 0)


def test_round_trip_without_skin_weights(tmp_path):
    vertices, faces = cylinder()
    m = build_model(vertices, faces, shin_joints(), np.full(len(vertices), 10), n_patches=20)
    save_model(tmp_path / "m.npz", m)
    back = load_model(tmp_path / "m.npz")
    assert back.skin_weights is None and back.n_patches == 20


def test_load_model_errors(tmp_path, model):
    path = tmp_path / "model.npz"
    with pytest.raises(InputError, match=re.escape(f"{tmp_path / 'nope.npz'}: file not found")):
        load_model(tmp_path / "nope.npz")
    save_model(path, model)
    arrays = load_npz(path)
    broken = dict(arrays)
    del broken["kappa"]
    save_npz(path, broken)
    with pytest.raises(InputError, match=re.escape(f"{path}: missing array(s) kappa")):
        load_model(path)
    broken = dict(arrays, gamma=arrays["gamma"][:-1])
    save_npz(path, broken)
    with pytest.raises(InputError, match=re.escape(f"{path}: gamma must have shape (200,)")):
        load_model(path)
    broken = dict(arrays, blend_indices=arrays["blend_indices"] + 1000)
    save_npz(path, broken)
    with pytest.raises(InputError, match=re.escape(f"{path}: blend weights is not a valid")):
        load_model(path)
    broken = dict(arrays, format_version=np.asarray(99))
    save_npz(path, broken)
    with pytest.raises(InputError, match=re.escape(f"{path}: model format_version 99")):
        load_model(path)


# --------------------------------------------------------------------------- errors


def test_bad_inputs_give_one_line_errors(tmp_path):
    vertices, faces = cylinder()
    labels = np.full(len(vertices), 10)
    joints = shin_joints()
    src = tmp_path / "model"
    mesh = f"{src / 'mesh.ply'}"

    # Two pieces: the tube and a separate copy shifted sideways.
    two_v = np.concatenate([vertices, vertices + [1.0, 0.0, 0.0]])
    two_f = np.concatenate([faces, faces + len(vertices)])
    with pytest.raises(InputError) as err:
        build_model(two_v, two_f, joints, np.concatenate([labels, labels]), source=src)
    assert str(err.value) == (
        f"{mesh}: mesh has 2 connected components (counting unused vertices); "
        "the reference model must be a single piece"
    )

    bad_faces = faces.copy()
    bad_faces[3, 1] = len(vertices) + 4
    with pytest.raises(InputError) as err:
        build_model(vertices, bad_faces, joints, labels, source=src)
    assert str(err.value) == (
        f"{mesh}: faces index vertex {len(vertices) + 4} but the mesh has {len(vertices)} vertices"
    )

    for n in (0, len(vertices) + 1):
        with pytest.raises(InputError) as err:
            build_model(vertices, faces, joints, labels, n_patches=n, source=src)
        assert str(err.value) == (
            f"{mesh}: n_patches={n} must be between 1 and the mesh's {len(vertices)} vertices"
        )

    flat = joints.copy()
    flat[11] = flat[10]
    with pytest.raises(InputError) as err:
        build_model(vertices, faces, flat, labels, source=src)
    assert str(err.value) == (
        f"{src / 'skeleton.json'}: bone knee_l -> ankle_l has zero length "
        "(joint ankle_l coincides with knee_l)"
    )
    # Without a source the message still says what is wrong.
    with pytest.raises(InputError, match="^reference skeleton: bone knee_l -> ankle_l"):
        build_model(vertices, faces, flat, labels)

    with pytest.raises(InputError) as err:
        build_model(vertices, faces, joints, np.full(len(vertices), 11), source=src)
    assert str(err.value).startswith(f"{src / 'skinning.npz'}: labels must be non-leaf joint")


def test_extreme_patch_counts():
    vertices, faces = cylinder(rings=6, around=8)
    labels = np.full(len(vertices), 10)
    one = build_model(vertices, faces, shin_joints(), labels, n_patches=1)
    assert one.n_patches == 1 and np.all(one.vertex_patch == 0)
    assert one.patch_adjacency.nnz == 0 and np.allclose(one.blend_weights.data, 1.0)
    every = build_model(vertices, faces, shin_joints(), labels, n_patches=len(vertices))
    assert np.array_equal(np.sort(every.vertex_patch), np.arange(len(vertices)))
    assert every.patch_radius == 1.0 and np.all(np.isfinite(every.blend_weights.data))


def test_model_from_dataset(tmp_path):
    params = section_defaults("synth")
    params.update(frames=1, cameras=2, width=64, height=48)
    write_synthetic_dataset(tmp_path / "ds", params, name="tiny")
    ds = open_dataset(tmp_path / "ds")
    m = model_from_dataset(ds, n_patches=100, lloyd_iterations=2)
    ref = ds.model()
    assert m.n_patches == 100 and m.lloyd_iterations == 2
    assert np.allclose(m.vertices, ref.vertices) and np.array_equal(m.labels, ref.labels)
    assert m.skin_weights is not None and m.skin_weights.shape == (len(ref.vertices), 15)
    assert Path(tmp_path / "ds" / "model" / "mesh.ply").is_file()


def test_noisy_labels_islands_are_absorbed(body):
    # Scattered single-vertex islands (noisy skinning) must not become tiny patches.
    rng = np.random.default_rng(1)
    labels = body.labels.copy()
    noisy = rng.choice(len(labels), 30, replace=False)
    labels[noisy] = rng.choice(PART_JOINTS, 30)
    m = build_model(body.vertices, body.faces, body.joints, labels, n_patches=200)
    assert m.n_patches == 200
    assert m.patch_sizes.max() <= 3 * m.patch_sizes.min()
    assert np.mean(labels == m.patch_joint[m.vertex_patch]) > 0.99
    # Fewer patches than parts: small parts share patches rather than failing.
    few = build_model(body.vertices, body.faces, body.joints, body.labels, n_patches=5)
    assert few.n_patches == 5 and few.patch_sizes.min() > 0
