"""Smoke test of ``benchmarks/paper.py --quick``: every table and figure is written.

One quick run (3 frames, 320x240, few sweep points; about 40 s) feeds all tests.
The CMU clip is played when ``../shared/data`` has it; otherwise the run leaves the
``bvh`` sequence out and only the test that needs it is skipped.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import REPO, SHARED_DATA

pytestmark = pytest.mark.slow

SCRIPT = REPO / "benchmarks" / "paper.py"
CLIP = SHARED_DATA / "cmu" / "01_01.bvh"

TABLES: dict[str, list[str]] = {
    "table1_speed": [
        "sequence",
        "frames",
        "views",
        "patches",
        "vertices",
        "hull_points",
        "targets",
        "hull_s",
        "partition_s",
        "track_s",
        "total_s",
        "iterations",
        "joint_mm",
        "status",
    ],
    "table2_shape": [
        "condition",
        "views",
        "motion",
        "method",
        "frames",
        "overlap_pct",
        "surface_mm",
        "surface_p95_mm",
        "joint_mm",
        "seconds_per_frame",
        "status",
    ],
    "fig6_bones": ["method", "bone", "side", "mean_cm", "sd_cm"],
    "fig8_tradeoff": [
        "variant",
        "keep_fraction",
        "targets",
        "track_s",
        "overlap_pct",
        "surface_mm",
        "joint_mm",
        "status",
    ],
    "fig7_outliers": [
        "condition",
        "variant",
        "hull_points",
        "phantom_points",
        "phantom_dropped",
        "part_accuracy",
        "phantom_fraction",
        "phantom_recall",
        "true_dropped",
        "near_vertices",
        "near_phantom_mm",
        "surface_mm",
        "joint_mm",
    ],
    "scaling": [
        "sweep",
        "parameter",
        "value",
        "vertices",
        "mean_edge_mm",
        "edge_cv",
        "patches",
        "hull_points",
        "targets",
        "hull_s",
        "partition_s",
        "track_s",
        "fit_s",
        "iterations",
        "s_per_iteration",
        "joint_mm",
        "track_exponent",
    ],
    "views": [
        "views",
        "joint_mm",
        "surface_mm",
        "surface_p95_mm",
        "overlap_pct",
        "track_s",
        "targets",
        "status",
    ],
}
"""Every table's expected CSV columns."""

FIGURES = ("fig6_bones", "fig8_tradeoff", "fig7_outliers", "scaling", "views")

ALWAYS_DEFINED = {
    "fig7_outliers": ["hull_points", "phantom_points", "near_vertices", "surface_mm", "joint_mm"],
}
"""Numeric columns that must be finite in every row (by default: all numeric columns)."""


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, float, str]:
    """Run the quick mode once: (output folder, wall seconds, stdout)."""
    root = tmp_path_factory.mktemp("paper")
    out = root / "out"
    bvh = CLIP if CLIP.is_file() else root / "no-such-clip.bvh"
    command = [
        sys.executable,
        str(SCRIPT),
        "--quick",
        "--out",
        str(out),
        "--workdir",
        str(root / "work"),
        "--bvh",
        str(bvh),
    ]
    start = time.perf_counter()
    proc = subprocess.run(command, capture_output=True, text=True, cwd=REPO, timeout=600)
    seconds = time.perf_counter() - start
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, seconds, proc.stdout


def read_table(out: Path, stem: str) -> pd.DataFrame:
    """A written table, checked for its expected columns and at least one row."""
    df = pd.read_csv(out / f"{stem}.csv")
    assert list(df.columns) == TABLES[stem], stem
    assert len(df) > 0, stem
    return df


def finite_columns(df: pd.DataFrame, stem: str) -> list[str]:
    """Numeric columns of a table that must be finite in every row."""
    if stem in ALWAYS_DEFINED:
        return ALWAYS_DEFINED[stem]
    return [c for c in df.columns if pd.api.types.is_numeric_dtype(df[c])]


def test_quick_run_reports_its_plan_and_finishes(quick_run: tuple[Path, float, str]) -> None:
    # (Its duration is printed by the script and recorded in its README, not asserted:
    # speed is measured by benchmarks, never by timed tests.)
    _, _, stdout = quick_run
    assert "estimated total" in stdout and "all done" in stdout


@pytest.mark.parametrize("stem", list(TABLES))
def test_table_files(quick_run: tuple[Path, float, str], stem: str) -> None:
    out, _, _ = quick_run
    df = read_table(out, stem)
    for column in finite_columns(df, stem):
        values = df[column].to_numpy(dtype=float)
        assert np.all(np.isfinite(values)), f"{stem}.{column}: {values}"
    markdown = (out / f"{stem}.md").read_text()
    assert markdown.startswith("# ") and "|---" in markdown


@pytest.mark.parametrize("stem", FIGURES)
def test_figure_files(quick_run: tuple[Path, float, str], stem: str) -> None:
    out, _, _ = quick_run
    data = (out / f"{stem}.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_readme_lists_everything(quick_run: tuple[Path, float, str]) -> None:
    out, _, _ = quick_run
    readme = (out / "README.md").read_text()
    for stem in TABLES:
        assert f"{stem}.csv" in readme and f"{stem}.md" in readme
    for stem in FIGURES:
        assert f"{stem}.png" in readme
    assert "wall time" in readme and "Whole run:" in readme
    assert "320x240" in readme and "overrides" in readme


def test_table2_has_every_method_and_condition(quick_run: tuple[Path, float, str]) -> None:
    df = read_table(quick_run[0], "table2_shape")
    methods = {"huang2013", "cagniart2010", "articulated_icp", "nricp_amberg"}
    assert set(df["method"]) == methods
    assert set(df["condition"]) == {"clean, 8 views", "noisy, 8 views", "noisy, 4 views"}
    assert set(df.loc[df["condition"] == "noisy, 4 views", "views"]) == {4}


def test_huang2013_is_ahead_of_both_baselines(quick_run: tuple[Path, float, str]) -> None:
    """The README's ordering holds in the miniature too (measured there: 2.6 / 3.9 /
    6.7 mm against at least 3.7 / 8.2 / 16.7 mm for the baselines)."""
    df = read_table(quick_run[0], "table2_shape")
    means = df[df["motion"] == "mean"].set_index(["condition", "method"])["joint_mm"]
    for condition in ("clean, 8 views", "noisy, 8 views", "noisy, 4 views"):
        ours = means[(condition, "huang2013")]
        baselines = [means[(condition, m)] for m in ("cagniart2010", "articulated_icp")]
        assert ours < min(baselines), (condition, ours, baselines)


def test_outliers_defined_for_the_partition(quick_run: tuple[Path, float, str]) -> None:
    df = read_table(quick_run[0], "fig7_outliers")
    partitioned = df[df["variant"].str.startswith("huang2013")]
    assert len(partitioned) == 4
    for column in ("part_accuracy", "phantom_fraction", "phantom_recall", "true_dropped"):
        values = partitioned[column].to_numpy(dtype=float)
        assert np.all(np.isfinite(values)) and np.all((values >= 0) & (values <= 1)), column
    with_phantoms = df[df["phantom_points"] > 0]
    assert np.all(np.isfinite(with_phantoms["near_phantom_mm"].to_numpy(dtype=float)))


def test_scaling_covers_every_sweep(quick_run: tuple[Path, float, str]) -> None:
    df = read_table(quick_run[0], "scaling")
    assert set(df["sweep"]) == {"vertices", "patches", "hull points", "views"}
    assert (df.groupby("sweep").size() >= 2).all()
    vertices = df.loc[df["sweep"] == "vertices", "vertices"]
    assert vertices.nunique() == len(vertices)


def test_quick_run_includes_cmu_clip(quick_run: tuple[Path, float, str]) -> None:
    if not CLIP.is_file():
        pytest.skip(f"test data not available: {CLIP} (the quick run left the bvh sequence out)")
    df = read_table(quick_run[0], "table1_speed")
    assert "bvh" in set(df["sequence"])
