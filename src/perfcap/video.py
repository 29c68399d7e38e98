"""Recordings as studios keep them: per camera a take, a background plate and a calibration.

The ``video`` layout (config ``format: video``; docs/conventions.md, "Video layout"):

* ``take``: the recording of one camera, a video file (anything OpenCV's FFmpeg backend
  reads) or a folder of images in name order;
* ``plate``: the empty scene from the same camera, a video, a folder of images or one image;
* ``calibration``: OpenCV FileStorage files (:mod:`perfcap.filestorage`), one per camera,
  or EasyMocap's ``intri.yml`` and ``extri.yml`` in the dataset folder.

Where each lives is a pattern relative to the dataset folder with ``{camera}`` standing for
the camera's name, without an extension for videos (``{camera}/video`` finds
``cam1/video.avi`` or the folder ``cam1/video/``). The cameras are the names that match the
take pattern, or EasyMocap's ``names``. Frame ``f`` of the dataset is frame
``f + frame_offsets[camera]`` of that camera's take (an unsynchronised start).

The reader over these files is :class:`perfcap.dataset.VideoDataset`. Silhouettes are not
part of a recording: the ``silhouettes`` stage writes them to a folder
(``results/<ds>/silhouettes/<camera>/<frame>.png`` in the workflow) that the reader is
given, and every later stage reads them as in any other layout.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from perfcap.errors import InputError
from perfcap.filestorage import EXTENSIONS

VIDEO_EXTENSIONS = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".webm", ".wmv")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
EASYMOCAP_FILES = ("intri.yml", "extri.yml")

#: Cameras farther than this from their mean position (metres) say the units are wrong
#: (studios and labs are tens of metres at most; a millimetre calibration read as metres
#: puts them kilometres apart).
MAX_RIG_RADIUS = 100.0


@dataclass(frozen=True)
class VideoLayout:
    """Where a ``video`` dataset's files are and how to read them.

    Attributes
    ----------
    take, plate : str
        Patterns relative to the dataset folder, ``{camera}`` for the camera's name; a
        video's extension may be left out.
    calibration : str or None
        Pattern of the per-camera FileStorage file; None: EasyMocap's ``intri.yml`` and
        ``extri.yml`` in the dataset folder if present, else the one ``.xml``, ``.yml``
        or ``.yaml`` file next to each take.
    units : {'m', 'cm', 'mm'}
        Units of the calibration's translations.
    frame_offsets : dict of str to int
        Frames to skip at the start of each camera's take (default 0).
    """

    take: str = "{camera}/video"
    plate: str = "{camera}/background"
    calibration: str | None = None
    units: str = "m"
    frame_offsets: dict = field(default_factory=dict)

    @classmethod
    def from_spec(cls, spec: dict | None) -> VideoLayout:
        """The layout from a config entry's keys (absent or None: the defaults)."""
        spec = {k: v for k, v in (spec or {}).items() if v is not None}
        known = {"take", "plate", "calibration", "units", "frame_offsets"}
        return cls(**{k: v for k, v in spec.items() if k in known})


class FrameSource:
    """The frames of one video file or image folder.

    Parameters
    ----------
    path : path-like
        A video file, a folder of images (name order) or a single image (one frame).

    Attributes
    ----------
    count : int
        Frames that can be read.
    width, height : int
        Frame size, pixels.
    fps : float or None
        The video's frame rate (None for images).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.fps = None
        self._capture = None
        if self.path.is_dir():
            self._images = sorted(
                p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS
            )
            if not self._images:
                raise InputError(f"{self.path}: no images ({', '.join(IMAGE_EXTENSIONS)})")
            first = self._imread(self._images[0])
        elif self.path.suffix.lower() in IMAGE_EXTENSIONS:
            if not self.path.is_file():
                raise InputError(f"{self.path}: image not found")
            self._images = [self.path]
            first = self._imread(self.path)
        else:
            self._images = None
            first = self._open_video()
        self.height, self.width = first.shape[:2]

    def _imread(self, path: Path) -> np.ndarray:
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(f"{path}: unreadable image")
        return image

    def _open_video(self) -> np.ndarray:
        if not self.path.is_file():
            raise InputError(f"{self.path}: video not found")
        capture = cv2.VideoCapture(str(self.path))
        ok, first = capture.read() if capture.isOpened() else (False, None)
        if not ok:
            raise InputError(f"{self.path}: unreadable video (OpenCV cannot decode it)")
        fps = capture.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if np.isfinite(fps) and fps > 0 else None
        self._stated = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        capture.release()
        return first

    @functools.cached_property
    def count(self) -> int:
        """Frames that decode (found when first asked: it may mean decoding the video)."""
        if self._images is not None:
            return len(self._images)
        # A container's frame count can overstate what decodes (a truncated last GOP):
        # trust it only if its last frame reads, else count by decoding.
        capture = cv2.VideoCapture(str(self.path))
        try:
            if self._stated > 0:
                capture.set(cv2.CAP_PROP_POS_FRAMES, self._stated - 1)
                if capture.grab():
                    return self._stated
                capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            count = 0
            while capture.grab():
                count += 1
            return count
        finally:
            capture.release()

    def read(self, index: int) -> np.ndarray:
        """Frame ``index`` (0-based) as ``(height, width, 3)`` uint8, BGR."""
        if self._images is not None:
            if not 0 <= index < len(self._images):
                raise InputError(f"{self.path}: no frame {index} (it has {len(self._images)})")
            image = self._imread(self._images[index])
        else:
            capture = cv2.VideoCapture(str(self.path))
            capture.set(cv2.CAP_PROP_POS_FRAMES, index)
            ok, image = capture.read() if index >= 0 else (False, None)
            capture.release()
            if not ok:
                raise InputError(
                    f"{self.path}: frame {index} cannot be decoded (the take has "
                    f"{self.count} frames)"
                )
        if image.shape[:2] != (self.height, self.width):
            raise InputError(
                f"{self.path}: frame {index} is {image.shape[1]}x{image.shape[0]}, the first "
                f"is {self.width}x{self.height}"
            )
        return image

    def frames(self, limit: int | None = None) -> Iterator[np.ndarray]:
        """Every frame in order (at most ``limit``, evenly spread), decoded once."""
        indices = np.arange(self.count)
        if limit is not None and self.count > limit:
            indices = np.unique(np.linspace(0, self.count - 1, limit).round().astype(int))
        if self._images is not None:
            for i in indices:
                image = self._imread(self._images[i])
                if image.shape[:2] != (self.height, self.width):
                    raise InputError(
                        f"{self._images[i]}: image is {image.shape[1]}x{image.shape[0]}, the "
                        f"first is {self.width}x{self.height}"
                    )
                yield image
            return
        wanted = set(indices.tolist())
        capture = cv2.VideoCapture(str(self.path))
        try:
            for i in range(int(indices[-1]) + 1):
                if not capture.grab():
                    raise InputError(f"{self.path}: frame {i} cannot be decoded")
                if i in wanted:
                    yield capture.retrieve()[1]
        finally:
            capture.release()


def _resolve(root: Path, pattern: str, camera: str, what: str) -> Path:
    """The file or folder a pattern names for one camera (a video's extension optional)."""
    base = root / pattern.format(camera=camera)
    if base.exists():
        return base
    found = sorted(
        p for p in base.parent.glob(base.name + ".*") if p.suffix.lower() in VIDEO_EXTENSIONS
    ) + sorted(
        p for p in base.parent.glob(base.name + ".*") if p.suffix.lower() in IMAGE_EXTENSIONS
    )
    if not found:
        raise InputError(f"camera {camera}: {what} {base}[.avi|.mp4|...] not found")
    return found[0]


def _matching_names(root: Path, pattern: str) -> set[str]:
    """The ``{camera}`` values for which ``pattern`` names a file or folder."""
    parts = re.escape(pattern).split(re.escape("{camera}"))
    regex = re.compile("(?P<camera>[^/]+)".join(parts) + r"(\.[A-Za-z0-9]+)?$")
    glob = pattern.replace("{camera}", "*")
    names = set()
    for path in list(root.glob(glob)) + list(root.glob(glob + ".*")):
        match = regex.match(path.relative_to(root).as_posix())
        if match and (path.is_dir() or path.suffix.lower() in VIDEO_EXTENSIONS + IMAGE_EXTENSIONS):
            names.add(match.group("camera"))
    return names


def camera_names(root: str | Path, layout: VideoLayout) -> list[str]:
    """The cameras of a ``video`` dataset, in name order (EasyMocap: its order).

    Names matching the take or the plate pattern: a camera with a plate but no take is
    a camera whose take is missing, named as such when the dataset opens.

    Raises
    ------
    InputError
        No take matches the pattern.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: dataset folder not found")
    if layout.calibration is None and (root / EASYMOCAP_FILES[0]).is_file():
        from perfcap.filestorage import easymocap_names

        return easymocap_names(root / EASYMOCAP_FILES[0])
    if "{camera}" not in layout.take:
        raise InputError(f"take pattern {layout.take!r} has no {{camera}}")
    takes = _matching_names(root, layout.take)
    if not takes:
        raise InputError(f"{root}: no take matches {layout.take!r} (no camera found)")
    plates = _matching_names(root, layout.plate) if "{camera}" in layout.plate else set()
    return sorted(takes | plates)


def take_path(root: str | Path, layout: VideoLayout, camera: str) -> Path:
    """The take of one camera."""
    return _resolve(Path(root), layout.take, camera, "take")


def plate_path(root: str | Path, layout: VideoLayout, camera: str) -> Path:
    """The background plate of one camera."""
    return _resolve(Path(root), layout.plate, camera, "background plate")


def calibration_paths(root: str | Path, layout: VideoLayout, camera: str) -> list[Path]:
    """The calibration file(s) of one camera (EasyMocap: the shared pair)."""
    root = Path(root)
    if layout.calibration is not None:
        return [root / layout.calibration.format(camera=camera)]
    if (root / EASYMOCAP_FILES[0]).is_file():
        return [root / name for name in EASYMOCAP_FILES]
    folder = take_path(root, layout, camera).parent
    found = sorted(p for p in folder.iterdir() if p.suffix.lower() in EXTENSIONS)
    if len(found) != 1:
        listed = ", ".join(p.name for p in found) or "none"
        raise InputError(
            f"camera {camera}: expected one calibration file (.xml, .yml, .yaml) in {folder}, "
            f"found {listed}; set the dataset's calibration pattern"
        )
    return found


def recording_files(root: str | Path, layout: VideoLayout) -> list[Path]:
    """Every take, plate and calibration (what segmentation depends on) that exists.

    An image folder is listed as the folder (thousands of frames per camera would make
    every frame's job depend on every image).
    """
    files: list[Path] = []
    for camera in camera_names(root, layout):
        for find in (take_path, plate_path, calibration_paths):
            try:
                found = find(root, layout, camera)
            except InputError:
                continue  # named by the check
            for path in found if isinstance(found, list) else [found]:
                if path.exists() and path not in files:
                    files.append(path)
    return files


def frame_offset(layout: VideoLayout, camera: str) -> int:
    """Frames to skip at the start of ``camera``'s take (config ``frame_offsets``)."""
    value = layout.frame_offsets.get(camera, 0)
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0:
        raise InputError(f"frame_offsets: camera {camera}: must be an integer >= 0, got {value!r}")
    return int(value)


def list_video_frames(root: str | Path, layout: VideoLayout) -> list[int]:
    """Frames every camera's take holds after its offset: ``0 .. min(count - offset) - 1``."""
    root = Path(root)
    counts = []
    for camera in camera_names(root, layout):
        source = FrameSource(take_path(root, layout, camera))
        counts.append(source.count - frame_offset(layout, camera))
    last = min(counts)
    if last <= 0:
        raise InputError(f"{root}: no frame is in every take after the frame offsets")
    return list(range(last))
