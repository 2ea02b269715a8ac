"""ASF (Acclaim Skeleton File) reader: the skeleton that AMC motion refers to."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocapfilter.skeleton.errors import MocapFormatError
from mocapfilter.skeleton.numbers import parse_float, parse_floats, parse_int

DOF_NAMES = ("tx", "ty", "tz", "rx", "ry", "rz", "l")


@dataclass(frozen=True)
class Units:
    mass: float = 1.0
    length: float = 1.0
    angle: str = "deg"  # "deg" or "rad": the unit of every angle in the ASF and its AMC files


@dataclass(frozen=True)
class Root:
    order: tuple[str, ...]  # AMC channel order of the root, e.g. ("TX", "TY", "TZ", "RX", "RY", "RZ")
    axis: str  # rotation order of the root's rotation channels, e.g. "XYZ"
    position: tuple[float, float, float]
    orientation: tuple[float, float, float]


@dataclass(frozen=True)
class Bone:
    id: int
    name: str
    direction: np.ndarray  # unit vector, world frame at the rest pose
    length: float
    axis: tuple[float, float, float]  # local frame as Euler angles (file angle units)
    axis_order: str  # e.g. "XYZ"
    dof: tuple[str, ...]  # e.g. ("rx", "ry", "rz"); empty for a rigid bone
    limits: tuple[tuple[float, float], ...]


@dataclass
class AsfSkeleton:
    name: str
    bones: dict[str, Bone]
    hierarchy: dict[str, list[str]]  # parent name ("root" included) -> children, file order
    root: Root
    units: Units = field(default_factory=Units)
    version: str = ""
    documentation: str = ""
    path: str | None = None

    def parents(self) -> dict[str, str]:
        """Bone name -> parent name ("root" for the bones attached to the root)."""
        return {c: p for p, children in self.hierarchy.items() for c in children}

    def order(self) -> list[str]:
        """Bones in hierarchy order, every parent before its children (root excluded)."""
        out: list[str] = []
        stack = list(reversed(self.hierarchy.get("root", [])))
        while stack:
            name = stack.pop()
            out.append(name)
            stack.extend(reversed(self.hierarchy.get(name, [])))
        return out

    def dof_count(self) -> dict[str, int]:
        """Number of AMC values per channel, the root included."""
        counts = {name: len(b.dof) for name, b in self.bones.items()}
        counts["root"] = len(self.root.order)
        return counts


def read_asf(path: str | Path) -> AsfSkeleton:
    """Read an ASF file; any problem raises :class:`MocapFormatError` naming the file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        raise MocapFormatError(path, None, f"not UTF-8 text ({exc.reason})") from None
    return parse_asf(text, path)


def _sections(lines: list[str], path: Path | str | None) -> list[tuple[str, int, list[tuple[int, str]]]]:
    """Split into (keyword, line number, [(line number, stripped line)]) per ``:section``."""
    sections: list[tuple[str, int, list[tuple[int, str]]]] = []
    for number, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith(":"):
            keyword, _, rest = line[1:].partition(" ")
            sections.append((keyword.lower(), number, []))
            if rest.strip():
                sections[-1][2].append((number, rest.strip()))
        elif not sections:
            raise MocapFormatError(path, number, f"expected a ':keyword' line, got {line[:40]!r}")
        else:
            sections[-1][2].append((number, line))
    return sections


def parse_asf(text: str, path: str | Path | None = None) -> AsfSkeleton:
    """Parse ASF text. Angles stay in the file's unit (``units.angle``)."""
    sections = _sections(text.splitlines(), path)
    found = {s[0] for s in sections}
    for required in ("root", "bonedata", "hierarchy"):
        if required not in found:
            raise MocapFormatError(path, None, f"missing ':{required}' section")
    version = name = documentation = ""
    units = Units()
    root: Root | None = None
    bones: dict[str, Bone] = {}
    hierarchy: dict[str, list[str]] = {}
    for keyword, number, body in sections:
        if keyword == "version":
            version = body[0][1] if body else ""
        elif keyword == "name":
            name = body[0][1] if body else ""
        elif keyword == "units":
            units = _parse_units(body, path)
        elif keyword == "documentation":
            documentation = "\n".join(line for _, line in body)
        elif keyword == "root":
            root = _parse_root(body, number, path)
        elif keyword == "bonedata":
            bones = _parse_bonedata(body, number, path)
        elif keyword == "hierarchy":
            hierarchy = _parse_hierarchy(body, number, path)
        else:
            raise MocapFormatError(path, number, f"unknown section ':{keyword}'")
    assert root is not None
    known = set(bones) | {"root"}
    seen_children: set[str] = set()
    for parent, children in hierarchy.items():
        for bone in [parent, *children]:
            if bone not in known:
                raise MocapFormatError(path, None, f"hierarchy names unknown bone {bone!r}")
        for child in children:
            if child == "root":  # would make order() loop forever
                raise MocapFormatError(path, None, f"{parent!r} lists 'root' as its child")
            if child in seen_children:
                raise MocapFormatError(path, None, f"bone {child!r} has two parents in the hierarchy")
            seen_children.add(child)
    skeleton = AsfSkeleton(name, bones, hierarchy, root, units, version, documentation,
                           str(path) if path else None)
    unreachable = set(bones) - set(skeleton.order())
    if unreachable:
        raise MocapFormatError(path, None,
                               f"bones not connected to the root: {', '.join(sorted(unreachable))}")
    return skeleton


def _parse_units(body: list[tuple[int, str]], path) -> Units:
    values: dict[str, str] = {}
    for number, line in body:
        parts = line.split()
        if len(parts) != 2:
            raise MocapFormatError(path, number, f"expected 'name value' in :units, got {line[:40]!r}")
        values[parts[0].lower()] = parts[1]
        if parts[0].lower() in ("mass", "length"):
            parse_float(parts[1], path, number, f"units {parts[0]}")
    angle = values.get("angle", "deg").lower()
    if angle not in ("deg", "rad"):
        raise MocapFormatError(path, None, f"units angle must be 'deg' or 'rad', got {angle!r}")
    return Units(float(values.get("mass", 1.0)), float(values.get("length", 1.0)), angle)


def _parse_root(body: list[tuple[int, str]], start: int, path) -> Root:
    fields: dict[str, tuple[int, list[str]]] = {}
    for number, line in body:
        key, *rest = line.split()
        fields[key.lower()] = (number, rest)
    for key in ("order", "axis", "position", "orientation"):
        if key not in fields:
            raise MocapFormatError(path, start, f":root is missing '{key}'")
    order_line, order = fields["order"]
    order = [o.upper() for o in order]
    for o in order:
        if o.lower() not in DOF_NAMES[:6]:
            raise MocapFormatError(path, order_line, f"root order: unknown channel {o!r}")
    axis_line, axis = fields["axis"]
    if len(axis) != 1 or sorted(axis[0].upper()) != ["X", "Y", "Z"]:
        raise MocapFormatError(path, axis_line, "root axis: expected a rotation order like XYZ")
    pos = parse_floats(fields["position"][1], path, fields["position"][0], "root position", 3)
    ori = parse_floats(fields["orientation"][1], path, fields["orientation"][0],
                       "root orientation", 3)
    return Root(tuple(order), axis[0].upper(), tuple(pos), tuple(ori))  # type: ignore[arg-type]


def _parse_bonedata(body: list[tuple[int, str]], start: int, path) -> dict[str, Bone]:
    bones: dict[str, Bone] = {}
    block: list[tuple[int, str]] | None = None
    block_start = start
    for number, line in body:
        word = line.split()[0].lower()
        if word == "begin":
            if block is not None:
                raise MocapFormatError(path, number, "expected 'end' before the next 'begin'")
            block, block_start = [], number
        elif word == "end":
            if block is None:
                raise MocapFormatError(path, number, "'end' without 'begin'")
            bone = _parse_bone(block, block_start, path)
            if bone.name in bones or bone.name == "root":
                raise MocapFormatError(path, block_start, f"duplicate bone name {bone.name!r}")
            bones[bone.name] = bone
            block = None
        elif block is None:
            raise MocapFormatError(path, number, f"expected 'begin', got {line[:40]!r}")
        else:
            block.append((number, line))
    if block is not None:
        raise MocapFormatError(path, block_start, "bone block has no 'end' (truncated file?)")
    return bones


def _parse_bone(block: list[tuple[int, str]], start: int, path) -> Bone:
    fields: dict[str, tuple[int, list[str]]] = {}
    limits: list[tuple[float, float]] = []
    in_limits = False
    for number, line in block:
        if in_limits and line.startswith("("):
            limits.append(_parse_limit(line, number, path))
            continue
        key, *rest = line.split()
        key = key.lower()
        in_limits = key == "limits"
        if in_limits:
            limits.append(_parse_limit(" ".join(rest), number, path))
        elif key in ("id", "name", "direction", "length", "axis", "dof", "bodymass", "cofmass"):
            fields[key] = (number, rest)
        else:
            raise MocapFormatError(path, number, f"unknown bone field {key!r}")
    for key in ("id", "name", "direction", "length", "axis"):
        if key not in fields:
            raise MocapFormatError(path, start, f"bone is missing '{key}'")
    n, v = fields["id"]
    if len(v) != 1:
        raise MocapFormatError(path, n, "expected one value for id")
    bone_id = parse_int(v[0], path, n, "bone id")
    n, v = fields["name"]
    if len(v) != 1:
        raise MocapFormatError(path, n, "expected one bone name")
    name = v[0]
    n, v = fields["direction"]
    direction = np.array(parse_floats(v, path, n, f"direction of {name}", 3))
    with np.errstate(over="ignore"):
        norm = float(np.linalg.norm(direction))
    if norm == 0.0 or not np.isfinite(norm):  # e.g. '1e200 1e200 0' would normalise to zero
        raise MocapFormatError(path, n, f"direction of {name} is the zero vector or too long")
    n, v = fields["length"]
    length = parse_floats(v, path, n, f"length of {name}", 1)[0]
    n, v = fields["axis"]
    if len(v) != 4 or sorted(v[3].upper()) != ["X", "Y", "Z"]:
        raise MocapFormatError(path, n, f"axis of {name}: expected 'a b c ORDER' like '0 0 20 XYZ'")
    axis = tuple(parse_floats(v[:3], path, n, f"axis of {name}", 3))
    axis_order = v[3].upper()
    dof: tuple[str, ...] = ()
    if "dof" in fields:
        n, v = fields["dof"]
        dof = tuple(d.lower() for d in v)
        for d in dof:
            if d not in DOF_NAMES:
                raise MocapFormatError(path, n, f"dof of {name}: unknown channel {d!r}")
    if len(limits) != len(dof):
        raise MocapFormatError(path, start,
                               f"bone {name} has {len(dof)} dof but {len(limits)} limits")
    return Bone(bone_id, name, direction / norm, length, axis, axis_order,  # type: ignore[arg-type]
                dof, tuple(limits))


def _parse_limit(text: str, number: int, path) -> tuple[float, float]:
    inner = text.strip()
    if not (inner.startswith("(") and inner.endswith(")")):
        raise MocapFormatError(path, number, f"expected a limit '(lo hi)', got {text[:40]!r}")
    parts = inner[1:-1].split()
    if len(parts) != 2:
        raise MocapFormatError(path, number, f"expected two numbers in a limit, got {len(parts)}")
    lo, hi = (parse_float(p, path, number, "limit", allow_inf=True) for p in parts)
    return (lo, hi)


def _parse_hierarchy(body: list[tuple[int, str]], start: int, path) -> dict[str, list[str]]:
    hierarchy: dict[str, list[str]] = {}
    opened = False
    closed = False
    for number, line in body:
        parts = line.split()
        if parts[0].lower() == "begin":
            opened = True
        elif parts[0].lower() == "end":
            closed = True
        elif not opened or closed:
            raise MocapFormatError(path, number, "hierarchy lines must be between 'begin' and 'end'")
        else:
            if parts[0] in hierarchy:
                raise MocapFormatError(path, number, f"{parts[0]!r} listed twice as a parent")
            hierarchy[parts[0]] = parts[1:]
    if not closed:
        raise MocapFormatError(path, start, "hierarchy has no 'end' (truncated file?)")
    return hierarchy
