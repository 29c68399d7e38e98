"""Tracking: rigid recovery from a visual hull, sequence accuracy, the normal equations
against an independent least-squares solve, and failure handling."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from perfcap import track as tr
from perfcap.body import load_body
from perfcap.config import section_defaults
from perfcap.dataset import open_dataset
from perfcap.evaluate import bone_lengths_by_part, joint_error, overlap_errors, surface_error
from perfcap.hull import carve_hull, vertex_normals
from perfcap.io import read_mesh
from perfcap.model import build_model
from perfcap.motion import axis_angle_matrix
from perfcap.partition import partition_frame
from perfcap.pipeline import track_sequence
from perfcap.render import render_silhouette
from perfcap.silhouette import distance_fields
from perfcap.skeleton import PARENTS, parts_from_weights
from perfcap.synth import make_rig, write_synthetic_dataset


@pytest.fixture(scope="module")
def body():
    """The built-in body: full resolution (filmed) and the tracking decimation."""
    return load_body("average", "full"), load_body("average", "track")


@pytest.fixture(scope="module")
def model(body):
    """Tracking model of the built-in body with the default 200 patches."""
    _, track = body
    return build_model(track.vertices, track.faces, track.joints, parts_from_weights(track.weights))


def targets_of(model, points, normals, motion=None):
    """Partitioned, kept targets of hull points against the reference model.

    ``motion`` (metres) is the partition's allowance for the motion since the
    reference: its phantom criterion drops points farther than that from the model.
    """
    out = partition_frame(
        points, normals, model.vertices, model.labels, mean_edge=model.mean_edge, motion=motion
    )
    return tr.partitioned_targets(out)


# --- a known rigid motion ---------------------------------------------------------------


def test_rigid_motion_is_recovered_from_a_visual_hull(body, model):
    """4 degrees about an oblique axis plus (2, -3, 1) cm, seen by 8 views at 640x480."""
    full, _ = body
    centre = full.joints[0]
    R = axis_angle_matrix(np.array([1.0, 2.0, 3.0]) / np.sqrt(14.0), np.deg2rad(4.0))
    t = np.array([0.02, -0.03, 0.01])

    def move(x):
        return (x - centre) @ R.T + centre + t

    moved = move(full.vertices)
    cameras = make_rig("ring", 8, 3.5, [1.0, 2.2], 640, 480, np.vstack([full.vertices, moved]))
    masks = [render_silhouette(c, moved, full.faces) for c in cameras]
    hull = carve_hull(cameras, masks, voxel_size=0.01)
    pm = tr.patch_model(model)
    fit = tr.track_frame(
        pm,
        # The partition must allow for the motion (at most 7 cm here), or it drops the
        # moved surface as phantom volume and biases the fit to the reference.
        targets_of(model, hull.vertices, hull.normals, motion=0.08),
        tr.rest_state(pm, model.joints),
        tr.TrackOptions(),
    )
    assert fit.status == "ok"
    error = np.linalg.norm(fit.state.joints - move(model.joints), axis=1)
    assert error.max() < 0.01, error
    # The surface moved with the joints: its vertices land on the moved reference.
    assert np.mean(np.linalg.norm(fit.vertices - move(model.vertices), axis=1)) < 0.01


# --- a short sequence --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("build", "distortion"),
    [("average", [0.0] * 5), ("heavy", [-0.2, 0.05, 0.0005, -0.0005, 0.0])],
    ids=["average", "heavy-barrel-lens"],
)
def test_tracked_sequence_meets_the_accuracy_bars(tmp_path, build, distortion):
    """5 tracked frames of jumping jacks, 8 views at 640x480: the issue's bars, for the
    default body and for the heavy build seen through a wide-angle (barrel) lens."""
    params = section_defaults("synth")
    params.update(
        motion="jumping_jacks", frames=6, width=640, height=480, build=build, distortion=distortion
    )
    write_synthetic_dataset(tmp_path / "jj", params, name="jj")
    ds = open_dataset(tmp_path / "jj")
    np.testing.assert_allclose(ds.cameras[0].dist, distortion)
    _, truth = ds.groundtruth_joints()
    reference = ds.model()
    joints, errors, surface, overlap = [reference.joints], [], [], []
    for out in track_sequence(ds):
        fit = out.fit
        assert fit.status == "ok"
        joints.append(fit.state.joints)
        errors.append(joint_error(fit.state.joints, truth[out.frame]))
        tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(out.frame))
        surface.append(surface_error(fit.vertices, tv, tf)[0])
        masks = [ds.silhouette(c.name, out.frame) for c in ds.cameras]
        overlap.append(np.nanmean(overlap_errors(ds.cameras, fit.vertices, reference.faces, masks)))
    assert len(errors) == 5
    # Measured (both cases): joints 1.3 mm, surface 0.9 mm, overlap 1.2 %, bone-length
    # SD 0.0015-0.0017 cm (the rigid-skeleton term); bounds about 2.5x.
    assert np.mean(errors) < 0.0032
    assert np.mean(surface) < 0.0023
    assert np.mean(overlap) < 3.0
    bone_sd = [np.std(v) for v in bone_lengths_by_part(np.array(joints)).values()]
    assert max(bone_sd) < 4e-5


# --- the normal equations against an independent least-squares solve ---------------------


def coarse_body(cell: float = 0.03):
    """The tracking body clustered on a ``cell`` grid (per part), ~1900 vertices.

    Small enough for a dense Jacobian of every residual sample; vertices of different
    parts never merge, so every bone keeps its patches.
    """
    track = load_body("average", "track")
    labels = parts_from_weights(track.weights)
    key = np.column_stack([np.floor(track.vertices / cell).astype(np.int64), labels])
    _, first, cluster = np.unique(key, axis=0, return_index=True, return_inverse=True)
    cluster = cluster.ravel()
    counts = np.bincount(cluster)
    vertices = np.stack(
        [np.bincount(cluster, track.vertices[:, j]) / counts for j in range(3)], axis=1
    )
    faces = cluster[track.faces]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])]
    faces = faces[faces[:, 0] != faces[:, 2]]
    _, unique = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    return vertices, faces[np.sort(unique)], track.joints, labels[first]


def stacked_residuals(pm, model, targets, assign, opts):
    """Every weighted residual of the energy, sample by sample, as a function of a state.

    Rigidity: per neighbour pair (k, l) and vertex v of P_k u P_l, ``sqrt(w) (x_k(v) -
    x_l(v))`` with ``w = alpha_vk + alpha_vl`` (times ``joint_rigidity`` when the two
    patches lie on different parts); data: per assignment ``sqrt(c) A^(1/2)
    (x_k(v) - y)``; bone: per patch ``sqrt(kappa) (R beta0 + c + t - gamma J_a - (1 -
    gamma) J_b)``; skeleton: per joint pair ``|J_i - J_j| - L_ij`` and, for pelvis and
    neck, the joint in its children's Kabsch frame against the rest (written out here
    with scipy's rotation fit, independently of the tracker's). Each term is scaled
    by ``sqrt(lambda / sum of its weights)`` as documented in track.py (the data term
    also by ``3 / (1 + 2 mu)``).
    """
    v0, c0 = pm.vertices, pm.centres
    k, l_ = pm.pairs[:, 0], pm.pairs[:, 1]
    member = (pm.patch[None, :] == k[:, None]) | (pm.patch[None, :] == l_[:, None])
    pair, vert = np.nonzero(member)
    alpha = model.blend_weights.toarray()
    w = alpha[vert, k[pair]] + alpha[vert, l_[pair]]
    # Pairs across a joint (patches of two parts) weigh joint_rigidity.
    across = model.patch_joint[k[pair]] != model.patch_joint[l_[pair]]
    w = w * np.where(across, opts.joint_rigidity, 1.0)
    rig_scale = np.sqrt(opts.lambda_r * w / w.sum())[:, None]
    mu = opts.tangential_weight
    m = targets.normals[assign.target]
    half = np.sqrt(mu) * np.eye(3) + (1 - np.sqrt(mu)) * m[:, :, None] * m[:, None, :]
    data_scale = np.sqrt(
        opts.lambda_d * 3.0 / ((1 + 2 * mu) * assign.weight.sum()) * assign.weight
    )[:, None]
    y = targets.points[assign.target]
    gam = pm.gamma[:, None]
    bone_scale = np.sqrt(opts.lambda_b * pm.kappa / pm.kappa.sum())[:, None]
    edges = tr.SKELETON_EDGES

    def residuals(state):
        R, t, J = state.R, state.t, state.joints

        def predict(patch, vertex):
            d = np.einsum("nab,nb->na", R[patch], v0[vertex] - c0[patch])
            return d + c0[patch] + t[patch]

        rig = rig_scale * (predict(k[pair], vert) - predict(l_[pair], vert))
        r = predict(assign.patch, assign.vertex) - y
        data = data_scale * np.einsum("nab,nb->na", half, r)
        foot = np.einsum("kab,kb->ka", R, pm.beta0) + c0 + t
        bone = bone_scale * (foot - gam * J[pm.bone_a] - (1 - gam) * J[pm.bone_b])
        length = np.linalg.norm(J[edges[:, 0]] - J[edges[:, 1]], axis=1)
        skeleton = np.sqrt(opts.lambda_l / len(edges)) * (length - pm.rest_edges)
        anchors = []
        for part in (0, 1):  # pelvis and neck: the parts with several children
            kids = [j for j in range(15) if PARENTS[j] == part]
            m, m0 = J[kids].mean(axis=0), pm.rest_joints[kids].mean(axis=0)
            rot, _ = Rotation.align_vectors(J[kids] - m, pm.rest_joints[kids] - m0)
            anchors.append(
                np.sqrt(opts.lambda_l / len(edges))
                * ((J[part] - m) - rot.apply(pm.rest_joints[part] - m0))
            )
        return np.concatenate([rig.ravel(), data.ravel(), bone.ravel(), skeleton, *anchors])

    return residuals


def test_normal_equations_match_least_squares(body):
    """solve_step(H, g, 0) is the least-squares solution of the linearised residuals."""
    full, _ = body
    model = build_model(*coarse_body(), n_patches=50)
    pm = tr.patch_model(model)
    assert len(set(zip(pm.bone_a.tolist(), pm.bone_b.tolist(), strict=True))) >= 12
    opts = tr.TrackOptions(lambda_l=10.0, tangential_weight=0.2)
    rng = np.random.default_rng(3)
    state = tr.apply_step(
        tr.rest_state(pm, model.joints), 0.01 * rng.standard_normal(6 * pm.n_patches + 45)
    )
    index = rng.choice(len(full.vertices), 600, replace=False)
    normals = vertex_normals(full.vertices, full.faces)
    targets = targets_of(model, full.vertices[index] + 0.005, normals[index])
    assign = tr.e_step(pm, state, targets, 2 * pm.mean_edge, opts)
    assert len(assign) > 300

    H, g, energy = tr.normal_equations(pm, state, targets, assign, opts, bone_term=True)
    n = H.shape[0]
    residuals = stacked_residuals(pm, model, targets, assign, opts)
    r0 = residuals(state)
    assert np.isclose(r0 @ r0, energy["total"], rtol=1e-9)
    # Central differences in the solver's parametrisation (left rotation update).
    h = 1e-6
    J = np.empty((len(r0), n))
    for i in range(n):
        step = np.zeros(n)
        step[i] = h
        J[:, i] = residuals(tr.apply_step(state, step)) - residuals(tr.apply_step(state, -step))
        J[:, i] /= 2 * h
    JtJ = J.T @ J
    assert np.linalg.matrix_rank(JtJ) == n
    # The normal equations are J^T J and J^T r of these residuals ...
    np.testing.assert_allclose(H.toarray(), JtJ, atol=1e-6 * np.abs(JtJ).max())
    np.testing.assert_allclose(g, J.T @ r0, atol=1e-6 * np.abs(g).max())
    # ... and their solution is that of the linearised least-squares problem.
    solution = least_squares(
        lambda d: r0 + J @ d, np.zeros(n), jac=lambda d: J, method="lm", xtol=1e-15, ftol=1e-15
    )
    delta = tr.solve_step(H, g, damping=0.0)
    np.testing.assert_allclose(delta, solution.x, atol=1e-6 * np.abs(solution.x).max())


# --- failure handling ----------------------------------------------------------------------


def test_empty_targets_keep_the_previous_fit(model):
    pm = tr.patch_model(model)
    init = tr.rest_state(pm, model.joints)
    empty = tr.unrestricted_targets(np.zeros((0, 3)), np.zeros((0, 3)))
    for method in ("huang2013", "cagniart2010"):
        fit = tr.track_frame(pm, empty, init, tr.TrackOptions(method=method))
        assert fit.status == "no-targets"
        assert fit.iterations == 0
        np.testing.assert_array_equal(fit.state.joints, init.joints)
        np.testing.assert_allclose(fit.vertices, model.vertices, atol=1e-12)


def test_tiny_or_broken_targets_do_not_crash(model):
    pm = tr.patch_model(model)
    init = tr.rest_state(pm, model.joints)
    normals = vertex_normals(model.vertices, model.faces)
    few = tr.unrestricted_targets(model.vertices[:3], normals[:3])
    fit = tr.track_frame(pm, few, init, tr.TrackOptions())
    assert fit.status in tr.STATUSES
    assert np.all(np.isfinite(fit.vertices))
    nan = tr.unrestricted_targets(np.full((4, 3), np.nan), np.ones((4, 3)))
    assert tr.track_frame(pm, nan, init, tr.TrackOptions()).status == "no-targets"
    far = tr.unrestricted_targets(model.vertices[:50] + 10.0, np.tile([0.0, 0.0, 1.0], (50, 1)))
    assert tr.track_frame(pm, far, init, tr.TrackOptions()).status == "no-targets"


def test_plausibility_checks():
    joints = load_body("average", "track").joints
    opts = tr.TrackOptions()
    before = tr.TrackState(np.eye(3)[None], np.zeros((1, 3)), joints)
    stretched = joints.copy()
    stretched[5] = joints[4] + 1.25 * (joints[5] - joints[4])  # forearm +25%
    assert not tr.is_plausible(before, tr.TrackState(before.R, before.t, stretched), opts)
    stretched[5] = joints[4] + 1.1 * (joints[5] - joints[4])
    assert tr.is_plausible(before, tr.TrackState(before.R, before.t, stretched), opts)
    broken = tr.TrackState(before.R, np.full((1, 3), np.nan), joints)
    assert not tr.is_plausible(before, broken, opts)


def test_divergence_is_flagged_and_the_previous_fit_kept(body, model):
    """Targets on a surface 1.6x larger: the read-out bones would grow by 60%."""
    full, _ = body
    centre = full.vertices.mean(axis=0)
    grown = (full.vertices - centre) * 1.6 + centre
    targets = tr.unrestricted_targets(grown, vertex_normals(grown, full.faces))
    pm = tr.patch_model(model)
    init = tr.rest_state(pm, model.joints)
    fit = tr.track_frame(pm, targets, init, tr.TrackOptions(method="cagniart2010"))
    assert fit.status == "diverged"
    assert fit.iterations > 0
    np.testing.assert_array_equal(fit.state.joints, init.joints)
    np.testing.assert_allclose(fit.vertices, model.vertices, atol=1e-12)


def test_a_diverged_fit_is_retried_conservatively(model, monkeypatch):
    """The first attempt is judged implausible; the conservative retry is kept."""
    pm = tr.patch_model(model)
    init = tr.rest_state(pm, model.joints)
    targets = tr.unrestricted_targets(
        model.vertices + [0.0, 0.0, 0.01], vertex_normals(model.vertices, model.faces)
    )
    calls = []
    real = tr.is_plausible

    def first_fails(before, after, opts):
        calls.append(opts)
        return len(calls) > 1 and real(before, after, opts)

    monkeypatch.setattr(tr, "is_plausible", first_fails)
    opts = tr.TrackOptions(method="cagniart2010")
    fit = tr.track_frame(pm, targets, init, opts)
    assert fit.status == "retried"
    assert len(calls) == 2
    assert calls[1].lambda_r > opts.lambda_r and calls[1].velocity == 0.0
    assert abs(np.mean(fit.vertices[:, 2] - model.vertices[:, 2]) - 0.01) < 0.003
    # Without retry the frame stays diverged and keeps the previous fit.
    calls.clear()
    fit = tr.track_frame(pm, targets, init, tr.TrackOptions(method="cagniart2010", retry=False))
    assert fit.status == "diverged"
    np.testing.assert_array_equal(fit.state.joints, init.joints)


# --- the silhouette term --------------------------------------------------------------------


def test_the_silhouette_term_keeps_a_four_view_fit_inside_the_silhouettes(body, model):
    """Four views carve a loose hull; fitted to it alone the surface is inflated. With
    the silhouette term the fit renders closer to the silhouettes and to the truth."""
    full, _ = body
    centre = full.joints[0]
    R = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.deg2rad(3.0))
    t = np.array([0.01, 0.02, 0.0])
    moved = (full.vertices - centre) @ R.T + centre + t
    truth = (model.vertices - centre) @ R.T + centre + t
    cameras = make_rig("humaneva", 4, 3.5, [1.0, 2.2], 640, 480, np.vstack([full.vertices, moved]))
    masks = [render_silhouette(c, moved, full.faces) for c in cameras]
    hull = carve_hull(cameras, masks, voxel_size=0.01)
    pm = tr.patch_model(model)
    targets = targets_of(model, hull.vertices, hull.normals, motion=0.05)
    fields = distance_fields(cameras, masks)
    results = {}
    for lambda_s in (0.0, 30.0):
        fit = tr.track_frame(
            pm, targets, tr.rest_state(pm, model.joints), tr.TrackOptions(lambda_s=lambda_s), fields
        )
        assert fit.status == "ok"
        overlap = np.nanmean(overlap_errors(cameras, fit.vertices, model.faces, masks))
        error = np.mean(np.linalg.norm(fit.vertices - truth, axis=1))
        results[lambda_s] = overlap, error, float(np.max(fit.energy["silhouette"]))
    (o0, e0, s0), (o1, e1, s1) = results[0.0], results[30.0]
    assert s0 == 0.0 and s1 > 0.0, results  # off at lambda_s = 0
    assert o1 < 0.9 * o0, results
    assert e1 < e0, results


# --- rigidity across joints ----------------------------------------------------------------


def bent_elbow(model, weights, degrees: float):
    """The reference body with its left forearm turned ``degrees`` forward of the upper
    arm, posed by its skinning: vertices, normals and joints."""
    from perfcap.articulated import pose_articulated
    from perfcap.register.subject import set_direction, state_from_joints
    from perfcap.skeleton import JOINT_NAMES

    rest = np.asarray(model.joints, dtype=np.float64)
    shoulder, elbow, wrist = (JOINT_NAMES.index(n) for n in ("shoulder_l", "elbow_l", "wrist_l"))
    upper = rest[elbow] - rest[shoulder]
    upper /= np.linalg.norm(upper)
    forward = np.array([0.0, -1.0, 0.0])  # the body faces -Y
    forward -= (forward @ upper) * upper
    forward /= np.linalg.norm(forward)
    turn = np.deg2rad(degrees)
    direction = np.cos(turn) * upper + np.sin(turn) * forward
    state = set_direction(state_from_joints(rest, rest), rest, elbow, wrist, direction)
    vertices, joints, _ = pose_articulated(model.vertices, weights, rest, state)
    return vertices, vertex_normals(vertices, model.faces), joints


def test_a_bend_seen_only_at_the_hand_is_kept_by_the_soft_rigidity_across_joints(body, model):
    """The left elbow bent 120 degrees from the reference, the forearm and upper arm
    unseen (as a 4-view hull leaves a punching arm) and only the hand among the
    targets: started from the true pose, the fit keeps it. At the paper's full
    rigidity across the joint the residuals between the upper-arm and forearm patches
    turn the forearm back toward the reference bend."""
    from perfcap.fit import patch_transforms
    from perfcap.skeleton import JOINT_NAMES

    _, track = body
    pm = tr.patch_model(model)
    assert pm.pair_across.any() and not pm.pair_across.all()
    across = pm.patch_part[pm.pairs[:, 0]] != pm.patch_part[pm.pairs[:, 1]]
    np.testing.assert_array_equal(pm.pair_across, across)
    vertices, normals, joints = bent_elbow(model, track.weights, 120.0)
    wrist = JOINT_NAMES.index("wrist_l")
    arm = np.isin(model.labels, [JOINT_NAMES.index("shoulder_l"), JOINT_NAMES.index("elbow_l")])
    seen = (np.random.default_rng(0).random(len(vertices)) < 0.5) & (
        ~arm | (track.weights[:, wrist] > 0.5)
    )
    targets = tr.unrestricted_targets(vertices[seen], normals[seen])
    R, t = patch_transforms(model.vertices, vertices, model.vertex_patch, model.patch_centres)
    start = tr.TrackState(R, t, joints.copy())
    errors = {}
    default = tr.TrackOptions().joint_rigidity
    for weight in (0.1, default, 1.0):
        fit = tr.fit_frame(pm, targets, start, tr.TrackOptions(joint_rigidity=weight))
        errors[weight] = 1000 * np.linalg.norm(fit.state.joints - joints, axis=1)
    # Measured: the wrist (the worst joint) 4.1 mm at 0.1, 11.9 mm at the default 0.3,
    # 32 mm at 1.
    assert errors[0.1].max() < 10.0
    assert errors[default].max() < 30.0
    assert errors[1.0][wrist] > 2 * errors[default][wrist] > 4 * errors[0.1][wrist]


def test_a_negative_joint_rigidity_is_named_in_one_line():
    """By the config schema (what `snakemake` and `perfcap --set` read) and by
    TrackOptions (the library)."""
    from perfcap.config import validate_section
    from perfcap.errors import InputError

    params = {**section_defaults("track"), "joint_rigidity": -0.5}
    with pytest.raises(
        InputError, match=r"^track.joint_rigidity: -0.5 is less than the minimum of 0$"
    ):
        validate_section(params, "track")
    with pytest.raises(InputError, match=r"^track.joint_rigidity: must be finite and >= 0$"):
        tr.TrackOptions(joint_rigidity=-0.5)
    with pytest.raises(InputError, match=r"^track.joint_rigidity: must be finite and >= 0$"):
        tr.TrackOptions(joint_rigidity=float("nan"))


def test_the_output_is_refined_toward_what_the_hull_explains_only_when_asked():
    """A blob on one of four views: the refinement's fields put its pixels outside the
    silhouette (the hull carved from all four does not explain them); with the option
    off, without a refinement or without a hull they are the fit's own fields."""
    from perfcap.render import add_blobs
    from perfcap.silhouette import sample

    body = load_body("average", "full")
    cameras = make_rig("ring", 4, 3.5, [1.0, 2.2], 640, 480, body.vertices)
    clean = [render_silhouette(c, body.vertices, body.faces) for c in cameras]
    noisy = [add_blobs(clean[0], 4, 10.0, np.random.default_rng(0)), *clean[1:]]
    hull = carve_hull(cameras, noisy, frame=0)
    fields = distance_fields(cameras, noisy)
    refine = tr.refinement_fields(cameras, noisy, hull, fields, tr.TrackOptions())
    assert len(refine) == 4
    v, u = np.nonzero(noisy[0] & ~clean[0])
    blob = np.column_stack([u, v]).astype(float)
    assert np.all(sample(fields[0], blob)[0] == 0.0)
    # Measured: 593 of the 683 blob pixels are outside the refinement's silhouette.
    assert np.mean(sample(refine[0], blob)[0] > 0.0) > 0.75
    v, u = np.nonzero(clean[1])
    body_pixels = np.column_stack([u, v]).astype(float)
    assert np.count_nonzero(sample(refine[1], body_pixels)[0] > 0.0) <= 6
    for opts in (
        tr.TrackOptions(consistent_silhouettes=False),
        tr.TrackOptions(refine_iterations=0),
        tr.TrackOptions.paper(),
    ):
        assert tr.refinement_fields(cameras, noisy, hull, fields, opts) is fields
    assert tr.refinement_fields(cameras, noisy, None, fields, tr.TrackOptions()) is fields


def test_tracked_surfaces_on_noisy_views_are_refined_toward_the_consistent_silhouettes(
    tmp_path,
):
    """3 tracked frames of a walk on 4 views with blobs and holes: the output surfaces
    refined toward the silhouettes the hull explains are closer to the truth than
    refined toward the observed ones; the joints are the tracker's either way."""
    params = section_defaults("synth")
    params.update(motion="walk", start=12, frames=4, width=640, height=480, rig="humaneva")
    params["noise"].update(blobs=3, blob_radius_px=10.0, holes=3, hole_radius_px=6.0)
    write_synthetic_dataset(tmp_path / "walk", params, name="walk")
    ds = open_dataset(tmp_path / "walk")
    runs = {}
    for on in (True, False):
        outs = list(track_sequence(ds, track_options={"consistent_silhouettes": on}))
        errors = []
        for out in outs:
            tv, tf, _ = read_mesh(ds.groundtruth_mesh_path(out.frame))
            errors.append(1000 * surface_error(out.fit.vertices, tv, tf)[0])
        runs[on] = (np.mean(errors), np.stack([o.fit.state.joints for o in outs]))
    print({k: v[0] for k, v in runs.items()})
    np.testing.assert_array_equal(runs[True][1], runs[False][1])
    # Measured: 2.28 against 2.51 mm.
    assert runs[True][0] < 0.95 * runs[False][0]
