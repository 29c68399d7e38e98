"""The free-form refinement toward the silhouettes: a known shape recovered, its linear
solve against a dense one, and the tracker's output surface refined around an unchanged
pose."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from perfcap import track as tr
from perfcap.articulated import vertex_normals
from perfcap.body import load_body
from perfcap.evaluate import overlap_errors, surface_error
from perfcap.hull import carve_hull
from perfcap.model import build_model
from perfcap.partition import partition_frame
from perfcap.refinement import (
    ANCHOR,
    refine_over_frames,
    refine_surface,
    silhouette_sizes,
    uniform_laplacian,
)
from perfcap.render import render_silhouette
from perfcap.silhouette import contour_terms, distance_fields
from perfcap.skeleton import parts_from_weights
from perfcap.synth import make_rig

CENTRE = np.array([0.0, 0.0, 1.0])
RADIUS = 0.33


def true_sphere() -> tuple[np.ndarray, np.ndarray]:
    """Vertices (metres) and faces of the sphere of radius 0.33 m the views see."""
    ico = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(ico.vertices) * RADIUS + CENTRE, np.asarray(ico.faces)


@pytest.fixture(scope="module")
def sphere_views():
    """A sphere of radius 0.33 m seen by a ring of 8 cameras at 640x480, and an
    ellipsoid that is too thin (0.30 m) and too tall (0.36 m) to start from."""
    truth, faces = true_sphere()
    start = (truth - CENTRE) / RADIUS * np.array([0.30, 0.30, 0.36]) + CENTRE
    cameras = make_rig("ring", 8, 3.0, [1.0, 1.6], 640, 480, truth)
    masks = [render_silhouette(c, truth, faces) for c in cameras]
    return start, faces, cameras, masks, distance_fields(cameras, masks)


def test_the_refinement_recovers_a_sphere_from_its_silhouettes(sphere_views):
    """Two passes take the ellipsoid onto the sphere: measured mean radial error 18.1 ->
    0.87 mm, overlap 11.4 -> 0.47 %; zero passes change nothing."""
    start, faces, cameras, masks, fields = sphere_views
    np.testing.assert_array_equal(refine_surface(start, faces, fields, 0, 4.0), start)
    refined = refine_surface(start, faces, fields, 2, 4.0)
    before = np.abs(np.linalg.norm(start - CENTRE, axis=1) - RADIUS)
    after = np.abs(np.linalg.norm(refined - CENTRE, axis=1) - RADIUS)
    assert np.mean(before) > 0.015
    assert np.mean(after) < 0.0022
    assert np.nanmean(overlap_errors(cameras, refined, faces, masks)) < 1.2
    # Deterministic: the same input gives the same surface.
    np.testing.assert_array_equal(refine_surface(start, faces, fields, 2, 4.0), refined)


def test_a_refinement_pass_solves_its_normal_equations(sphere_views):
    """One pass against a dense solve of the same least squares, assembled here from the
    residuals: sum w (s + m . d_v)^2 + lam |L d|^2 + ANCHOR lam |d|^2 (the conjugate
    gradients run to a tight tolerance here; the default stops earlier)."""
    start, faces, _, _, fields = sphere_views
    n = len(start)
    normals = vertex_normals(start, faces)
    gate = 0.15 * float(np.median(silhouette_sizes(fields)))
    rows, rhs = [], []
    for _, (vertex, offset, direction, weight) in contour_terms(
        fields, start, normals, faces, 2.0, gate
    ):
        for v, s, m, w in zip(vertex, offset, direction, weight, strict=True):
            row = np.zeros(3 * n)
            row[3 * v : 3 * v + 3] = np.sqrt(w) * m
            rows.append(row)
            rhs.append(-np.sqrt(w) * s)
    J, b = np.array(rows), np.array(rhs)
    data = J.T @ J
    lam = 4.0 * np.trace(data) / n
    L = np.kron(uniform_laplacian(n, faces).toarray(), np.eye(3))
    A = data + lam * (L.T @ L) + ANCHOR * lam * np.eye(3 * n)
    expected = start + np.linalg.solve(A, J.T @ b).reshape(n, 3)
    got = refine_surface(start, faces, fields, 1, 4.0, tolerance=1e-8)
    step = np.abs(expected - start).max()
    assert step > 1e-3
    assert np.abs(got - expected).max() < 1e-4 * step


def _turned(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points turned 40 degrees about z and 23 about x around the sphere's centre and
    moved by (0.15, -0.10, 0.05) m; the rotation."""
    a, b = np.deg2rad(40.0), np.deg2rad(23.0)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    R = rz @ rx
    return (points - CENTRE) @ R.T + CENTRE + np.array([0.15, -0.10, 0.05]), R


def test_a_frames_skinning_carries_the_displacement_into_it(sphere_views):
    """One frame whose vertices are the reference turned and moved (every skinning
    matrix the rotation R): the displacement found in reference coordinates, turned by
    R, is the one the frame's own refinement finds (the Laplacian does not see a
    rotation), to the solver's tolerance."""
    start, faces, cameras, _, _ = sphere_views
    moved, R = _turned(start)
    truth, _ = _turned(true_sphere()[0])
    fields = distance_fields(cameras, [render_silhouette(c, truth, faces) for c in cameras])
    own = refine_surface(moved, faces, fields, 2, 4.0, tolerance=1e-10) - moved
    blend = np.broadcast_to(R, (len(start), 3, 3))
    d, (frame,) = refine_over_frames([moved], [blend], faces, [fields], 2, 4.0, tolerance=1e-10)
    assert np.abs(own).max() > 0.02
    np.testing.assert_allclose(d @ R.T, own, atol=1e-7)
    np.testing.assert_allclose(frame, moved + d @ R.T, atol=1e-12)


def test_one_frames_blob_is_outvoted_by_another_frame(sphere_views):
    """The true sphere refined toward silhouettes with a 25-pixel blob on one view's
    outline: alone, the surface bulges toward it (measured 5.96 mm out of the sphere);
    with a second frame that shows the sphere turned and moved, clean, 2.05 mm, as
    refined toward clean silhouettes alone (2.04 mm: the facets' own error)."""
    _, faces, cameras, masks, fields = sphere_views
    truth = true_sphere()[0]
    blob = masks[0].copy()
    ys, xs = np.nonzero(blob)
    yy, xx = np.mgrid[: blob.shape[0], : blob.shape[1]]
    blob |= (yy - ys.mean()) ** 2 + (xx - xs.max()) ** 2 < 25**2
    noisy = distance_fields(cameras, [blob, *masks[1:]])
    moved, R = _turned(truth)
    other = distance_fields(cameras, [render_silhouette(c, moved, faces) for c in cameras])
    blend = np.broadcast_to(R, (len(truth), 3, 3))

    def bulge(x):
        return float(np.max(np.linalg.norm(x - CENTRE, axis=1) - RADIUS))

    alone = refine_surface(truth, faces, noisy, 2, 4.0)
    both = (
        truth + refine_over_frames([truth, moved], [None, blend], faces, [noisy, other], 2, 4.0)[0]
    )
    clean = refine_surface(truth, faces, fields, 2, 4.0)
    assert bulge(alone) > 0.004
    assert bulge(both) < 0.6 * bulge(alone)
    assert bulge(both) < 1.5 * bulge(clean)
    with pytest.raises(ValueError, match="one blend and one set of fields per frame"):
        refine_over_frames([truth, moved], [None], faces, [noisy, other], 2, 4.0)
    with pytest.raises(ValueError, match="one blend and one set of fields per frame"):
        refine_over_frames([], [], faces, [], 2, 4.0)


def test_the_tracked_surface_is_refined_around_an_unchanged_pose():
    """The tracker's model is the average build; the filmed subject is the heavy build,
    slightly turned. The refined surface renders closer to the silhouettes and lies
    closer to the subject's own surface; the state (patches, joints) and the surface
    the next frame starts from are the tracker's, untouched. Measured: overlap 2.74 ->
    1.23 %, surface error 1.47 -> 1.08 mm."""
    subject = load_body("heavy", "full")
    track = load_body("average", "track")
    labels = parts_from_weights(track.weights)
    model = build_model(track.vertices, track.faces, track.joints, labels)
    centre = subject.joints[0]
    angle = np.deg2rad(3.0)
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    moved = (subject.vertices - centre) @ R.T + centre + np.array([0.01, 0.02, 0.0])
    cameras = make_rig("ring", 8, 3.5, [1.0, 2.2], 640, 480, np.vstack([track.vertices, moved]))
    masks = [render_silhouette(c, moved, subject.faces) for c in cameras]
    hull = carve_hull(cameras, masks, voxel_size=0.01)
    parted = partition_frame(
        hull.vertices,
        hull.normals,
        model.vertices,
        model.labels,
        mean_edge=model.mean_edge,
        motion=0.05,
    )
    pm = tr.patch_model(model)
    fields = distance_fields(cameras, masks)
    opts = tr.TrackOptions()
    targets = tr.partitioned_targets(parted)
    fit = tr.track_frame(pm, targets, tr.rest_state(pm, model.joints), opts, fields)
    assert fit.status == "ok" and fit.tracked_vertices is None
    refined = tr.refine_output(fit, pm, fields, opts)
    assert refined.state is fit.state
    np.testing.assert_array_equal(refined.tracked_vertices, fit.vertices)
    np.testing.assert_array_equal(refined.surface, fit.vertices)
    assert refined.timings["refine"] > 0
    o0 = np.nanmean(overlap_errors(cameras, fit.vertices, model.faces, masks))
    o1 = np.nanmean(overlap_errors(cameras, refined.vertices, model.faces, masks))
    e0 = surface_error(fit.vertices, moved, subject.faces)[0]
    e1 = surface_error(refined.vertices, moved, subject.faces)[0]
    assert o1 < 0.6 * o0 and o1 < 2.5, (o0, o1)
    assert e1 < 0.85 * e0 and e1 < 0.0025, (e0, e1)
    # Off (0 passes), for a baseline, or without silhouettes: the fit as it was.
    for off, views in ((tr.TrackOptions(refine_iterations=0), fields), (opts, None)):
        assert tr.refine_output(fit, pm, views, off) is fit
    baseline = tr.TrackOptions(method="cagniart2010")
    assert tr.refine_output(fit, pm, fields, baseline) is fit


def test_the_refinement_never_changes_the_tracking(tmp_path):
    """Three tracked frames with and without the refinement: the same partitions, joints
    and patch transforms bit for bit (the next frame starts from the tracker's surface),
    and only the output surface differs."""
    from perfcap.config import section_defaults
    from perfcap.dataset import open_dataset
    from perfcap.pipeline import track_sequence
    from perfcap.synth import write_synthetic_dataset

    params = section_defaults("synth")
    params.update(motion="kick", frames=4, cameras=6, width=320, height=240)
    write_synthetic_dataset(tmp_path / "kick", params, name="kick")
    ds = open_dataset(tmp_path / "kick")
    runs = {n: list(track_sequence(ds, track_options={"refine_iterations": n})) for n in (0, 2)}
    for plain, refined in zip(runs[0], runs[2], strict=True):
        for key in ("points", "part", "prob", "keep"):
            np.testing.assert_array_equal(plain.targets[key], refined.targets[key])
        np.testing.assert_array_equal(plain.fit.state.joints, refined.fit.state.joints)
        np.testing.assert_array_equal(plain.fit.state.t, refined.fit.state.t)
        np.testing.assert_array_equal(plain.fit.vertices, refined.fit.tracked_vertices)
        assert plain.fit.tracked_vertices is None
        assert np.abs(refined.fit.vertices - plain.fit.vertices).max() > 1e-4


@pytest.mark.parametrize(
    ("key", "value", "schema", "library"),
    [
        ("refine_iterations", -1, "is less than the minimum of 0", "must be >= 0"),
        ("refine_smoothness", 0.0, "is less than or equal to the minimum of 0", "must be finite"),
    ],
)
def test_bad_refinement_settings_are_named(key, value, schema, library):
    """Each key is checked by the config schema (what `snakemake` and `perfcap --set`
    read) and by TrackOptions (the library), each in one line naming it."""
    from perfcap.config import section_defaults, validate_section
    from perfcap.errors import InputError

    params = {**section_defaults("track"), key: value}
    with pytest.raises(InputError, match=rf"^track.{key}: {value} {schema}$"):
        validate_section(params, "track")
    with pytest.raises(InputError, match=rf"^track.{key}: {library}"):
        tr.TrackOptions(**{key: value})
