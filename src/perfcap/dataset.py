"""Dataset access: one reader interface over the native layout and public layouts.

A reader exposes ``name``, ``cameras``, ``frames``, ``fps``, ``up``,
``silhouette(camera, frame)`` (a bool mask), ``silhouette_path(camera, frame)``,
the reference model (:meth:`model`) and ground truth when present. The native
layout is docs/conventions.md, "Dataset layout"; :class:`VlasicDataset` reads Vlasic et al. (2008)
folders in place and :class:`VideoDataset` camera recordings (takes, plates and OpenCV
calibrations, :mod:`perfcap.video`).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from perfcap.cameras import Camera, check_calibration, from_projection_matrix
from perfcap.errors import InputError
from perfcap.io import atomic_output, load_npz, read_json, read_mesh, write_json, write_mesh
from perfcap.skeleton import JOINT_NAMES, N_JOINTS, PARENTS, PART_JOINTS, parts_from_weights

if TYPE_CHECKING:
    from perfcap import video

FORMAT_VERSION = 1
FORMATS = ("native", "vlasic", "video")
UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")
PROJECTION_RESIDUAL_LIMIT = 1e-6
"""Largest accepted relative residual when splitting a P matrix into K [R | t]."""


@dataclass(frozen=True)
class ReferenceModel:
    """The subject's reference surface and skeleton at the first frame.

    Attributes
    ----------
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    joints : (15, 3) float, metres
        Canonical joint order.
    labels : (V,) int
        Part of each vertex (a non-leaf joint index).
    weights : (V, 15) float or None
        Skinning weights in canonical order, when the dataset gives weights.
    """

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    labels: np.ndarray
    weights: np.ndarray | None


#: Missing-view policies (config ``datasets.<name>.missing_views``).
MISSING_VIEWS = ("error", "skip")

#: A principal point farther than this fraction of the image size from its centre says
#: the images were resized or cropped against the calibration (real lenses: < 0.05).
PRINCIPAL_POINT_OFFSET = 0.2

#: A mask whose foreground covers more than this fraction of the image and of its border
#: is taken to be inverted (a person seldom fills a view, let alone its edges).
INVERTED_FRACTION = 0.5


def read_silhouette(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a silhouette image as people save them, as a bool mask.

    Any bit depth or channel count: 0/255 and 0/1 8-bit masks, 16-bit masks (0/65535 or
    8-bit values), colour or alpha-channel images, JPEG masks with compression noise
    (see :func:`threshold_image`).

    Parameters
    ----------
    path : path-like
        Image file.
    shape : (height, width), optional
        Expected size; a mismatch raises :class:`InputError`.

    Returns
    -------
    (height, width) bool

    Raises
    ------
    InputError
        Missing or unreadable file, wrong size, or a mask that looks inverted (foreground
        over more than :data:`INVERTED_FRACTION` of the image and of its border).
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: silhouette file not found")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path}: unreadable image")
    mask = threshold_image(image)
    if shape is not None and mask.shape != tuple(shape):
        raise InputError(
            f"{path}: image is {mask.shape[1]}x{mask.shape[0]}, expected {shape[1]}x{shape[0]}"
        )
    inside, border = mask.mean(), border_fraction(mask)
    if inside > INVERTED_FRACTION and border > INVERTED_FRACTION:
        raise InputError(
            f"{path}: foreground covers {100 * inside:.0f}% of the image and "
            f"{100 * border:.0f}% of its border: an inverted mask? (the subject must be "
            "the bright part)"
        )
    return mask


def border_fraction(mask: np.ndarray) -> float:
    """Fraction of a mask's one-pixel border that is foreground.

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    float in [0, 1]
    """
    edges = np.concatenate([mask[0], mask[-1], mask[1:-1, 0], mask[1:-1, -1]])
    return float(edges.mean()) if edges.size else 0.0


def value_range(channel: np.ndarray) -> float:
    """The range of values a mask channel is written in.

    1 for an integer image whose values are 0/1; 255 for a 16-bit image holding 8-bit
    values; else the dtype's full range (1.0 for floats).

    Parameters
    ----------
    channel : (H, W) uint8, uint16 or float32

    Returns
    -------
    float
    """
    if channel.dtype == np.float32:
        return 1.0
    peak = int(channel.max()) if channel.size else 0
    if peak <= 1:
        return 1.0
    if channel.dtype == np.uint16 and peak <= 255:
        return 255.0
    return float(np.iinfo(channel.dtype).max)


def threshold_image(image: np.ndarray) -> np.ndarray:
    """Foreground mask of an image: grey brighter than half its value range.

    Grey is OpenCV's luminance of the colour channels, weighted by the alpha channel
    when there is one (2 or 4 channels). Each channel's range is found by
    :func:`value_range`, so 0/1 masks and 8-bit values in 16-bit files read as masks;
    a threshold at half the range leaves JPEG compression noise out.

    Parameters
    ----------
    image : (H, W) or (H, W, C) array
        Integer or float dtype (floats are taken to span 0..1); bool is accepted.

    Returns
    -------
    (H, W) bool
    """
    import cv2

    if image.dtype == bool:
        return image.any(axis=2) if image.ndim == 3 else image.copy()
    if image.dtype not in (np.uint8, np.uint16, np.float32):
        # cvtColor takes only these; other depths are rare and converted once.
        full_in = np.iinfo(image.dtype).max if np.issubdtype(image.dtype, np.integer) else 1.0
        image = (image.astype(np.float64) / full_in).astype(np.float32)
    alpha = None
    if image.ndim == 2 or image.shape[2] == 1:
        grey = image.reshape(image.shape[:2])
    elif image.shape[2] == 2:
        grey, alpha = image[..., 0], image[..., 1]
    elif image.shape[2] == 3:
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    else:
        grey, alpha = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY), image[..., 3]
    if alpha is None and grey.dtype != np.float32:
        # An integer grey above half its range, without converting the image (the same
        # mask: a range is 1 or odd, so no integer value sits on the half).
        return grey > value_range(grey) / 2
    level = grey.astype(np.float32) / value_range(grey)
    if alpha is not None:
        level = level * (alpha.astype(np.float32) / value_range(alpha))
    return level > 0.5


def write_silhouette(path: str | Path, mask: np.ndarray) -> None:
    """Write a bool mask as an 8-bit single-channel PNG (0 / 255), atomically."""
    import cv2

    with atomic_output(path) as tmp:
        if not cv2.imwrite(str(tmp), np.where(mask, 255, 0).astype(np.uint8)):
            raise OSError(f"{path}: could not write PNG")


def frame_name(frame: int) -> str:
    """The 6-digit file stem of a frame (``42 -> '000042'``)."""
    return f"{int(frame):06d}"


class Dataset:
    """Common behaviour of every reader; subclasses set the attributes in ``__init__``."""

    root: Path
    name: str
    cameras: list[Camera]
    frames: list[int]
    fps: float
    up: str
    format: str
    #: What a missing or unreadable silhouette is (:data:`MISSING_VIEWS`): ``error``
    #: (named, the default) or ``skip`` (the frame is carved and tracked without it).
    missing_views: str = "error"

    def camera(self, camera: str | int) -> Camera:
        """Look a camera up by name or index."""
        if isinstance(camera, (int, np.integer)):
            return self.cameras[int(camera)]
        for cam in self.cameras:
            if cam.name == camera:
                return cam
        raise InputError(f"{self.root}: no camera named {camera!r}")

    def silhouette_path(self, camera: str | int, frame: int) -> Path:
        """Path of the silhouette of one view and frame."""
        raise NotImplementedError

    def without_views(self, names: Sequence[str], where: str = "holdout_views") -> Dataset:
        """The same dataset with some cameras left out (held out of the fit).

        Parameters
        ----------
        names : sequence of str
            Camera names.
        where : str
            What to name in the error for an unknown camera.

        Returns
        -------
        Dataset
            A shallow copy whose ``cameras`` lack ``names`` (everything else shared).

        Raises
        ------
        InputError
            A name that is no camera of the dataset, or every camera left out.
        """
        known = [c.name for c in self.cameras]
        for name in names:
            if name not in known:
                raise InputError(
                    f"{where}: {self.root}: no camera named {name!r} (cameras: {', '.join(known)})"
                )
        kept = [c for c in self.cameras if c.name not in set(names)]
        if not kept:
            raise InputError(f"{where}: {self.root}: every camera is held out")
        other = copy.copy(self)
        other.cameras = kept
        return other

    def silhouette(self, camera: str | int, frame: int) -> np.ndarray:
        """The silhouette of one view and frame as a ``(height, width)`` bool mask."""
        cam = self.camera(camera)
        self.check_frame(frame)
        return read_silhouette(self.silhouette_path(cam.name, frame), (cam.height, cam.width))

    def check_frame(self, frame: int) -> None:
        """Raise :class:`InputError` if ``frame`` is not in the dataset."""
        if frame not in self._frame_set:
            raise InputError(
                f"{self.root}: frame {frame} is outside the dataset's frames "
                f"{self.frames[0]}-{self.frames[-1]}"
            )

    @property
    def _frame_set(self) -> set[int]:
        return set(self.frames)

    def has_model(self) -> bool:
        """Whether a reference model is present."""
        return (self.root / "model" / "mesh.ply").is_file()

    def model(self) -> ReferenceModel:
        """Read the reference model (docs/conventions.md, "Dataset layout")."""
        return read_model(self.root / "model")

    def groundtruth_joints(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Ground-truth joints: ``frames (F,)`` and ``joints (F, 15, 3)`` metres, or None."""
        path = self.root / "groundtruth" / "joints.npz"
        if not path.is_file():
            return None
        data = load_npz(path, required=("frames", "joints"))
        frames = data["frames"].astype(np.int64)
        joints = data["joints"].astype(np.float64)
        if joints.shape != (len(frames), N_JOINTS, 3):
            raise InputError(
                f"{path}: joints must have shape ({len(frames)}, {N_JOINTS}, 3), got {joints.shape}"
            )
        return frames, joints

    def groundtruth_mesh_path(self, frame: int) -> Path | None:
        """Path of the ground-truth mesh of a frame, or None when absent."""
        path = self.root / "groundtruth" / "meshes" / f"{frame_name(frame)}.ply"
        return path if path.is_file() else None


class NativeDataset(Dataset):
    """The native layout of docs/conventions.md, "Dataset layout".

    Parameters
    ----------
    root : path-like
        The dataset folder (holding ``dataset.json``).
    frames : (first, last), optional
        Restrict to an inclusive sub-range of the dataset's frames.
    """

    format = "native"

    def __init__(self, root: str | Path, frames: tuple[int, int] | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: dataset folder not found")
        meta_path = self.root / "dataset.json"
        meta = read_json(meta_path)
        for key in ("name", "format_version", "frames"):
            if key not in meta:
                raise InputError(f"{meta_path}: missing key {key!r}")
        if meta["format_version"] != FORMAT_VERSION:
            raise InputError(
                f"{meta_path}: format_version {meta['format_version']!r} is not supported "
                f"(expected {FORMAT_VERSION})"
            )
        first, last = _frame_range(meta["frames"], meta_path)
        self.meta = meta
        self.name = str(meta["name"])
        self.fps = float(meta.get("fps", 30.0))
        self.up = str(meta.get("up", "+z"))
        if self.up not in UP_AXES:
            raise InputError(
                f"{meta_path}: up must be one of {', '.join(UP_AXES)}, got {self.up!r}"
            )
        self.missing_views = str(meta.get("missing_views", "error"))
        if self.missing_views not in MISSING_VIEWS:
            raise InputError(
                f"{meta_path}: missing_views must be one of {', '.join(MISSING_VIEWS)}, "
                f"got {self.missing_views!r}"
            )
        if frames is not None:
            sub_first, sub_last = _frame_range(frames, "config frames")
            if sub_first < first or sub_last > last:
                raise InputError(
                    f"{meta_path}: requested frames {sub_first}-{sub_last} are outside the "
                    f"dataset's frames {first}-{last}"
                )
            first, last = sub_first, sub_last
        self.frames = list(range(first, last + 1))
        self.cameras = read_cameras(self.root / "cameras.json")

    def silhouette_path(self, camera: str | int, frame: int) -> Path:
        name = self.camera(camera).name
        return self.root / "silhouettes" / name / f"{frame_name(frame)}.png"


class VlasicDataset(Dataset):
    """The layout of Vlasic et al. (2008), read in place.

    ``calibration/Camera{i}.Pmat.cal`` holds a 3x4 projection matrix per view;
    silhouettes are ``silhouettes/Silhouette{i}_{frame:04d}.png``. Image sizes
    come from the first silhouette of each view. There is no reference model;
    a ``model/`` folder in the native layout next to them is used when present.

    Parameters
    ----------
    root : path-like
        The sequence folder.
    frames : (first, last), optional
        Inclusive frame range; by default every frame with a silhouette in the
        first view.
    fps : float
        Frame rate (the published sequences run at 30 Hz; config ``fps``).
    up : str
        The world's up axis (the published sequences are +Y up; config ``up``).

    Image sizes are checked against the calibration as far as a bare P matrix allows:
    the principal point must lie within :data:`PRINCIPAL_POINT_OFFSET` of the image
    centre (a resized or cropped silhouette moves it far off).
    """

    format = "vlasic"
    _pattern = re.compile(r"Silhouette(\d+)_(\d+)\.png$")

    def __init__(
        self,
        root: str | Path,
        frames: tuple[int, int] | None = None,
        fps: float = 30.0,
        up: str = "+y",
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: dataset folder not found")
        calib_dir = self.root / "calibration"
        files = sorted(calib_dir.glob("Camera*.Pmat.cal"), key=_camera_number)
        if not files:
            raise InputError(f"{calib_dir}: no Camera*.Pmat.cal files")
        if up not in UP_AXES:
            raise InputError(f"{self.root}: up must be one of {', '.join(UP_AXES)}, got {up!r}")
        if not (np.isfinite(fps) and fps > 0):
            raise InputError(f"{self.root}: fps must be a positive number, got {fps!r}")
        self.name = self.root.name
        self.fps = float(fps)
        self.up = up
        self.meta = {"name": self.name, "format": "vlasic"}
        self._numbers = {}
        available: dict[int, set[int]] = {}
        for path in sorted((self.root / "silhouettes").glob("Silhouette*_*.png")):
            match = self._pattern.search(path.name)
            if match:
                available.setdefault(int(match.group(1)), set()).add(int(match.group(2)))
        self.cameras = []
        for path in files:
            number = _camera_number(path)
            name = f"Camera{number}"
            P = _read_matrix(path, (3, 4))
            if number not in available:
                raise InputError(f"camera {name}: no silhouettes in {self.root / 'silhouettes'}")
            first_frame = min(available[number])
            size = _image_size(self._silhouette_file(number, first_frame))
            camera, residual = from_projection_matrix(P, size[0], size[1], name=name)
            if residual > PROJECTION_RESIDUAL_LIMIT:
                raise InputError(
                    f"{path}: projection matrix is not K [R | t] (residual {residual:.2g})"
                )
            centre = camera.K[:2, 2]
            if np.any(np.abs(centre / size - 0.5) > PRINCIPAL_POINT_OFFSET):
                raise InputError(
                    f"camera {name}: principal point ({centre[0]:.0f}, {centre[1]:.0f}) px "
                    f"is far from the centre of its {size[0]}x{size[1]} silhouettes "
                    f"({self._silhouette_file(number, first_frame).name}): images resized "
                    "or cropped against the calibration?"
                )
            self.cameras.append(camera)
            self._numbers[name] = number
        first_view = available[_camera_number(files[0])]
        if frames is None:
            first, last = min(first_view), max(first_view)
        else:
            first, last = _frame_range(frames, "config frames")
        self.frames = list(range(first, last + 1))

    def _silhouette_file(self, number: int, frame: int) -> Path:
        return self.root / "silhouettes" / f"Silhouette{number}_{frame:04d}.png"

    def silhouette_path(self, camera: str | int, frame: int) -> Path:
        return self._silhouette_file(self._numbers[self.camera(camera).name], frame)


class VideoDataset(Dataset):
    """A ``video`` recording: takes, background plates and OpenCV calibrations.

    Parameters
    ----------
    root : path-like
        The dataset folder.
    layout : perfcap.video.VideoLayout, optional
        Where the files are (default: the default patterns).
    silhouettes : path-like, optional
        Where the silhouettes stage writes ``<camera>/<frame>.png`` (default:
        ``<root>/silhouettes``).
    frames : (first, last), optional
        Inclusive frame range (default: every frame all takes hold).
    fps : float, optional
        Frame rate (default: the first take's, else 30).
    up : str
        World up axis (default ``+z``, a floor checkerboard's normal).
    """

    format = "video"

    def __init__(
        self,
        root: str | Path,
        layout=None,
        silhouettes: str | Path | None = None,
        frames: tuple[int, int] | None = None,
        fps: float | None = None,
        up: str = "+z",
    ) -> None:
        from perfcap import video

        self.root = Path(root)
        self.layout = layout or video.VideoLayout()
        if up not in UP_AXES:
            raise InputError(f"{self.root}: up must be one of {', '.join(UP_AXES)}, got {up!r}")
        self.name = self.root.name
        self.up = up
        self.meta = {"name": self.name, "format": "video"}
        self.silhouette_root = (
            Path(silhouettes) if silhouettes is not None else self.root / "silhouettes"
        )
        names = video.camera_names(self.root, self.layout)
        for camera in self.layout.frame_offsets:
            if camera not in names:
                raise InputError(
                    f"frame_offsets: {self.root}: no camera named {camera!r} "
                    f"(cameras: {', '.join(names)})"
                )
        self.takes = {c: video.take_path(self.root, self.layout, c) for c in names}
        sizes = {}
        self._sources: dict = {}
        for camera in names:
            source = video.FrameSource(self.takes[camera])
            self._sources[camera] = source
            sizes[camera] = (source.width, source.height)
        self.cameras = self._read_cameras(sizes)
        self._check_scale()
        first_fps = self._sources[names[0]].fps
        self.fps = float(fps if fps is not None else first_fps or 30.0)
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise InputError(f"{self.root}: fps must be a positive number, got {fps!r}")
        if frames is None:
            # Counting frames may decode every take: only when no range is given.
            first = 0
            last = (
                min(s.count - video.frame_offset(self.layout, c) for c, s in self._sources.items())
                - 1
            )
        else:
            first, last = int(frames[0]), int(frames[1])
        if first < 0 or last < first:
            raise InputError(f"{self.root}: frames {first}-{last} is not a frame range")
        self.frames = list(range(first, last + 1))

    def _read_cameras(self, sizes: dict[str, tuple[int, int]]) -> list:
        from perfcap import video
        from perfcap.filestorage import read_camera, read_easymocap

        units = self.layout.units
        files = video.calibration_paths(self.root, self.layout, next(iter(sizes)))
        if [p.name for p in files] == list(
            video.EASYMOCAP_FILES
        ) and self.layout.calibration is None:
            return read_easymocap(files[0], files[1], sizes, units)
        cameras = []
        for camera, (width, height) in sizes.items():
            path = video.calibration_paths(self.root, self.layout, camera)[0]
            cameras.append(read_camera(path, camera, width, height, units))
        return cameras

    def _check_scale(self) -> None:
        """A capture volume kilometres wide is a calibration in other units."""
        from perfcap import video

        centres = np.array([c.centre for c in self.cameras])
        if len(centres) < 2:
            return
        spread = float(np.max(np.linalg.norm(centres - centres.mean(axis=0), axis=1)))
        if spread > video.MAX_RIG_RADIUS:
            raise InputError(
                f"{self.root}: the cameras lie up to {spread:.0f} m from their centre with "
                f"units {self.layout.units!r}: is the calibration in millimetres (units: mm)?"
            )

    def source(self, camera: str) -> video.FrameSource:
        """The take of one camera."""
        return self._sources[self.camera(camera).name]

    def plate(self, camera: str) -> video.FrameSource:
        """The background plate of one camera."""
        from perfcap import video

        return video.FrameSource(video.plate_path(self.root, self.layout, self.camera(camera).name))

    def image(self, camera: str, frame: int) -> np.ndarray:
        """The take's image of one camera at dataset frame ``frame``, ``(h, w, 3)`` uint8 BGR."""
        from perfcap import video

        self.check_frame(frame)
        name = self.camera(camera).name
        return self._sources[name].read(frame + video.frame_offset(self.layout, name))

    def silhouette_path(self, camera: str | int, frame: int) -> Path:
        return self.silhouette_root / self.camera(camera).name / f"{frame_name(frame)}.png"

    def silhouette(self, camera: str | int, frame: int) -> np.ndarray:
        path = self.silhouette_path(camera, frame)
        if not path.is_file():
            raise InputError(
                f"{path}: silhouette file not found (the silhouettes stage makes it: "
                f"perfcap silhouettes {self.root} --format video --frame {frame})"
            )
        return super().silhouette(camera, frame)

    def has_silhouettes(self) -> bool:
        """Whether the silhouettes stage has written anything yet."""
        return self.silhouette_root.is_dir() and any(self.silhouette_root.iterdir())

    def recording_problems(self) -> list[str]:
        """Every problem of the takes and plates (the calibration fails when opened).

        Each plate must read and match its take's image size; each take must decode its
        last requested frame.
        """
        from perfcap import video

        problems = []
        for camera in self.cameras:
            take = self._sources[camera.name]
            try:
                plate = self.plate(camera.name)
            except InputError as exc:
                problems.append(str(exc))
                continue
            if (plate.width, plate.height) != (take.width, take.height):
                problems.append(
                    f"camera {camera.name}: {plate.path}: background plate is "
                    f"{plate.width}x{plate.height}, the take is {take.width}x{take.height}"
                )
                continue
            try:
                # Plates are short: decode all of it, as the background stage will.
                for _ in plate.frames():
                    pass
            except InputError as exc:
                problems.append(f"camera {camera.name}: {exc}")
            offset = video.frame_offset(self.layout, camera.name)
            if self.frames[-1] + offset >= take.count:
                problems.append(
                    f"camera {camera.name}: {take.path}: frame {self.frames[-1]} is past the "
                    f"take (frames 0-{take.count - offset - 1} after its offset of {offset})"
                )
        return problems


def open_dataset(
    path: str | Path,
    format: str = "native",
    frames: tuple[int, int] | None = None,
    up: str | None = None,
    fps: float | None = None,
    video: dict | None = None,
) -> Dataset:
    """Open a dataset with the reader for its layout.

    Parameters
    ----------
    path : path-like
        Dataset folder.
    format : {'native', 'vlasic', 'video'}
        Layout.
    frames : (first, last), optional
        Inclusive frame sub-range.
    up : str, optional
        Up axis of a ``vlasic`` (default ``+y``) or ``video`` dataset (default ``+z``); a
        native dataset has its own in ``dataset.json``.
    fps : float, optional
        Frame rate of a ``vlasic`` dataset (default 30) or a ``video`` one (default: the
        takes'); native: ``dataset.json``.
    video : dict, optional
        A ``video`` dataset's layout (:class:`perfcap.video.VideoLayout` keys) and
        ``silhouettes``, the folder the silhouettes stage writes.

    Returns
    -------
    Dataset
    """
    if format == "native":
        if up is not None or fps is not None:
            raise InputError(
                f"{path}: a native dataset's up axis and frame rate are in its dataset.json "
                "(up and fps are for the vlasic layout)"
            )
        return NativeDataset(path, frames=frames)
    if format == "vlasic":
        return VlasicDataset(
            path, frames=frames, up="+y" if up is None else up, fps=30.0 if fps is None else fps
        )
    if format == "video":
        from perfcap.video import VideoLayout

        video = video or {}
        return VideoDataset(
            path,
            VideoLayout.from_spec(video),
            silhouettes=video.get("silhouettes"),
            frames=frames,
            fps=fps,
            up="+z" if up is None else up,
        )
    raise InputError(f"unknown dataset format {format!r} (expected one of {', '.join(FORMATS)})")


def list_frames(path: str | Path, format: str = "native", video: dict | None = None) -> list[int]:
    """The frames of a dataset, found cheaply (no image is opened).

    Used when the workflow is parsed, which happens once per job on a cluster.

    Parameters
    ----------
    path : path-like
        Dataset folder.
    format : {'native', 'vlasic', 'video'}
    video : dict, optional
        A ``video`` dataset's layout (see :func:`open_dataset`).

    Returns
    -------
    list of int
    """
    path = Path(path)
    if format == "video":
        from perfcap.video import VideoLayout, list_video_frames

        return list_video_frames(path, VideoLayout.from_spec(video))
    if format == "native":
        meta_path = path / "dataset.json"
        first, last = _frame_range(read_json(meta_path).get("frames"), meta_path)
        return list(range(first, last + 1))
    if format == "vlasic":
        calib = sorted((path / "calibration").glob("Camera*.Pmat.cal"), key=_camera_number)
        if not calib:
            raise InputError(f"{path / 'calibration'}: no Camera*.Pmat.cal files")
        number = _camera_number(calib[0])
        found = sorted(
            int(m.group(2))
            for p in (path / "silhouettes").glob(f"Silhouette{number}_*.png")
            if (m := VlasicDataset._pattern.search(p.name))
        )
        if not found:
            raise InputError(f"{path / 'silhouettes'}: no silhouettes for Camera{number}")
        return list(range(found[0], found[-1] + 1))
    raise InputError(f"unknown dataset format {format!r} (expected one of {', '.join(FORMATS)})")


def calibration_files(
    path: str | Path, format: str = "native", video: dict | None = None
) -> list[Path]:
    """The files a dataset's cameras and frames are read from (no image is opened).

    What every workflow stage reading the dataset depends on.

    Parameters
    ----------
    path : path-like
        Dataset folder.
    format : {'native', 'vlasic', 'video'}
    video : dict, optional
        A ``video`` dataset's layout (see :func:`open_dataset`).

    Returns
    -------
    list of Path
        Native: ``dataset.json`` and ``cameras.json``; vlasic: every
        ``calibration/Camera*.Pmat.cal``, in camera order; video: every camera's
        calibration files.
    """
    root = Path(path)
    if format == "video":
        from perfcap.video import VideoLayout, calibration_paths, camera_names

        layout = VideoLayout.from_spec(video)
        files: list[Path] = []
        for camera in camera_names(root, layout):
            files += [p for p in calibration_paths(root, layout, camera) if p not in files]
        return files
    if format == "native":
        return [root / "dataset.json", root / "cameras.json"]
    if format == "vlasic":
        return sorted((root / "calibration").glob("Camera*.Pmat.cal"), key=_camera_number)
    raise InputError(f"unknown dataset format {format!r} (expected one of {', '.join(FORMATS)})")


def silhouette_files(path: str | Path, format: str, frame: int) -> list[Path]:
    """The silhouette files of one frame that exist, in camera order (no image is opened).

    A missing or unlisted view is left out: naming it is ``perfcap check``'s job.

    Parameters
    ----------
    path : path-like
        Dataset folder.
    format : {'native', 'vlasic'}
    frame : int

    Returns
    -------
    list of Path
    """
    root = Path(path)
    if format == "native":
        entries = read_json(root / "cameras.json").get("cameras")
        names = [str(e["name"]) for e in entries or [] if isinstance(e, dict) and "name" in e]
        files = [root / "silhouettes" / name / f"{frame_name(frame)}.png" for name in names]
    else:
        numbers = [_camera_number(p) for p in calibration_files(root, format)]
        files = [root / "silhouettes" / f"Silhouette{n}_{int(frame):04d}.png" for n in numbers]
    return [f for f in files if f.is_file()]


def read_cameras(path: str | Path) -> list[Camera]:
    """Read and validate ``cameras.json``.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    list of Camera
    """
    path = Path(path)
    data = read_json(path)
    if data.get("units", "m") != "m":
        raise InputError(f"{path}: units must be 'm', got {data.get('units')!r}")
    entries = data.get("cameras")
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{path}: 'cameras' must be a non-empty list")
    cameras = []
    names = set()
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise InputError(f"{path}: camera #{i} is not an object")
        name = str(entry.get("name", f"#{i}"))
        for key in ("name", "width", "height", "K", "R", "t"):
            if key not in entry:
                raise InputError(f"{path}: camera {name}: missing key {key!r}")
        if name in names:
            raise InputError(f"{path}: camera name {name!r} appears twice")
        names.add(name)
        dist = entry.get("dist")
        try:
            check_calibration(
                name, entry["width"], entry["height"], entry["K"], entry["R"], entry["t"], dist
            )
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
        cameras.append(
            Camera(
                name=name,
                width=int(entry["width"]),
                height=int(entry["height"]),
                K=entry["K"],
                R=entry["R"],
                t=entry["t"],
                dist=dist,
            )
        )
    return cameras


def write_cameras(path: str | Path, cameras: list[Camera]) -> None:
    """Write ``cameras.json`` (metres)."""
    write_json(path, {"units": "m", "cameras": [c.to_dict() for c in cameras]})


def read_model(model_dir: str | Path) -> ReferenceModel:
    """Read ``mesh.ply``, ``skeleton.json`` and ``skinning.npz`` of a reference model.

    Joints are matched to the canonical order by name; skinning columns (or
    labels) follow ``skeleton.json``'s order and are reordered accordingly.

    Parameters
    ----------
    model_dir : path-like
        The ``model/`` folder.

    Returns
    -------
    ReferenceModel
    """
    model_dir = Path(model_dir)
    vertices, faces, _ = read_mesh(model_dir / "mesh.ply")
    if len(faces) == 0:
        raise InputError(f"{model_dir / 'mesh.ply'}: mesh has no faces")
    skel_path = model_dir / "skeleton.json"
    order, joints = _read_skeleton(skel_path)
    skin_path = model_dir / "skinning.npz"
    data = load_npz(skin_path)
    weights = None
    if "weights" in data:
        w = data["weights"].astype(np.float64)
        if w.shape != (len(vertices), N_JOINTS):
            raise InputError(
                f"{skin_path}: weights must have shape ({len(vertices)}, {N_JOINTS}), got {w.shape}"
            )
        if not np.all(np.isfinite(w)) or w.min() < 0:
            raise InputError(f"{skin_path}: weights must be finite and non-negative")
        error = np.abs(w.sum(axis=1) - 1.0)
        if error.max() > 1e-3:
            row = int(np.argmax(error))
            raise InputError(
                f"{skin_path}: weight rows must sum to 1 ({int(np.sum(error > 1e-3))} do not; "
                f"row {row} sums to {w[row].sum():.4g})"
            )
        weights = np.empty_like(w)
        weights[:, order] = w
        labels = parts_from_weights(weights)
    elif "labels" in data:
        raw = data["labels"].astype(np.int64)
        if raw.shape != (len(vertices),):
            raise InputError(
                f"{skin_path}: labels must have shape ({len(vertices)},), got {raw.shape}"
            )
        if raw.min() < 0 or raw.max() >= N_JOINTS:
            raise InputError(f"{skin_path}: labels must index the {N_JOINTS} joints")
        labels = order[raw]
        if not np.all(np.isin(labels, PART_JOINTS)):
            raise InputError(f"{skin_path}: labels must name non-leaf joints only")
    else:
        raise InputError(f"{skin_path}: needs an array 'weights' or 'labels'")
    return ReferenceModel(vertices, faces, joints, labels, weights)


def write_model(
    model_dir: str | Path,
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray,
    weights: np.ndarray,
) -> None:
    """Write a reference model in canonical joint order.

    Parameters
    ----------
    model_dir : path-like
        Destination ``model/`` folder.
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    joints : (15, 3) float, metres
    weights : (V, 15) float
        Skinning weights, rows summing to 1.
    """
    from perfcap.io import save_npz

    model_dir = Path(model_dir)
    write_mesh(model_dir / "mesh.ply", vertices, faces)
    skeleton = {
        "joints": [
            {
                "name": JOINT_NAMES[j],
                "parent": None if PARENTS[j] < 0 else JOINT_NAMES[PARENTS[j]],
                "position": [float(x) for x in joints[j]],
            }
            for j in range(N_JOINTS)
        ]
    }
    write_json(model_dir / "skeleton.json", skeleton)
    save_npz(model_dir / "skinning.npz", {"weights": np.asarray(weights, dtype=np.float32)})


def write_dataset_json(
    root: str | Path, name: str, frames: tuple[int, int], fps: float, up: str = "+z", **extra
) -> None:
    """Write ``dataset.json``; ``extra`` keys record how the data was made."""
    meta = {
        "name": name,
        "format_version": FORMAT_VERSION,
        "frames": [int(frames[0]), int(frames[1])],
        "fps": float(fps),
        "up": up,
    }
    meta.update(extra)
    write_json(Path(root) / "dataset.json", meta)


def write_groundtruth_joints(root: str | Path, frames: np.ndarray, joints: np.ndarray) -> None:
    """Write ``groundtruth/joints.npz``: ``frames (F,)`` int, ``joints (F, 15, 3)`` metres."""
    from perfcap.io import save_npz

    save_npz(
        Path(root) / "groundtruth" / "joints.npz",
        {"frames": np.asarray(frames, dtype=np.int64), "joints": np.asarray(joints, np.float32)},
    )


def _read_skeleton(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read skeleton.json; return the canonical index of each listed joint and canonical joints."""
    data = read_json(path)
    entries = data.get("joints")
    if not isinstance(entries, list):
        raise InputError(f"{path}: 'joints' must be a list")
    names = [str(e.get("name")) if isinstance(e, dict) else None for e in entries]
    unknown = [n for n in names if n not in JOINT_NAMES]
    if unknown:
        raise InputError(f"{path}: unknown joint name(s) {', '.join(map(str, unknown))}")
    missing = [n for n in JOINT_NAMES if n not in names]
    if missing:
        raise InputError(f"{path}: missing joint(s) {', '.join(missing)}")
    if len(names) != N_JOINTS:
        raise InputError(f"{path}: expected {N_JOINTS} joints, got {len(names)}")
    order = np.array([JOINT_NAMES.index(n) for n in names], dtype=np.int64)
    joints = np.empty((N_JOINTS, 3))
    for entry, j in zip(entries, order, strict=True):
        expected = None if PARENTS[j] < 0 else JOINT_NAMES[PARENTS[j]]
        if entry.get("parent") != expected:
            raise InputError(
                f"{path}: joint {JOINT_NAMES[j]} has parent {entry.get('parent')!r}, "
                f"expected {expected!r}"
            )
        try:
            position = np.asarray(entry.get("position"), dtype=np.float64)
        except (TypeError, ValueError):
            position = np.full(1, np.nan)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise InputError(f"{path}: joint {JOINT_NAMES[j]} needs a finite 3D position")
        joints[j] = position
    return order, joints


def _frame_range(value: object, where: object) -> tuple[int, int]:
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value)
    ):
        raise InputError(f"{where}: frames must be [first, last] integers, got {value!r}")
    first, last = int(value[0]), int(value[1])
    if first < 0 or last < first:
        raise InputError(f"{where}: frames [first, last] need 0 <= first <= last, got {value!r}")
    return first, last


def _camera_number(path: Path) -> int:
    match = re.search(r"Camera(\d+)", path.name)
    return int(match.group(1)) if match else -1


def _read_matrix(path: Path, shape: tuple[int, int]) -> np.ndarray:
    try:
        values = np.array(path.read_text().split(), dtype=np.float64)
    except (OSError, UnicodeDecodeError):
        raise InputError(f"{path}: unreadable calibration file") from None
    except ValueError:
        raise InputError(f"{path}: calibration file has non-numeric entries") from None
    if values.size != shape[0] * shape[1]:
        raise InputError(
            f"{path}: expected {shape[0] * shape[1]} numbers for a {shape[0]}x{shape[1]} "
            f"matrix, got {values.size}"
        )
    if not np.all(np.isfinite(values)):
        raise InputError(f"{path}: calibration has non-finite values")
    return values.reshape(shape)


#: A PNG file's first 8 bytes, then its IHDR chunk's length and type.
_PNG_HEADER = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR"


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) of an image, read from its header where possible.

    A PNG's size is in its first 24 bytes (decoding a 1600x1200 mask to learn it cost
    every job that opens an 8-view dataset 0.1 s); other formats are decoded.
    """
    import cv2

    with open(path, "rb") as handle:
        head = handle.read(24)
    if len(head) == 24 and head[:16] == _PNG_HEADER:
        width, height = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        if width > 0 and height > 0:
            return width, height
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path}: unreadable image")
    return int(image.shape[1]), int(image.shape[0])
