"""Acclaim ASF (skeleton) and AMC (motion) files.

The parsers cope with what real CMU files contain: CRLF and lone-CR line
endings, missing ``:FULLY-SPECIFIED``/``:DEGREES`` header lines, trailing spaces
and odd indentation.  Anything else malformed raises
:class:`hgp_ppl.errors.ParseError` naming the file, the line and what was
expected.  Nothing is dropped silently: an unknown keyword, bone or section is an
error, not a skipped line.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from .errors import ParseError

MM_PER_INCH = 25.4
_INTEGER = re.compile(r"-?[0-9]+")  # ASCII digits only: int() rejects some str.isdigit() characters
_MAX_FRAME = 2**63 - 1  # frame numbers are stored as int64
ROTATION_DOFS = ("rx", "ry", "rz")
ROOT_CHANNELS = ("tx", "ty", "tz", "rx", "ry", "rz")


@dataclass(frozen=True)
class Bone:
    """One ASF bone; angles in the file's angle unit, lengths in skeleton units."""

    name: str
    parent: str  # "root" for the root's children
    direction: tuple[float, float, float]
    length: float
    axis: tuple[float, float, float]
    axis_order: str  # e.g. "XYZ": the order the axis rotations are applied in
    dofs: tuple[str, ...] = ()  # e.g. ("rx", "ry", "rz"), in the AMC value order
    limits: tuple[tuple[float, float], ...] = ()
    id: int | None = None


@dataclass(frozen=True)
class Skeleton:
    """An ASF skeleton.  ``bones`` are in topological order (parents first)."""

    path: str
    name: str
    bones: tuple[Bone, ...]
    length_unit: float = 1.0  # ``:units length``: one skeleton unit is 1/length inch
    angle_unit: str = "deg"
    mass: float = 1.0
    root_order: tuple[str, ...] = ROOT_CHANNELS
    root_axis_order: str = "XYZ"
    root_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    root_orientation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _index: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        self._index.update({b.name: i for i, b in enumerate(self.bones)})

    @property
    def mm_per_unit(self) -> float:
        """Millimetres per skeleton length unit (25.4 / 0.45 ≈ 56.44 for CMU)."""
        return MM_PER_INCH / self.length_unit

    @property
    def bone_names(self) -> tuple[str, ...]:
        """The bones' names, in topological order (parents first)."""
        return tuple(b.name for b in self.bones)

    def bone(self, name: str) -> Bone:
        """The bone named ``name``; a :class:`KeyError` naming the skeleton's file if there is none."""
        try:
            return self.bones[self._index[name]]
        except KeyError:
            raise KeyError(f"skeleton {self.path} has no bone {name!r}") from None

    def has_bone(self, name: str) -> bool:
        """Whether the skeleton has a bone named ``name``."""
        return name in self._index

    def dof_count(self, name: str) -> int:
        """Number of AMC values for ``name`` (the root included)."""
        return len(self.root_order) if name == "root" else len(self.bone(name).dofs)


# ---------------------------------------------------------------- helpers


def _read_text(source: str | os.PathLike, text: str | None) -> tuple[str, str]:
    path = str(source)
    if text is None:
        try:
            with open(path, "rb") as fh:
                raw = fh.read()
        except OSError as err:
            raise ParseError(path, None, f"cannot read file ({err.strerror})") from None
        text = raw.decode("latin-1")
    return path, text


def _lines(text: str):
    """(line number, stripped line) pairs; CRLF, LF and lone CR all end a line."""
    for number, line in enumerate(text.splitlines(), start=1):
        yield number, line.strip()


def _number(path, line, token, what, *, allow_inf=False) -> float:
    try:
        value = float(token)
    except ValueError:
        raise ParseError(path, line, f"expected a number for {what}, got {token!r}") from None
    if math.isnan(value) or (math.isinf(value) and not allow_inf):
        raise ParseError(path, line, f"expected a finite number for {what}, got {token!r}")
    return value


def _numbers(path, line, tokens, count, what, **kw) -> tuple[float, ...]:
    if len(tokens) != count:
        raise ParseError(path, line, f"expected {count} values for {what}, got {len(tokens)}")
    return tuple(_number(path, line, t, what, **kw) for t in tokens)


def _axis_order(path, line, token) -> str:
    order = token.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ParseError(path, line, f"expected an axis order such as XYZ, got {token!r}")
    return order


# ---------------------------------------------------------------- ASF

_ASF_SECTIONS = {"version", "name", "units", "documentation", "root", "bonedata", "hierarchy"}
_BONE_KEYS = {"id", "name", "direction", "length", "axis", "dof", "limits", "bodymass", "cofmass"}


def parse_asf(source: str | os.PathLike, text: str | None = None) -> Skeleton:
    """Parse an ASF skeleton from ``source`` (a path), or from ``text`` if given
    (``source`` then only names it in error messages)."""
    path, text = _read_text(source, text)
    section = None
    seen: set[str] = set()
    name = os.path.splitext(os.path.basename(path))[0]
    units = {"length": 1.0, "angle": "deg", "mass": 1.0}
    root = {"order": ROOT_CHANNELS, "axis": "XYZ", "position": (0.0,) * 3, "orientation": (0.0,) * 3}
    bones: dict[str, dict] = {}
    bone: dict | None = None
    pending_limits: tuple[dict, int] | None = None  # limits continue over lines
    hierarchy: list[tuple[int, str, list[str]]] = []
    in_hierarchy_block = False
    hierarchy_closed = False
    last_line = 0

    for ln, line in _lines(text):
        last_line = ln
        if not line or line.startswith("#"):
            continue
        if line.startswith(":"):
            if bone is not None:
                raise ParseError(path, ln, f"expected 'end' closing bone {bone.get('name', '?')!r}")
            parts = line[1:].split(None, 1)
            if not parts:
                raise ParseError(path, ln, "expected a section name after ':'")
            key, *rest = parts
            key = key.lower()
            if key not in _ASF_SECTIONS:
                raise ParseError(path, ln, f"unknown section ':{key}'")
            if key in seen:
                raise ParseError(path, ln, f"section ':{key}' appears twice")
            seen.add(key)
            section = key
            pending_limits = None
            if key == "name" and rest:
                name = rest[0].strip()
            continue
        tokens = line.split()
        if section is None:
            raise ParseError(path, ln, "expected a section keyword such as ':root' before data")
        if section in ("version", "name", "documentation"):
            continue  # free text: kept out of the model on purpose
        if section == "units":
            if len(tokens) != 2:
                raise ParseError(path, ln, "expected 'mass|length|angle VALUE' in :units")
            k, v = tokens[0].lower(), tokens[1]
            if k == "angle":
                if v.lower() not in ("deg", "rad"):
                    raise ParseError(path, ln, f"expected angle unit 'deg' or 'rad', got {v!r}")
                units["angle"] = v.lower()
            elif k in ("length", "mass"):
                units[k] = _number(path, ln, v, f"units {k}")
                if units[k] <= 0:
                    raise ParseError(path, ln, f"expected a positive units {k}, got {v!r}")
            else:
                raise ParseError(path, ln, f"unknown unit {k!r} (expected mass, length or angle)")
            continue
        if section == "root":
            k = tokens[0].lower()
            if k == "order":
                order = tuple(t.lower() for t in tokens[1:])
                if not order or any(t not in ROOT_CHANNELS for t in order) or len(set(order)) != len(order):
                    raise ParseError(path, ln, "expected root order channels among TX TY TZ RX RY RZ")
                root["order"] = order
            elif k == "axis":
                if len(tokens) != 2:
                    raise ParseError(path, ln, "expected 'axis ORDER' in :root")
                root["axis"] = _axis_order(path, ln, tokens[1])
            elif k in ("position", "orientation"):
                root[k] = _numbers(path, ln, tokens[1:], 3, f"root {k}")
            else:
                raise ParseError(path, ln, f"unknown root field {k!r}")
            continue
        if section == "bonedata":
            k = tokens[0].lower()
            if bone is None:
                if k != "begin" or len(tokens) != 1:
                    raise ParseError(path, ln, f"expected 'begin' to open a bone, got {line!r}")
                bone = {"line": ln}
                continue
            if k == "end" and len(tokens) == 1:
                _finish_bone(path, bone, bones)
                bone, pending_limits = None, None
                continue
            if pending_limits is not None and line.startswith("("):
                _add_limits(path, ln, line, bone)
                continue
            pending_limits = None
            if k not in _BONE_KEYS:
                raise ParseError(path, ln, f"unknown bone field {k!r}")
            if k in bone:
                raise ParseError(path, ln, f"bone field {k!r} given twice")
            args = tokens[1:]
            if k == "id":
                if len(args) != 1 or not _INTEGER.fullmatch(args[0]):
                    raise ParseError(path, ln, "expected an integer bone id")
                bone["id"] = int(args[0])
            elif k == "name":
                if len(args) != 1:
                    raise ParseError(path, ln, "expected one bone name")
                if args[0] == "root":
                    raise ParseError(path, ln, "a bone may not be called 'root'")
                bone["name"] = args[0]
            elif k == "direction":
                bone["direction"] = _numbers(path, ln, args, 3, "direction")
            elif k == "length":
                bone["length"] = _numbers(path, ln, args, 1, "length")[0]
                if bone["length"] < 0:
                    raise ParseError(path, ln, "expected a non-negative bone length")
            elif k == "axis":
                if len(args) != 4:
                    raise ParseError(path, ln, "expected 'axis A B C ORDER'")
                bone["axis"] = _numbers(path, ln, args[:3], 3, "axis")
                bone["axis_order"] = _axis_order(path, ln, args[3])
            elif k == "dof":
                dofs = tuple(a.lower() for a in args)
                bad = [d for d in dofs if d not in ROTATION_DOFS]
                if not dofs or bad or len(set(dofs)) != len(dofs):
                    raise ParseError(path, ln, f"expected dofs among rx ry rz, got {' '.join(args)!r}")
                bone["dof"] = dofs
            elif k == "limits":
                bone["limits"] = []
                pending_limits = (bone, ln)
                _add_limits(path, ln, line[len(tokens[0]):].strip(), bone)
            else:  # bodymass, cofmass: accepted, not used by the kinematics
                bone[k] = _numbers(path, ln, args, len(args), k) if args else ()
            continue
        if section == "hierarchy":
            if tokens == ["begin"] and not in_hierarchy_block and not hierarchy_closed:
                in_hierarchy_block = True
                continue
            if tokens == ["end"] and in_hierarchy_block:
                in_hierarchy_block, hierarchy_closed = False, True
                continue
            if not in_hierarchy_block:
                raise ParseError(path, ln, f"expected 'begin' or 'end' in :hierarchy, got {line!r}")
            if len(tokens) < 2:
                raise ParseError(path, ln, "expected 'PARENT CHILD [CHILD ...]'")
            hierarchy.append((ln, tokens[0], tokens[1:]))
            continue

    if bone is not None:
        raise ParseError(path, last_line, f"expected 'end' closing bone {bone.get('name', '?')!r}")
    for required in ("root", "bonedata", "hierarchy"):
        if required not in seen:
            raise ParseError(path, None, f"missing section ':{required}'")
    if in_hierarchy_block:
        raise ParseError(path, last_line, "expected 'end' closing :hierarchy")
    ordered = _order_bones(path, bones, hierarchy)
    return Skeleton(
        path=path,
        name=name,
        bones=ordered,
        length_unit=units["length"],
        angle_unit=units["angle"],
        mass=units["mass"],
        root_order=root["order"],
        root_axis_order=root["axis"],
        root_position=root["position"],
        root_orientation=root["orientation"],
    )


def _add_limits(path, ln, text, bone):
    body = text.replace("(", " ").replace(")", " ").split()
    if not text.startswith("(") or len(body) % 2:
        raise ParseError(path, ln, f"expected limits as '(MIN MAX)', got {text!r}")
    vals = [_number(path, ln, t, "limits", allow_inf=True) for t in body]
    bone["limits"].extend(zip(vals[0::2], vals[1::2]))


def _finish_bone(path, bone, bones):
    ln = bone["line"]
    for required in ("name", "direction", "length", "axis"):
        if required not in bone:
            raise ParseError(path, ln, f"bone opened here lacks its '{required}' line")
    if bone["name"] in bones:
        raise ParseError(path, ln, f"bone {bone['name']!r} defined twice")
    dofs = bone.get("dof", ())
    limits = tuple(bone.get("limits", ()))
    if limits and len(limits) != len(dofs):
        raise ParseError(path, ln, f"bone {bone['name']!r}: expected {len(dofs)} limits, got {len(limits)}")
    bone["dof"], bone["limits"] = dofs, limits
    bones[bone["name"]] = bone


def _order_bones(path, bones, hierarchy) -> tuple[Bone, ...]:
    parent: dict[str, str] = {}
    children: dict[str, list[str]] = {"root": []}
    for ln, p, kids in hierarchy:
        if p != "root" and p not in bones:
            raise ParseError(path, ln, f"unknown bone {p!r} in :hierarchy")
        for kid in kids:
            if kid not in bones:
                raise ParseError(path, ln, f"unknown bone {kid!r} in :hierarchy")
            if kid in parent:
                raise ParseError(path, ln, f"bone {kid!r} has two parents in :hierarchy")
            parent[kid] = p
            children.setdefault(p, []).append(kid)
    order: list[str] = []
    stack = list(reversed(children["root"]))
    while stack:
        b = stack.pop()
        order.append(b)
        stack.extend(reversed(children.get(b, [])))
    missing = [b for b in bones if b not in set(order)]
    if missing:
        raise ParseError(path, None, f"bones not reachable from root in :hierarchy: {', '.join(missing)}")
    out = []
    for b in order:
        d = bones[b]
        out.append(
            Bone(
                name=b,
                parent=parent[b],
                direction=d["direction"],
                length=d["length"],
                axis=d["axis"],
                axis_order=d["axis_order"],
                dofs=d["dof"],
                limits=d["limits"],
                id=d.get("id"),
            )
        )
    return tuple(out)


# ---------------------------------------------------------------- AMC


@dataclass(frozen=True)
class Motion:
    """AMC frames: ``channels[bone]`` is an array (frames, values of that bone),
    rows in the order of ``frame_numbers`` (the AMC's own frame numbers)."""

    path: str
    frame_numbers: np.ndarray
    channels: dict[str, np.ndarray]
    angle_unit: str = "deg"

    def __len__(self) -> int:
        return len(self.frame_numbers)

    def rows(self, frames) -> np.ndarray:
        """Row indices of the given AMC frame numbers; a missing one is a DataError."""
        from .errors import DataError

        lookup = {int(n): i for i, n in enumerate(self.frame_numbers)}
        rows, missing = [], []
        for n in frames:
            (rows if int(n) in lookup else missing).append(lookup.get(int(n), int(n)))
        if missing:
            lo, hi = int(self.frame_numbers[0]), int(self.frame_numbers[-1])
            shown = ", ".join(map(str, missing[:8])) + (" ..." if len(missing) > 8 else "")
            raise DataError(
                f"{self.path}: frame number(s) {shown} not in the file "
                f"(it has {len(self)} frames numbered {lo}..{hi})"
            )
        return np.asarray(rows, dtype=int)

    def select(self, frames) -> Motion:
        """The sub-motion of the given AMC frame numbers, in the order given."""
        rows = self.rows(frames)
        return Motion(
            self.path,
            self.frame_numbers[rows],
            {k: v[rows] for k, v in self.channels.items()},
            self.angle_unit,
        )


def parse_amc(
    source: str | os.PathLike, skeleton: Skeleton | None = None, text: str | None = None
) -> Motion:
    """Parse an AMC motion.  With a ``skeleton``, every frame must give each bone
    that has dofs (and the root) exactly its number of values; without one, every
    frame must give the same bones with the same counts as the first frame."""
    path, text = _read_text(source, text)
    angle_unit = skeleton.angle_unit if skeleton is not None else "deg"
    expected: dict[str, int] | None = None
    if skeleton is not None:
        expected = {"root": len(skeleton.root_order)}
        expected.update({b.name: len(b.dofs) for b in skeleton.bones if b.dofs})
    numbers: list[int] = []
    values: dict[str, list[list[float]]] = {}
    current: dict[str, list[float]] | None = None
    current_line = 0
    in_header = True

    def close_frame():
        nonlocal expected
        if current is None:
            return
        if "root" not in current:
            raise ParseError(path, current_line, f"frame {numbers[-1]} has no 'root' line")
        if expected is None:
            expected = {k: len(v) for k, v in current.items()}
        missing = [b for b in expected if b not in current]
        if missing:
            raise ParseError(path, current_line, f"frame {numbers[-1]} lacks bone(s) {', '.join(missing)}")
        for k, v in current.items():
            values.setdefault(k, []).append(v)

    for ln, line in _lines(text):
        if not line or line.startswith("#"):
            continue
        if line.startswith(":"):
            if not in_header:
                raise ParseError(path, ln, f"expected header keywords before the first frame, got {line!r}")
            key = line[1:].split()[0].upper() if len(line) > 1 else ""
            if key == "DEGREES":
                angle_unit = "deg"
            elif key == "RADIANS":
                angle_unit = "rad"
            elif key != "FULLY-SPECIFIED":
                raise ParseError(path, ln, f"unknown header keyword {line!r}")
            continue
        tokens = line.split()
        if len(tokens) == 1 and tokens[0].isascii() and tokens[0].isdigit():
            close_frame()
            number = int(tokens[0])
            if number > _MAX_FRAME:
                raise ParseError(path, ln, f"frame number {tokens[0]} is too large")
            if numbers and number <= numbers[-1]:
                raise ParseError(path, ln, f"expected a frame number above {numbers[-1]}, got {number}")
            numbers.append(number)
            current, current_line, in_header = {}, ln, False
            continue
        if current is None:
            raise ParseError(path, ln, f"expected a frame number, got {line!r}")
        bone = tokens[0]
        if expected is not None and bone not in expected:
            if skeleton is not None and skeleton.has_bone(bone):
                raise ParseError(path, ln, f"bone {bone!r} has no dofs in {skeleton.path}")
            raise ParseError(path, ln, f"unknown bone {bone!r}")
        if bone in current:
            raise ParseError(path, ln, f"bone {bone!r} given twice in frame {numbers[-1]}")
        vals = tokens[1:]
        if expected is not None and len(vals) != expected[bone]:
            raise ParseError(path, ln, f"expected {expected[bone]} values for {bone!r}, got {len(vals)}")
        current[bone] = [_number(path, ln, t, bone) for t in vals]
    close_frame()
    if not numbers:
        raise ParseError(path, None, "missing section: no frames (expected a frame number line)")
    channels = {
        k: np.asarray(v, dtype=np.float64).reshape(len(numbers), len(v[0])) for k, v in values.items()
    }
    return Motion(path, np.asarray(numbers, dtype=np.int64), channels, angle_unit)
