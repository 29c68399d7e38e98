"""perfcap installed as users install it: a wheel (not an editable install) in a fresh
virtual environment runs every ``perfcap`` command and the workflow, reading nothing
from the source tree."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]


def run(cmd: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    # PYTHONPATH would let the source tree in by the back door.
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert done.returncode == 0, f"{' '.join(cmd)}\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A virtual environment with perfcap installed from a wheel built from this tree.

    The environment sees the machine's packages (numpy, snakemake, ...: nothing is
    downloaded) but perfcap only from its own site-packages.
    """
    root = tmp_path_factory.mktemp("install")
    run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q"]
        + ["-w", str(root / "wheels"), str(REPO)],
        root,
    )
    (wheel,) = (root / "wheels").glob("perfcap-*.whl")
    venv.create(root / "env", system_site_packages=True, with_pip=False)
    python = root / "env" / "bin" / "python"
    # --ignore-installed: a perfcap in the machine's site-packages must not stand in.
    run(
        [str(python), "-m", "pip", "install", "--no-deps", "--ignore-installed", "-q", str(wheel)],
        root,
    )
    return python


def test_the_wheel_carries_the_schema_and_the_assets(installed: Path, tmp_path: Path):
    code = (
        "import perfcap, perfcap.config as c, perfcap.body as b;"
        "print(perfcap.__file__); print(c.SCHEMA_PATH.is_file());"
        "print(c.section_defaults('track')['method'])"
    )
    where, schema, method = run([str(installed), "-c", code], tmp_path).stdout.split()
    env = installed.parent.parent
    assert where.startswith(str(env)) and "site-packages" in where, where
    assert schema == "True"
    assert method == "huang2013"


@pytest.mark.slow
def test_every_command_and_the_workflow_run_from_the_wheel(installed: Path, tmp_path: Path):
    perfcap = [str(installed), "-m", "perfcap.cli"]
    script = installed.parent / "perfcap"
    assert script.is_file(), "the console script is not installed"
    data = tmp_path / "tiny"
    run(
        [str(script), "synth", "--out", str(data), "--frames", "2", "--cameras", "4"]
        + ["--width", "320", "--height", "240"],
        tmp_path,
    )
    ds = [str(data)]
    run([*perfcap, "check", *ds], tmp_path)
    run([*perfcap, "cameras", *ds, "--json", str(tmp_path / "cameras.json")], tmp_path)
    run([*perfcap, "model", *ds, "--results", str(tmp_path / "r")], tmp_path)
    for frame in ("0", "1"):
        run([*perfcap, "hull", *ds, "--frame", frame, "--results", str(tmp_path / "r")], tmp_path)
    results = ["--results", str(tmp_path / "r")]
    run([*perfcap, "track", *ds, "--frame", "0", *results], tmp_path)
    run([*perfcap, "partition", *ds, "--frame", "1", *results], tmp_path)
    run([*perfcap, "track", *ds, "--frame", "1", *results], tmp_path)
    assert (tmp_path / "r" / "fit" / "000001.npz").is_file()
    run([*perfcap, "register", *ds, "--results", str(tmp_path / "r"), "--out", "m"], tmp_path)
    assert (tmp_path / "m" / "mesh.ply").is_file()

    work = tmp_path / "workflow"
    work.mkdir()
    config = {"datasets": {"tiny": {"path": str(data), "format": "native"}}}
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    snakefile = REPO / "workflow" / "Snakefile"
    run(
        [str(installed), "-m", "snakemake", "-s", str(snakefile), "-d", str(work)]
        + ["--cores", "2", "--configfile", str(work / "config.yaml")],
        tmp_path,
    )
    assert (work / "results" / "tiny" / "eval" / "summary.json").is_file()
