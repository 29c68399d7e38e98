"""Time the model stage and measure its patches on the built-in tracking body.

Usage: ``python benchmarks/bench_model.py [--patches 100 200 400] [--repeats 3] [--sweep]``.
Prints, per patch count and for patches cut at part boundaries or not, the seconds of
model preparation (best of ``--repeats``; :func:`perfcap.model.build_model`, excluding
file I/O), the patch size min/mean/max (vertices), max/min, the coefficient of
variation of the sizes, the part purity (fraction of vertices whose part is their
patch's majority part) and S (patch radius in edges). ``--sweep`` adds counts 50-500 and
the same statistics without the merge/split balancing. Target: under 5 s per build.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from perfcap.body import load_body
from perfcap.model import build_model, patch_cells, patch_joints


def size_stats(vertex_patch: np.ndarray, labels: np.ndarray, n_patches: int) -> dict:
    """Size and purity statistics of a patching.

    Parameters
    ----------
    vertex_patch : (V,) int
    labels : (V,) int
    n_patches : int

    Returns
    -------
    dict
        ``min``, ``mean``, ``max``, ``ratio`` (max/min), ``cv`` and ``purity``.
    """
    sizes = np.bincount(vertex_patch, minlength=n_patches)
    joint, _ = patch_joints(labels, vertex_patch, n_patches)
    return {
        "min": int(sizes.min()),
        "mean": float(sizes.mean()),
        "max": int(sizes.max()),
        "ratio": float(sizes.max() / max(sizes.min(), 1)),
        "cv": float(sizes.std() / sizes.mean()),
        "purity": float(np.mean(labels == joint[vertex_patch])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patches", type=int, nargs="+", default=[100, 200, 400])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--build", default="average")
    parser.add_argument("--sweep", action="store_true", help="also 50-500 and no balancing")
    args = parser.parse_args()
    body = load_body(args.build, "track")
    counts = sorted(set(args.patches) | (set(range(50, 501, 50)) if args.sweep else set()))
    print(f"model: built-in '{args.build}' tracking body, {len(body.vertices)} vertices")
    header = (
        f"{'patches':>7} {'parts':>5} {'balance':>7} {'seconds':>8} {'min':>4} {'mean':>6} "
        f"{'max':>4} {'max/min':>7} {'cv':>5} {'purity':>6} {'S':>5}"
    )
    print(header)
    worst: dict[tuple[bool, bool], float] = {}
    for n in counts:
        for respect in (True, False):
            best = np.inf
            for _ in range(args.repeats):
                start = time.perf_counter()
                model = build_model(
                    body.vertices,
                    body.faces,
                    body.joints,
                    body.labels,
                    body.weights,
                    n_patches=n,
                    respect_parts=respect,
                )
                best = min(best, time.perf_counter() - start)
            rows = [(True, model.vertex_patch, f"{best:8.2f}", f"{model.patch_radius:5.2f}")]
            if args.sweep:
                cell, _ = patch_cells(
                    body.vertices, body.faces, body.labels, n, respect, balance=False
                )
                rows.append((False, cell, f"{'-':>8}", f"{'-':>5}"))
            for balanced, cell, seconds, radius in rows:
                s = size_stats(cell, body.labels, n)
                key = (respect, balanced)
                worst[key] = max(worst.get(key, 0.0), s["ratio"])
                print(
                    f"{n:7d} {'cut' if respect else 'free':>5} {'yes' if balanced else 'no':>7} "
                    f"{seconds} {s['min']:4d} {s['mean']:6.1f} {s['max']:4d} {s['ratio']:7.2f} "
                    f"{s['cv']:5.2f} {s['purity']:6.3f} {radius}"
                )
    for (respect, balanced), ratio in sorted(worst.items()):
        print(
            f"largest max/min, parts {'cut' if respect else 'free'}, "
            f"balancing {'on' if balanced else 'off'}: {ratio:.2f}"
        )


if __name__ == "__main__":
    main()
