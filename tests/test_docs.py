"""The README's figures against the committed tables they come from (docs/paper/*.csv),
so the two cannot drift, and the orderings the README claims."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from conftest import REPO

README = (REPO / "README.md").read_text()
PAPER = REPO / "docs" / "paper"
METHODS = ["huang2013", "cagniart2010", "articulated_icp", "nricp_amberg"]
CONDITIONS = {
    "clean, 8 views: joint / surface / overlap": "clean, 8 views",
    "noisy, 8 views": "noisy, 8 views",
    "noisy, 4 views": "noisy, 4 views",
}


def agrees(printed: str, value: float) -> bool:
    """Whether a printed figure is the value rounded to its last printed digit."""
    digits = len(printed.split(".")[1]) if "." in printed else 0
    return abs(float(printed) - value) <= 0.5 * 10.0**-digits + 1e-9


def readme_row(label: str) -> list[str]:
    """The cells of the README table row starting with ``label``."""
    line = next(x for x in README.splitlines() if x.strip().startswith(f"| {label} |"))
    return [c.strip() for c in line.strip().strip("|").split("|")][1:]


def numbers(cell: str) -> list[str]:
    return re.findall(r"\d+(?:\.\d+)?", cell)


@pytest.fixture(scope="module")
def table2() -> pd.DataFrame:
    table = pd.read_csv(PAPER / "table2_shape.csv")
    return table[table["motion"] == "mean"].set_index(["condition", "method"])


@pytest.mark.parametrize("label", list(CONDITIONS))
def test_table_ii_rows_are_the_committed_means(table2, label):
    condition = CONDITIONS[label]
    for method, cell in zip(METHODS, readme_row(label), strict=True):
        joint, surface, overlap = numbers(cell)
        row = table2.loc[(condition, method)]
        assert agrees(joint, row["joint_mm"]), (condition, method, joint, row["joint_mm"])
        assert agrees(surface, row["surface_mm"]), (condition, method, surface)
        assert agrees(overlap, row["overlap_pct"]), (condition, method, overlap)


def test_table_ii_seconds_are_the_committed_ones(table2):
    cells = readme_row("seconds per frame (noisy, 4 views)")
    for method, cell in zip(METHODS, cells, strict=True):
        assert agrees(cell, table2.loc[("noisy, 4 views", method)]["seconds_per_frame"])


@pytest.mark.parametrize("condition", list(CONDITIONS.values()))
def test_huang2013_is_ahead_of_both_baselines_on_joint_error(table2, condition):
    joint = {m: table2.loc[(condition, m)]["joint_mm"] for m in METHODS[:3]}
    assert joint["huang2013"] < min(joint["cagniart2010"], joint["articulated_icp"])


def test_table_i_speed_is_the_committed_one():
    table = pd.read_csv(PAPER / "table1_speed.csv")
    match = re.search(
        r"0\.\d+-\d\.\d+ s per frame for hull \+ partition \+ track \((\S+) \+ (\S+) \+ "
        r"(\S+)-(\S+)\s+s\)",
        README.replace("\n  ", " "),
    )
    assert match, "Table I sentence not found in the README"
    total = re.search(r"patches: (\S+)-(\S+) s per frame", README.replace("\n  ", " "))
    assert agrees(total.group(1), table["total_s"].min())
    assert agrees(total.group(2), table["total_s"].max())
    hull, partition, low, high = match.groups()
    assert agrees(hull, table["hull_s"].mean())
    assert agrees(partition, table["partition_s"].mean())
    assert agrees(low, table["track_s"].min()) and agrees(high, table["track_s"].max())


def test_figure_8_trade_off_is_the_committed_one():
    table = pd.read_csv(PAPER / "fig8_tradeoff.csv")
    text = README.replace("\n  ", " ")
    kept, every = re.search(r"\((\S+) s per frame against (\S+) s, the median", text).groups()
    partition = table[table["variant"] == "partition"].set_index("keep_fraction")
    assert agrees(kept, partition.loc[0.3, "track_s"])
    assert agrees(every, float(np.median(table[table["keep_fraction"] == 1.0]["track_s"])))
    points = re.search(r"for \+(\S+) points of overlap error", text).group(1)
    delta = partition.loc[0.3, "overlap_pct"] - partition.loc[1.0, "overlap_pct"]
    assert agrees(points, delta)


def test_figure_7_outliers_are_the_committed_ones():
    table = pd.read_csv(PAPER / "fig7_outliers.csv")
    clean = table[table["condition"] == "clean"]
    default = clean[clean["variant"].str.contains("default")].iloc[0]
    text = README.replace("\n  ", " ")
    phantom, recall, dropped = re.search(
        r"\((\S+)% of hull points are phantom volume\): the partition drops (\S+)% of them "
        r"and (\S+)% of the true surface",
        text,
    ).groups()
    assert agrees(phantom, 100 * default["phantom_fraction"])
    assert agrees(recall, 100 * default["phantom_recall"])
    assert agrees(dropped, 100 * default["true_dropped"])


def test_figure_6_bones_are_the_committed_ones():
    table = pd.read_csv(PAPER / "fig6_bones.csv")
    pooled = table[table["side"] == "pooled"].groupby("method")["sd_cm"]
    text = README.replace("\n  ", " ")
    low, high, low_c, high_c, default = re.search(
        r"bone-length SD (\S+)-(\S+) cm with the bone binding \(huang2013\) against "
        r"(\S+)-(\S+) cm without it \(cagniart2010\); with the default skeleton term (\S+) cm",
        text,
    ).groups()
    assert agrees(low, pooled.min()["huang2013, lambda_l=0"])
    assert agrees(high, pooled.max()["huang2013, lambda_l=0"])
    assert agrees(low_c, pooled.min()["cagniart2010"])
    assert agrees(high_c, pooled.max()["cagniart2010"])
    assert agrees(default, pooled.max()["huang2013, lambda_l=100 (default)"])


def test_views_are_the_committed_ones():
    joint = pd.read_csv(PAPER / "views.csv").set_index("views")["joint_mm"]
    text = README.replace("\n  ", " ")
    two, low, high, four = re.search(
        r"joint error (\S+) mm with 2 views, (\S+)-(\S+) mm with 3, 6, 8 and 12 ring views; "
        r"4 ring views are worse \((\S+) mm\)",
        text,
    ).groups()
    assert agrees(two, joint[2]) and agrees(four, joint[4])
    assert agrees(low, joint[[3, 6, 8, 12]].min()) and agrees(high, joint[[3, 6, 8, 12]].max())
