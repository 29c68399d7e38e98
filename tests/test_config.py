"""Config validation, defaults and per-dataset parameters."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from perfcap.config import (
    deep_merge,
    section_defaults,
    set_dotted,
    stage_params,
    validate_config,
    validate_section,
)
from perfcap.errors import InputError

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def config() -> dict:
    return yaml.safe_load((REPO / "config" / "config.yaml").read_text())


def test_shipped_config_is_valid_and_spells_out_the_defaults(config):
    validate_config(config)
    # config.yaml lists every default for users to edit; it must not drift from the schema.
    for section in SECTIONS:
        assert config[section] == section_defaults(section), section


SECTIONS = (
    "synth",
    "silhouettes",
    "model",
    "hull",
    "partition",
    "track",
    "register",
    "evaluate",
    "workflow",
)


@pytest.mark.parametrize("section", SECTIONS)
def test_every_key_is_documented(section):
    text = (REPO / "config" / "README.md").read_text()
    assert f"## `{section}`" in text
    for key, value in section_defaults(section).items():
        names = [f"{key}.{sub}" for sub in value] if isinstance(value, dict) else [key]
        for name in names:
            assert f"`{name}`" in text, name


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c["datasets"]["demo"]["synth"].update(frames=0), "datasets.demo.synth.frames"),
        (lambda c: c["datasets"]["demo"]["synth"].update(rig="dome"), "datasets.demo.synth.rig"),
        (lambda c: c["synth"]["noise"].update(blobs=-2), "synth.noise.blobs"),
        (lambda c: c.update(datasets={}), "datasets"),
        (lambda c: c.update(tracking={}), "(top level)"),
        (lambda c: c["datasets"].update(x={"path": "a", "synth": {}}), "datasets.x: give exactly"),
        (lambda c: c["datasets"].update(x={"format": "vlasic"}), "datasets.x: give exactly"),
        (lambda c: c["datasets"].update(y={"path": "a", "format": "hdf5"}), "datasets.y.format"),
        (lambda c: c["datasets"].update(z={"path": "a", "frames": [4]}), "datasets.z.frames"),
        (lambda c: c["datasets"].update(v={"path": "a", "take": "cam/video"}), "datasets.v.take"),
        (lambda c: c["datasets"].update(v={"path": "a", "units": "inch"}), "datasets.v.units"),
        (lambda c: c["datasets"].update(v={"path": "a", "until": "fit"}), "datasets.v.until"),
        (
            lambda c: c["datasets"].update(v={"path": "a", "frame_offsets": {"cam1": -2}}),
            "datasets.v.frame_offsets.cam1",
        ),
        (lambda c: c["silhouettes"].update(support=2), "silhouettes.support"),
        (
            lambda c: c["datasets"].update(m={"path": "a", "missing_views": "maybe"}),
            "datasets.m.missing_views: 'maybe' is not one of ['error', 'skip']",
        ),
        (lambda c: c["datasets"].update(u={"path": "a", "up": "z"}), "datasets.u.up"),
        (lambda c: c["datasets"].update(f={"path": "a", "fps": 0}), "datasets.f.fps"),
    ],
)
def test_bad_config_names_the_key(config, edit, message):
    edit(config)
    with pytest.raises(InputError) as err:
        validate_config(config)
    text = str(err.value)
    assert text.startswith(f"config: {message}"), text
    assert "\n" not in text


def test_parameter_precedence(config):
    config["synth"]["seed"] = 5
    config["datasets"]["demo"]["synth"] = {"frames": 3}
    config["datasets"]["demo"]["overrides"] = {"synth": {"seed": 9, "noise": {"blobs": 2}}}
    validate_config(config)
    p = stage_params(config, "demo", "synth")
    assert p["frames"] == 3 and p["seed"] == 9 and p["noise"]["blobs"] == 2
    assert p["noise"]["holes"] == 0 and p["width"] == 640
    with pytest.raises(InputError, match="no dataset named 'nope'"):
        stage_params(config, "nope", "synth")


def test_minimal_config_gets_schema_defaults():
    config = {"datasets": {"d": {"synth": {}}}}
    validate_config(config)
    assert stage_params(config, "d", "synth") == section_defaults("synth")


def test_helpers():
    base = {"a": {"b": 1, "c": 2}, "d": [1]}
    merged = deep_merge(base, {"a": {"b": 5}, "d": [2]})
    assert merged == {"a": {"b": 5, "c": 2}, "d": [2]} and base["a"]["b"] == 1
    p: dict = {}
    set_dotted(p, "noise.blobs=3")
    set_dotted(p, "camera_heights=[1, 2]")
    assert p == {"noise": {"blobs": 3}, "camera_heights": [1, 2]}
    with pytest.raises(InputError, match="expected KEY=VALUE"):
        set_dotted(p, "noise.blobs")
    params = copy.deepcopy(section_defaults("synth"))
    params["width"] = 3
    with pytest.raises(InputError, match=r"^synth.width: 3 is less than the minimum of 16$"):
        validate_section(params, "synth")


@pytest.mark.parametrize(
    ("section", "key"),
    [
        ("register", "shape"),
        ("register", "refine_frames"),
        ("register", "consistent_silhouettes"),
        ("track", "consistent_silhouettes"),
    ],
)
def test_a_switch_must_be_a_boolean(section, key):
    params = {**section_defaults(section), key: "yes"}
    with pytest.raises(InputError, match=rf"^{section}.{key}: 'yes' is not of type 'boolean'$"):
        validate_section(params, section)


def test_library_defaults_match_the_schema():
    """The library's own defaults are the workflow's, so `perfcap` and Snakemake agree."""
    import dataclasses

    from perfcap import partition, track

    part = section_defaults("partition")
    assert {k: part[k] for k in partition.DEFAULTS} == partition.DEFAULTS
    fields = {f.name: f.default for f in dataclasses.fields(track.TrackOptions)}
    assert section_defaults("track") == fields
    from perfcap.register import RegisterOptions
    from perfcap.stages import register_options

    assert register_options(section_defaults("register")) == RegisterOptions()
