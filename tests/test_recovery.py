"""Loss-of-track recovery: lost frames detected and registered again (perfcap.recovery)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perfcap import track as tr
from perfcap.cameras import Camera
from perfcap.config import section_defaults
from perfcap.dataset import frame_name, open_dataset, write_groundtruth_joints, write_silhouette
from perfcap.evaluate import joint_error
from perfcap.io import read_json, read_mesh, write_mesh
from perfcap.pipeline import track_sequence
from perfcap.recovery import is_lost, outside_fraction
from perfcap.render import render_silhouette
from perfcap.silhouette import distance_fields
from perfcap.synth import write_synthetic_dataset

JUMP_FRAME = 3
JUMP = np.array([0.4, 0.0, 0.0])


def jumped_dataset(out: Path, frames: int = 6) -> Path:
    """A walk whose subject is 40 cm further along x from frame 3 on (re-rendered)."""
    p = section_defaults("synth")
    p.update(frames=frames, motion="walk", width=640, height=480)
    write_synthetic_dataset(out, p, name="jump")
    meta = read_json(out / "dataset.json")
    cameras = [
        Camera(c["name"], c["width"], c["height"], c["K"], c["R"], c["t"], c.get("dist"))
        for c in meta["synthetic"]["cameras_true"]
    ]
    truth = np.load(out / "groundtruth" / "joints.npz")
    joints = truth["joints"].copy()
    for f in range(JUMP_FRAME, frames):
        path = out / "groundtruth" / "meshes" / f"{frame_name(f)}.ply"
        vertices, faces, _ = read_mesh(path)
        vertices = vertices + JUMP
        write_mesh(path, vertices, faces)
        joints[f] += JUMP
        for cam in cameras:
            mask = render_silhouette(cam, vertices, faces)
            write_silhouette(out / "silhouettes" / cam.name / f"{frame_name(f)}.png", mask)
    write_groundtruth_joints(out, truth["frames"], joints)
    return out


@pytest.fixture(scope="module")
def jump(tmp_path_factory) -> Path:
    return jumped_dataset(tmp_path_factory.mktemp("recovery") / "jump")


def errors(dataset, outputs) -> dict[int, tuple[str, float]]:
    truth = dataset.groundtruth_joints()[1]
    return {
        o.frame: (o.fit.status, 1000 * joint_error(o.fit.state.joints, truth[o.frame]))
        for o in outputs
    }


def test_a_sudden_40_cm_jump_is_registered_again_and_tracking_goes_on(jump):
    ds = open_dataset(jump)
    found = errors(ds, track_sequence(ds))
    status, error = found[JUMP_FRAME]
    # Measured: 1.4 mm at the jump, 2.1 mm after (the walk's usual 2-3 mm).
    assert status == "reregistered"
    assert error < 3.5
    assert all(found[f][0] == "ok" and found[f][1] < 5.5 for f in found if f != JUMP_FRAME)
    lost = errors(ds, track_sequence(ds, track_options={"recover": False}))
    # Without recovery the fit stays behind (measured 184-197 mm, status ok).
    assert all(lost[f][1] > 100.0 for f in lost if f >= JUMP_FRAME)


def test_a_forced_divergence_is_registered_again(jump, monkeypatch):
    ds = open_dataset(jump)
    real = tr.track_frame
    calls = []

    def diverge_on_second(pm, targets, init, opts, fields=None):
        result = real(pm, targets, init, opts, fields)
        calls.append(1)
        if len(calls) == 2:  # frame 2
            result = tr.FitResult(
                init.without_prior(), result.vertices, result.energy, 1, 0.0, "diverged"
            )
        return result

    monkeypatch.setattr(tr, "track_frame", diverge_on_second)
    found = errors(ds, track_sequence(ds, frames=[0, 1, 2]))
    assert found[2][0] == "reregistered"
    assert found[2][1] < 3.5  # as at the jump (1.4 mm)


def test_outside_fraction_and_lost_statuses():
    from perfcap.synth import make_rig

    sphere_v, sphere_f = _sphere(0.2)
    # Framed for a 2 m wide volume, so that the moved sphere stays in every image.
    volume = np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 2.0]])
    cams = make_rig("ring", 4, 4.0, [1.0], 320, 240, volume)
    masks = [render_silhouette(c, sphere_v + [0, 0, 1.0], sphere_f) for c in cams]
    fields = distance_fields(cams, masks)
    at = sphere_v + [0, 0, 1.0]
    assert outside_fraction(fields, at, 0.02) < 0.01
    assert outside_fraction(fields, at + [0.5, 0, 0], 0.02) > 0.95
    # A 1 cm shift is within the 2 cm tolerance.
    assert outside_fraction(fields, at + [0.01, 0, 0], 0.02) < 0.01
    assert is_lost("diverged", False, fields, at, 0.01)
    assert is_lost("no-targets", False, fields, at, 0.01)
    assert not is_lost("no-targets", True, fields, at, 0.01)
    assert not is_lost("ok", False, fields, at, 0.01)
    assert is_lost("ok", False, fields, at + [0.5, 0, 0], 0.01)


def _sphere(radius: float):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)
