"""Figures of the evaluation stage and of the Snakemake report.

Every function takes plain arrays or DataFrames, writes one image atomically (through
:func:`perfcap.io.atomic_output`, so a killed job never leaves a half-written file that
looks complete) and returns its path:

- :func:`plot_error_curves` -- per-frame overlap, joint and surface error (PNG).
- :func:`plot_bone_lengths` -- mean bone length per body part with standard deviation and
  the ground truth (the paper's Figure 6) (PNG).
- :func:`plot_overlay` / :func:`plot_overlays` -- input silhouette against the rendered fit,
  one view or a grid of views (PNG).
- :func:`plot_mesh_and_skeleton` -- the fitted mesh with its skeleton, front and side (PNG).
- :func:`animate_sequence` -- the tracked sequence as a GIF (or MP4 when ffmpeg exists).

Figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg canvas and never
touch ``pyplot``, so nothing depends on (or changes) the global backend and no GUI is ever
opened. Sizes are fixed (no ``bbox_inches="tight"``), so an image's pixel size depends only
on its kind (see :data:`DPI` and the ``*_SIZE_IN`` constants) and reruns give identical files.

Colours come from the Okabe-Ito palette, which stays distinguishable under the common forms
of colour blindness: in overlays, blue is *missed* (observed only) and orange is *extra*
(rendered only); on skeletons and bone bars, blue is the subject's left and vermillion
the subject's right.

Meshes are drawn by a small orthographic painter's-algorithm rasteriser (OpenCV polygon
fills, back to front, flat Lambert shading, 2x supersampled) instead of ``plot_trisurf`` or
a ``PolyCollection``: it draws a 10k-triangle body in well under 0.1 s per view, which keeps
animations of long sequences cheap, and it leaves no seams between triangles.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pandas as pd
from matplotlib import patheffects
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from perfcap.io import atomic_output
from perfcap.skeleton import JOINT_NAMES, N_JOINTS, PARENTS, PART_JOINTS, PART_NAMES

PathLike = str | os.PathLike

DPI = 120
"""Resolution of every PNG, dots per inch."""

ERROR_CURVES_WIDTH_IN = 7.5
"""Width of :func:`plot_error_curves`; its height is :func:`error_curves_height_in`."""
BONE_LENGTHS_SIZE_IN = (7.5, 4.0)
"""Size of :func:`plot_bone_lengths`, inches."""
OVERLAY_SIZE_IN = (5.0, 6.0)
"""Size of :func:`plot_overlay`, inches."""
OVERLAY_PANEL_IN = (2.4, 3.0)
"""Size of one view in :func:`plot_overlays`; the figure adds a title and legend band."""
MESH_SIZE_IN = (7.5, 5.5)
"""Size of :func:`plot_mesh_and_skeleton`, inches."""
ANIMATION_SIZE_IN = (6.4, 4.0)
"""Size of a picture of :func:`animate_sequence`, inches (small, to keep GIFs small)."""
ANIMATION_DPI = 80
ANIMATION_MAX_FRAMES = 60
"""Default largest number of pictures in an animation (about 1-2 MB as GIF)."""

# Okabe-Ito colours (Okabe & Ito 2008, "Color universal design").
BLUE = "#0072B2"
ORANGE = "#E69F00"
VERMILLION = "#D55E00"
GREEN = "#009E73"
PURPLE = "#CC79A7"
GREY = "#8C8C8C"
DARK = "#333333"
FAIL_RED = "#D7191C"

LEFT_COLOUR = BLUE
RIGHT_COLOUR = VERMILLION
CENTRE_COLOUR = DARK

OVERLAY_COLOURS: dict[str, tuple[int, int, int]] = {
    "background": (255, 255, 255),
    "agree": (170, 170, 170),
    "missed": (0, 114, 178),  # observed only: BLUE
    "extra": (230, 159, 0),  # rendered only: ORANGE
}
"""RGB of the four overlay classes (see :func:`overlay_image`)."""

MESH_COLOUR = np.array([0.80, 0.82, 0.86])
"""Base albedo of the mesh: a light cool grey that lets the skeleton colours stand out."""

OVERLAP_REFERENCE_PCT = 6.0
"""The paper's silhouette overlap error bound (docs/conventions.md, "Reference figures")."""
CORRECT_POSE_MM = 80.0
"""Mean joint error below which a pose counts as correct (docs/conventions.md,
"Reference figures")."""

STYLE: dict[str, object] = {
    "font.family": "DejaVu Sans",
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.titleweight": "bold",
    "axes.labelsize": 9,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "axes.axisbelow": True,
    "axes.edgecolor": "#555555",
    "grid.color": "#E3E3E3",
    "grid.linewidth": 0.7,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "xtick.color": "#444444",
    "ytick.color": "#444444",
    "legend.fontsize": 8,
    "legend.frameon": False,
    "lines.linewidth": 1.6,
    "figure.facecolor": "white",
    "savefig.facecolor": "white",
    "figure.titlesize": 11,
    "figure.titleweight": "bold",
}
"""Matplotlib rc settings shared by every figure."""

OK_STATUSES = ("ok", "reference")
"""Fit statuses that are not marked as failures in :func:`plot_error_curves`."""

_BONE_COLUMN = re.compile(r"^bone_(?P<part>.+)_cm$")


# ---------------------------------------------------------------------------------------
# Shared helpers
# ---------------------------------------------------------------------------------------


@contextlib.contextmanager
def _figure(size_in: tuple[float, float], dpi: float = DPI, **kwargs) -> Iterator[Figure]:
    """A styled Agg figure (the style must be active while artists are created)."""
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=size_in, dpi=dpi, **kwargs)
        FigureCanvasAgg(fig)
        yield fig


def _save_png(fig: Figure, path: PathLike) -> Path:
    """Write ``fig`` as PNG atomically and return the final path."""
    path = Path(path)
    with atomic_output(path, suffix=".png") as tmp:
        # No metadata beyond the software name, so identical figures give identical bytes.
        fig.savefig(tmp, format="png", dpi=fig.dpi, metadata={"Software": None})
    return path


def _side(name: str) -> str:
    """``left``, ``right`` or ``centre`` from a joint or part name's ``_l`` / ``_r`` suffix."""
    if name.endswith("_l"):
        return "left"
    if name.endswith("_r"):
        return "right"
    return "centre"


_SIDE_COLOUR = {"left": LEFT_COLOUR, "right": RIGHT_COLOUR, "centre": CENTRE_COLOUR}


def _pretty_part(name: str) -> str:
    """``upper_arm_l`` -> ``upper arm\\nleft`` for a compact two-line tick label."""
    side = _side(name)
    base = name[:-2] if side != "centre" else name
    base = base.replace("_", " ")
    return f"{base}\n{side}" if side != "centre" else base


def _finite(values: np.ndarray) -> bool:
    return bool(np.any(np.isfinite(values)))


# ---------------------------------------------------------------------------------------
# 1. Error curves
# ---------------------------------------------------------------------------------------


def error_curves_height_in(n_panels: int) -> float:
    """Height in inches of :func:`plot_error_curves` with ``n_panels`` metric panels.

    Parameters
    ----------
    n_panels : int
        Number of metric panels (0 gives the size of the "nothing to plot" figure).

    Returns
    -------
    float
    """
    return 0.9 + 2.1 * max(1, n_panels)


def _numeric(metrics: pd.DataFrame, column: str) -> np.ndarray | None:
    """A column as float, or None when it is absent or holds no finite value."""
    if column not in metrics.columns:
        return None
    values = pd.to_numeric(metrics[column], errors="coerce").to_numpy(dtype=np.float64)
    return values if _finite(values) else None


def plot_error_curves(metrics: pd.DataFrame, path: PathLike, title: str | None = None) -> Path:
    """Per-frame error curves, one panel per metric present, sharing the frame axis.

    Panels (each only when its column holds at least one finite value):
    silhouette overlap error ``overlap_pct`` (%, mean over views, with the views'
    ``overlap_<camera>`` columns as thin grey lines when present); joint error ``joint_mm``
    (mm); surface error ``surface_mm`` (mean) and ``surface_p95_mm`` (95th percentile, mm).
    Frames whose ``status`` is not ``ok`` or ``reference`` are marked with a red cross on
    every panel (at the bottom of a panel where the value is missing). Dotted lines show
    the paper's 6 % overlap bound and the 80 mm correct-pose threshold when they fall
    within reach of the data.

    Parameters
    ----------
    metrics : DataFrame
        One row per frame with a ``frame`` column (the table of ``eval/metrics.csv``);
        rows may come in any order.
    path : path-like
        Destination PNG.
    title : str, optional
        Figure title; default "Per-frame error".

    Returns
    -------
    Path
        ``path``. The image is :data:`ERROR_CURVES_WIDTH_IN` by
        :func:`error_curves_height_in` inches at :data:`DPI`.

    Raises
    ------
    ValueError
        If ``metrics`` has no ``frame`` column.
    """
    if "frame" not in metrics.columns:
        raise ValueError(
            f"plot_error_curves: metrics needs a 'frame' column, got {list(metrics.columns)}"
        )
    table = metrics.sort_values("frame").reset_index(drop=True)
    frames = pd.to_numeric(table["frame"], errors="coerce").to_numpy(dtype=np.float64)

    overlap = _numeric(table, "overlap_pct")
    views = {
        c[len("overlap_") :]: v
        for c in table.columns
        if c.startswith("overlap_") and c != "overlap_pct"
        for v in [_numeric(table, c)]
        if v is not None
    }
    joint = _numeric(table, "joint_mm")
    surface = _numeric(table, "surface_mm")
    surface_p95 = _numeric(table, "surface_p95_mm")

    panels: list[dict] = []
    if overlap is not None:
        panels.append(
            {
                "ylabel": "overlap error (%)",
                "title": "Silhouette overlap error (|rendered XOR observed| / |observed|)",
                "unit": "%",
                "series": [("mean over views", overlap, BLUE, "-")],
                "views": views,
                "reference": (
                    OVERLAP_REFERENCE_PCT,
                    "paper's bound: 6 %",
                    "all frames < 6 % (paper's bound)",
                ),
            }
        )
    if joint is not None:
        panels.append(
            {
                "ylabel": "joint error (mm)",
                "title": "Mean joint error (14 joints, pelvis excluded)",
                "unit": "mm",
                "series": [("joint error", joint, VERMILLION, "-")],
                "reference": (
                    CORRECT_POSE_MM,
                    "correct pose: < 80 mm",
                    "all frames < 80 mm (correct pose)",
                ),
            }
        )
    if surface is not None or surface_p95 is not None:
        series = []
        if surface is not None:
            series.append(("mean", surface, GREEN, "-"))
        if surface_p95 is not None:
            series.append(("95th percentile", surface_p95, PURPLE, "--"))
        panels.append(
            {
                "ylabel": "surface error (mm)",
                "unit": "mm",
                "title": "Distance from fitted vertices to the true surface",
                "series": series,
            }
        )

    bad = np.zeros(len(table), dtype=bool)
    bad_labels: list[str] = []
    if "status" in table.columns:
        status = table["status"].astype(str).str.strip()
        bad = ~status.isin(OK_STATUSES).to_numpy() & table["status"].notna().to_numpy()
        bad_labels = sorted(set(status[bad]))

    size = (ERROR_CURVES_WIDTH_IN, error_curves_height_in(len(panels)))
    with _figure(size, layout="constrained") as fig:
        fig.suptitle(title or "Per-frame error")
        if not panels:
            ax = fig.add_subplot()
            ax.set_axis_off()
            ax.text(
                0.5,
                0.5,
                "no per-frame error metrics to plot\n"
                "(no overlap_pct, joint_mm, surface_mm or surface_p95_mm values)",
                ha="center",
                va="center",
                color=GREY,
                transform=ax.transAxes,
            )
            return _save_png(fig, path)
        axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
        few = len(frames) <= 60
        for ax, panel in zip(axes, panels, strict=True):
            _error_panel(ax, frames, panel, bad, bad_labels, few)
        axes[-1].set_xlabel("frame")
        axes[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
        if len(frames) == 1 or np.nanmin(frames) == np.nanmax(frames):
            axes[-1].set_xlim(np.nanmin(frames) - 1, np.nanmax(frames) + 1)
        return _save_png(fig, path)


def _error_panel(
    ax, frames: np.ndarray, panel: dict, bad: np.ndarray, bad_labels: list[str], few: bool
) -> None:
    """One metric panel of :func:`plot_error_curves`."""
    ymax = 0.0
    views: dict[str, np.ndarray] = panel.get("views", {})
    for i, values in enumerate(views.values()):
        ax.plot(
            frames,
            values,
            color="#CCCCCC",
            lw=0.7,
            zorder=1,
            label=f"per view ({len(views)})" if i == 0 else None,
        )
        ymax = max(ymax, float(np.nanmax(values)))
    first = None
    for label, values, colour, style in panel["series"]:
        mean = float(np.nanmean(values))
        ax.plot(
            frames,
            values,
            color=colour,
            ls=style,
            marker="o" if few else None,
            ms=3,
            zorder=3,
            label=f"{label} (sequence mean {mean:.1f} {panel['unit']})",
        )
        ymax = max(ymax, float(np.nanmax(values)))
        first = values if first is None else first
    reference = panel.get("reference")
    # A reference line far above the data would squash the curves into the bottom of the
    # panel; it is drawn only when it is within reach (the legend still states it).
    if reference is not None and reference[0] <= 1.6 * max(ymax, 1e-9):
        ax.axhline(reference[0], color=GREY, ls=":", lw=1.2, zorder=2, label=reference[1])
        ymax = max(ymax, reference[0])
    elif reference is not None and np.all(np.nan_to_num(first, nan=0.0) < reference[0]):
        ax.plot([], [], " ", label=reference[2])
    if np.any(bad) and first is not None:
        y = np.where(np.isfinite(first[bad]), first[bad], 0.0)
        ax.scatter(
            frames[bad],
            y,
            marker="x",
            s=40,
            color=FAIL_RED,
            linewidths=1.8,
            zorder=4,
            clip_on=False,
            label="status: " + ", ".join(bad_labels),
        )
    ax.set_ylim(0.0, 1.12 * ymax if ymax > 0 else 1.0)
    ax.set_ylabel(panel["ylabel"])
    ax.set_title(panel["title"], loc="left", fontsize=9)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), borderaxespad=0.3)


# ---------------------------------------------------------------------------------------
# 2. Bone lengths
# ---------------------------------------------------------------------------------------


def bone_lengths_by_name(joints: np.ndarray) -> dict[str, np.ndarray]:
    """Bone length of every part over frames, keyed by part name.

    A named wrapper of :func:`perfcap.evaluate.bone_lengths_by_part`, ready for
    :func:`plot_bone_lengths` (use it on the ground-truth joints too and take the means).

    Parameters
    ----------
    joints : (F, 15, 3) float, metres

    Returns
    -------
    dict of str to (F,) float, metres
        In canonical part order.
    """
    from perfcap.evaluate import bone_lengths_by_part

    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"joints must have shape (F, {N_JOINTS}, 3), got {joints.shape}")
    return {PART_NAMES[p]: v for p, v in bone_lengths_by_part(joints).items()}


def _part_key(key: object) -> str:
    """A part given by name or by its joint index, as its name."""
    if isinstance(key, (int, np.integer)):
        if int(key) not in PART_NAMES:
            raise ValueError(f"{key} is not a part index; parts are {sorted(PART_NAMES)}")
        return PART_NAMES[int(key)]
    return str(key)


def _lengths_table(
    lengths: Mapping[object, np.ndarray] | pd.DataFrame,
) -> dict[str, np.ndarray]:
    """Normalise the inputs of :func:`plot_bone_lengths` to part name -> metres."""
    if isinstance(lengths, pd.DataFrame):
        bone_columns = [c for c in lengths.columns if _BONE_COLUMN.match(str(c))]
        if bone_columns:
            # The evaluate stage's metrics table: ``bone_<part>_cm`` columns in centimetres.
            out = {
                _BONE_COLUMN.match(str(c))["part"]: pd.to_numeric(
                    lengths[c], errors="coerce"
                ).to_numpy(dtype=np.float64)
                / 100.0
                for c in bone_columns
            }
        else:
            out = {
                _part_key(c): pd.to_numeric(lengths[c], errors="coerce").to_numpy(np.float64)
                for c in lengths.columns
                if str(c) != "frame"
            }
    else:
        out = {
            _part_key(k): np.atleast_1d(np.asarray(v, dtype=np.float64)) for k, v in lengths.items()
        }
    for name, values in out.items():
        if values.ndim != 1:
            raise ValueError(f"bone lengths of {name!r} must be one value per frame (F,)")
    # Canonical parts first, in the skeleton's order; anything else after, as given.
    canonical = [PART_NAMES[p] for p in PART_JOINTS if PART_NAMES[p] in out]
    return {n: out[n] for n in canonical + [n for n in out if n not in canonical]}


def _paired_order(names: list[str]) -> list[str]:
    """Left and right of the same part side by side (``upper_arm_l, upper_arm_r, ...``)."""
    order: list[str] = []
    for name in names:
        if name in order:
            continue
        order.append(name)
        side = _side(name)
        if side != "centre":
            twin = name[:-1] + ("r" if side == "left" else "l")
            if twin in names and twin not in order:
                order.append(twin)
    return order


def plot_bone_lengths(
    lengths: Mapping[object, np.ndarray] | pd.DataFrame,
    path: PathLike,
    truth: Mapping[object, float] | None = None,
    title: str | None = None,
) -> Path:
    """Mean bone length per body part with its standard deviation over the sequence.

    The paper's Figure 6: bars are the mean over frames (cm), error bars one standard
    deviation (its value is printed above each bar, as it is often too small to see); black
    diamonds are the ground-truth length.
    Left and right parts sit side by side, coloured like the skeleton plots.

    Parameters
    ----------
    lengths : dict of str or int to (F,) float metres, or DataFrame
        Bone length per frame of each part, keyed by part name (``PART_NAMES`` values) or
        part index (as from :func:`perfcap.evaluate.bone_lengths_by_part`). A DataFrame
        has one column per part in metres (a ``frame`` column is ignored), or is the
        evaluate stage's metrics table, whose ``bone_<part>_cm`` columns are in cm.
        NaN values (frames without a fit) are ignored.
    path : path-like
        Destination PNG.
    truth : dict of str or int to float metres, optional
        Ground-truth length of each part.
    title : str, optional

    Returns
    -------
    Path
        ``path``; the image is :data:`BONE_LENGTHS_SIZE_IN` at :data:`DPI`.

    Raises
    ------
    ValueError
        If no part has a finite length.
    """
    table = _lengths_table(lengths)
    table = {k: v for k, v in table.items() if _finite(v)}
    if not table:
        raise ValueError("plot_bone_lengths: no part has a finite bone length")
    truth_cm = {_part_key(k): 100.0 * float(v) for k, v in (truth or {}).items()}
    names = _paired_order(list(table))
    mean = np.array([np.nanmean(table[n]) for n in names]) * 100.0
    std = np.array([np.nanstd(table[n]) for n in names]) * 100.0
    n_frames = max(int(np.count_nonzero(np.isfinite(table[n]))) for n in names)
    # Centre bars in a mid grey: the skeleton's dark grey would dominate a bar chart.
    bar_colour = {**_SIDE_COLOUR, "centre": "#7A7A7A"}
    colours = [bar_colour[_side(n)] for n in names]
    x = np.arange(len(names))

    with _figure(BONE_LENGTHS_SIZE_IN, layout="constrained") as fig:
        ax = fig.add_subplot()
        ax.grid(axis="x", visible=False)
        ax.bar(x, mean, width=0.7, color=colours, alpha=0.85, zorder=2)
        ax.errorbar(
            x, mean, yerr=std, fmt="none", ecolor="black", elinewidth=1.2, capsize=4, zorder=3
        )
        top = mean + std
        known = [(i, truth_cm[n]) for i, n in enumerate(names) if n in truth_cm]
        for i, t in known:
            top[i] = max(top[i], t)
        for xi, yi, si in zip(x, top, std, strict=True):
            ax.annotate(
                f"±{si:.2f} cm",
                (xi, yi),
                xytext=(0, 3),
                textcoords="offset points",
                ha="center",
                va="bottom",
                fontsize=7,
                color="#444444",
            )
        handles = [
            Patch(color=bar_colour[s], alpha=0.85, label=s)
            for s in ("centre", "left", "right")
            if s in {_side(n) for n in names}
        ]
        if known:
            ax.scatter(
                [i for i, _ in known],
                [t for _, t in known],
                marker="D",
                s=30,
                color="black",
                edgecolors="white",
                linewidths=0.8,
                zorder=4,
            )
            handles.append(
                Line2D([], [], marker="D", ls="none", color="black", label="ground truth")
            )
        ax.set_xticks(x, [_pretty_part(n) for n in names])
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.set_ylim(0.0, 1.25 * float(np.max(top)))  # headroom for the legend
        ax.set_ylabel("bone length (cm)")
        ax.set_title(
            title
            or f"Bone length per body part: mean ± s.d. over {n_frames} "
            f"frame{'s' * (n_frames != 1)}"
        )
        ax.legend(handles=handles, loc="upper right", ncols=len(handles))
        return _save_png(fig, path)


# ---------------------------------------------------------------------------------------
# 3. Silhouette overlays
# ---------------------------------------------------------------------------------------


def _check_masks(observed: np.ndarray, rendered: np.ndarray, where: str):
    observed = np.asarray(observed)
    rendered = np.asarray(rendered)
    if observed.ndim != 2 or rendered.ndim != 2:
        raise ValueError(
            f"{where}: masks must be 2-D (H, W), got observed {observed.shape} "
            f"and rendered {rendered.shape}"
        )
    if observed.shape != rendered.shape:
        raise ValueError(
            f"{where}: observed mask {observed.shape} and rendered mask {rendered.shape} "
            "differ in shape"
        )
    return observed.astype(bool), rendered.astype(bool)


def overlay_image(observed: np.ndarray, rendered: np.ndarray) -> np.ndarray:
    """Colour-code the agreement of two masks.

    Parameters
    ----------
    observed, rendered : (H, W) bool
        Input silhouette and the fit rendered into the same view.

    Returns
    -------
    (H, W, 3) uint8
        :data:`OVERLAY_COLOURS`: ``agree`` where both are set, ``missed`` where only the
        observed silhouette is, ``extra`` where only the rendering is, else ``background``.

    Raises
    ------
    ValueError
        If the masks are not 2-D or differ in shape.
    """
    observed, rendered = _check_masks(observed, rendered, "overlay_image")
    image = np.empty(observed.shape + (3,), dtype=np.uint8)
    image[:] = OVERLAY_COLOURS["background"]
    image[observed & rendered] = OVERLAY_COLOURS["agree"]
    image[observed & ~rendered] = OVERLAY_COLOURS["missed"]
    image[rendered & ~observed] = OVERLAY_COLOURS["extra"]
    return image


def crop_box(
    mask: np.ndarray, margin: float = 0.08, min_margin: int = 8
) -> tuple[int, int, int, int]:
    """Bounding box of a mask, grown by a margin and clipped to the image.

    Parameters
    ----------
    mask : (H, W) bool
    margin : float
        Fraction of the box's larger side added on every side.
    min_margin : int
        At least this many pixels on every side.

    Returns
    -------
    (v0, v1, u0, u1) : int
        Rows ``v0:v1`` and columns ``u0:u1`` (end exclusive); the whole image when the
        mask is empty.
    """
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    h, w = mask.shape
    if len(rows) == 0:
        return 0, h, 0, w
    r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    pad = max(min_margin, int(round(margin * max(r1 - r0, c1 - c0))))
    return max(0, r0 - pad), min(h, r1 + pad), max(0, c0 - pad), min(w, c1 + pad)


def _grow(lo: float, hi: float, length: float, limit: int) -> tuple[float, float]:
    """Widen ``[lo, hi)`` to ``length`` about its centre, kept inside ``[0, limit)`` if it fits."""
    length = max(length, hi - lo)
    start = (lo + hi) / 2 - length / 2
    if length <= limit:
        start = min(max(start, 0.0), limit - length)
    return start, start + length


_OVERLAY_LABELS = {
    "agree": "both",
    "missed": "missed (observed only)",
    "extra": "extra (rendered only)",
}


def _overlay_handles(observed: np.ndarray | None = None, rendered: np.ndarray | None = None):
    """Legend patches of the overlay classes, with pixel counts when masks are given."""
    handles = []
    for key, label in _OVERLAY_LABELS.items():
        if observed is not None and rendered is not None:
            inside = {
                "agree": observed & rendered,
                "missed": observed & ~rendered,
                "extra": rendered & ~observed,
            }[key]
            label = f"{label}: {np.count_nonzero(inside):,} px"
        handles.append(
            Patch(
                facecolor=np.array(OVERLAY_COLOURS[key]) / 255.0,
                edgecolor="#666666",
                linewidth=0.5,
                label=label,
            )
        )
    return handles


def _overlap_pct(observed: np.ndarray, rendered: np.ndarray) -> float:
    from perfcap.render import overlap_error

    return overlap_error(rendered, observed)


def _draw_overlay(ax, observed: np.ndarray, rendered: np.ndarray, ticks: bool) -> None:
    """Draw the cropped overlay into ``ax`` in pixel coordinates of the full image."""
    v0, v1, u0, u1 = crop_box(observed | rendered)
    # Grow the box to the axes' shape, so every panel is filled at the same scale on both
    # axes; beyond the image edge the axes show a pale grey (no pixels there).
    bbox = ax.get_position()
    fig_w, fig_h = ax.figure.get_size_inches() * ax.figure.dpi
    axes_w, axes_h = bbox.width * fig_w, bbox.height * fig_h
    h, w = observed.shape
    span = max((u1 - u0) / axes_w, (v1 - v0) / axes_h)  # image pixels per screen pixel
    lo_u, hi_u = _grow(u0, u1, span * axes_w, w)
    lo_v, hi_v = _grow(v0, v1, span * axes_h, h)
    u0, u1 = max(0, math.floor(lo_u)), min(w, math.ceil(hi_u))
    v0, v1 = max(0, math.floor(lo_v)), min(h, math.ceil(hi_v))
    image = overlay_image(observed[v0:v1, u0:u1], rendered[v0:v1, u0:u1])
    # Pixel centres sit at integer (u, v) (docs/conventions.md, "Conventions"), so
    # pixel u spans u +- 0.5.
    extent = (u0 - 0.5, u1 - 0.5, v1 - 0.5, v0 - 0.5)
    # Enlarged crops stay crisp (nearest); shrunk ones are filtered so thin slivers of
    # disagreement do not vanish or alias.
    shrink = span > 1.0
    ax.set_facecolor("#EFEFEF")
    ax.imshow(
        image,
        extent=extent,
        interpolation="antialiased" if shrink else "nearest",
        origin="upper",
    )
    ax.set_xlim(lo_u - 0.5, hi_u - 0.5)
    ax.set_ylim(hi_v - 0.5, lo_v - 0.5)
    ax.grid(False)
    for spine in ax.spines.values():
        spine.set_visible(True)
        spine.set_color("#999999")
    if ticks:
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        ax.xaxis.set_major_locator(MaxNLocator(5, integer=True))
        ax.yaxis.set_major_locator(MaxNLocator(6, integer=True))
    else:
        ax.set_xticks([])
        ax.set_yticks([])


def _error_text(observed: np.ndarray, rendered: np.ndarray) -> str:
    error = _overlap_pct(observed, rendered)
    if math.isnan(error):
        return "overlap error n/a (empty silhouette)"
    return f"overlap error {error:.1f} %"


def plot_overlay(
    observed: np.ndarray, rendered: np.ndarray, path: PathLike, title: str | None = None
) -> Path:
    """The input silhouette against the rendered fit in one view.

    Pixels set in both masks are grey, in neither white, observed only (*missed* by the
    fit) blue and rendered only (*extra*) orange (:data:`OVERLAY_COLOURS`). The picture is
    cropped to the union's bounding box with a margin; axes are in image pixels (u right,
    v down). The subtitle gives the view's overlap error
    (``|rendered XOR observed| / |observed|``).

    Parameters
    ----------
    observed : (H, W) bool
        Input silhouette.
    rendered : (H, W) bool
        Fit rendered into the same camera (:func:`perfcap.render.render_silhouette`).
    path : path-like
        Destination PNG.
    title : str, optional
        E.g. ``"demo, frame 12, cam03"``.

    Returns
    -------
    Path
        ``path``; the image is :data:`OVERLAY_SIZE_IN` at :data:`DPI`.

    Raises
    ------
    ValueError
        If the masks are not 2-D or differ in shape.
    """
    observed, rendered = _check_masks(observed, rendered, "plot_overlay")
    with _figure(OVERLAY_SIZE_IN) as fig:
        ax = fig.add_axes((0.15, 0.19, 0.8, 0.7))
        _draw_overlay(ax, observed, rendered, ticks=True)
        fig.suptitle(title or "Silhouette overlay", y=0.975)
        fig.text(0.5, 0.915, _error_text(observed, rendered), ha="center", fontsize=9)
        fig.legend(
            handles=_overlay_handles(observed, rendered),
            loc="lower center",
            bbox_to_anchor=(0.5, 0.0),
            ncols=1,
        )
        return _save_png(fig, path)


def overlays_size_in(n_views: int, columns: int = 4) -> tuple[float, float]:
    """Size in inches of :func:`plot_overlays` with ``n_views`` views.

    Parameters
    ----------
    n_views : int
    columns : int

    Returns
    -------
    (width, height) : float
    """
    cols = max(1, min(columns, n_views))
    rows = max(1, math.ceil(n_views / cols))
    return OVERLAY_PANEL_IN[0] * cols, OVERLAY_PANEL_IN[1] * rows + 1.1


def plot_overlays(
    observed: Sequence[np.ndarray | None],
    rendered: Sequence[np.ndarray | None],
    path: PathLike,
    names: Sequence[str] | None = None,
    title: str | None = None,
    columns: int = 4,
) -> Path:
    """Overlays of several views of one frame in a grid (see :func:`plot_overlay`).

    Each view is cropped to its own union box and titled with its name and overlap error;
    a view whose silhouette is missing (``None``) shows "no silhouette".

    Parameters
    ----------
    observed, rendered : sequence of (H_i, W_i) bool or None
        Per view; the two masks of a view must have the same shape.
    path : path-like
        Destination PNG.
    names : sequence of str, optional
        View names (default ``view 0``, ``view 1``, ...).
    title : str, optional
    columns : int
        Views per row.

    Returns
    -------
    Path
        ``path``; the image is :func:`overlays_size_in` at :data:`DPI`.

    Raises
    ------
    ValueError
        If the sequences differ in length, are empty, or a view's masks differ in shape.
    """
    if len(observed) != len(rendered) or not len(observed):
        raise ValueError(
            f"plot_overlays: need as many rendered masks as observed ones (at least one), "
            f"got {len(observed)} and {len(rendered)}"
        )
    names = list(names) if names is not None else [f"view {i}" for i in range(len(observed))]
    if len(names) != len(observed):
        raise ValueError(f"plot_overlays: {len(names)} names for {len(observed)} views")
    pairs = []
    for name, obs, ren in zip(names, observed, rendered, strict=True):
        pairs.append(
            None if obs is None or ren is None else _check_masks(obs, ren, f"plot_overlays {name}")
        )
    cols = max(1, min(columns, len(pairs)))
    rows = math.ceil(len(pairs) / cols)
    width, height = overlays_size_in(len(pairs), columns)
    top_band, bottom_band = 0.5 / height, 0.6 / height
    cell_w, cell_h = 1.0 / cols, (1.0 - top_band - bottom_band) / rows
    with _figure((width, height)) as fig:
        for i, (name, pair) in enumerate(zip(names, pairs, strict=True)):
            r, c = divmod(i, cols)
            rect = (
                c * cell_w + 0.04 * cell_w,
                1.0 - top_band - (r + 1) * cell_h + 0.03 * cell_h,
                0.92 * cell_w,
                0.85 * cell_h,
            )
            ax = fig.add_axes(rect)
            if pair is None:
                ax.set_axis_off()
                ax.text(0.5, 0.5, "no silhouette", ha="center", va="center", color=GREY)
                ax.set_title(name, fontsize=9)
                continue
            obs, ren = pair
            _draw_overlay(ax, obs, ren, ticks=False)
            error = _overlap_pct(obs, ren)
            ax.set_title(f"{name}: {'n/a' if math.isnan(error) else f'{error:.1f} %'}", fontsize=9)
        fig.suptitle(title or "Silhouette overlays", y=1.0 - 0.15 / height, va="top")
        handles = _overlay_handles()
        fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, 0.0), ncols=3)
        return _save_png(fig, path)


def outlined_image(image: np.ndarray, mask: np.ndarray, thickness: int = 2) -> np.ndarray:
    """A camera image with a silhouette's contours drawn on it.

    Parameters
    ----------
    image : (H, W, 3) uint8
        BGR, as OpenCV reads it.
    mask : (H, W) bool
    thickness : int, pixels

    Returns
    -------
    (H, W, 3) uint8
        RGB, for matplotlib.
    """
    import cv2

    if image.shape[:2] != mask.shape:
        raise ValueError(f"outlined_image: image {image.shape[:2]} and mask {mask.shape} differ")
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    rgb = np.ascontiguousarray(image[..., ::-1])
    cv2.drawContours(rgb, contours, -1, (40, 220, 60), thickness)
    return rgb


def plot_silhouettes(
    images: Sequence[np.ndarray],
    masks: Sequence[np.ndarray],
    path: PathLike,
    names: Sequence[str],
    notes: Sequence[str] | None = None,
    title: str | None = None,
    columns: int = 4,
) -> Path:
    """Every view of one frame with its silhouette outlined, in a grid.

    Parameters
    ----------
    images : sequence of (H_i, W_i, 3) uint8
        BGR camera images.
    masks : sequence of (H_i, W_i) bool
    path : path-like
        Destination PNG.
    names : sequence of str
        View names (panel titles).
    notes : sequence of str, optional
        A second title line per view.
    title : str, optional
    columns : int

    Returns
    -------
    Path
    """
    if not len(images) or len(images) != len(masks) or len(names) != len(images):
        raise ValueError(
            f"plot_silhouettes: {len(images)} images, {len(masks)} masks, {len(names)} names"
        )
    cols = max(1, min(columns, len(images)))
    rows = math.ceil(len(images) / cols)
    aspect = images[0].shape[0] / images[0].shape[1]
    panel_w = 3.2
    width, height = panel_w * cols, (panel_w * aspect + 0.45) * rows + 0.5
    with _figure((width, height)) as fig:
        top = 0.5 / height
        cell_w, cell_h = 1.0 / cols, (1.0 - top) / rows
        for i, (image, mask, name) in enumerate(zip(images, masks, names, strict=True)):
            r, c = divmod(i, cols)
            ax = fig.add_axes(
                (
                    c * cell_w + 0.02 * cell_w,
                    1.0 - top - (r + 1) * cell_h,
                    0.96 * cell_w,
                    0.86 * cell_h,
                )
            )
            ax.imshow(outlined_image(image, np.asarray(mask, dtype=bool)), interpolation="none")
            ax.set_axis_off()
            label = name if notes is None else f"{name}\n{notes[i]}"
            ax.set_title(label, fontsize=8)
        fig.suptitle(title or "Silhouettes", y=1.0 - 0.1 / height, va="top")
        return _save_png(fig, path)


# ---------------------------------------------------------------------------------------
# 4./5. Mesh and skeleton pictures
# ---------------------------------------------------------------------------------------


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must be an integer array of shape (T, 3), got {faces.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"faces index vertices outside 0..{len(vertices) - 1}")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("vertices have non-finite coordinates")
    return vertices, faces.astype(np.int64)


def _check_joints(joints: np.ndarray | None, leading: tuple[int, ...] = ()) -> np.ndarray | None:
    if joints is None:
        return None
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != leading + (N_JOINTS, 3):
        raise ValueError(f"joints must have shape {leading + (N_JOINTS, 3)}, got {joints.shape}")
    return joints


def up_vector(up: str) -> np.ndarray:
    """Unit vector of an up axis written ``+x``, ``-y``, ... (docs/conventions.md, "Conventions").

    Parameters
    ----------
    up : str

    Returns
    -------
    (3,) float
    """
    axes = {"x": 0, "y": 1, "z": 2}
    text = str(up).strip().lower()
    if len(text) != 2 or text[0] not in "+-" or text[1] not in axes:
        raise ValueError(f"up axis must be one of +x, -x, +y, -y, +z, -z, got {up!r}")
    vector = np.zeros(3)
    vector[axes[text[1]]] = 1.0 if text[0] == "+" else -1.0
    return vector


def view_basis(up: str, joints: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The subject's up, left and forward directions, for front and side views.

    Left is taken from the skeleton (hips and shoulders, right to left) made horizontal;
    without a usable skeleton the first world axis perpendicular to ``up`` is used.
    Forward is ``left x up`` (right-handed), so the front view looks back along it.

    Parameters
    ----------
    up : str
        Dataset up axis, e.g. ``"+z"``.
    joints : (15, 3) float, optional

    Returns
    -------
    dict with ``up``, ``left``, ``forward`` : (3,) float unit vectors
    """
    u = up_vector(up)
    left = np.zeros(3)
    if joints is not None:
        name = {n: i for i, n in enumerate(JOINT_NAMES)}
        left = (joints[name["hip_l"]] - joints[name["hip_r"]]) + (
            joints[name["shoulder_l"]] - joints[name["shoulder_r"]]
        )
    left = left - (left @ u) * u
    # Missing (NaN) joints or a degenerate skeleton fall back to a world axis.
    if not np.all(np.isfinite(left)) or np.linalg.norm(left) < 1e-6:
        left = np.eye(3)[int(np.argmin(np.abs(u)))]
        left = left - (left @ u) * u
    left /= np.linalg.norm(left)
    return {"up": u, "left": left, "forward": np.cross(left, u)}


def front_and_side_views(basis: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    """The front view and the view from the subject's right, for :func:`render_mesh`.

    Parameters
    ----------
    basis : dict
        From :func:`view_basis`.

    Returns
    -------
    list of (str, (3, 3) float)
        Title and view matrix per view; the matrix rows are screen right, screen up and
        toward the viewer (a right-handed orthonormal frame).
    """
    u, left, forward = basis["up"], basis["left"], basis["forward"]
    return [
        # Facing the subject: their left is on the right of the picture.
        ("front", np.stack([left, u, forward])),
        # From the subject's right side: they face to the right of the picture.
        ("side (from the right)", np.stack([forward, u, -left])),
    ]


def render_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    view: np.ndarray,
    limits: tuple[float, float, float, float],
    size_px: tuple[int, int],
    supersample: int = 2,
    colour: np.ndarray = MESH_COLOUR,
) -> np.ndarray:
    """Orthographic flat-shaded picture of a mesh (painter's algorithm).

    Triangles are filled back to front, so nearer ones cover farther ones; shading is
    two-sided Lambert (mesh orientation need not be consistent) with a light from the
    viewer's upper left plus ambient light.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (T, 3) int
    view : (3, 3) float
        Rows: screen right, screen up, toward the viewer (orthonormal).
    limits : (xmin, xmax, ymin, ymax) float, metres
        Screen area covered by the picture.
    size_px : (width, height) int
    supersample : int
        Render this many times larger and shrink, for smooth edges.
    colour : (3,) float in [0, 1]
        Albedo.

    Returns
    -------
    (height, width, 4) uint8
        RGBA, transparent where no triangle is.
    """
    vertices, faces = _check_mesh(vertices, faces)
    width, height = (int(s) for s in size_px)
    s = max(1, int(supersample))
    xmin, xmax, ymin, ymax = limits
    screen = vertices @ np.asarray(view, dtype=np.float64).T
    # Pixel (c, r) has its centre at integer (c, r) in OpenCV's fill coordinates.
    px = (screen[:, 0] - xmin) / (xmax - xmin) * (width * s) - 0.5
    py = (ymax - screen[:, 1]) / (ymax - ymin) * (height * s) - 0.5
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) @ np.asarray(view).T
    length = np.linalg.norm(normal, axis=1)
    keep = length > 0
    light = np.array([-0.35, 0.5, 1.0])
    light /= np.linalg.norm(light)
    shade = np.zeros(len(faces))
    shade[keep] = np.abs(normal[keep] @ light) / length[keep]
    rgb = np.clip((0.32 + 0.68 * shade)[:, None] * colour[None, :], 0.0, 1.0)
    order = np.argsort(screen[faces, 2].mean(axis=1), kind="stable")
    order = order[keep[order]]
    shift = 4  # sub-pixel precision of the fills: coordinates in 1/16 px
    points = np.round(np.stack([px, py], axis=1) * (1 << shift)).astype(np.int32)
    colours = np.concatenate([np.round(rgb * 255), np.full((len(faces), 1), 255.0)], axis=1)
    colours = colours.astype(np.int32).tolist()
    canvas = np.zeros((height * s, width * s, 4), dtype=np.uint8)
    corner = points[faces]
    for t in order.tolist():
        cv2.fillConvexPoly(canvas, corner[t], colours[t], lineType=cv2.LINE_8, shift=shift)
    if s > 1:
        # Shrink colour premultiplied by alpha, so that edges do not pick up the black of the
        # empty background.
        alpha = canvas[..., 3:4].astype(np.float32) / 255.0
        premul = np.concatenate([canvas[..., :3] * alpha, alpha * 255.0], axis=2)
        small = cv2.resize(premul, (width, height), interpolation=cv2.INTER_AREA)
        a = small[..., 3:4] / 255.0
        rgb_small = np.where(a > 0, small[..., :3] / np.maximum(a, 1e-6), 0.0)
        canvas = np.concatenate([rgb_small, small[..., 3:4]], axis=2)
        canvas = np.clip(np.round(canvas), 0, 255).astype(np.uint8)
    return canvas


def _screen_bounds(points: np.ndarray, view: np.ndarray) -> np.ndarray:
    """(xmin, xmax, ymin, ymax) of points in a view's screen coordinates."""
    screen = points.reshape(-1, 3) @ view.T
    # nan-aware: ground-truth joints may be missing (NaN) in some frames.
    x, y = screen[:, 0], screen[:, 1]
    return np.array([np.nanmin(x), np.nanmax(x), np.nanmin(y), np.nanmax(y)])


def _fit_limits(
    bounds: list[np.ndarray], axes_px: list[tuple[float, float]], pad: float = 0.06
) -> list[tuple[float, float, float, float]]:
    """Screen limits of each panel: one common scale, each panel centred on its bounds."""
    scale = np.inf  # pixels per metre
    for b, (w, h) in zip(bounds, axes_px, strict=True):
        dx = max(b[1] - b[0], 1e-3) * (1 + 2 * pad)
        dy = max(b[3] - b[2], 1e-3) * (1 + 2 * pad)
        scale = min(scale, w / dx, h / dy)
    out = []
    for b, (w, h) in zip(bounds, axes_px, strict=True):
        cx, cy = (b[0] + b[1]) / 2, (b[2] + b[3]) / 2
        half_w, half_h = w / scale / 2, h / scale / 2
        out.append((cx - half_w, cx + half_w, cy - half_h, cy + half_h))
    return out


_BONES = [(int(PARENTS[j]), j) for j in range(N_JOINTS) if PARENTS[j] >= 0]
_JOINT_SIDES = [_side(n) for n in JOINT_NAMES]
_OUTLINE = [patheffects.withStroke(linewidth=4.2, foreground="white")]


class _SkeletonArtists:
    """Bones and joints of one panel, updatable for animations."""

    def __init__(self, ax, joints: np.ndarray, view: np.ndarray, truth: np.ndarray | None):
        self.view = view
        self.bones = []
        for _ in _BONES:
            (line,) = ax.plot([], [], lw=2.4, solid_capstyle="round", path_effects=_OUTLINE)
            self.bones.append(line)
        self.dots = ax.scatter(
            np.zeros(N_JOINTS),
            np.zeros(N_JOINTS),
            s=22,
            c=[_SIDE_COLOUR[s] for s in _JOINT_SIDES],
            edgecolors="white",
            linewidths=0.9,
        )
        self.truth = None
        if truth is not None:
            self.truth = ax.scatter(
                np.zeros(N_JOINTS),
                np.zeros(N_JOINTS),
                s=40,
                facecolors="none",
                edgecolors="black",
                linewidths=1.0,
                zorder=30,
            )
        self.update(joints, truth)

    def update(self, joints: np.ndarray, truth: np.ndarray | None = None) -> None:
        screen = joints @ self.view.T
        # Draw the bones nearest to the viewer last, so the near limb covers the far one.
        depth = [(screen[a, 2] + screen[b, 2]) / 2 for a, b in _BONES]
        for rank, index in enumerate(np.argsort(depth, kind="stable")):
            a, b = _BONES[index]
            line = self.bones[index]
            line.set_data(screen[[a, b], 0], screen[[a, b], 1])
            line.set_color(_SIDE_COLOUR[_JOINT_SIDES[b]])
            line.set_zorder(10 + rank)
        self.dots.set_offsets(screen[:, :2])
        self.dots.set_zorder(10 + len(_BONES))
        if self.truth is not None and truth is not None:
            self.truth.set_offsets((truth @ self.view.T)[:, :2])


def _skeleton_legend(fig, truth: bool, y: float = 0.0) -> None:
    handles = [
        Line2D([], [], color=LEFT_COLOUR, lw=2.4, marker="o", label="left"),
        Line2D([], [], color=RIGHT_COLOUR, lw=2.4, marker="o", label="right"),
        Line2D([], [], color=CENTRE_COLOUR, lw=2.4, marker="o", label="centre"),
    ]
    if truth:
        handles.append(
            Line2D(
                [], [], ls="none", marker="o", mfc="none", mec="black", label="ground-truth joints"
            )
        )
    fig.legend(handles=handles, loc="lower center", bbox_to_anchor=(0.5, y), ncols=len(handles))


def _panel_rects(n: int, bottom: float, top: float) -> list[tuple[float, float, float, float]]:
    gap = 0.02
    width = (1.0 - gap * (n + 1)) / n
    return [(gap + i * (width + gap), bottom, width, top - bottom) for i in range(n)]


def _axes_px(fig, rect) -> tuple[int, int]:
    w, h = fig.get_size_inches() * fig.dpi
    return max(1, int(round(rect[2] * w))), max(1, int(round(rect[3] * h)))


def _scale_bar(ax, limits, floor: float, length_m: float = 0.5) -> None:
    """A vertical ruler of known length standing on the floor line at the panel's left.

    The axes are hidden, so this is the picture's only scale; vertical, because the space
    beside the legs is free in most poses while the floor line runs along the bottom.
    """
    xmin, xmax, ymin, ymax = limits
    x0 = xmin + 0.04 * (xmax - xmin)
    ax.plot(
        [x0, x0], [floor, floor + length_m], color=DARK, lw=2.0, solid_capstyle="butt", zorder=2
    )
    for y in (floor, floor + length_m):
        ax.plot(
            [x0 - 0.01 * (xmax - xmin), x0 + 0.01 * (xmax - xmin)],
            [y, y],
            color=DARK,
            lw=1.0,
            zorder=2,
        )
    ax.text(
        x0 + 0.02 * (xmax - xmin),
        floor + length_m / 2,
        f"{length_m * 100:.0f} cm",
        ha="left",
        va="center",
        fontsize=7,
        color=DARK,
    )


def _mesh_panels(fig, views, limits, rects):
    """Create hidden-axes panels at fixed rectangles with their view titles."""
    axes = []
    for (name, _), lim, rect in zip(views, limits, rects, strict=True):
        ax = fig.add_axes(rect)
        ax.set_axis_off()
        ax.set_xlim(lim[0], lim[1])
        ax.set_ylim(lim[2], lim[3])
        ax.set_title(name, fontsize=9, fontweight="normal", color="#444444")
        axes.append(ax)
    return axes


def _floor_line(ax, height: float) -> None:
    """A thin line at the lowest point, so that a standing subject has a floor."""
    ax.axhline(height, color="#CFCFCF", lw=1.0, zorder=0)


def plot_mesh_and_skeleton(
    vertices: np.ndarray,
    faces: np.ndarray,
    joints: np.ndarray | None,
    path: PathLike,
    up: str = "+z",
    title: str | None = None,
    truth_joints: np.ndarray | None = None,
) -> Path:
    """The fitted mesh with its skeleton, seen from the front and from the right side.

    Orthographic, flat-shaded mesh (see :func:`render_mesh`); the skeleton is drawn on top
    of it (bones as lines, joints as dots; the subject's left blue, right vermillion,
    centre dark grey), optionally with ground-truth joints as black rings. Views are
    oriented by the dataset's up axis and by the skeleton's left-right direction; both
    share one scale, shown by a 50 cm bar, and a thin line marks the lowest point.

    Parameters
    ----------
    vertices : (V, 3) float, metres
    faces : (T, 3) int
    joints : (15, 3) float, metres, or None
        Fitted joints in canonical order (None draws the mesh alone).
    path : path-like
        Destination PNG.
    up : str
        Up axis of the dataset (``"+z"``, ``"+y"``, ...).
    title : str, optional
    truth_joints : (15, 3) float, metres, optional

    Returns
    -------
    Path
        ``path``; the image is :data:`MESH_SIZE_IN` at :data:`DPI`.

    Raises
    ------
    ValueError
        On malformed vertices, faces, joints or up axis.
    """
    vertices, faces = _check_mesh(vertices, faces)
    joints = _check_joints(joints)
    truth_joints = _check_joints(truth_joints)
    basis = view_basis(up, joints)
    views = front_and_side_views(basis)
    points = [vertices] + [j for j in (joints, truth_joints) if j is not None]
    cloud = np.concatenate(points)
    with _figure(MESH_SIZE_IN) as fig:
        rects = _panel_rects(len(views), bottom=0.08, top=0.88)
        px = [_axes_px(fig, r) for r in rects]
        limits = _fit_limits([_screen_bounds(cloud, v) for _, v in views], px)
        axes = _mesh_panels(fig, views, limits, rects)
        floor = float((vertices @ basis["up"]).min())
        for ax, (_, view), lim, size in zip(axes, views, limits, px, strict=True):
            image = render_mesh(vertices, faces, view, lim, size)
            ax.imshow(image, extent=lim, interpolation="nearest", zorder=1)
            _floor_line(ax, floor)
            if joints is not None:
                _SkeletonArtists(ax, joints, view, truth_joints)
        _scale_bar(axes[0], limits[0], floor)
        fig.suptitle(title or "Fitted mesh and skeleton", y=0.975)
        if joints is not None:
            _skeleton_legend(fig, truth_joints is not None)
        return _save_png(fig, path)


def animate_sequence(
    vertices_seq: np.ndarray,
    faces: np.ndarray,
    joints_seq: np.ndarray | None,
    path: PathLike,
    fps: float = 30.0,
    up: str = "+z",
    frames: Sequence[int] | None = None,
    max_frames: int = ANIMATION_MAX_FRAMES,
    title: str | None = None,
) -> Path:
    """A short animation of the tracked mesh with its skeleton, front and side.

    Frames are subsampled evenly to at most ``max_frames`` and played at the speed of the
    capture (``fps`` divided by the step), so a long sequence stays small (a few MB at
    most) and still plays in real time. The views are fixed by the first frame's skeleton
    and the framing by the whole sequence, so the camera does not move.

    Parameters
    ----------
    vertices_seq : (F, V, 3) float, metres
    faces : (T, 3) int
    joints_seq : (F, 15, 3) float, metres, or None
    path : path-like
        Destination ``.gif`` (Pillow), or ``.mp4`` (needs ffmpeg on the PATH).
    fps : float
        Capture frame rate.
    up : str
        Up axis of the dataset.
    frames : sequence of int, optional
        Frame numbers, for the caption of each picture (default 0..F-1).
    max_frames : int
        Most pictures in the animation.
    title : str, optional

    Returns
    -------
    Path
        ``path``; pictures are :data:`ANIMATION_SIZE_IN` at :data:`ANIMATION_DPI`.

    Raises
    ------
    ValueError
        On malformed input, an unknown suffix, or ``.mp4`` without ffmpeg.
    """
    from matplotlib.animation import FFMpegWriter, PillowWriter

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animate_sequence: {path}: write a .gif or .mp4, not {suffix!r}")
    if suffix == ".mp4" and not FFMpegWriter.isAvailable():
        raise ValueError(f"animate_sequence: {path}: ffmpeg is not installed; write a .gif")
    vertices_seq = np.asarray(vertices_seq, dtype=np.float64)
    if vertices_seq.ndim != 3 or vertices_seq.shape[2] != 3 or len(vertices_seq) == 0:
        raise ValueError(f"vertices_seq must have shape (F, V, 3), got {vertices_seq.shape}")
    n = len(vertices_seq)
    _check_mesh(vertices_seq[0], faces)
    joints_seq = _check_joints(joints_seq, (n,))
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"animate_sequence: fps must be positive, got {fps}")
    frames = list(frames) if frames is not None else list(range(n))
    if len(frames) != n:
        raise ValueError(f"animate_sequence: {len(frames)} frame numbers for {n} frames")
    step = max(1, math.ceil(n / max(1, int(max_frames))))
    picks = list(range(0, n, step))
    if not np.all(np.isfinite(vertices_seq[picks])):
        raise ValueError("vertices_seq has non-finite coordinates")

    basis = view_basis(up, None if joints_seq is None else joints_seq[0])
    views = front_and_side_views(basis)
    cloud = vertices_seq[picks].reshape(-1, 3)
    if joints_seq is not None:
        cloud = np.concatenate([cloud, joints_seq[picks].reshape(-1, 3)])
    floor = float(np.nanmin(cloud @ basis["up"]))
    playback = fps / step
    with _figure(ANIMATION_SIZE_IN, dpi=ANIMATION_DPI) as fig:
        rects = _panel_rects(len(views), bottom=0.02, top=0.80)
        px = [_axes_px(fig, r) for r in rects]
        limits = _fit_limits([_screen_bounds(cloud, v) for _, v in views], px)
        axes = _mesh_panels(fig, views, limits, rects)
        images, skeletons = [], []
        for ax, (_, view), lim, size in zip(axes, views, limits, px, strict=True):
            blank = np.zeros((size[1], size[0], 4), dtype=np.uint8)
            images.append(ax.imshow(blank, extent=lim, interpolation="nearest", zorder=1))
            _floor_line(ax, floor)
            if joints_seq is not None:
                skeletons.append(_SkeletonArtists(ax, joints_seq[0], view, None))
        _scale_bar(axes[0], limits[0], floor)
        fig.suptitle(title or "Tracked sequence", y=0.975)
        caption = fig.text(0.5, 0.875, "", ha="center", fontsize=9, color="#444444")
        if suffix == ".gif":
            writer = PillowWriter(fps=playback)
        else:
            writer = FFMpegWriter(fps=playback, codec="h264", extra_args=["-pix_fmt", "yuv420p"])
        with atomic_output(path, suffix=suffix) as tmp, writer.saving(fig, tmp, ANIMATION_DPI):
            for i in picks:
                for image, (_, view), lim, size in zip(images, views, limits, px, strict=True):
                    image.set_data(render_mesh(vertices_seq[i], faces, view, lim, size))
                for skeleton in skeletons:
                    skeleton.update(joints_seq[i])
                seconds = (frames[i] - frames[0]) / fps
                caption.set_text(f"frame {frames[i]}   t = {seconds:.2f} s")
                writer.grab_frame()
    return path
