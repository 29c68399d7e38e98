"""Stages run by hand with `perfcap <stage>`: the same chain as the workflow, and its errors."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from perfcap.cli import main
from perfcap.errors import InputError
from perfcap.fit import load_fit
from perfcap.hull import read_hull
from perfcap.model import load_model
from perfcap.partition import load_targets


@pytest.fixture(scope="module")
def chain(tmp_path_factory) -> Path:
    """A 3-frame 4-view dataset processed by hand up to the fit of frame 1."""
    root = tmp_path_factory.mktemp("byhand")
    cwd = os.getcwd()
    os.chdir(root)
    try:
        args = ["synth", "--out", "ds", "--frames", "3", "--cameras", "6", "--width", "320"]
        assert main([*args, "--height", "240"]) == 0
        assert main(["model", "ds", "--set", "n_patches=120"]) == 0
        assert main(["hull", "ds", "--frame", "1", "--set", "voxel_size=0.015"]) == 0
        assert main(["track", "ds", "--frame", "0"]) == 0
        assert main(["partition", "ds", "--frame", "1"]) == 0
        assert main(["track", "ds", "--frame", "1"]) == 0
    finally:
        os.chdir(cwd)
    return root / "results" / "ds"


def test_chain_outputs(chain: Path):
    model = load_model(chain / "model.npz")
    assert model.n_patches == 120
    hull = read_hull(chain / "hull" / "000001.ply")
    assert len(hull.vertices) > 1000 and not hull.empty
    targets = load_targets(chain / "targets" / "000001.npz")
    assert len(targets["points"]) == len(hull.vertices)
    first = load_fit(chain / "fit" / "000000.npz", model.n_vertices)
    assert first["status"] == "reference"
    np.testing.assert_allclose(first["vertices"], model.vertices, atol=1e-6)
    fit = load_fit(chain / "fit" / "000001.npz", model.n_vertices)
    assert fit["status"] in ("ok", "retried") and fit["iterations"] >= 1
    assert fit["patch_R"].shape == (120, 3, 3)
    # The body moved a little between frames 0 and 1; the fit followed without exploding.
    shift = np.linalg.norm(fit["vertices"] - first["vertices"], axis=1)
    assert 0 < np.median(shift) < 0.1


def test_missing_previous_fit_is_one_line(chain: Path, capsys):
    cwd = os.getcwd()
    os.chdir(chain.parents[1])
    try:
        assert main(["partition", "ds", "--frame", "2"]) == 2
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err.strip()
    assert err.startswith("perfcap: error: ") and err.endswith("hull/000002.ply: file not found")


def test_register_names_a_missing_hull_of_a_frame_refining_the_shape(chain: Path, capsys):
    cwd = os.getcwd()
    os.chdir(chain.parents[1])
    try:
        assert main(["hull", "ds", "--frame", "0", "--set", "voxel_size=0.015"]) == 0
        capsys.readouterr()
        assert main(["register", "ds", "--frame", "1", "--set", "shape_stride=1"]) == 2
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err.strip()
    assert err == (
        "perfcap: error: results/ds/hull/000002.ply: missing (frame 2 refines the shape: "
        "run `perfcap hull` for it first, or set register.shape_frames=1)"
    )


def test_bad_parameter_is_named(capsys):
    assert main(["hull", "nowhere", "--frame", "1", "--set", "voxel_size=-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "perfcap: error: hull.voxel_size: -1 is less than or equal to the minimum of 0"


def test_corrupt_fit_is_named(chain: Path, tmp_path: Path):
    from perfcap.errors import InputError

    bad = tmp_path / "fit.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match=rf"^{bad}: not a readable NPZ file"):
        load_fit(bad)
    good = load_fit(chain / "fit" / "000001.npz")
    np.savez(bad, **{k: v for k, v in good.items() if k != "joints"})
    with pytest.raises(InputError, match=rf"^{bad}: missing array\(s\) joints$"):
        load_fit(bad)


def test_the_fit_keeps_the_trackers_surface_and_the_partition_follows_it(
    chain: Path, tmp_path: Path
):
    """The fit's surface (NPZ ``vertices`` and the PLY) is refined toward the silhouettes;
    ``tracked_vertices`` is the patches' own, and the next frame's partition reads that:
    a fit whose refined surface is moved 1 m gives the same targets. A fit written without
    refinement reads its vertices as the tracked surface; a mismatched one is named."""
    from perfcap.io import read_mesh, save_npz
    from perfcap.stages import run_partition

    carve_frame_2(chain)
    fit = load_fit(chain / "fit" / "000001.npz")
    moved = np.linalg.norm(fit["vertices"] - fit["tracked_vertices"], axis=1)
    assert 0 < np.median(moved) < 0.01 and moved.max() < 0.05
    np.testing.assert_allclose(read_mesh(chain / "fit" / "000001.ply")[0], fit["vertices"])
    hull, model = chain / "hull" / "000002.ply", chain / "model.npz"
    raw = dict(np.load(chain / "fit" / "000001.npz"))
    elsewhere = tmp_path / "elsewhere.npz"
    save_npz(elsewhere, {**raw, "vertices": raw["vertices"] + np.float32(1.0)})
    targets = {}
    for name, previous in (("fit", chain / "fit" / "000001.npz"), ("moved", elsewhere)):
        out = tmp_path / f"{name}_targets.npz"
        run_partition(hull, model, previous, None, 2, {}, out)
        targets[name] = out.read_bytes()
    assert targets["fit"] == targets["moved"]
    plain = tmp_path / "plain.npz"
    save_npz(plain, {k: v for k, v in raw.items() if k != "tracked_vertices"})
    np.testing.assert_array_equal(load_fit(plain)["tracked_vertices"], load_fit(plain)["vertices"])
    bad = tmp_path / "bad.npz"
    save_npz(bad, {**raw, "tracked_vertices": raw["tracked_vertices"][:-1]})
    n = len(raw["vertices"])
    message = rf"^{bad}: tracked_vertices must have shape \({n}, 3\) like the model, got"
    with pytest.raises(InputError, match=message):
        load_fit(bad, n)


def test_empty_hull_flows_through(chain: Path, tmp_path: Path):
    """A frame whose hull is empty gives empty targets and keeps the previous fit."""
    from perfcap.dataset import open_dataset
    from perfcap.hull import carve_hull, write_hull
    from perfcap.stages import run_partition, run_track

    ds = open_dataset(chain.parents[1] / "ds")
    masks = [np.zeros((c.height, c.width), bool) for c in ds.cameras]
    empty = carve_hull(ds.cameras, masks)
    assert empty.empty and len(empty.vertices) == 0
    hull = tmp_path / "hull.ply"
    write_hull(hull, empty)
    targets = tmp_path / "targets.npz"
    previous = chain / "fit" / "000001.npz"
    run_partition(hull, chain / "model.npz", previous, None, 2, {}, targets)
    assert len(load_targets(targets)["points"]) == 0
    out = tmp_path / "fit.npz"
    status = run_track(
        chain / "model.npz", 2, {}, out, tmp_path / "fit.ply", previous=previous, targets=targets
    )
    assert status == "no-targets"
    before, after = load_fit(previous), load_fit(out)
    # The tracker's surface is kept (the previous one was also refined toward its
    # silhouettes; this frame has none to refine toward).
    np.testing.assert_allclose(after["vertices"], before["tracked_vertices"], atol=1e-6)
    np.testing.assert_allclose(after["joints"], before["joints"], atol=1e-6)


@pytest.mark.parametrize("method", ["cagniart2010", "articulated_icp"])
def test_baselines_share_the_fit_format(chain: Path, tmp_path: Path, method: str):
    from perfcap.stages import run_track

    out = tmp_path / "fit.npz"
    status = run_track(
        chain / "model.npz",
        1,
        {"method": method},
        out,
        tmp_path / "fit.ply",
        previous=chain / "fit" / "000000.npz",
        hull=chain / "hull" / "000001.ply",
    )
    assert status in ("ok", "retried")
    fit = load_fit(out, 5000)
    assert fit["method"] == method and fit["patch_R"].shape == (120, 3, 3)
    reference = load_fit(chain / "fit" / "000001.npz")
    # Both baselines land near the huang2013 fit of the same frame.
    assert np.median(np.linalg.norm(fit["vertices"] - reference["vertices"], axis=1)) < 0.02
    # The patch transforms reproduce the fitted surface where patches are rigid.
    model = load_model(chain / "model.npz")
    p = model.vertex_patch
    pred = np.einsum("nab,nb->na", fit["patch_R"][p], model.vertices - model.patch_centres[p])
    pred += model.patch_centres[p] + fit["patch_t"][p]
    assert np.median(np.linalg.norm(pred - fit["vertices"], axis=1)) < 0.005
    if method == "articulated_icp":
        assert fit["local_rotations"].shape == (15, 3, 3)


def test_first_tracked_frame_allows_no_motion_since_the_reference(chain: Path, tmp_path: Path):
    """Frame 1 has no fit f-2, and the reference is frame 0's pose: the distance
    criterion allows no motion, as for a subject seen still over the last frame. A hull
    moved 6 cm (3 mean edges) from the model loses the same points either way, most of
    them; without a dataset nothing exempts the points that moved (the support test)."""
    import dataclasses
    import shutil

    from perfcap.hull import write_hull
    from perfcap.stages import run_partition

    hull = read_hull(chain / "hull" / "000001.ply")
    hull = dataclasses.replace(hull, vertices=hull.vertices + np.array([0.06, 0.0, 0.0]))
    moved = tmp_path / "hull.ply"
    write_hull(moved, hull)
    model = chain / "model.npz"
    previous = chain / "fit" / "000000.npz"
    first = tmp_path / "first.npz"
    run_partition(moved, model, previous, None, 1, {}, first)
    dropped_first = load_targets(first)["part"] < 0
    still = tmp_path / "still.npz"
    shutil.copy(previous, still)
    later = tmp_path / "later.npz"
    run_partition(moved, model, previous, still, 3, {}, later)
    dropped_later = load_targets(later)["part"] < 0
    np.testing.assert_array_equal(dropped_first, dropped_later)
    assert np.count_nonzero(dropped_first) > 0.5 * len(hull.vertices)


def carve_frame_2(chain: Path) -> None:
    """The hull of frame 2 by hand, as the fixture carves frame 1's."""
    cwd = os.getcwd()
    os.chdir(chain.parents[1])
    try:
        assert main(["hull", "ds", "--frame", "2", "--set", "voxel_size=0.015"]) == 0
    finally:
        os.chdir(cwd)


def block_spec(path: Path) -> dict:
    """The dataset spec a track job receives (``dataset_spec`` in the workflow)."""
    spec = {"path": str(path), "format": "native", "frames": [0, 2]}
    spec.update(holdout=[], up=None, fps=None, missing_views=None, video=None)
    return spec


def test_a_block_killed_midway_takes_back_its_finished_frames(chain: Path, tmp_path, monkeypatch):
    """`run_chain` (a track job over a block of frames): interrupted at frame 2, the rerun
    fits frame 2 only and gives the uninterrupted run's files, bit for bit; with a changed
    parameter nothing is taken back."""
    from perfcap import stages
    from perfcap.config import section_defaults

    carve_frame_2(chain)
    spec = block_spec(chain.parents[1] / "ds")
    frames = [0, 1, 2]

    def run(out: Path, track: dict, journal: Path | None) -> list[str]:
        names = [f"{f:06d}" for f in frames]
        return stages.run_chain(
            chain / "model.npz",
            frames,
            section_defaults("partition"),
            track,
            [out / f"targets/{n}.npz" for n in names],
            [out / f"fit/{n}.npz" for n in names],
            [out / f"fit/{n}.ply" for n in names],
            out / "timing.tsv",
            hulls=[chain / "hull/000001.ply", chain / "hull/000002.ply"],
            dataset=spec,
            register=section_defaults("register"),
            journal=journal,
        )

    track = section_defaults("track")
    with pytest.raises(InputError, match=r"^track frames 0-2: 3 frames but 2 hulls and 3 outputs$"):
        stages.run_chain(
            chain / "model.npz",
            frames,
            section_defaults("partition"),
            track,
            *[[tmp_path / f"x{i}.{e}" for i in frames] for e in ("npz", "npz", "ply")],
            tmp_path / "t.tsv",
            hulls=[chain / "hull/000001.ply"],
            dataset=spec,
        )
    whole = run(tmp_path / "whole", track, None)
    assert whole[0] == "reference" and set(whole[1:]) <= {"ok", "retried"}

    fitted: list[int] = []
    real = stages.run_frame

    def interrupted(model, frame, *args, **kwargs):
        if frame == 2:
            raise KeyboardInterrupt
        fitted.append(frame)
        return real(model, frame, *args, **kwargs)

    def counted(model, frame, *args, **kwargs):
        fitted.append(frame)
        return real(model, frame, *args, **kwargs)

    out, journal = tmp_path / "killed", tmp_path / "resume" / "block"
    monkeypatch.setattr(stages, "run_frame", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run(out, track, journal)
    assert fitted == [0, 1] and not (out / "timing.tsv").exists()
    for path in out.rglob("*.np[z]"):
        path.unlink()  # Snakemake removes an interrupted job's outputs before its rerun
    fitted.clear()
    monkeypatch.setattr(stages, "run_frame", counted)
    assert run(out, track, journal) == whole
    assert fitted == [2]
    for path in (tmp_path / "whole").rglob("*.np[z]"):
        assert (out / path.relative_to(tmp_path / "whole")).read_bytes() == path.read_bytes()
    assert not (tmp_path / "resume").exists()  # the journal is gone with the block

    monkeypatch.setattr(stages, "run_frame", interrupted)
    fitted.clear()
    with pytest.raises(KeyboardInterrupt):
        run(out, track, journal)
    monkeypatch.setattr(stages, "run_frame", counted)
    fitted.clear()
    run(out, {**track, "lambda_r": 2.0}, journal)
    assert fitted == [0, 1, 2]


def test_a_block_reads_ahead_the_frame_it_fits_next(chain: Path, tmp_path):
    """`run_chain` reads each frame's silhouettes and hull on a second thread while it fits
    the frame before: its files are those of the frames fitted one by one (`run_frame`,
    reading in turn), bit for bit; and a silhouette of frame 2 that cannot be read stops
    the block at frame 2, naming the file, after frame 1 is written."""
    import shutil

    from perfcap import stages
    from perfcap.config import section_defaults
    from perfcap.dataset import open_dataset

    carve_frame_2(chain)
    data = tmp_path / "ds"
    shutil.copytree(chain.parents[1] / "ds", data)
    spec = block_spec(data)
    partition, track = section_defaults("partition"), section_defaults("track")
    hulls = [chain / "hull/000001.ply", chain / "hull/000002.ply"]
    model, first = chain / "model.npz", chain / "fit/000000.npz"

    def block(out: Path) -> list[str]:
        return stages.run_chain(
            model,
            [1, 2],
            partition,
            track,
            [out / f"t{f}.npz" for f in (1, 2)],
            [out / f"f{f}.npz" for f in (1, 2)],
            [out / f"f{f}.ply" for f in (1, 2)],
            out / "timing.tsv",
            hulls=hulls,
            previous=first,
            dataset=spec,
            register=section_defaults("register"),
        )

    block(tmp_path / "block")
    single = tmp_path / "single"
    single.mkdir()
    before = None
    for frame, hull in zip((1, 2), hulls, strict=True):
        previous = first if frame == 1 else single / "f1.npz"
        stages.run_frame(
            model,
            frame,
            partition,
            track,
            single / f"t{frame}.npz",
            single / f"f{frame}.npz",
            single / f"f{frame}.ply",
            previous=previous,
            hull=hull,
            before_previous=before,
            dataset=spec,
            register=section_defaults("register"),
        )
        before = previous
    for name in ("t1.npz", "f1.npz", "t2.npz", "f2.npz", "f2.ply"):
        assert (tmp_path / "block" / name).read_bytes() == (single / name).read_bytes(), name

    broken = open_dataset(data).silhouette_path(0, 2)
    broken.write_bytes(b"not an image")
    out = tmp_path / "broken"
    with pytest.raises(InputError, match=rf"^{broken}") as error:
        block(out)
    assert "\n" not in str(error.value)
    assert (out / "f1.npz").exists() and not (out / "t2.npz").exists()


def test_no_velocity_is_carried_out_of_a_frame_a_recovery_corrected(chain: Path, tmp_path):
    """The motion into a frame that a recovery corrected (re-registered, a limb found
    again) is the correction of the frame before, not a velocity: the next fit starts from
    that frame's fit as if nothing came before it. After an ordinary frame the
    constant-velocity start applies, and the fit differs."""
    from perfcap.config import section_defaults
    from perfcap.io import load_npz, save_npz
    from perfcap.recovery import CORRECTED
    from perfcap.stages import run_track

    track = section_defaults("track")
    first, data = chain / "fit" / "000000.npz", load_npz(chain / "fit" / "000001.npz")

    def fitted(status: str, before: Path | None) -> np.ndarray:
        previous = tmp_path / f"previous_{status}.npz"
        save_npz(previous, {**data, "status": np.str_(status)})
        out = tmp_path / f"{status}_{before is not None}.npz"
        run_track(
            chain / "model.npz",
            1,
            track,
            out,
            out.with_suffix(".ply"),
            previous=previous,
            targets=chain / "targets" / "000001.npz",
            before_previous=before,
        )
        return load_fit(out)["vertices"]

    assert set(CORRECTED) == {"reregistered", "limb-recovered"}
    for status in CORRECTED:
        np.testing.assert_array_equal(fitted(status, first), fitted(status, None))
    # Measured: the constant-velocity start ends 0.82 mm away (float32 files: 1e-7 m).
    moved = np.abs(fitted("ok", first) - fitted("ok", None)).max()
    assert moved > 3e-4


def test_a_hull_block_writes_each_frames_hull_as_a_frame_alone(chain: Path, tmp_path):
    """`run_hulls` (a hull job over a block of frames) writes the files `perfcap hull`
    writes frame by frame, bit for bit; frames and outputs of different lengths are one
    line naming both counts."""
    from perfcap.config import section_defaults
    from perfcap.stages import run_hulls

    carve_frame_2(chain)
    params = {**section_defaults("hull"), "voxel_size": 0.015}
    outs = [tmp_path / "000001.ply", tmp_path / "000002.ply"]
    run_hulls(block_spec(chain.parents[1] / "ds"), [1, 2], params, outs)
    for frame, out in zip((1, 2), outs, strict=True):
        assert out.read_bytes() == (chain / "hull" / f"{frame:06d}.ply").read_bytes()
    with pytest.raises(InputError, match=r"^hull: 2 frames but 1 outputs$"):
        run_hulls(block_spec(chain.parents[1] / "ds"), [1, 2], params, outs[:1])


def test_the_first_tracked_frame_drops_volume_the_reference_cannot_explain(chain: Path, tmp_path):
    """At the first tracked frame (no fit f-2) the reference pose is that frame's: the
    distance criterion runs with no motion allowance, so hull points 10 cm off the
    reference surface are outliers (phantom volume of a few-view hull), while points on
    it are kept; from the second frame on, the observed motion widens the allowance."""
    from dataclasses import replace

    from perfcap.config import section_defaults
    from perfcap.hull import write_hull
    from perfcap.partition import GROUP_OUTLIER, load_targets
    from perfcap.stages import run_partition

    model = load_model(chain / "model.npz")
    hull = read_hull(chain / "hull" / "000001.ply")
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    surface = model.vertices[rng.choice(model.n_vertices, 400, replace=False)]
    # Points in the body's box 8-15 cm from every reference vertex (5 mean edges and more).
    low, high = model.vertices.min(axis=0), model.vertices.max(axis=0)
    box = rng.uniform(low, high, (4000, 3))
    distance, _ = cKDTree(model.vertices).query(box)
    phantom = box[(distance > 0.08) & (distance < 0.15)][:50]
    assert len(phantom) == 50
    points = np.vstack([surface, phantom])
    normals = np.tile([0.0, -1.0, 0.0], (len(points), 1))
    fake = replace(hull, vertices=points, normals=normals, faces=np.zeros((0, 3), np.int64))
    path = tmp_path / "hull.ply"
    write_hull(path, fake)
    params = section_defaults("partition")
    first = chain / "fit" / "000000.npz"
    run_partition(path, chain / "model.npz", first, None, 1, params, tmp_path / "t.npz")
    targets = load_targets(tmp_path / "t.npz")
    far = np.arange(len(fake.vertices)) >= len(surface)
    assert np.all(targets["group"][far] == GROUP_OUTLIER) and np.all(targets["part"][far] == -1)
    assert np.mean(targets["group"][~far] == GROUP_OUTLIER) < 0.05


def test_a_frames_inputs_carry_the_refinements_consistent_silhouettes(chain: Path, tmp_path):
    """The track stage reads with each frame the fields its output surface is refined
    toward (`track.consistent_silhouettes`): a blob pasted on one silhouette of frame 1
    lies outside them, inside the fit's own; with the option off they are the fit's."""
    import shutil

    from perfcap import stages
    from perfcap.config import section_defaults
    from perfcap.dataset import (
        open_dataset,
        read_silhouette,
        silhouette_files,
        write_silhouette,
    )
    from perfcap.hull import carve_hull, write_hull
    from perfcap.silhouette import sample

    data = tmp_path / "ds"
    shutil.copytree(chain.parents[1] / "ds", data)
    first = silhouette_files(data, "native", 1)[0]
    mask = read_silhouette(first)
    rows, cols = np.nonzero(mask)
    # A 6 px disc beside the silhouette's box, where no other view sees the body.
    u0, v0 = int(cols.max()) + 12, int(rows.mean())
    vv, uu = np.mgrid[: mask.shape[0], : mask.shape[1]]
    blob = (uu - u0) ** 2 + (vv - v0) ** 2 <= 36
    write_silhouette(first, mask | blob)
    ds = open_dataset(data)
    hull = tmp_path / "hull.ply"
    write_hull(hull, carve_hull(ds.cameras, stages.frame_masks(ds, 1), 0.015, frame=1))
    spec = block_spec(data)
    track = section_defaults("track")
    inputs = stages.read_frame_inputs(spec, 1, hull, track)
    pixels = np.column_stack(np.nonzero(blob)[::-1]).astype(float)
    assert np.all(sample(inputs.fields[0], pixels)[0] == 0.0)
    assert np.all(sample(inputs.refine_fields[0], pixels)[0] > 0.0)
    off = stages.read_frame_inputs(spec, 1, hull, {**track, "consistent_silhouettes": False})
    assert off.refine_fields is off.fields
