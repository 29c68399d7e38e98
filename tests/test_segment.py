"""Silhouettes from images: the background model, the clean-up and the views' agreement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from perfcap.config import deep_merge, section_defaults
from perfcap.dataset import open_dataset, read_silhouette
from perfcap.segment import (
    FOREGROUND,
    SHADOW,
    classify,
    clean_mask,
    consistent_masks,
    hull_agreement,
    learn_background,
    stray_blobs,
)
from perfcap.stages import run_background, run_silhouettes
from perfcap.synth import write_synthetic_dataset
from perfcap.synth_video import write_video_dataset

FRAMES = 2


@pytest.fixture(scope="module")
def filmed(tmp_path_factory) -> tuple[Path, Path]:
    """The built-in body filmed by 6 cameras at 480x360 over a textured room, with its
    shadow on the floor, sensor noise and a 3 % brighter take than plate."""
    root = tmp_path_factory.mktemp("segment")
    params = {"frames": FRAMES, "cameras": 6, "width": 480, "height": 360, "seed": 0}
    write_synthetic_dataset(root / "native", deep_merge(section_defaults("synth"), params))
    write_video_dataset(root / "native", root / "video", plate_frames=10, seed=0)
    return root / "native", root / "video"


def segment(filmed, out: Path, consistency: bool) -> np.ndarray:
    """IoU against the true masks, ``(frames, views)``."""
    params = {**section_defaults("silhouettes"), "consistency": consistency}
    spec = {"path": str(filmed[1]), "format": "video", "video": {"silhouettes": str(out)}}
    run_background(spec, params, out / "background.npz")
    truth = open_dataset(filmed[0])
    ious = []
    for frame in truth.frames:
        run_silhouettes(spec, frame, params, out / "background.npz", out / f"{frame:06d}.json")
        row = []
        for camera in truth.cameras:
            true = truth.silhouette(camera.name, frame)
            found = read_silhouette(out / camera.name / f"{frame:06d}.png")
            row.append(np.count_nonzero(true & found) / np.count_nonzero(true | found))
        ious.append(row)
    return np.array(ious)


def test_silhouettes_of_a_textured_room_with_a_shadow_match_the_truth(filmed, tmp_path: Path):
    """Measured: IoU 0.980-0.998 per view with the agreement step, 0.925-0.998 without;
    the same PNGs from a second run."""
    agreed = segment(filmed, tmp_path / "agreed", True)
    alone = segment(filmed, tmp_path / "alone", False)
    assert agreed.min() >= 0.97, agreed
    assert agreed.mean() > alone.mean() + 0.005
    again = tmp_path / "again"
    segment(filmed, again, True)
    for png in (tmp_path / "agreed").glob("*/*.png"):
        assert png.read_bytes() == (again / png.parent.name / png.name).read_bytes()


def test_another_body_rig_and_motion_with_camouflage(tmp_path: Path):
    """A slim body kicking before 8 cameras at 640x480; in one view its foot crosses
    a floor of its trousers' colour. Measured: per frame the mean IoU over views is
    0.991 (0.974-0.975 without the agreement step), the worst view 0.965 (0.902)."""
    params = {"frames": 4, "cameras": 8, "width": 640, "height": 480, "seed": 1}
    params.update(build="slim", motion="kick")
    write_synthetic_dataset(tmp_path / "native", deep_merge(section_defaults("synth"), params))
    write_video_dataset(tmp_path / "native", tmp_path / "video", plate_frames=10, seed=1)
    agreed = segment((tmp_path / "native", tmp_path / "video"), tmp_path / "out", True)
    assert agreed.mean(axis=1).min() >= 0.98 and agreed.min() >= 0.93, agreed


def test_a_shadow_and_a_change_of_exposure_are_background():
    rng = np.random.default_rng(0)
    plate = rng.uniform(60, 200, (40, 60, 3))
    # A grey patch, so that a saturated colour of its brightness changes chromaticity only.
    plate[25:35, 35:50] = 120.0
    frames = [np.clip(plate + rng.normal(0, 2, plate.shape), 0, 255) for _ in range(8)]
    model = learn_background([f.astype(np.uint8) for f in frames])
    image = plate * 1.1  # the lights brighter everywhere
    image[10:20, 10:30] *= 0.6  # a shadow
    image[25:35, 35:50] = [60.0, 200.0, 100.0]  # a green shirt
    image[2:8, 2:8] *= 0.2  # darker than a shadow
    labels, _ = classify(model, np.clip(image, 0, 255).astype(np.uint8))
    assert np.all(labels[10:20, 10:30] == SHADOW)
    assert np.all(labels[25:35, 35:50] == FOREGROUND)
    assert np.all(labels[2:8, 2:8] == FOREGROUND)
    outside = np.ones(labels.shape, dtype=bool)
    outside[25:35, 35:50] = outside[2:8, 2:8] = False
    assert np.mean(labels[outside] == FOREGROUND) < 0.01


def test_clean_up_keeps_the_person_and_fills_only_small_holes():
    mask = np.zeros((200, 300), dtype=bool)
    mask[40:180, 100:160] = True  # the person: 8400 px, 14 % of the image
    mask[50:52, 120:122] = False  # a small hole (4 px)
    mask[100:130, 120:150] = False  # a big hole (900 px): a gap between arm and body
    mask[10:14, 10:14] = True  # a speck (16 px)
    mask[150:190, 220:260] = True  # a second large blob
    clean = clean_mask(mask, min_area=0.001, max_hole=0.002, min_person=0.005)
    assert clean[51, 121] and not clean[115, 135]
    assert not clean[12, 12] and clean[170, 240]
    assert stray_blobs(clean) == 1
    assert not clean_mask(mask & False).any()
    speck_only = np.zeros_like(mask)
    speck_only[50:60, 50:60] = True  # 100 px: below a person's 0.5 % of the image
    assert not clean_mask(speck_only).any()


def test_agreement_removes_what_no_other_view_sees_and_fills_what_all_others_see(filmed):
    truth = open_dataset(filmed[0])
    cameras = truth.cameras
    masks = [truth.silhouette(c.name, 0) for c in cameras]
    blob = masks[0].copy()
    blob[10:40, 10:40] = True  # no other view sees anything there
    hole = masks[1].copy()
    ys, xs = np.nonzero(hole)
    cy, cx = int(ys.mean()), int(xs.mean())
    hole[cy - 6 : cy + 6, cx - 4 : cx + 4] = False  # a hole in the torso
    scores = [np.zeros(m.shape, dtype=np.float32) for m in masks]
    scores[1][cy - 6 : cy + 6, cx - 4 : cx + 4] = 0.7  # the colour changed, if weakly
    noisy = [blob, hole, *masks[2:]]
    agreed, changes = consistent_masks(cameras, noisy, scores)
    assert changes[0].removed_blobs == 1 and changes[0].removed_pixels == 900
    assert not agreed[0][10:40, 10:40].any()
    assert agreed[1][cy - 6 : cy + 6, cx - 4 : cx + 4].all()
    assert all(c.removed_blobs == 0 for c in changes[1:])
    before, _ = hull_agreement(cameras, noisy)
    after, inside = hull_agreement(cameras, agreed)
    assert before[0] < 0.97 and after.min() > before.min() and inside.min() > 0.9
    scores[1][:] = 0.0  # nothing in the image says foreground: a small hole is still
    agreed, _ = consistent_masks(cameras, noisy, scores)  # filled under the hull
    assert agreed[1][cy - 6 : cy + 6, cx - 4 : cx + 4].all()
    agreed, _ = consistent_masks(cameras, noisy, scores, max_hole=0.0)  # not a hole then
    assert not agreed[1][cy - 6 : cy + 6, cx - 4 : cx + 4].any()
    # A small enclosed gap that no other view fills (as between an arm and the body):
    # a ring of foreground beside the body, its inside open.
    x0 = int(xs.max()) + 30
    ring = masks[1].copy()
    ring[cy - 1 : cy + 1, x0 - 40 : x0] = True  # joined to the body by a thin bridge
    ring[cy - 8 : cy + 8, x0 : x0 + 16] = True
    ring[cy - 5 : cy + 5, x0 + 4 : x0 + 13] = False
    inside = ~masks[1][cy - 5 : cy + 5, x0 + 4 : x0 + 13]
    agreed, _ = consistent_masks(cameras, [masks[0], ring, *masks[2:]], scores)
    assert not agreed[1][cy - 5 : cy + 5, x0 + 4 : x0 + 13][inside].any()
