"""Tests of the evaluation and report figures (perfcap.plots)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from perfcap import plots
from perfcap.skeleton import PART_JOINTS, PART_NAMES


def _png(path: Path) -> np.ndarray:
    """RGB pixels of a written PNG (asserting it exists, is a PNG and is not empty)."""
    assert path.is_file() and path.stat().st_size > 1000
    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im.convert("RGB"))


def _size(size_in: tuple[float, float], dpi: float = plots.DPI) -> tuple[int, int]:
    """(height, width) in pixels of a figure of ``size_in`` inches."""
    return round(size_in[1] * dpi), round(size_in[0] * dpi)


def _has_colour(image: np.ndarray, colour: str | tuple[int, int, int], tol: int = 12) -> int:
    """Number of pixels within ``tol`` of a colour."""
    if isinstance(colour, str):
        colour = tuple(int(colour[i : i + 2], 16) for i in (1, 3, 5))
    return int(np.count_nonzero(np.all(np.abs(image.astype(int) - colour) <= tol, axis=-1)))


def _no_temporaries(folder: Path) -> None:
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]


@pytest.fixture(scope="module")
def body():
    from perfcap.body import load_body

    return load_body("average", "track")


def _metrics(n: int = 12) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    table = pd.DataFrame(
        {
            "frame": np.arange(100, 100 + n),
            "status": ["reference"] + ["ok"] * (n - 1),
            "overlap_pct": 3 + rng.random(n),
            "overlap_cam00": 3 + rng.random(n),
            "overlap_cam01": 3 + rng.random(n),
            "joint_mm": 30 + 5 * rng.random(n),
            "surface_mm": 6 + rng.random(n),
            "surface_p95_mm": 14 + rng.random(n),
        }
    )
    return table.sample(frac=1.0, random_state=1)  # any row order


# --- error curves -----------------------------------------------------------------------


def test_error_curves_size_and_determinism(tmp_path):
    path = plots.plot_error_curves(_metrics(), tmp_path / "curves.png", title="test")
    assert path == tmp_path / "curves.png"
    image = _png(path)
    expected = _size((plots.ERROR_CURVES_WIDTH_IN, plots.error_curves_height_in(3)))
    assert image.shape[:2] == expected
    again = plots.plot_error_curves(_metrics(), tmp_path / "again.png", title="test")
    assert path.read_bytes() == again.read_bytes()
    _no_temporaries(tmp_path)


def test_error_curves_skip_missing_and_nan_columns(tmp_path):
    table = _metrics()[["frame", "overlap_pct"]].assign(joint_mm=np.nan)
    image = _png(plots.plot_error_curves(table, tmp_path / "one.png"))
    assert image.shape[:2] == _size((plots.ERROR_CURVES_WIDTH_IN, plots.error_curves_height_in(1)))
    # Only the p95 surface column: the surface panel still appears.
    table = _metrics()[["frame", "surface_p95_mm"]]
    image = _png(plots.plot_error_curves(table, tmp_path / "p95.png"))
    assert image.shape[:2] == _size((plots.ERROR_CURVES_WIDTH_IN, plots.error_curves_height_in(1)))
    # No metric at all still gives a (labelled) figure, so the pipeline's output exists.
    image = _png(plots.plot_error_curves(pd.DataFrame({"frame": [0]}), tmp_path / "none.png"))
    assert image.shape[:2] == _size((plots.ERROR_CURVES_WIDTH_IN, plots.error_curves_height_in(0)))
    # A single frame.
    _png(plots.plot_error_curves(_metrics(1), tmp_path / "single.png"))


def test_error_curves_mark_failed_frames(tmp_path):
    good = _png(plots.plot_error_curves(_metrics(), tmp_path / "good.png"))
    assert _has_colour(good, plots.FAIL_RED, tol=30) == 0
    table = _metrics().sort_values("frame").reset_index(drop=True)
    table.loc[4, "status"] = "diverged"
    table.loc[7, ["status", "overlap_pct", "joint_mm"]] = ["no-targets", np.nan, np.nan]
    bad = _png(plots.plot_error_curves(table, tmp_path / "bad.png"))
    assert _has_colour(bad, plots.FAIL_RED, tol=30) > 50


def test_error_curves_need_frame_column(tmp_path):
    with pytest.raises(ValueError, match="'frame' column"):
        plots.plot_error_curves(pd.DataFrame({"overlap_pct": [1.0]}), tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


# --- bone lengths -----------------------------------------------------------------------


def _lengths(n: int = 20) -> dict[int, np.ndarray]:
    rng = np.random.default_rng(2)
    return {p: 0.25 + 0.01 * p + 0.003 * rng.normal(size=n) for p in PART_JOINTS}


def test_bone_lengths_inputs_agree(tmp_path):
    by_index = _lengths()
    by_name = {PART_NAMES[p]: v for p, v in by_index.items()}
    truth = {PART_NAMES[p]: 0.25 + 0.01 * p for p in PART_JOINTS}
    a = plots.plot_bone_lengths(by_index, tmp_path / "a.png", truth=truth)
    b = plots.plot_bone_lengths(by_name, tmp_path / "b.png", truth=truth)
    wide = pd.DataFrame(by_name).assign(frame=np.arange(20))
    c = plots.plot_bone_lengths(wide, tmp_path / "c.png", truth=truth)
    # The metrics table stores bone_<part>_cm in centimetres.
    metrics = pd.DataFrame({f"bone_{n}_cm": 100 * v for n, v in by_name.items()})
    d = plots.plot_bone_lengths(metrics.assign(frame=np.arange(20)), tmp_path / "d.png", truth)
    assert _png(a).shape[:2] == _size(plots.BONE_LENGTHS_SIZE_IN)
    assert a.read_bytes() == b.read_bytes() == c.read_bytes()
    assert np.abs(_png(a).astype(int) - _png(d).astype(int)).max() < 60  # rounding of cm


def test_bone_lengths_partial_and_nan(tmp_path):
    lengths = {"thigh_l": np.array([0.4, np.nan, 0.41]), "thigh_r": np.array([0.4, 0.4, 0.4])}
    _png(plots.plot_bone_lengths(lengths, tmp_path / "partial.png"))
    with pytest.raises(ValueError, match="no part has a finite"):
        plots.plot_bone_lengths({"torso": np.array([np.nan])}, tmp_path / "nan.png")


def test_bone_lengths_by_name_matches_evaluate():
    from perfcap.evaluate import bone_lengths_by_part

    joints = np.random.default_rng(3).normal(size=(4, 15, 3))
    named = plots.bone_lengths_by_name(joints)
    assert list(named) == [PART_NAMES[p] for p in PART_JOINTS]
    for p, v in bone_lengths_by_part(joints).items():
        np.testing.assert_array_equal(named[PART_NAMES[p]], v)


# --- overlays ---------------------------------------------------------------------------


def _masks() -> tuple[np.ndarray, np.ndarray]:
    """A 120x160 view: observed-only block on the left, rendered-only on the right."""
    observed = np.zeros((120, 160), dtype=bool)
    rendered = np.zeros_like(observed)
    observed[20:100, 30:90] = True  # columns 30-59 observed only
    rendered[20:100, 60:130] = True  # columns 90-129 rendered only
    return observed, rendered


def test_overlay_image_colours():
    observed, rendered = _masks()
    image = plots.overlay_image(observed, rendered)
    colours = plots.OVERLAY_COLOURS
    assert tuple(image[50, 40]) == colours["missed"]
    assert tuple(image[50, 70]) == colours["agree"]
    assert tuple(image[50, 110]) == colours["extra"]
    assert tuple(image[5, 5]) == colours["background"]


def test_overlay_png_colours_where_expected(tmp_path):
    observed, rendered = _masks()
    path = plots.plot_overlay(observed, rendered, tmp_path / "overlay.png", title="synthetic")
    image = _png(path)
    assert image.shape[:2] == _size(plots.OVERLAY_SIZE_IN)
    # Only inside the axes (the legend repeats the colours, tick labels have grey edges).
    h, w = image.shape[:2]
    area = image[int(0.12 * h) : int(0.80 * h), int(0.16 * w) : int(0.94 * w)]

    def columns(colour):
        hit = np.all(area == colour, axis=-1)
        return np.flatnonzero(hit.any(axis=0))

    missed = columns(plots.OVERLAY_COLOURS["missed"])
    agree = columns(plots.OVERLAY_COLOURS["agree"])
    extra = columns(plots.OVERLAY_COLOURS["extra"])
    assert len(missed) > 20 and len(agree) > 20 and len(extra) > 20
    # Observed-only on the left, agreement in the middle, rendered-only on the right.
    assert missed.max() < agree.min() + 2 and agree.max() < extra.min() + 2
    # Widths in proportion to the masks: 30, 30 and 40 image pixels.
    assert len(extra) / len(missed) == pytest.approx(40 / 30, rel=0.1)


def test_overlay_crops_to_the_union(tmp_path):
    observed = np.zeros((1000, 1000), dtype=bool)
    observed[500:520, 600:610] = True
    image = _png(plots.plot_overlay(observed, observed, tmp_path / "small.png"))
    # A 20x10 silhouette in a 1000x1000 image fills a good part of the axes once cropped.
    assert _has_colour(image, plots.OVERLAY_COLOURS["agree"], tol=0) > 5000


def test_overlay_rejects_bad_masks(tmp_path):
    observed, _ = _masks()
    with pytest.raises(ValueError, match=r"observed mask \(120, 160\).*\(60, 80\).*differ"):
        plots.plot_overlay(observed, np.zeros((60, 80), bool), tmp_path / "bad.png")
    with pytest.raises(ValueError, match="2-D"):
        plots.plot_overlay(observed[..., None], observed[..., None], tmp_path / "bad.png")
    assert not (tmp_path / "bad.png").exists()
    _no_temporaries(tmp_path)


def test_overlay_empty_masks(tmp_path):
    empty = np.zeros((30, 40), dtype=bool)
    _png(plots.plot_overlay(empty, empty, tmp_path / "empty.png"))


def test_overlays_grid(tmp_path):
    observed, rendered = _masks()
    views = [observed, observed, None]
    renders = [rendered, observed, None]
    path = plots.plot_overlays(views, renders, tmp_path / "grid.png", names=["a", "b", "c"])
    assert _png(path).shape[:2] == _size(plots.overlays_size_in(3))
    with pytest.raises(ValueError, match="as many"):
        plots.plot_overlays(views, renders[:2], tmp_path / "bad.png")
    with pytest.raises(ValueError, match="differ in shape"):
        plots.plot_overlays([observed], [rendered[:10]], tmp_path / "bad.png")


# --- mesh and skeleton ------------------------------------------------------------------


def test_mesh_and_skeleton(tmp_path, body):
    path = plots.plot_mesh_and_skeleton(
        body.vertices, body.faces, body.joints, tmp_path / "mesh.png", up="+z", title="rest"
    )
    image = _png(path)
    assert image.shape[:2] == _size(plots.MESH_SIZE_IN)
    assert _has_colour(image, plots.LEFT_COLOUR, tol=10) > 200
    assert _has_colour(image, plots.RIGHT_COLOUR, tol=10) > 200
    # The front view (left half) shows the subject's left limbs on the right of the picture.
    front = image[:, : image.shape[1] // 2]
    blue = np.flatnonzero(np.all(np.abs(front.astype(int) - (0, 114, 178)) <= 10, -1).any(0))
    red = np.flatnonzero(np.all(np.abs(front.astype(int) - (213, 94, 0)) <= 10, -1).any(0))
    assert np.median(blue) > np.median(red)
    again = plots.plot_mesh_and_skeleton(
        body.vertices, body.faces, body.joints, tmp_path / "again.png", up="+z", title="rest"
    )
    assert path.read_bytes() == again.read_bytes()


def test_mesh_orientation_follows_up_axis(tmp_path, body):
    # The same body in a +Y-up world must give the same picture with up="+y".
    rotate = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # z -> y
    z_up = plots.plot_mesh_and_skeleton(body.vertices, body.faces, None, tmp_path / "z.png")
    y_up = plots.plot_mesh_and_skeleton(
        body.vertices @ rotate.T, body.faces, None, tmp_path / "y.png", up="+y"
    )
    a, b = _png(z_up).astype(int), _png(y_up).astype(int)
    assert np.mean(np.abs(a - b)) < 0.5


def test_mesh_with_truth_and_without_skeleton(tmp_path, body):
    truth = body.joints + 0.02
    truth[5] = np.nan  # a missing ground-truth marker
    _png(
        plots.plot_mesh_and_skeleton(
            body.vertices, body.faces, body.joints, tmp_path / "t.png", truth_joints=truth
        )
    )
    _png(plots.plot_mesh_and_skeleton(body.vertices, body.faces, None, tmp_path / "n.png"))


def test_mesh_rejects_bad_input(tmp_path, body):
    with pytest.raises(ValueError, match="faces index"):
        plots.plot_mesh_and_skeleton(body.vertices[:10], body.faces, None, tmp_path / "x.png")
    with pytest.raises(ValueError, match="joints must have shape"):
        plots.plot_mesh_and_skeleton(body.vertices, body.faces, body.joints[:3], tmp_path / "x.png")
    with pytest.raises(ValueError, match="up axis"):
        plots.plot_mesh_and_skeleton(body.vertices, body.faces, None, tmp_path / "x.png", up="z")
    assert not (tmp_path / "x.png").exists()


def test_render_mesh_covers_the_body(body):
    # Its speed: benchmarks/bench_render.py.
    view = plots.front_and_side_views(plots.view_basis("+z", body.joints))[0][1]
    limits = (-1.0, 1.0, -0.1, 1.9)
    image = plots.render_mesh(body.vertices, body.faces, view, limits, (300, 300))
    assert image.shape == (300, 300, 4)
    coverage = np.count_nonzero(image[..., 3] > 127) / image[..., 3].size
    assert 0.03 < coverage < 0.5
    assert image[0, 0, 3] == 0  # corners are empty


# --- animation --------------------------------------------------------------------------


def _sequence(body, n: int):
    shift = np.zeros((n, 1, 3))
    shift[:, 0, 0] = np.linspace(0.0, 0.3, n)  # walk sideways
    return body.vertices[None] + shift, body.joints[None] + shift


def test_animation_gif(tmp_path, body):
    vertices, joints = _sequence(body, 10)
    path = plots.animate_sequence(
        vertices,
        body.faces,
        joints,
        tmp_path / "seq.gif",
        fps=30,
        up="+z",
        frames=range(50, 60),
        max_frames=4,
    )
    assert path.stat().st_size < 5_000_000
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.n_frames == 4  # frames 50, 53, 56, 59
        w, h = plots.ANIMATION_SIZE_IN
        assert im.size == (round(w * plots.ANIMATION_DPI), round(h * plots.ANIMATION_DPI))
        assert im.info["duration"] == 100  # 30 fps every 3rd frame: real time
    _no_temporaries(tmp_path)


def test_animation_rejects_bad_input(tmp_path, body):
    vertices, joints = _sequence(body, 3)
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        plots.animate_sequence(vertices, body.faces, joints, tmp_path / "a.avi")
    with pytest.raises(ValueError, match="joints must have shape"):
        plots.animate_sequence(vertices, body.faces, joints[:2], tmp_path / "a.gif")
    with pytest.raises(ValueError, match="vertices_seq"):
        plots.animate_sequence(vertices[0], body.faces, joints, tmp_path / "a.gif")
    if shutil.which("ffmpeg") is None:
        with pytest.raises(ValueError, match="ffmpeg"):
            plots.animate_sequence(vertices, body.faces, joints, tmp_path / "a.mp4")
    assert not list(tmp_path.iterdir())


def test_plots_never_load_pyplot():
    # pyplot would pick a (possibly GUI) backend; the figures use the Agg canvas directly.
    import subprocess
    import sys

    code = (
        "import sys, perfcap.plots, matplotlib.animation; print('matplotlib.pyplot' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
