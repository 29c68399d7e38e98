"""Camera images of a synthetic sequence, in the ``video`` layout, with the true masks.

A native synthetic dataset (:mod:`perfcap.synth`: cameras, ground-truth meshes) becomes
what a studio records: per camera a take (a folder of PNG frames) and a plate (frames of
the empty room), and an OpenCV calibration file. The room is a textured, smoothly shaded
background; the body is painted with its own texture and shading; a light casts the
body's shadow on the floor (the mesh flattened onto the floor along the light, rendered in
every view, so it is the same shadow seen from each camera); every frame gets sensor noise
and the take a small change of exposure against the plate. The silhouettes of the native
dataset are the true masks.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np

from perfcap.dataset import NativeDataset, frame_name
from perfcap.filestorage import write_camera
from perfcap.io import atomic_output, read_mesh
from perfcap.plots import up_vector
from perfcap.render import render_silhouette, smooth_random_field


def room_texture(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A textured, unevenly lit room: ``(h, w, 3)`` float, 0-255, BGR.

    Smooth colour patches (furniture, walls) under a shading gradient, with a fine
    texture and a few sharp edges, the cases background differencing finds hard.
    """
    h, w = shape
    # Walls and floor of moderate colour (rooms are seldom saturated), lit unevenly.
    tint = rng.uniform(-25, 25, 3)
    light = smooth_random_field(shape, h / 4, rng)[..., None]
    colour = np.stack([smooth_random_field(shape, h / 6, rng) for _ in range(3)], axis=2)
    fine = smooth_random_field(shape, 3.0, rng)[..., None]
    rows = np.linspace(0.7, 1.1, h)[:, None, None]
    image = (140 + tint + 40 * light + 20 * colour + 12 * fine) * rows
    # Sharp-edged panels (doors, pictures): edges that jitter in real takes.
    for _ in range(6):
        x0, y0 = rng.integers(0, w - w // 6), rng.integers(0, h - h // 6)
        x1, y1 = x0 + rng.integers(w // 20, w // 6), y0 + rng.integers(h // 20, h // 6)
        image[y0:y1, x0:x1] = rng.uniform(30, 230, 3)
    return np.clip(image, 0, 255)


def shadow_mesh(
    vertices: np.ndarray, up: np.ndarray, floor: float, light: np.ndarray
) -> np.ndarray:
    """The mesh flattened onto the floor along the light's direction.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    up : (3,) float
        Unit up vector.
    floor : float, metres
        Height of the floor along ``up``.
    light : (3,) float
        Direction the light travels (pointing down, toward the floor).

    Returns
    -------
    (V, 3) float, metres
        Vertices on the floor (slightly above it, so that it renders in front).
    """
    light = np.asarray(light, dtype=np.float64) / np.linalg.norm(light)
    height = vertices @ up - floor - 1e-3
    return vertices - (height / (light @ up))[:, None] * light[None, :]


#: Where clothes change along the body's height (fractions of it): trousers below the
#: first, shirt up to the second, then the head's skin.
CLOTHING_BANDS = (0.47, 0.84)


def body_paint(
    camera,
    vertices: np.ndarray,
    faces: np.ndarray,
    up: np.ndarray,
    colours: np.ndarray,
    shading: np.ndarray,
) -> np.ndarray:
    """The body's colours in one view: trousers, shirt and skin by height, shaded.

    Parameters
    ----------
    camera : Camera
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    up : (3,) float
    colours : (3, 3) float, 0-255
        Trousers, shirt and skin colour (BGR).
    shading : (h, w) float in [-1, 1]
        Smooth variation of brightness (folds, light).

    Returns
    -------
    (h, w, 3) float, 0-255
        Meaningful where the body's mask is set.
    """
    height = vertices @ up
    low, top = height.min(), height.max()
    level = (height[faces].mean(axis=1) - low) / max(top - low, 1e-9)
    paint = np.zeros((camera.height, camera.width, 3))
    bands = (0.0, *CLOTHING_BANDS, 1.01)
    for colour, lo, hi in zip(colours, bands[:-1], bands[1:], strict=True):
        part = render_silhouette(camera, vertices, faces[(level >= lo) & (level < hi)])
        paint[part] = colour
    return np.clip(paint * (1.0 + 0.25 * shading[..., None]), 0, 255)


def paint_frame(
    room: np.ndarray,
    person: np.ndarray,
    mask: np.ndarray,
    shadow: np.ndarray,
    rng: np.random.Generator,
    gain: float = 1.0,
    noise: float = 3.0,
    darkening: float = 0.6,
) -> np.ndarray:
    """One camera image: room, shadow, person, exposure and sensor noise.

    Parameters
    ----------
    room, person : (h, w, 3) float, 0-255
        The empty room and the body's paint.
    mask, shadow : (h, w) bool
        Where the body and its shadow are.
    rng : numpy.random.Generator
    gain : float
        Exposure against the plate.
    noise : float, 0-255 units
        Standard deviation of the sensor noise.
    darkening : float
        Brightness of the floor in the shadow.

    Returns
    -------
    (h, w, 3) uint8
    """
    image = room.copy()
    soft = cv2.GaussianBlur(shadow.astype(np.float32), (0, 0), 2.0)[..., None]
    image *= 1.0 - (1.0 - darkening) * soft
    image[mask] = person[mask]
    image = image * gain + rng.normal(0.0, noise, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def write_video_dataset(
    native: str | Path,
    out: str | Path,
    plate_frames: int = 10,
    seed: int = 0,
    gain: float = 1.03,
    noise: float = 3.0,
    light: tuple[float, float, float] = (0.5, 0.3, -1.0),
    with_model: bool = False,
) -> NativeDataset:
    """Film a native synthetic dataset's meshes as a ``video`` dataset.

    Parameters
    ----------
    native : path-like
        A native dataset with ground-truth meshes (``perfcap synth``).
    out : path-like
        Destination folder: ``<camera>/video/<frame>.png``, ``<camera>/background/``
        (``plate_frames`` images) and ``<camera>/calibration.yml`` (metres).
    plate_frames : int
    seed : int
    gain, noise : float
        See :func:`paint_frame`.
    light : (3,) float
        Direction of the light in the world frame (down along the dataset's up axis).
    with_model : bool
        Copy the source's ``model/`` and ``groundtruth/`` folders too (the layout reads
        them like the native one's), so that the filmed sequence is tracked and scored.

    Returns
    -------
    NativeDataset
        The source dataset, whose silhouettes are the true masks.
    """
    dataset = NativeDataset(native)
    out = Path(out)
    up = up_vector(dataset.up)
    rng = np.random.default_rng(seed)
    meshes = {f: read_mesh(dataset.groundtruth_mesh_path(f))[:2] for f in dataset.frames}
    floor = min(float((v @ up).min()) for v, _ in meshes.values())
    # One subject: the same clothes in every view.
    colours = np.array([rng.uniform(20, 110, 3), rng.uniform(30, 220, 3), [120, 150, 200]])
    direction = np.asarray(light, dtype=np.float64)
    if direction @ up > 0:
        direction = -direction  # the light falls toward the floor
    for camera in dataset.cameras:
        shape = (camera.height, camera.width)
        room = room_texture(shape, rng)
        shading = smooth_random_field(shape, 10.0, rng)
        folder = out / camera.name
        for i in range(plate_frames):
            empty = np.zeros(shape, dtype=bool)
            _write_png(
                folder / "background" / f"{i:06d}.png",
                paint_frame(room, room, empty, empty, rng, noise=noise),
            )
        for frame, (vertices, faces) in meshes.items():
            mask = render_silhouette(camera, vertices, faces)
            person = body_paint(camera, vertices, faces, up, colours, shading)
            flat = shadow_mesh(vertices, up, floor, direction)
            shadow = render_silhouette(camera, flat, faces) & ~mask
            image = paint_frame(room, person, mask, shadow, rng, gain=gain, noise=noise)
            _write_png(folder / "video" / f"{frame_name(frame)}.png", image)
        folder.mkdir(parents=True, exist_ok=True)
        write_camera(folder / "calibration.yml", camera)
    if with_model:
        for part in ("model", "groundtruth"):
            if (dataset.root / part).is_dir():
                shutil.copytree(dataset.root / part, out / part, dirs_exist_ok=True)
    return dataset


def _write_png(path: Path, image: np.ndarray) -> None:
    with atomic_output(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError(f"{path}: could not write PNG")
