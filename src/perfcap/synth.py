"""Synthetic multi-view sequences with exact ground truth.

A built-in body (:mod:`perfcap.body`, or any point of the shape space of
:mod:`perfcap.shape`) plays a motion (:mod:`perfcap.motion`), is filmed by a camera rig
and rendered into silhouettes (:mod:`perfcap.render`), optionally degraded by noise; the
result is written in the native dataset layout with the ground-truth joints and meshes,
so every stage can be measured.

Several options exist to break the tracker's own assumptions: a subject dressed in the
MakeHuman skirt or hair (rendered with the body, part of the ground-truth surface),
ground-truth skinning weights smoothed away from the model's (``weight_smoothing``),
first frames taken mid-clip (``start``), a heading, a world with +Y up, and datasets
without the true model (``model: false``, so that the registration stage makes one).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from perfcap.body import Body, forward_kinematics, load_body, skin
from perfcap.cameras import Camera
from perfcap.dataset import (
    frame_name,
    write_cameras,
    write_dataset_json,
    write_groundtruth_joints,
    write_model,
    write_silhouette,
)
from perfcap.errors import InputError
from perfcap.io import atomic_output, write_mesh
from perfcap.shape import Shape, helper_mesh, shaped_body

logger = logging.getLogger("perfcap")

RIGS = ("ring", "humaneva")
FRAME_MARGIN = 0.08
"""Fraction of the half image kept free around the subject's bounding box."""

MID_CLIP_FRAMES = 300
"""A clip started mid-way (``start > 0``) is made at least this long, then cut."""

BUILD_SHAPES: dict[str, Shape] = {
    "average": Shape(),
    "heavy": Shape(weight=1.0),
    "slim": Shape(weight=0.0),
}
"""The shape-space point of each named build (identical bodies, see tests/test_shape.py)."""

UP_ROTATIONS: dict[str, np.ndarray] = {
    "+z": np.eye(3),
    "+y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
}
"""World rotation of a written dataset, from the +Z-up synthetic world, per ``synth.up``."""


def look_at(
    centre: np.ndarray, target: np.ndarray, up: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera rotation and translation of a camera at ``centre`` facing ``target``.

    The image's ``v`` axis points as close to ``-up`` as possible (OpenCV: v down).

    Parameters
    ----------
    centre : (3,) float, metres
        Optical centre.
    target : (3,) float, metres
        Point on the optical axis.
    up : (3,) float
        World up direction.

    Returns
    -------
    R : (3, 3) float
    t : (3,) float, metres
    """
    z = np.asarray(target, float) - np.asarray(centre, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ np.asarray(centre, float)


def rig_centres(
    rig: str, n_cameras: int, radius: float, heights: list[float], target: np.ndarray
) -> np.ndarray:
    """Camera positions of a layout around ``target`` (+Z up).

    Parameters
    ----------
    rig : {'ring', 'humaneva'}
        ``ring``: ``n_cameras`` evenly spaced in azimuth, the first in front of
        the subject (who faces -Y). ``humaneva``: 4 cameras at the corners of the
        capture area, as in HumanEva-II.
    n_cameras : int
        Cameras in a ring.
    radius : float, metres
        Horizontal distance from ``target``.
    heights : list of float, metres
        Camera heights above the floor, cycled over the cameras.
    target : (3,) float, metres
        Centre of the capture volume.

    Returns
    -------
    (N, 3) float, metres
    """
    if rig == "ring":
        if n_cameras < 1:
            raise InputError(f"synth: a ring needs at least 1 camera, got {n_cameras}")
        azimuth = -np.pi / 2 + 2 * np.pi * np.arange(n_cameras) / n_cameras
    elif rig == "humaneva":
        azimuth = np.pi / 4 + np.pi / 2 * np.arange(4)
    else:
        raise InputError(f"synth: unknown rig {rig!r} (expected one of {', '.join(RIGS)})")
    z = np.resize(np.asarray(heights, dtype=float), len(azimuth))
    return np.column_stack(
        [target[0] + radius * np.cos(azimuth), target[1] + radius * np.sin(azimuth), z]
    )


def make_rig(
    rig: str,
    n_cameras: int,
    radius: float,
    heights: list[float],
    width: int,
    height: int,
    subject_points: np.ndarray,
) -> list[Camera]:
    """Cameras that all look at the subject and frame it in every frame.

    The focal length (shared by all cameras, square pixels, principal point at
    the image centre) is the largest that keeps every point of ``subject_points``
    inside every image with a margin of :data:`FRAME_MARGIN`.

    Parameters
    ----------
    rig : {'ring', 'humaneva'}
    n_cameras : int
    radius : float, metres
    heights : list of float, metres
    width, height : int, pixels
    subject_points : (n, 3) float, metres
        Points the subject occupies over the sequence (e.g. its posed vertices).

    Returns
    -------
    list of Camera
    """
    lo, hi = subject_points.min(axis=0), subject_points.max(axis=0)
    target = (lo + hi) / 2
    centres = rig_centres(rig, n_cameras, radius, heights, target)
    up = np.array([0.0, 0.0, 1.0])
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    poses = [look_at(c, target, up) for c in centres]
    half = np.array([width, height]) / 2.0 * (1.0 - FRAME_MARGIN)
    focal = np.inf
    for R, t in poses:
        xc = corners @ R.T + t
        if np.any(xc[:, 2] <= 0.1):
            raise InputError(
                "synth: a camera is inside the subject's bounding box; increase radius"
            )
        xn = np.abs(xc[:, :2] / xc[:, 2:3])
        focal = min(focal, float(np.min(half / np.maximum(xn.max(axis=0), 1e-9))))
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0, 0, 1.0]])
    return [Camera(f"cam{i:02d}", width, height, K, R, t) for i, (R, t) in enumerate(poses)]


def perturb_cameras(
    cameras: list[Camera], pixels: float, degrees: float, rng: np.random.Generator
) -> list[Camera]:
    """Calibration errors: principal point and orientation noise, centres kept.

    Parameters
    ----------
    cameras : list of Camera
    pixels : float
        Standard deviation of the principal-point error, pixels.
    degrees : float
        Standard deviation of each axis of the rotation error, degrees.
    rng : numpy.random.Generator

    Returns
    -------
    list of Camera
    """
    from scipy.spatial.transform import Rotation

    out = []
    for cam in cameras:
        K = cam.K.copy()
        K[:2, 2] += rng.normal(scale=pixels, size=2)
        dR = Rotation.from_rotvec(np.deg2rad(rng.normal(scale=degrees, size=3))).as_matrix()
        R = dR @ cam.R
        out.append(Camera(cam.name, cam.width, cam.height, K, R, -R @ cam.centre, cam.dist))
    return out


@dataclass(frozen=True)
class Sequence:
    """A posed body over time.

    Attributes
    ----------
    body : Body
        The full-resolution body (rest pose).
    joints : (F, 15, 3) float, metres
    rotations : (F, 15, 3, 3) float
        Global joint rotations.
    motion : str
        Name of the motion.
    fps : float
    """

    body: Body
    joints: np.ndarray
    rotations: np.ndarray
    motion: str
    fps: float
    shape: Shape = Shape()
    helpers: tuple[Body, ...] = ()

    def vertices(self, frame: int, body: Body | None = None) -> np.ndarray:
        """Posed vertices of ``body`` (default: the full-resolution one) at ``frame``."""
        b = self.body if body is None else body
        return skin(b.vertices, b.weights, b.joints, self.joints[frame], self.rotations[frame])

    def state(self, frame: int):
        """The pose at ``frame`` as an :class:`perfcap.articulated.ArticulatedState` of
        the body's rest joints: each joint's rotation from its parent's frame, and the
        root's translation."""
        from perfcap.articulated import ArticulatedState
        from perfcap.skeleton import PARENTS

        rot = self.rotations[frame]
        local = np.array([rot[j] if p < 0 else rot[p].T @ rot[j] for j, p in enumerate(PARENTS)])
        return ArticulatedState(local, self.joints[frame, 0] - self.body.joints[0])

    def surface(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The visible surface at ``frame``: the body and its helpers (clothing, hair).

        Returns
        -------
        vertices : (V, 3) float64, metres
        faces : (F, 3) int64
        parts : (V,) int64
            Part label of each vertex.
        """
        pieces = [self.body, *self.helpers]
        vertices = [self.vertices(frame, b) for b in pieces]
        offsets = np.cumsum([0] + [len(v) for v in vertices])
        faces = np.concatenate([b.faces + o for b, o in zip(pieces, offsets, strict=False)])
        parts = np.concatenate([b.labels for b in pieces])
        return np.concatenate(vertices), faces, parts


def make_motion_for(params: dict, rest_joints: np.ndarray):
    """The motion a synth config asks for, on a given rest skeleton."""
    from perfcap import motion as motion_lib

    n = int(params["frames"])
    fps = float(params["fps"])
    if params["motion"] == "bvh":
        if not params.get("bvh"):
            raise InputError("config: synth.bvh: motion 'bvh' needs the path of a BVH file")
        clip = motion_lib.read_bvh(params["bvh"])
        start = int(params.get("bvh_start", 0))
        speed = float(params.get("speed", 1.0))
        if not speed > 0:
            raise InputError(f"config: synth.speed: must be positive, got {speed:g}")
        # The clip is sampled every speed / fps seconds of its own time: enough source
        # frames for n output frames at that pace.
        stop = start + int(np.ceil((n + 1) * clip.fps * speed / fps))
        if start >= clip.n_frames:
            raise InputError(
                f"{params['bvh']}: synth.bvh_start {start} is past the clip's "
                f"{clip.n_frames} frames"
            )
        motion = motion_lib.retarget_bvh(
            clip, rest_joints, frames=(start, min(stop, clip.n_frames)), fps=fps / speed
        )
        if motion.n_frames < n:
            raise InputError(
                f"{params['bvh']}: only {motion.n_frames} frames at {fps:g} fps and "
                f"{speed:g}x pace from frame {start}, {n} requested"
            )
        # Played back at the dataset's rate: speed times as fast as recorded.
        return replace(motion.slice(0, n), fps=fps)
    return motion_lib.make_motion(params["motion"], rest_joints, n, fps=fps, speed=params["speed"])


def subject_shape(params: dict) -> Shape:
    """The shape-space point of a synth config: ``shape`` if given, else the build's."""
    if params.get("shape"):
        return Shape.from_dict(params["shape"])
    if params["build"] not in BUILD_SHAPES:
        load_body(params["build"])  # the one-line error naming the valid builds
    return BUILD_SHAPES[params["build"]]


def smooth_weights(weights: np.ndarray, faces: np.ndarray, passes: int) -> np.ndarray:
    """Skinning weights averaged ``passes`` times over each vertex's mesh neighbours.

    Widens every blend zone by about one edge per pass: ground truth skinned with these
    moves differently from a model skinned with the original weights.

    Parameters
    ----------
    weights : (V, 15) float
    faces : (F, 3) int
    passes : int

    Returns
    -------
    (V, 15) float64
        Rows summing to 1.
    """
    import scipy.sparse as sp

    n = len(weights)
    a = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adj = sp.coo_matrix((np.ones(len(a)), (a[:, 0], a[:, 1])), shape=(n, n)).tocsr()
    adj = ((adj + adj.T) > 0).astype(np.float64) + sp.identity(n, format="csr")
    step = sp.diags(1.0 / np.asarray(adj.sum(axis=1)).ravel()) @ adj
    out = np.asarray(weights, dtype=np.float64)
    for _ in range(int(passes)):
        out = step @ out
    return out / out.sum(axis=1, keepdims=True)


def make_sequence(params: dict) -> Sequence:
    """Pose the configured subject with the configured motion.

    Parameters
    ----------
    params : dict
        The effective ``synth`` parameters (see config/README.md): the subject comes
        from ``shape`` (or ``build``), ``clothing`` and ``weight_smoothing``; the motion
        from ``motion``, ``frames``, ``start`` and ``heading``.

    Returns
    -------
    Sequence
        Joints and rotations of the frames ``start .. start + frames - 1`` of the clip,
        turned by ``heading`` about the vertical through the origin (+Z up).
    """
    shape = subject_shape(params)
    body = shaped_body(shape, "full")
    helpers = tuple(helper_mesh(shape, name) for name in params.get("clothing") or ())
    passes = int(params.get("weight_smoothing", 0))
    if passes:
        body = replace(body, weights=smooth_weights(body.weights, body.faces, passes))
    start = int(params.get("start", 0))
    # Looping clips fit whole cycles (and the walk whole laps) into their length; a clip
    # long enough keeps a mid-clip frame at the motion's natural pace.
    length = int(params["frames"]) + start
    if start:
        length = max(length, MID_CLIP_FRAMES)
    clip_params = {**params, "frames": length}
    motion = make_motion_for(clip_params, body.joints)
    stop = start + int(params["frames"])
    joints, rotations = forward_kinematics(
        body.joints, motion.local_rotations[start:stop], motion.root_translation[start:stop]
    )
    heading = np.deg2rad(float(params.get("heading", 0.0)))
    if heading:
        c, s = np.cos(heading), np.sin(heading)
        turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        joints, rotations = joints @ turn.T, turn @ rotations
    return Sequence(body, joints, rotations, params["motion"], float(params["fps"]), shape, helpers)


def rotate_camera(camera: Camera, rotation: np.ndarray) -> Camera:
    """The same camera in a world rotated by ``rotation`` (``X' = rotation @ X``)."""
    return replace(camera, R=camera.R @ rotation.T)


def write_synthetic_dataset(out: str | Path, params: dict, name: str = "synthetic") -> dict:
    """Render a synthetic sequence and write it as a native dataset with ground truth.

    Writes ``dataset.json`` (with how the data was made) last, so a folder
    without it is incomplete.

    Parameters
    ----------
    out : path-like
        Destination folder (created).
    params : dict
        Effective ``synth`` parameters.
    name : str
        Dataset name.

    Returns
    -------
    dict
        Timings in seconds: ``pose``, ``render``, ``write`` and ``total``.

    Raises
    ------
    InputError
        Parameters that do not fit the config schema, before anything is rendered.
    """
    from perfcap.config import validate_section
    from perfcap.render import NoiseConfig, apply_noise, render_silhouette

    validate_section(params, "synth")
    start = time.perf_counter()
    out = Path(out)
    seq = make_sequence(params)
    n_frames = len(seq.joints)
    surfaces = [seq.surface(f) for f in range(n_frames)]
    verts = np.stack([v for v, _, _ in surfaces])
    faces, parts = surfaces[0][1], surfaces[0][2]
    t_pose = time.perf_counter() - start
    cameras = make_rig(
        params["rig"],
        int(params["cameras"]),
        float(params["radius"]),
        list(params["camera_heights"]),
        int(params["width"]),
        int(params["height"]),
        verts.reshape(-1, 3),
    )
    distortion = np.asarray(params.get("distortion") or np.zeros(5), dtype=np.float64)
    if np.any(distortion != 0):
        cameras = [replace(c, dist=distortion.copy()) for c in cameras]
    noise_params = dict(params.get("noise") or {})
    noise = NoiseConfig(seed=int(params["seed"]), **noise_params)
    calib = params.get("calibration_noise") or {}
    written = cameras
    if calib.get("pixels", 0) or calib.get("degrees", 0):
        rng = np.random.default_rng([int(params["seed"]), 7])
        written = perturb_cameras(cameras, calib.get("pixels", 0.0), calib.get("degrees", 0.0), rng)
    # The subject is made and filmed in a +Z-up world; the files are in the asked one.
    up = params.get("up", "+z")
    world = UP_ROTATIONS[up]
    write_cameras(out / "cameras.json", [rotate_camera(c, world) for c in written])

    t_render = t_write = 0.0
    for f in range(n_frames):
        t0 = time.perf_counter()
        masks = [render_silhouette(cam, verts[f], faces) for cam in cameras]
        masks = apply_noise(masks, noise, f)
        t1 = time.perf_counter()
        for cam, mask in zip(cameras, masks, strict=True):
            if mask is not None:
                write_silhouette(out / "silhouettes" / cam.name / f"{frame_name(f)}.png", mask)
        write_mesh(
            out / "groundtruth" / "meshes" / f"{frame_name(f)}.ply", verts[f] @ world.T, faces
        )
        t_render += t1 - t0
        t_write += time.perf_counter() - t1

    if params.get("model", True):
        # The true model: the tracking mesh of the subject's body, skinned by the model's
        # own weights (not the smoothed ground-truth ones), in the first frame's pose.
        track = shaped_body(seq.shape, "track")
        model_verts = seq.vertices(0, track)
        write_model(
            out / "model",
            model_verts @ world.T,
            track.faces,
            seq.joints[0] @ world.T,
            track.weights,
        )
    write_groundtruth_joints(out, np.arange(n_frames), seq.joints @ world.T)
    with atomic_output(out / "groundtruth" / "mesh_parts.npy") as tmp, open(tmp, "wb") as fh:
        np.save(fh, parts.astype(np.int8), allow_pickle=False)
    body = seq.body
    made = {
        "generator": "perfcap.synth",
        "params": params,
        "body": {
            "build": body.build,
            "shape": seq.shape.to_dict(),
            "clothing": [h.build for h in seq.helpers],
            "vertices": len(verts[0]),
            "faces": len(faces),
        },
        "cameras_true": [rotate_camera(c, world).to_dict() for c in cameras],
    }
    # Dropped views are missing on purpose: every stage skips them.
    policy = "skip" if params["noise"]["dropped_views"] else "error"
    write_dataset_json(
        out, name, (0, n_frames - 1), float(params["fps"]), up, missing_views=policy, synthetic=made
    )
    total = time.perf_counter() - start
    timings = {"pose": t_pose, "render": t_render, "write": t_write, "total": total}
    logger.info(
        "synth %s: %d frames x %d views at %dx%d in %.1f s (%.3f s per frame)",
        name,
        n_frames,
        len(cameras),
        params["width"],
        params["height"],
        total,
        total / n_frames,
    )
    return timings
