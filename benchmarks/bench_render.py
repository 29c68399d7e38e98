"""Speed of silhouette rendering: milliseconds per render for body-sized meshes.

Two tables. Silhouettes (``perfcap.render.render_silhouette``): a capsule scaled to a
standing body (1.75 m tall, 0.45 m wide, 0.25 m deep) at 3.5 m is
rendered by a camera whose field of view is the same at every image size, so the body
fills about 80% of the image height. Prints the median over ``--repeats`` renders, with
and without lens distortion. Pictures (``perfcap.plots.render_mesh``, the shaded mesh
of the report's mesh figures): the built-in body at the report's picture sizes, median
over ``--repeats`` renders (the first, which builds caches, apart).

Usage: ``python benchmarks/bench_render.py [--repeats 30]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import trimesh

from perfcap.cameras import Camera
from perfcap.render import render_silhouette

SIZES = ((640, 480), (1024, 768), (1600, 1200))
FACE_COUNTS = {5000: (50, 50), 27000: (116, 116)}
"""Target triangle count -> trimesh capsule ``count`` giving about that many."""


def body_capsule(count: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """A capsule scaled to body size, standing on z = 0 (metres)."""
    mesh = trimesh.creation.capsule(height=1.0, radius=0.5, count=count)
    vertices = mesh.vertices * (0.45, 0.25, 1.75 / 2.0) + (0.0, 0.0, 1.75 / 2.0)
    return vertices, np.asarray(mesh.faces)


def camera(width: int, height: int, distorted: bool) -> Camera:
    """Camera 3.5 m in front of the body (looking along +y), at 1 m height."""
    focal = 0.45 * height * 3.5 / (1.75 / 2.0) / 1.0  # body height ~ 0.8 image height
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0, 0, 1]])
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # x right, z up
    centre = np.array([0.0, -3.5, 0.9])
    dist = np.array([-0.25, 0.08, 0.001, -0.001, 0.0]) if distorted else np.zeros(5)
    return Camera("bench", width, height, K, R, -R @ centre, dist)


def median_ms(cam: Camera, vertices: np.ndarray, faces: np.ndarray, repeats: int) -> float:
    """Median wall time of one render, milliseconds."""
    render_silhouette(cam, vertices, faces)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        render_silhouette(cam, vertices, faces)
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    print(f"{'triangles':>9}  {'image':>9}  {'fg %':>5}  {'ms (no dist)':>12}  {'ms (dist)':>9}")
    for count in FACE_COUNTS.values():
        vertices, faces = body_capsule(count)
        for width, height in SIZES:
            plain = camera(width, height, distorted=False)
            fg = 100.0 * render_silhouette(plain, vertices, faces).mean()
            ms_plain = median_ms(plain, vertices, faces, args.repeats)
            ms_dist = median_ms(camera(width, height, True), vertices, faces, args.repeats)
            print(
                f"{len(faces):>9}  {width:>4}x{height:<4}  {fg:>5.1f}  "
                f"{ms_plain:>12.2f}  {ms_dist:>9.2f}"
            )
    picture_table(min(args.repeats, 10))


def picture_table(repeats: int) -> None:
    """Milliseconds per shaded picture of the built-in body (plots.render_mesh)."""
    from perfcap import plots
    from perfcap.body import load_body

    body = load_body("average", "track")
    view = plots.front_and_side_views(plots.view_basis("+z", body.joints))[0][1]
    limits = (-1.0, 1.0, -0.1, 1.9)
    print(f"\n{'vertices':>9}  {'picture':>9}  {'ms (first)':>10}  {'ms (median)':>11}")
    for size in ((300, 300), (800, 800)):
        times = []
        for _ in range(repeats + 1):
            start = time.perf_counter()
            plots.render_mesh(body.vertices, body.faces, view, limits, size)
            times.append(time.perf_counter() - start)
        print(
            f"{len(body.vertices):>9}  {size[0]:>4}x{size[1]:<4}  {1e3 * times[0]:>10.1f}  "
            f"{1e3 * float(np.median(times[1:])):>11.1f}"
        )


if __name__ == "__main__":
    main()
