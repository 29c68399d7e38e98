"""Workflow configuration: validation against the JSON schema and per-dataset parameters.

The schema (``perfcap/schemas/config.schema.yaml``, package data) is the single source of the
defaults: each top-level parameter section carries its full default object.
A dataset's parameters are, from lowest to highest precedence, the schema
default, the config's global section, the dataset's ``overrides`` and (for
``synth``) the dataset's own ``synth`` block.
"""

from __future__ import annotations

import copy
from functools import cache
from pathlib import Path

from perfcap.errors import InputError

#: Package data, so that a non-editable install (``pip install .``, a wheel) has it too.
SCHEMA_PATH = Path(__file__).resolve().parent / "schemas" / "config.schema.yaml"


@cache
def load_schema(path: str | None = None) -> dict:
    """The config schema as a dict (cached)."""
    import yaml

    schema_path = Path(path) if path else SCHEMA_PATH
    return yaml.safe_load(schema_path.read_text())


def _location(error) -> str:
    parts = [str(p) for p in error.absolute_path]
    return ".".join(parts) if parts else "(top level)"


def validate_config(config: dict, schema_path: str | None = None) -> None:
    """Raise :class:`InputError` naming the first offending key of a bad config.

    Parameters
    ----------
    config : dict
        The loaded configuration.
    schema_path : str, optional
        Schema file; defaults to the workflow's.
    """
    import jsonschema

    schema = load_schema(str(schema_path) if schema_path else None)
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    if not errors:
        return
    error = jsonschema.exceptions.best_match(errors)
    if error.validator == "oneOf" and list(error.absolute_path)[:1] == ["datasets"]:
        raise InputError(
            f"config: {_location(error)}: give exactly one of 'path' (recorded data) "
            "or 'synth' (a built-in synthetic sequence)"
        )
    raise InputError(f"config: {_location(error)}: {error.message}")


def validate_section(params: dict, section: str, schema_path: str | None = None) -> None:
    """Raise :class:`InputError` if a parameter section does not fit the schema.

    Parameters
    ----------
    params : dict
        Values of the section (e.g. built from command-line flags).
    section : str
        Top-level section name, e.g. ``'synth'``.
    schema_path : str, optional
        Schema file; defaults to the workflow's.
    """
    import jsonschema

    schema = load_schema(str(schema_path) if schema_path else None)
    sub = {"$defs": schema.get("$defs", {}), **schema["properties"][section]}
    errors = list(jsonschema.Draft202012Validator(sub).iter_errors(params))
    if errors:
        error = jsonschema.exceptions.best_match(errors)
        where = ".".join([section, *map(str, error.absolute_path)])
        raise InputError(f"{where}: {error.message}")


def set_dotted(params: dict, assignment: str) -> None:
    """Apply ``key.sub=value`` (value parsed as YAML) to a nested dict in place."""
    import yaml

    key, sep, raw = assignment.partition("=")
    if not sep or not key:
        raise InputError(f"--set {assignment!r}: expected KEY=VALUE")
    *parents, leaf = key.split(".")
    node = params
    for part in parents:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise InputError(f"--set {assignment!r}: {part} is not a section")
    try:
        node[leaf] = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise InputError(f"--set {assignment!r}: value is not valid YAML") from None


def deep_merge(base: dict, update: dict) -> dict:
    """Recursively merge ``update`` into a copy of ``base`` (dicts merge, other values replace)."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def section_defaults(section: str, schema_path: str | None = None) -> dict:
    """The schema's default object of a top-level parameter section."""
    schema = load_schema(str(schema_path) if schema_path else None)
    prop = schema["properties"].get(section)
    if prop is None or "default" not in prop:
        raise KeyError(f"config schema has no defaults for section {section!r}")
    return copy.deepcopy(prop["default"])


def stage_params(config: dict, dataset: str, section: str, schema_path: str | None = None) -> dict:
    """Effective parameters of one section for one dataset.

    Parameters
    ----------
    config : dict
        Validated configuration.
    dataset : str
        Dataset name (a key of ``config['datasets']``).
    section : str
        Parameter section, e.g. ``'synth'``.
    schema_path : str, optional
        Schema file; defaults to the workflow's.

    Returns
    -------
    dict
    """
    if dataset not in config["datasets"]:
        raise InputError(f"config: datasets: no dataset named {dataset!r}")
    entry = config["datasets"][dataset]
    params = deep_merge(section_defaults(section, schema_path), config.get(section) or {})
    params = deep_merge(params, (entry.get("overrides") or {}).get(section) or {})
    if section == "synth" and "synth" in entry:
        params = deep_merge(params, entry["synth"] or {})
    return params
