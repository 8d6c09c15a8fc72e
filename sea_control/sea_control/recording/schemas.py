"""ROS 2 message definitions for MCAP schemas, read from the installed ``.msg`` files.

An MCAP schema of encoding ``ros2msg`` is the type's ``.msg`` text followed, for
every type it depends on (recursively, each once), by a delimiter line of 80
``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text. This is the text
``ros2 bag record -s mcap`` writes (rosbag2_storage_mcap's definition cache);
Foxglove and the ``mcap_ros2`` decoder reject a schema that lacks a dependency.

The texts come from the ament index (``share/<pkg>/msg/<Type>.msg``) of the
running environment, never from copies, so a changed message changes the schema.
The type hash (``RIHS01_...``) comes from the ``<Type>.json`` rosidl installs
beside the ``.msg``; rosbag2 (Jazzy) stores it as channel metadata ``topic_type_hash``.
"""
from __future__ import annotations

import functools
import json
import re
from pathlib import Path

__all__ = ["SchemaError", "split_type_name", "message_definition", "type_hash",
           "field_dependencies", "same_layout", "DELIMITER"]

DELIMITER = "=" * 80

# Field types that are not messages (rosidl primitives; `string<=N` etc. are
# bounded forms whose base name is checked after stripping the bound).
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})
_TYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Za-z][A-Za-z0-9_]*)$")


class SchemaError(LookupError):
    """A message type's definition cannot be found or understood."""


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``'pkg/msg/Type'`` or ``'pkg/Type'`` -> ``('pkg', 'msg', 'Type')``."""
    match = _TYPE_RE.match(type_name.strip())
    if not match:
        raise SchemaError(f"{type_name!r} is not a ROS 2 type name (expected pkg/msg/Type)")
    package, interface, name = match.groups()
    return package, interface or "msg", name


def _share_dir(package: str) -> Path:
    # Imported here: the ament index is only needed when a schema is first built.
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError:
        raise SchemaError(f"package {package!r} is not in the ament index "
                          "(AMENT_PREFIX_PATH); is the environment sourced?") from None


@functools.lru_cache(maxsize=None)
def _msg_text(package: str, interface: str, name: str) -> str:
    path = _share_dir(package) / interface / f"{name}.msg"
    try:
        return path.read_text()
    except OSError as err:
        raise SchemaError(f"no definition for {package}/{interface}/{name}: cannot read {path} "
                          f"({err.strerror})") from None


def field_dependencies(text: str, package: str) -> list[str]:
    """The message types the fields of a ``.msg`` text use, as ``pkg/Type``, sorted.

    Constants (``uint8 X=1``) have primitive types and add nothing. A bare type
    name means the same package, except ``Header``, which rosidl maps to
    ``std_msgs/Header`` (the ROS 1 convention it keeps).
    """
    deps = set()
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        field_type = line.split()[0]
        base = re.split(r"[\[<]", field_type, maxsplit=1)[0]   # drop [N], [<=N], <=N
        if base in _PRIMITIVES:
            continue
        if "/" in base:
            deps.add(base)
        elif base == "Header":
            deps.add("std_msgs/Header")
        else:
            deps.add(f"{package}/{base}")
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` schema text of ``type_name`` (``pkg/msg/Type``) with every
    dependency appended once, depth first, in the order rosbag2 writes them.

    Raises
    ------
    SchemaError
        If the type or one of its dependencies has no installed ``.msg``.
    """
    seen: set[str] = set()

    def expand(package: str, interface: str, name: str, depth: int) -> str:
        if depth > 50:  # a cycle cannot be a valid message; stop instead of recursing forever
            raise SchemaError(f"definition of {type_name} nests deeper than 50 levels")
        text = _msg_text(package, interface, name)
        parts = [text]
        for dep in field_dependencies(text, package):
            if dep in seen:
                continue
            seen.add(dep)
            dep_pkg, dep_iface, dep_name = split_type_name(dep)
            parts.append(f"\n{DELIMITER}\nMSG: {dep}\n")
            parts.append(expand(dep_pkg, dep_iface, dep_name, depth + 1))
        return "".join(parts)

    return expand(*split_type_name(type_name), 0)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type hash of ``type_name``, or ``''`` if rosidl left none."""
    package, interface, name = split_type_name(type_name)
    try:
        doc = json.loads((_share_dir(package) / interface / f"{name}.json").read_text())
    except (OSError, ValueError, SchemaError):
        return ""
    full = f"{package}/{interface}/{name}"
    for entry in doc.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


def _layout(text: str) -> tuple[str, ...]:
    """A definition's lines without comments, blank lines or spacing: what fixes
    the wire layout (a ``#`` inside a string constant is cut too, which can only
    make two equal layouts read as different)."""
    return tuple(" ".join(line.split("#", 1)[0].split()) for line in text.splitlines()
                 if line.split("#", 1)[0].strip())


def same_layout(schema_text: str, type_name: str) -> bool:
    """Whether a recording's ``ros2msg`` schema of ``type_name`` has the fields of
    the installed ``.msg`` (and of its dependencies), comments aside: if not (a
    recording made before a field was added), its data must be decoded with the
    recording's own schema. True when the installed definition cannot be read."""
    try:
        installed = message_definition(type_name)
    except SchemaError:
        return True
    return _layout(schema_text) == _layout(installed)
