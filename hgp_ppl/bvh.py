"""Biovision BVH files: a reader and its own forward kinematics (NumPy).

:func:`parse_bvh` reads the joint hierarchy (names, parents, offsets, channel
lists in file order, End Sites), the frame count, the frame time and the
motion as an array (frames, channels).  It copes with CRLF, LF and lone-CR line
endings, tabs, trailing spaces, odd indentation, keywords and channel names in
any letter case and a ``{`` on the same line as its ``ROOT``/``JOINT``/``End
Site``.  Anything else malformed raises :class:`hgp_ppl.errors.ParseError`
naming the file, the line and what was expected; nothing else escapes.

:func:`bvh_positions` is the BVH convention: a joint's rotation channels apply
in their listed order as intrinsic rotations (``Zrotation Yrotation
Xrotation`` gives ``R_local = Rz·Ry·Rx``), ``R_global = R_parent_global ·
R_local`` and ``position = parent_position + R_parent_global · (offset + t)``,
where ``t`` holds the joint's position channels (zero where it has none).  The
root's parent is the world (identity, origin), so the root sits at its
``OFFSET`` plus its position channels.

Lengths in a BVH file have no stated unit.  ``mm_per_unit`` (an argument of
both functions, kept on the :class:`Bvh`) scales them to millimetres; CMU's
BVH release uses the ASF skeleton unit, ``1 unit = 25.4 / 0.45 mm``
(:data:`CMU_MM_PER_UNIT`).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import DataError, ParseError

#: Millimetres per length unit in CMU's BVH release (its ASF unit, 1/0.45 inch).
CMU_MM_PER_UNIT = 25.4 / 0.45

#: Channel names, as written in the canonical spelling.
CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_BY_LOWER = {c.lower(): c for c in CHANNELS}

_LINE_BREAK = re.compile(r"\r\n|\r|\n")
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")
_INTEGER = re.compile(r"[0-9]+\Z")


@dataclass(frozen=True)
class BvhJoint:
    """One joint (or End Site) of a BVH hierarchy.

    ``offset`` is in file units; ``channels`` are the canonical channel names in
    file order and ``first_channel`` the motion column of the first of them.
    An End Site is named ``"<parent name> End Site"`` (a name no real joint can
    have) and has no channels.
    """

    name: str
    parent: int  # index into Bvh.joints, -1 for a ROOT
    offset: tuple[float, float, float]
    channels: tuple[str, ...] = ()
    first_channel: int = 0
    end_site: bool = False
    line: int = 0  # line of its ROOT / JOINT / End Site keyword


@dataclass(frozen=True, eq=False)
class Bvh:
    """A parsed BVH file.  ``joints`` are in file order (parents first);
    ``motion`` is (frames, channels) in file units and degrees."""

    path: str
    joints: tuple[BvhJoint, ...]
    frame_time: float
    motion: np.ndarray
    mm_per_unit: float = 1.0
    _index: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        self._index.update({j.name: i for i, j in enumerate(self.joints)})

    @property
    def frame_count(self) -> int:
        """The number of frames (rows of ``motion``)."""
        return int(self.motion.shape[0])

    def __len__(self) -> int:
        return self.frame_count

    @property
    def frame_rate(self) -> float:
        """Frames per second: 1 / ``frame_time``."""
        return 1.0 / self.frame_time

    @property
    def num_channels(self) -> int:
        """The number of channels per frame (columns of ``motion``)."""
        return int(self.motion.shape[1])

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Every joint's name, End Sites included, in the rows of :func:`bvh_positions`."""
        return tuple(j.name for j in self.joints)

    @property
    def parents(self) -> tuple[int, ...]:
        """Each joint's parent index into ``joints`` (-1 for a ROOT), in file order."""
        return tuple(j.parent for j in self.joints)

    def index(self, name: str) -> int:
        """Row of joint ``name`` in :func:`bvh_positions`."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"{self.path} has no joint {name!r}") from None

    def joint(self, name: str) -> BvhJoint:
        """The joint named ``name``; a :class:`KeyError` naming the file if there is none."""
        return self.joints[self.index(name)]

    def has_joint(self, name: str) -> bool:
        """Whether the file has a joint named ``name``."""
        return name in self._index

    def column(self, joint: str, channel: str) -> int:
        """Motion column of ``joint``'s ``channel`` (e.g. ``"Zrotation"``)."""
        j = self.joint(joint)
        canonical = _CHANNEL_BY_LOWER.get(channel.lower())
        if canonical not in j.channels:
            raise KeyError(f"joint {joint!r} of {self.path} has no channel {channel!r}")
        return j.first_channel + j.channels.index(canonical)

    @property
    def channel_names(self) -> tuple[str, ...]:
        """``"Joint.Channel"`` for every motion column."""
        return tuple(f"{j.name}.{c}" for j in self.joints for c in j.channels)

    def with_units(self, mm_per_unit: float) -> Bvh:
        """The same file with another length scale."""
        return replace(self, mm_per_unit=_check_scale(mm_per_unit), _index={})


# ---------------------------------------------------------------- reading


def _check_scale(mm_per_unit) -> float:
    value = float(mm_per_unit)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"mm_per_unit must be a positive finite number, got {mm_per_unit!r}")
    return value


def _decode(raw: bytes) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")


def _read(source, text) -> tuple[str, str]:
    path = str(source)
    if isinstance(text, (bytes, bytearray)):
        text = _decode(bytes(text))
    elif text is None:
        try:
            with open(path, "rb") as fh:
                raw = fh.read()
        except OSError as err:
            raise ParseError(path, None, f"cannot read file ({err.strerror})") from None
        text = _decode(raw)
    text = text.removeprefix("\ufeff")
    return path, text


def _number(path, line, token, what) -> float:
    if not _NUMBER.match(token):
        raise ParseError(path, line, f"expected a number for {what}, got {token!r}")
    value = float(token)
    if not math.isfinite(value):
        raise ParseError(path, line, f"expected a finite number for {what}, got {token!r}")
    return value


class _Open:
    """A ROOT / JOINT / End Site block being read."""

    __slots__ = ("braced", "channels", "end_site", "has_child", "index", "line", "name", "offset")

    def __init__(self, index, name, line, end_site):
        self.index, self.name, self.line, self.end_site = index, name, line, end_site
        self.braced = False
        self.offset = None
        self.channels = None
        self.has_child = False

    def what(self) -> str:
        return f"End Site of {self.name!r}" if self.end_site else f"joint {self.name!r}"


def parse_bvh(
    source: str | os.PathLike, text: str | bytes | None = None, *, mm_per_unit: float = 1.0
) -> Bvh:
    """Parse a BVH file from ``source`` (a path), or from ``text`` if given
    (``source`` then only names it in error messages).  ``mm_per_unit`` is kept
    on the result for :func:`bvh_positions` (use :data:`CMU_MM_PER_UNIT` for
    CMU files)."""
    scale = _check_scale(mm_per_unit)
    path, text = _read(source, text)
    lines = _LINE_BREAK.split(text)

    # ---- hierarchy
    joints: list[dict] = []
    names: dict[str, int] = {}
    stack: list[_Open] = []
    n_channels = 0
    seen_hierarchy = False
    motion_line = None
    last_nonblank = 0
    ln = 0

    def new_block(line_no, name, end_site):
        parent = stack[-1].index if stack else -1
        if stack:
            stack[-1].has_child = True
        joints.append({"name": name, "parent": parent, "line": line_no, "end_site": end_site})
        stack.append(_Open(len(joints) - 1, name, line_no, end_site))

    def close_block(line_no):
        nonlocal n_channels
        block = stack.pop()
        if block.offset is None:
            raise ParseError(path, line_no, f"expected an OFFSET line in {block.what()} (opened at line {block.line})")
        if block.channels is None and not block.end_site:
            raise ParseError(path, line_no, f"expected a CHANNELS line in {block.what()} (opened at line {block.line})")
        j = joints[block.index]
        j["offset"] = block.offset
        j["channels"] = tuple(block.channels or ())

    for ln, raw_line in enumerate(lines, start=1):
        tokens = raw_line.split()
        if not tokens:
            continue
        last_nonblank = ln
        key = tokens[0].upper()
        if not seen_hierarchy:
            if key != "HIERARCHY" or len(tokens) != 1:
                raise ParseError(path, ln, f"expected 'HIERARCHY' to open the file, got {raw_line.strip()!r}")
            seen_hierarchy = True
            continue
        if key == "MOTION":
            if stack:
                raise ParseError(
                    path, ln, f"expected '}}' closing {stack[-1].what()} (opened at line {stack[-1].line}) before MOTION"
                )
            if not joints:
                raise ParseError(path, ln, "expected a ROOT joint before MOTION")
            if len(tokens) != 1:
                raise ParseError(path, ln, f"expected 'MOTION' alone on its line, got {raw_line.strip()!r}")
            motion_line = ln
            break
        if stack and stack[-1].braced is False and key != "{":
            raise ParseError(path, ln, f"expected '{{' opening {stack[-1].what()}, got {raw_line.strip()!r}")
        if key in ("ROOT", "JOINT"):
            if key == "ROOT" and stack:
                raise ParseError(path, ln, f"expected 'JOINT' inside {stack[-1].what()}, got 'ROOT'")
            if key == "JOINT" and not stack:
                raise ParseError(path, ln, "expected 'ROOT' (or MOTION) at the top level, got 'JOINT'")
            if stack and stack[-1].end_site:
                raise ParseError(path, ln, "an End Site may not have child joints")
            rest = tokens[1:]
            opened = bool(rest) and rest[-1] == "{"
            if opened:
                rest = rest[:-1]
            if len(rest) != 1:
                raise ParseError(path, ln, f"expected '{key} NAME', got {raw_line.strip()!r}")
            name = rest[0]
            if name in names:
                raise ParseError(path, ln, f"joint {name!r} defined twice (first at line {joints[names[name]]['line']})")
            if "{" in name or "}" in name:
                raise ParseError(path, ln, f"expected a joint name, got {name!r}")
            _require_header_done(path, ln, stack)
            names[name] = len(joints)
            new_block(ln, name, False)
            stack[-1].braced = opened
            continue
        if key == "END":
            rest = tokens[1:]
            opened = bool(rest) and rest[-1] == "{"
            if opened:
                rest = rest[:-1]
            if len(rest) != 1 or rest[0].upper() != "SITE":
                raise ParseError(path, ln, f"expected 'End Site', got {raw_line.strip()!r}")
            if not stack:
                raise ParseError(path, ln, "expected 'ROOT' at the top level, got 'End Site'")
            if stack[-1].end_site:
                raise ParseError(path, ln, "an End Site may not have an End Site")
            _require_header_done(path, ln, stack)
            site = f"{stack[-1].name} End Site"
            count = 1
            while site in names:  # a second End Site of the same joint
                count += 1
                site = f"{stack[-1].name} End Site {count}"
            names[site] = len(joints)
            new_block(ln, site, True)
            stack[-1].braced = opened
            continue
        if all(t in ("{", "}") for t in tokens):
            for t in tokens:
                if t == "{":
                    if not stack or stack[-1].braced:
                        raise ParseError(path, ln, "unexpected '{' (expected one after ROOT, JOINT or End Site)")
                    stack[-1].braced = True
                else:
                    if not stack:
                        raise ParseError(path, ln, "unbalanced '}': no joint is open here")
                    if not stack[-1].braced:
                        raise ParseError(path, ln, f"expected '{{' opening {stack[-1].what()}, got '}}'")
                    close_block(ln)
            continue
        if key == "OFFSET":
            if not stack:
                raise ParseError(path, ln, "expected 'ROOT' at the top level, got 'OFFSET'")
            block = stack[-1]
            if block.offset is not None:
                raise ParseError(path, ln, f"second OFFSET line in {block.what()}")
            if block.has_child:
                raise ParseError(path, ln, f"expected OFFSET before the children of {block.what()}")
            if len(tokens) != 4:
                raise ParseError(path, ln, f"expected 'OFFSET X Y Z' (3 numbers), got {len(tokens) - 1} values")
            block.offset = tuple(_number(path, ln, t, f"OFFSET of {block.what()}") for t in tokens[1:])
            continue
        if key == "CHANNELS":
            if not stack:
                raise ParseError(path, ln, "expected 'ROOT' at the top level, got 'CHANNELS'")
            block = stack[-1]
            if block.end_site:
                raise ParseError(path, ln, "an End Site has no channels")
            if block.channels is not None:
                raise ParseError(path, ln, f"second CHANNELS line in {block.what()}")
            if block.has_child:
                raise ParseError(path, ln, f"expected CHANNELS before the children of {block.what()}")
            if len(tokens) < 2 or not _INTEGER.match(tokens[1]):
                raise ParseError(path, ln, "expected 'CHANNELS N NAME...' with a whole number N")
            count = int(tokens[1])
            listed = tokens[2:]
            if count != len(listed):
                raise ParseError(path, ln, f"CHANNELS says {count} channels but lists {len(listed)}")
            chans = []
            for t in listed:
                canonical = _CHANNEL_BY_LOWER.get(t.lower())
                if canonical is None:
                    raise ParseError(
                        path, ln, f"unknown channel name {t!r} (expected one of {', '.join(CHANNELS)})"
                    )
                if canonical in chans:
                    raise ParseError(path, ln, f"channel {t!r} listed twice")
                chans.append(canonical)
            block.channels = chans
            joints[block.index]["first_channel"] = n_channels
            n_channels += len(chans)
            continue
        if key == "HIERARCHY":
            raise ParseError(path, ln, "second 'HIERARCHY' line")
        raise ParseError(path, ln, f"unknown keyword {tokens[0]!r} in the hierarchy")

    if not seen_hierarchy:
        raise ParseError(path, None, "empty file: expected 'HIERARCHY'")
    if motion_line is None:
        if stack:
            raise ParseError(
                path, last_nonblank, f"expected '}}' closing {stack[-1].what()} (opened at line {stack[-1].line})"
            )
        raise ParseError(path, None, "missing MOTION section")

    # ---- motion header
    header: dict[str, tuple[int, str]] = {}
    data_start = len(lines) + 1
    for ln in range(motion_line + 1, len(lines) + 1):
        line = lines[ln - 1].strip()
        if not line:
            continue
        if "frames" not in header:
            m = re.match(r"frames\s*:\s*(.*)\Z", line, re.IGNORECASE)
            if not m:
                raise ParseError(path, ln, f"expected 'Frames: N' after MOTION, got {line!r}")
            if not _INTEGER.match(m.group(1)):
                raise ParseError(path, ln, f"expected a whole number of frames, got {m.group(1)!r}")
            header["frames"] = (ln, m.group(1))
            continue
        m = re.match(r"frame\s+time\s*:\s*(.*)\Z", line, re.IGNORECASE)
        if not m:
            raise ParseError(path, ln, f"expected 'Frame Time: SECONDS' after 'Frames:', got {line!r}")
        header["time"] = (ln, m.group(1))
        data_start = ln + 1
        break
    if "frames" not in header:
        raise ParseError(path, motion_line, "expected 'Frames: N' after MOTION (the file ends)")
    if "time" not in header:
        raise ParseError(path, header["frames"][0], "expected 'Frame Time: SECONDS' after this line (the file ends)")
    frames_line, frames_text = header["frames"]
    time_line, time_text = header["time"]
    frame_count = int(frames_text)
    frame_time = _number(path, time_line, time_text, "Frame Time")
    if frame_time <= 0:
        raise ParseError(path, time_line, f"expected a positive Frame Time, got {time_text!r}")
    if n_channels == 0 and frame_count > 0:
        raise ParseError(path, frames_line, f"Frames: {frame_count}, but the hierarchy declares no channels")

    # ---- motion lines
    columns = _column_names(joints)
    rows: list[list[float]] = []
    for ln in range(data_start, len(lines) + 1):
        tokens = lines[ln - 1].split()
        if not tokens:
            continue
        if len(rows) == frame_count:
            raise ParseError(
                path, ln, f"more motion lines than 'Frames: {frame_count}' (line {frames_line}) announces"
            )
        if len(tokens) != n_channels:
            raise ParseError(path, ln, f"expected {n_channels} values on a motion line, got {len(tokens)}")
        row = []
        for i, t in enumerate(tokens):
            if _NUMBER.match(t):
                v = float(t)
                if math.isfinite(v):
                    row.append(v)
                    continue
            raise ParseError(path, ln, f"expected a finite number for value {i + 1} ({columns[i]}), got {t!r}")
        rows.append(row)
    if len(rows) != frame_count:
        raise ParseError(
            path, frames_line, f"'Frames: {frame_count}' but the file has {len(rows)} motion line(s)"
        )
    motion = np.asarray(rows, dtype=np.float64).reshape(frame_count, n_channels)
    built = tuple(
        BvhJoint(
            name=j["name"],
            parent=j["parent"],
            offset=j["offset"],
            channels=j["channels"],
            first_channel=j.get("first_channel", 0),
            end_site=j["end_site"],
            line=j["line"],
        )
        for j in joints
    )
    return Bvh(path=path, joints=built, frame_time=frame_time, motion=motion, mm_per_unit=scale)


def _require_header_done(path, ln, stack):
    """A child opens: its parent must have had its OFFSET (and CHANNELS) first."""
    if not stack:
        return
    block = stack[-1]
    if block.offset is None:
        raise ParseError(path, ln, f"expected OFFSET in {block.what()} before its children")
    if block.channels is None:
        raise ParseError(path, ln, f"expected CHANNELS in {block.what()} before its children")


def _column_names(joints) -> list[str]:
    return [f"{j['name']}.{c}" for j in joints for c in j["channels"]]


# ---------------------------------------------------------------- kinematics


def _elementary(axis: int, degrees: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations about ``axis`` (0, 1, 2) by ``degrees`` (F,)."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    i, j = (axis + 1) % 3, (axis + 2) % 3  # cyclic: x -> (y, z), y -> (z, x), z -> (x, y)
    R = np.zeros(a.shape + (3, 3))
    R[..., axis, axis] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def _rows(bvh: Bvh, frame_rows) -> np.ndarray:
    if frame_rows is None:
        return bvh.motion
    rows = np.asarray(list(frame_rows) if not isinstance(frame_rows, np.ndarray) else frame_rows)
    if rows.size and (rows.dtype.kind not in "iu" or rows.min() < 0 or rows.max() >= bvh.frame_count):
        raise DataError(
            f"{bvh.path}: frame rows must be whole numbers in 0..{bvh.frame_count - 1} (motion lines, 0-based)"
        )
    return bvh.motion[rows.astype(int).reshape(-1)]


def bvh_transforms(bvh: Bvh, frame_rows=None, *, mm_per_unit: float | None = None):
    """World positions (frames, joints, 3) and rotations (frames, joints, 3, 3)
    of every joint (End Sites included, rows as in ``bvh.joint_names``) for the
    motion lines ``frame_rows`` (0-based; None for all).  Positions are in mm
    at ``mm_per_unit`` (default ``bvh.mm_per_unit``)."""
    scale = bvh.mm_per_unit if mm_per_unit is None else _check_scale(mm_per_unit)
    motion = _rows(bvh, frame_rows)
    F = motion.shape[0]
    positions = np.zeros((F, len(bvh.joints), 3))
    rotations = np.zeros((F, len(bvh.joints), 3, 3))
    eye = np.broadcast_to(np.eye(3), (F, 3, 3))
    for k, j in enumerate(bvh.joints):
        R_local = eye
        t = np.zeros((F, 3))
        for c_i, name in enumerate(j.channels):
            col = motion[:, j.first_channel + c_i]
            axis = "XYZ".index(name[0])
            if name.endswith("rotation"):
                R_local = R_local @ _elementary(axis, col)
            else:
                t[:, axis] = col
        local_t = np.asarray(j.offset) + t
        if j.parent < 0:
            R_parent, p_parent = eye, np.zeros((F, 3))
        else:
            R_parent, p_parent = rotations[:, j.parent], positions[:, j.parent]
        positions[:, k] = p_parent + np.einsum("fij,fj->fi", R_parent, local_t)
        rotations[:, k] = R_parent @ R_local
    return positions * scale, rotations


def bvh_positions(bvh: Bvh, frame_rows=None, *, mm_per_unit: float | None = None) -> np.ndarray:
    """World positions (frames, joints, 3) of every joint, End Sites included
    (rows as in ``bvh.joint_names``), in mm at ``mm_per_unit`` (default
    ``bvh.mm_per_unit``; 1.0 keeps file units), for the 0-based motion lines
    ``frame_rows`` (None for all)."""
    return bvh_transforms(bvh, frame_rows, mm_per_unit=mm_per_unit)[0]
