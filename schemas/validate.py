"""Check manifests and shard files against the JSON layouts in this folder.

Layouts are data: `manifest.v1.json` lists every manifest key with its type and default;
`<kind>.v<N>.json` lists the groups, datasets (dtype, symbolic shape, units, frame) and attributes
of one shard kind. This module is the only code that interprets them. A manifest key marked
`"unhashed_default": true` was added after datasets were built: at its default it stays out of the
manifest hash (`hashed_view`), and a manifest resolved before it existed reads it at its default
(`with_added_defaults`). A key marked `"unhashed_value": V` was added with a default that changes
content: V is what the code did before it, which a resolved manifest lacking it reads as
(`absent_values`), and at V it stays out of the hash, so a manifest stating V is the dataset built
before the key (`at_unhashed_values`). docs/design.md, "Identity across releases", gives the rules.
"""

from __future__ import annotations

import dataclasses
import json
import re
from functools import cache
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from datagen.errors import ManifestError

HERE = Path(__file__).resolve().parent


@cache
def load_layout(name: str, version: int) -> dict[str, Any]:
    """The layout `name` (e.g. 'manifest', 'objects') of `version`, as parsed JSON."""
    path = HERE / f"{name}.v{version}.json"
    if not path.exists():
        raise FileNotFoundError(f"no layout {name!r} version {version} ({path})")
    return json.loads(path.read_text())


def section_defaults(section: str, layout: str = "manifest", version: int = 1) -> dict[str, Any]:
    """The default of every key of one table of a manifest-like layout, named by its dotted path
    (keys without one, such as `objects.sets`, and sub-tables are left out), e.g.
    `section_defaults("objects")`, `section_defaults("validate.physics")`."""
    spec = {"fields": load_layout(layout, version)["fields"]}
    for name in section.split("."):
        spec = spec["fields"][name]
    return {name: field["default"] for name, field in spec["fields"].items() if "default" in field}


def absent_values(section: str, layout: str = "manifest", version: int = 1) -> dict[str, Any]:
    """What each key of one table (dotted path, as `section_defaults` takes it) marked
    ``"unhashed_value"`` reads as where a resolved manifest lacks it: the value that does what the
    code did before the key existed (a record made then lacks it), not the key's default."""
    spec = {"fields": load_layout(layout, version)["fields"]}
    for name in section.split("."):
        spec = spec["fields"][name]
    marked = {name: field for name, field in spec["fields"].items() if "unhashed_value" in field}
    return {name: field["unhashed_value"] for name, field in marked.items()}


def table_values(settings: type, table: dict[str, Any]) -> dict[str, Any]:
    """The values of a resolved manifest table for the fields of dataclass `settings` (its other
    keys left out), lists as tuples, as the frozen settings dataclasses take them."""
    values = {f.name: table[f.name] for f in dataclasses.fields(settings) if f.name in table}
    return {name: tuple(v) if isinstance(v, list) else v for name, v in values.items()}


def shard_layout(schema: str, version: int) -> dict[str, Any]:
    """Layout of a shard kind given its `schema` attribute, e.g. 'datagen.objects'."""
    return load_layout(schema.removeprefix("datagen."), version)


# ---------------------------------------------------------------- manifests

_SCALARS = {"str": str, "int": int, "float": (int, float), "bool": bool}


def _type_ok(value: Any, kind: str) -> bool:
    if kind.startswith("list["):
        inner = kind[5:-1]
        return isinstance(value, list) and all(_type_ok(v, inner) for v in value)
    if isinstance(value, bool) and kind != "bool":
        return False  # TOML booleans are not numbers here
    return isinstance(value, _SCALARS[kind])


def _coerce(value: Any, kind: str) -> Any:
    if kind == "float":
        return float(value)
    if kind == "list[float]":
        return [float(v) for v in value]
    return value


def resolve_manifest(data: dict[str, Any], *, source: str, base_dir: Path) -> dict[str, Any]:
    """Validate a parsed manifest and return it with every default filled in.

    Raises ManifestError naming `source`, the dotted key and what was expected. Keys marked
    `"path": true` are resolved to absolute paths against `base_dir` (the manifest's folder).
    """
    return resolve_layout(data, "manifest", 1, source=source, base_dir=base_dir)


def resolve_layout(
    data: dict[str, Any], name: str, version: int, *, source: str, base_dir: Path
) -> dict[str, Any]:
    """`resolve_manifest` against another manifest-like layout `name` of `version` (e.g. the
    evaluation manifest's `eval-manifest.v1.json`).

    A table may take its fields from another layout (``"fields_from": "manifest.v1#scenes"``,
    dotted path of tables, less the names in ``"omit"``, plus its own ``"fields"``), and a table
    marked ``"optional": true`` resolves to None when absent.
    """
    return _resolve_table(data, load_layout(name, version)["fields"], "", source, base_dir)


def hashed_view(data: dict[str, Any], name: str = "manifest", version: int = 1) -> dict[str, Any]:
    """The resolved manifest `data` as its hash sees it: keys marked ``"unhashed_default": true``
    (added to the layout after datasets were built) are left out while they hold their default
    or one of their ``"former_defaults"`` (a table so marked: while every key in it does), so a
    manifest resolved before they existed hashes the same and its dataset can be continued; a
    key marked ``"unhashed_value"`` is left out while it holds that value (what the code did
    before the key), so a manifest stating it hashes as one resolved before the key existed."""
    return _hashed_table(data, load_layout(name, version)["fields"])


def _hashed_table(data: dict[str, Any], fields: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        spec = fields.get(key)
        if spec is None:
            out[key] = value
        elif _unhashed(spec, value):
            continue
        elif spec["type"] == "table" and isinstance(value, dict):
            out[key] = _hashed_table(value, _table_fields(spec))
        elif spec["type"] == "array" and isinstance(value, list):
            out[key] = [_hashed_table(v, spec["items"]["fields"]) for v in value]
        else:
            out[key] = value
    return out


def _unhashed(spec: dict[str, Any], value: Any) -> bool:
    """Whether a key of `spec` holding `value` is left out of the hash (see `hashed_view`)."""
    if "unhashed_value" in spec and value == spec["unhashed_value"]:
        return True
    return bool(spec.get("unhashed_default")) and (
        value == _default(spec) or value in spec.get("former_defaults", [])
    )


def with_added_defaults(data: dict[str, Any], name: str = "manifest", version: int = 1) -> dict[str, Any]:
    """A manifest resolved by an older release, `data`, as today's resolves it: the keys marked
    ``"unhashed_default": true`` that it lacks (added to the layout since) filled in at their
    default, which by that mark is what the code did before the key existed; a key holding one of
    its ``"former_defaults"`` (a default a release replaced by one that does the same for the
    datasets built before it) reads as today's default. Nothing else is added or checked: a hashed
    key it lacks reads as the behaviour before that key (the code that reads it says how), and the
    unmarked tables it lacks stay absent."""
    return _with_added(data, load_layout(name, version)["fields"])


def at_unhashed_values(
    data: dict[str, Any], name: str = "manifest", version: int = 1, recorded: dict[str, Any] | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The resolved manifest `data` with every key marked ``"unhashed_value"`` that it holds at
    another value set to that value (the manifest of the same dataset built before those keys
    existed), and {dotted key: that value} of the keys so set. With `recorded` (the manifest of a
    dataset's record) such a key is set to the value `recorded` holds where it holds one (a
    dataset built at an earlier default of the key), else to the unhashed value."""
    changed: dict[str, Any] = {}
    fields = load_layout(name, version)["fields"]
    return _at_unhashed(data, fields, "", changed, recorded if isinstance(recorded, dict) else {}), changed


def _at_unhashed(
    data: dict[str, Any],
    fields: dict[str, Any],
    prefix: str,
    changed: dict[str, Any],
    recorded: dict[str, Any],
) -> dict:
    out = dict(data)
    for key, value in data.items():
        spec = fields.get(key)
        if spec is None:
            continue
        then = recorded.get(key)
        if "unhashed_value" in spec:
            target = spec["unhashed_value"] if then is None else then
            if value != target:
                out[key] = changed[prefix + key] = target
        elif spec["type"] == "table" and isinstance(value, dict):
            then = then if isinstance(then, dict) else {}
            out[key] = _at_unhashed(value, _table_fields(spec), f"{prefix}{key}.", changed, then)
        elif spec["type"] == "array" and isinstance(value, list):
            inner = spec["items"]["fields"]
            where = f"{prefix}{key}[]."
            then = then if isinstance(then, list) and len(then) == len(value) else [{}] * len(value)
            out[key] = [
                _at_unhashed(v, inner, where, changed, t if isinstance(t, dict) else {})
                if isinstance(v, dict)
                else v
                for v, t in zip(value, then, strict=True)
            ]
    return out


def _with_added(data: dict[str, Any], fields: dict[str, Any]) -> dict[str, Any]:
    out = dict(data)
    for key, spec in fields.items():
        value = data.get(key)
        if key not in data:
            if spec.get("unhashed_default"):
                out[key] = _default(spec)
        elif value in spec.get("former_defaults", []):
            out[key] = _default(spec)
        elif spec["type"] == "table" and isinstance(value, dict):
            out[key] = _with_added(value, _table_fields(spec))
        elif spec["type"] == "array" and isinstance(value, list):
            out[key] = [_with_added(v, spec["items"]["fields"]) if isinstance(v, dict) else v for v in value]
    return out


def _default(spec: dict[str, Any]) -> Any:
    """The value a key resolves to when a manifest leaves it out (a fresh copy): its default, or for
    a table every default of its keys (as `_resolve_table` fills them; None for an optional one)."""
    if spec["type"] != "table":
        return json.loads(json.dumps(spec.get("default")))
    if spec.get("optional"):
        return None
    fields = _table_fields(spec)
    return {k: _default(f) for k, f in fields.items() if f["type"] == "table" or "default" in f}


def _table_fields(spec: dict[str, Any]) -> dict[str, Any]:
    """The fields of a table spec, following `fields_from` (see `resolve_layout`)."""
    ref = spec.get("fields_from")
    if not ref:
        return spec["fields"]
    layout, _, path = ref.partition("#")
    name, _, version = layout.rpartition(".v")
    table = {"fields": load_layout(name, int(version))["fields"]}
    for part in path.split("."):
        table = table["fields"][part]
    omit = set(spec.get("omit", []))
    return {k: v for k, v in _table_fields(table).items() if k not in omit} | spec.get("fields", {})


def _resolve_table(
    data: Any, fields: dict[str, Any], prefix: str, source: str, base_dir: Path
) -> dict[str, Any]:
    where = prefix.rstrip(".") or "top level"
    if not isinstance(data, dict):
        raise ManifestError(f"{source}: '{where}' must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ManifestError(
            f"{source}: unknown key '{prefix}{unknown[0]}' (expected one of: {', '.join(sorted(fields))})"
        )
    out: dict[str, Any] = {}
    for name, spec in fields.items():
        key = prefix + name
        kind = spec["type"]
        if name not in data:
            if spec.get("required"):
                raise ManifestError(f"{source}: missing required key '{key}' ({spec['description']})")
            if kind == "table":
                optional = spec.get("optional")
                out[name] = (
                    None if optional else _resolve_table({}, _table_fields(spec), key + ".", source, base_dir)
                )
            else:
                out[name] = json.loads(json.dumps(spec.get("default")))
            continue
        value = data[name]
        if kind == "table":
            out[name] = _resolve_table(value, _table_fields(spec), key + ".", source, base_dir)
        elif kind == "array":
            if not isinstance(value, list):
                raise ManifestError(
                    f"{source}: '{key}' must be an array of tables, got {type(value).__name__}"
                )
            item_fields = spec["items"]["fields"]
            out[name] = [
                _resolve_table(v, item_fields, f"{key}[{i}].", source, base_dir) for i, v in enumerate(value)
            ]
        else:
            out[name] = _resolve_scalar(value, spec, key, source, base_dir)
    return out


def _resolve_scalar(value: Any, spec: dict[str, Any], key: str, source: str, base_dir: Path) -> Any:
    kind = spec["type"]
    if not _type_ok(value, kind):
        raise ManifestError(f"{source}: '{key}' must be {kind}, got {type(value).__name__} {value!r}")
    value = _coerce(value, kind)
    values = value if isinstance(value, list) else [value]
    for v in values:
        if "choices" in spec and v not in spec["choices"]:
            raise ManifestError(f"{source}: '{key}' = {v!r} is not one of {spec['choices']}")
        if "min" in spec and (v < spec["min"] or (spec.get("exclusive_min") and v == spec["min"])):
            raise ManifestError(f"{source}: '{key}' = {v!r} is below its minimum {spec['min']}")
        if "max" in spec and v > spec["max"]:
            raise ManifestError(f"{source}: '{key}' = {v!r} is above its maximum {spec['max']}")
    if spec.get("path") and value:
        value = str((base_dir / value).resolve())
    return value


# ---------------------------------------------------------------- shards

_DIM = re.compile(r"^[A-Za-z_][A-Za-z0-9_+]*$")


def validate_shard(path: Path) -> list[str]:
    """Problems found checking the shard `path` against its layout; [] when it conforms."""
    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        return [f"{path}: not a readable HDF5 file ({exc})"]
    with f:
        schema = f.attrs.get("schema")
        version = f.attrs.get("schema_version")
        if schema is None or version is None:
            return [f"{path}: missing root attribute 'schema' or 'schema_version'"]
        schema = schema.decode() if isinstance(schema, bytes) else str(schema)
        try:
            layout = shard_layout(schema, int(version))
        except FileNotFoundError:
            return [f"{path}: unknown schema {schema!r} version {version}"]
        problems = [
            f"{path}: missing root attribute '{name}'" for name in layout["root_attrs"] if name not in f.attrs
        ]
        group = layout["group"]
        if group not in f:
            return problems + [f"{path}: missing group '/{group}'"]
        try:
            for key in f[group]:
                problems += _validate_item(f[group][key], layout["item"], f"{path}:/{group}/{key}")
        except (OSError, RuntimeError, KeyError) as exc:
            problems.append(f"{path}: unreadable data ({exc})")
        return problems


def _validate_item(g: h5py.Group, spec: dict[str, Any], where: str) -> list[str]:
    problems = []
    dims: dict[str, int] = {}
    for name, ds_spec in spec["datasets"].items():
        if name not in g:
            if not ds_spec.get("optional"):
                problems.append(f"{where}: missing dataset '{name}'")
            continue
        ds = g[name]
        if not isinstance(ds, h5py.Dataset):
            problems.append(f"{where}: '{name}' is not a dataset")
            continue
        if ds_spec["dtype"] == "bytes":  # fixed-length byte strings of any length
            if ds.dtype.kind != "S":
                problems.append(f"{where}/{name}: dtype {ds.dtype}, layout says fixed-length bytes")
        elif np.dtype(ds.dtype) != np.dtype(ds_spec["dtype"]):
            problems.append(f"{where}/{name}: dtype {ds.dtype}, layout says {ds_spec['dtype']}")
        shape = ds_spec["shape"]
        if len(ds.shape) != len(shape):
            problems.append(f"{where}/{name}: rank {len(ds.shape)} (shape {ds.shape}), layout says {shape}")
            continue
        for size, sym in zip(ds.shape, shape, strict=True):
            if isinstance(sym, int):
                if size != sym:
                    problems.append(f"{where}/{name}: shape {ds.shape}, layout says {shape}")
            elif _DIM.match(sym) and "+" not in sym and dims.setdefault(sym, size) != size:
                problems.append(f"{where}/{name}: dimension {sym} = {size}, elsewhere {dims[sym]}")
    for name, attr_spec in spec["attrs"].items():
        if name not in g.attrs and not attr_spec.get("optional"):
            problems.append(f"{where}: missing attribute '{name}'")
    return problems
