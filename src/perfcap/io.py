"""File helpers shared by every stage: atomic writes, NPZ without pickle, PLY meshes.

A stage that is killed half-way must not leave a file that looks complete, so
every writer goes through :func:`atomic_output`: the data is written next to the
target and renamed into place only once it is whole.
"""

from __future__ import annotations

import contextlib
import glob
import io
import json
import os
import tempfile
import zipfile
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from perfcap.errors import InputError


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path that is renamed to ``path`` when the block succeeds.

    Parameters
    ----------
    path : path-like
        Final destination; its parent folders are created.
    suffix : str, optional
        Suffix of the temporary file (some writers choose the format by it);
        defaults to the suffix of ``path``.

    Yields
    ------
    Path
        Where to write. Removed if the block raises.

    Notes
    -----
    Temporaries of ``path`` left by an earlier, killed writer are removed first, so
    two processes must not write the same file at once (Snakemake never does).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix, suffix = f".{path.name}.", suffix or path.suffix
    # A writer killed with -9 never reaches its ``finally``: its temporary stays behind.
    # The rerun that writes the same file again clears it, so nothing is left over.
    for stale in path.parent.glob(f"{glob.escape(prefix)}*{glob.escape(suffix)}"):
        stale.unlink(missing_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        # mkstemp makes owner-only files; give results the usual umask-based mode.
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _umask() -> int:
    """The process umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


#: zlib level of compressed NPZ files. Float arrays barely compress: level 1 writes a
#: frame's targets (25,000 points) in half the time of numpy's default 6, 3 % larger.
DEFLATE_LEVEL = 1


def save_npz(
    path: str | os.PathLike, arrays: Mapping[str, np.ndarray], compress: bool = True
) -> None:
    """Write arrays to an NPZ file atomically.

    Parameters
    ----------
    path : path-like
        Destination ``.npz``.
    arrays : mapping of str to array
        Contents; object arrays are refused so the file loads without pickle.
    compress : bool
        Use zip deflate, at level 1 (:data:`DEFLATE_LEVEL`).
    """
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"{path}: array {key!r} has dtype object; NPZ files are pickle-free")
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with atomic_output(path) as tmp, zipfile.ZipFile(tmp, "w", allowZip64=True) as archive:
        for key, value in arrays.items():
            # A fixed date, as numpy's savez: the same arrays give the same bytes.
            entry = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            # Serialised in memory first (a copy of the array): writestr takes the level,
            # where Python 3.11's ZipFile.open takes it only through a private attribute.
            data = io.BytesIO()
            np.lib.format.write_array(data, np.asarray(value), allow_pickle=False)
            archive.writestr(
                entry, data.getbuffer(), compress_type=method, compresslevel=DEFLATE_LEVEL
            )


def load_npz(path: str | os.PathLike, required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read an NPZ file without pickle, checking that required keys exist.

    Parameters
    ----------
    path : path-like
        Source file.
    required : tuple of str
        Keys that must be present.

    Returns
    -------
    dict of str to ndarray
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InputError(f"{path}: not a readable NPZ file ({exc})") from None
    missing = [k for k in required if k not in arrays]
    if missing:
        raise InputError(f"{path}: missing array(s) {', '.join(missing)}")
    return arrays


def read_json(path: str | os.PathLike) -> dict:
    """Read a JSON object, turning a missing or malformed file into an :class:`InputError`.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    dict
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object at the top level")
    return data


def write_json(path: str | os.PathLike, data: object) -> None:
    """Write JSON atomically with stable formatting."""
    with atomic_output(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2) + "\n")


def read_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read a triangle mesh (PLY, OBJ, ...) exactly as stored.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    vertices : (V, 3) float64, metres
    faces : (F, 3) int64
    normals : (V, 3) float64 or None
        Vertex normals when the file stores them.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    own = _read_own_ply(path)
    if own is not None:
        return _checked_mesh(path, *own)
    import trimesh

    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise InputError(f"{path}: not a readable mesh ({type(exc).__name__}: {exc})") from None
    vertices = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    normals = None
    ply = mesh.metadata.get("_ply_raw", {}).get("vertex", {}).get("data") if mesh.metadata else None
    # Binary PLYs give a structured array, ASCII ones a dict of columns.
    columns = ply.dtype.names if isinstance(ply, np.ndarray) else ply
    if columns is not None and all(k in columns for k in ("nx", "ny", "nz")):
        normals = np.column_stack([np.ravel(ply[k]) for k in ("nx", "ny", "nz")]).astype(np.float64)
    return _checked_mesh(path, vertices, faces, normals)


def _checked_mesh(
    path: Path, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The mesh as read, or a one-line error naming the file."""
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{path}: mesh has non-finite vertex coordinates")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"{path}: mesh faces index missing vertices")
    return vertices, faces, normals


def _read_own_ply(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None] | None:
    """Read a PLY in exactly the layout :func:`write_mesh` writes, or None for any other.

    Every stage job reads a hull or fit; this path saves each of them trimesh's import
    (about 0.25 s of a 1 s job). Anything else (ASCII, other properties or elements) goes
    to trimesh.
    """
    with open(path, "rb") as fh:
        head = fh.read(65536)
        end = head.find(b"end_header\n")
        if not head.startswith(b"ply\n") or end < 0:
            return None
        lines = head[:end].decode("ascii", "replace").splitlines()[1:]
        lines = [ln for ln in lines if not ln.startswith("comment ")]
        names = ["x", "y", "z"]
        if len(lines) == 10:  # with normals (7 without)
            names += ["nx", "ny", "nz"]
        expected = [
            "format binary_little_endian 1.0",
            "element vertex *",
            *[f"property float {n}" for n in names],
            "element face *",
            "property list uchar int vertex_indices",
        ]
        if len(lines) != len(expected) or any(
            ln != want and not (want.endswith("*") and ln.startswith(want[:-1]))
            for ln, want in zip(lines, expected, strict=True)
        ):
            return None
        try:
            n_vertices = int(lines[1].split()[2])
            n_faces = int(lines[len(names) + 2].split()[2])
        except (IndexError, ValueError):
            return None
        fh.seek(end + len(b"end_header\n"))
        body = fh.read()
    vsize, fsize = 4 * len(names) * n_vertices, 13 * n_faces
    if len(body) != vsize + fsize:
        raise InputError(
            f"{path}: truncated or padded PLY ({len(body)} data bytes, expected {vsize + fsize})"
        )
    data = np.frombuffer(body, dtype="<f4", count=len(names) * n_vertices)
    data = data.reshape(n_vertices, len(names)).astype(np.float64)
    fdata = np.frombuffer(body, dtype=[("n", "u1"), ("v", "<i4", (3,))], offset=vsize)
    if n_faces and np.any(fdata["n"] != 3):
        return None
    normals = data[:, 3:].copy() if len(names) == 6 else None
    return data[:, :3].copy(), fdata["v"].astype(np.int64), normals


def write_mesh(
    path: str | os.PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray | None = None,
    comments: list[str] | None = None,
) -> None:
    """Write a binary PLY mesh atomically (float32 vertices, optional normals).

    Parameters
    ----------
    path : path-like
        Destination ``.ply``.
    vertices : (V, 3) float, metres
    faces : (F, 3) int
    normals : (V, 3) float, optional
        Unit vertex normals, stored as ``nx ny nz``.
    comments : list of str, optional
        Header ``comment`` lines (ASCII, one line each), read back by
        :func:`read_mesh_comments`.
    """
    comments = list(comments or [])
    for text in comments:
        if "\n" in text or "\r" in text or not text.isascii():
            raise ValueError(f"{path}: a PLY comment must be one line of ASCII, got {text!r}")
    vertices = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    vdata = np.empty(len(vertices), dtype=fields)
    vdata["x"], vdata["y"], vdata["z"] = vertices.T
    if normals is not None:
        n = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
        vdata["nx"], vdata["ny"], vdata["nz"] = n.T
    fdata = np.empty(len(faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    fdata["n"] = 3
    fdata["v"] = faces
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {text}" for text in comments]
    header += [f"element vertex {len(vertices)}"]
    header += [f"property float {name}" for name, _ in fields]
    header += [f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(vdata.tobytes())
        fh.write(fdata.tobytes())


def read_mesh_comments(path: str | os.PathLike) -> list[str]:
    """The ``comment`` lines of a PLY header, in order, without the keyword.

    Parameters
    ----------
    path : path-like
        A PLY file (ASCII or binary).

    Returns
    -------
    list of str
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file not found")
    header = b""
    with open(path, "rb") as fh:
        while b"end_header" not in header:
            block = fh.read(65536)
            if not block:
                raise InputError(f"{path}: not a PLY file (no end_header)")
            header += block
    lines = header.split(b"end_header", 1)[0].decode("ascii", errors="replace").splitlines()
    if not lines or lines[0].strip() != "ply":
        raise InputError(f"{path}: not a PLY file")
    return [line[len("comment ") :] for line in lines if line.startswith("comment ")]
