"""2D keypoints from a detector: COCO-17 and Human3.6M-17 files, mapped onto the 15 markers.

Two formats (docs/keypoints.md has the tables):

* ``coco17`` (:data:`COCO17`): the COCO keypoint *results* format, a JSON list
  of ``{"image_id": int, "category_id": 1, "keypoints": [x1, y1, v1, ... x17,
  y17, v17], "score": float}``, read by :func:`read_coco`, written by
  :func:`write_coco`;
* ``h36m17`` (:data:`H36M17`): the Human3.6M-17 order of 2D-to-3D lifting work,
  a ``.npy`` array (T, 17, 2) or an ``.npz`` with ``keypoints`` (T, 17, 2) and
  optional ``confidence`` (T, 17) and ``frames`` (T,), read by
  :func:`read_h36m`, written by :func:`write_h36m`.

Either reader returns a :class:`Keypoints`: the 17 raw keypoints and, through
the format's correspondence (:data:`MARKER_SOURCES`), image points of the
library's 15 markers (:data:`hgp_ppl.kinematics.MARKER_NAMES`) with a mask.
A marker is observed only where its source keypoint is (a derived marker, the
midpoint of two keypoints, only where both are); the others are NaN with mask
False.  Pixel coordinates: x to the right, y down, as the image is stored.

Malformed files raise :class:`~hgp_ppl.errors.ParseError`, one line naming the
file and, for a JSON list, the entry (counted from 0) and what was expected.
This module needs NumPy only (no JAX).
"""

from __future__ import annotations

import itertools
import json
import math
import numbers
import os
import zipfile
from dataclasses import dataclass

import numpy as np

from .errors import ParseError
from .files import atomic_write, dumps_json, read_json

#: COCO's 17 person keypoints, in COCO order.
COCO17: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)

#: The Human3.6M-17 order of 2D-to-3D lifting work (VideoPose3D and others).
H36M17: tuple[str, ...] = (
    "pelvis", "r_hip", "r_knee", "r_ankle", "l_hip", "l_knee", "l_ankle",
    "spine", "thorax", "neck_nose", "head",
    "l_shoulder", "l_elbow", "l_wrist", "r_shoulder", "r_elbow", "r_wrist",
)

#: Joint names of each format.
FORMATS: dict[str, tuple[str, ...]] = {"coco17": COCO17, "h36m17": H36M17}

#: The 15 markers (:data:`hgp_ppl.kinematics.MARKER_NAMES`, written out so that
#: this module needs no JAX; a test checks the two agree).
MARKER_NAMES: tuple[str, ...] = (
    "pelvis", "lhip", "rhip", "lknee", "rknee", "lfoot", "rfoot", "neck", "head",
    "lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist",
)

#: Per format, per marker: the alternatives it is read from, first one first.
#: Each alternative is a tuple of keypoint names whose mean is the marker (one
#: name: that keypoint; two: their midpoint), usable only when all are
#: observed.  No alternative: the marker is never observed in that format.
MARKER_SOURCES: dict[str, dict[str, tuple[tuple[str, ...], ...]]] = {
    "coco17": {
        "pelvis": (("left_hip", "right_hip"),),
        "lhip": (("left_hip",),),
        "rhip": (("right_hip",),),
        "lknee": (("left_knee",),),
        "rknee": (("right_knee",),),
        "lfoot": (("left_ankle",),),
        "rfoot": (("right_ankle",),),
        "neck": (("left_shoulder", "right_shoulder"),),
        "head": (("nose",), ("left_ear", "right_ear")),
        "lshoulder": (("left_shoulder",),),
        "rshoulder": (("right_shoulder",),),
        "lelbow": (("left_elbow",),),
        "relbow": (("right_elbow",),),
        "lwrist": (("left_wrist",),),
        "rwrist": (("right_wrist",),),
    },
    "h36m17": {
        "pelvis": (("pelvis",),),
        "lhip": (("l_hip",),),
        "rhip": (("r_hip",),),
        "lknee": (("l_knee",),),
        "rknee": (("r_knee",),),
        "lfoot": (("l_ankle",),),
        "rfoot": (("r_ankle",),),
        "neck": (("thorax",),),
        "head": (("head",),),
        "lshoulder": (("l_shoulder",),),
        "rshoulder": (("r_shoulder",),),
        "lelbow": (("l_elbow",),),
        "relbow": (("r_elbow",),),
        "lwrist": (("l_wrist",),),
        "rwrist": (("r_wrist",),),
    },
}

_COCO_KEYS = ("image_id", "category_id", "keypoints", "score")
PERSON_CATEGORY = 1


@dataclass(frozen=True, eq=False)
class Keypoints:
    """2D keypoints of T frames, in pixels (x right, y down).

    ``frames``: the frame number of each row (COCO ``image_id``, h36m
    ``frames``), increasing.  ``points`` (T, 15, 2): the 15 markers
    (:data:`MARKER_NAMES`), NaN where ``mask`` (T, 15) is False.  ``raw``
    (T, 17, 2): the file's keypoints in its format's order (:attr:`joints`),
    NaN where missing; ``confidence`` (T, 17) as the file gives it (COCO ``v``;
    h36m ``confidence``, or 1 where a point is given and 0 where it is NaN).
    ``format`` is ``"coco17"`` or ``"h36m17"``, ``source`` the file read.
    """

    frames: list[int]
    points: np.ndarray
    mask: np.ndarray
    raw: np.ndarray
    confidence: np.ndarray
    format: str
    source: str

    @property
    def joints(self) -> tuple[str, ...]:
        """Names of the 17 raw keypoints, in order."""
        return FORMATS[self.format]

    @property
    def marker_names(self) -> tuple[str, ...]:
        """The names of the 15 markers of ``points`` (:data:`MARKER_NAMES`)."""
        return MARKER_NAMES

    def __len__(self) -> int:
        return len(self.frames)


def _check_format(format: str) -> tuple[str, ...]:
    if format not in FORMATS:
        raise ValueError(f"unknown keypoint format {format!r}: expected one of {', '.join(FORMATS)}")
    return FORMATS[format]


def _check_min_confidence(min_confidence) -> float:
    value = float(min_confidence)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"min_confidence must be a finite number >= 0, got {min_confidence!r}")
    return value


def markers_from_keypoints(raw, format: str) -> tuple[np.ndarray, np.ndarray]:
    """The 15 markers ``(..., 15, 2)`` and their mask ``(..., 15)`` from
    keypoints ``raw`` ``(..., 17, 2)`` of ``format`` (NaN = missing), by
    :data:`MARKER_SOURCES`: each marker from its first alternative whose
    keypoints are all present; NaN and False where none is."""
    names = _check_format(format)
    raw = np.asarray(raw, dtype=np.float64)
    if raw.shape[-2:] != (len(names), 2):
        raise ValueError(f"expected keypoints (..., {len(names)}, 2), got shape {raw.shape}")
    present = np.all(np.isfinite(raw), axis=-1)
    points = np.full(raw.shape[:-2] + (len(MARKER_NAMES), 2), np.nan)
    mask = np.zeros(raw.shape[:-2] + (len(MARKER_NAMES),), dtype=bool)
    for m, marker in enumerate(MARKER_NAMES):
        for alternative in MARKER_SOURCES[format][marker]:
            idx = [names.index(n) for n in alternative]
            ok = np.all(present[..., idx], axis=-1) & ~mask[..., m]
            value = raw[..., idx, :].mean(axis=-2)
            points[..., m, :] = np.where(ok[..., None], value, points[..., m, :])
            mask[..., m] |= ok
    return points, mask


def _keypoints(path, frames, raw, confidence, format, min_confidence) -> Keypoints:
    raw = np.array(raw, dtype=np.float64)
    confidence = np.array(confidence, dtype=np.float64)
    missing = ~np.all(np.isfinite(raw), axis=-1) | (confidence <= 0) | (confidence < min_confidence)
    raw[missing] = np.nan
    points, mask = markers_from_keypoints(raw, format)
    return Keypoints(frames=[int(f) for f in frames], points=points, mask=mask, raw=raw,
                     confidence=confidence, format=format, source=os.fspath(path))


# ---------------------------------------------------------------- COCO


def _is_number(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _is_integer(x) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def _read_json(path: str):
    return read_json(path, "a JSON list of COCO keypoint results")


def read_coco(path: str | os.PathLike, *, min_confidence: float = 0.0) -> Keypoints:
    """Read a COCO keypoint results file (a JSON list of ``{"image_id",
    "category_id", "keypoints", "score"}``).

    * ``image_id`` (an integer >= 0) is the frame number; ``frames`` are the
      image ids present, sorted (an image without an entry is simply absent).
    * Only people (``category_id`` 1) are read; entries of other categories are
      skipped without an error (they must still be well formed).
    * One person per image: of several entries with one ``image_id`` the one
      with the highest ``score`` is kept (the first in the file on a tie).
    * A keypoint with ``v <= 0`` or ``v < min_confidence`` is missing.

    Anything else is a :class:`ParseError` naming the file and the entry
    (counted from 0): not a JSON list, an entry that is not an object, a
    missing key, ``keypoints`` not 51 numbers, a non-finite number, a
    non-integer ``image_id``/``category_id``, bad JSON (with its line and
    column), an empty file, no person entry at all.
    """
    path = os.fspath(path)
    min_confidence = _check_min_confidence(min_confidence)
    data = _read_json(path)
    if not isinstance(data, list):
        raise ParseError(path, None, f"expected a JSON list of COCO keypoint results, got a JSON "
                         f"{_json_kind(data)}")
    best: dict[int, tuple[float, int, list]] = {}
    for i, entry in enumerate(data):
        where = f"entry {i}"
        if not isinstance(entry, dict):
            raise ParseError(path, None, f"{where}: expected an object with keys {', '.join(_COCO_KEYS)}, "
                             f"got a JSON {_json_kind(entry)}")
        for key in _COCO_KEYS:
            if key not in entry:
                raise ParseError(path, None, f"{where}: missing key {key!r} (expected keys "
                                 f"{', '.join(_COCO_KEYS)})")
        image_id, category, kp, score = (entry[k] for k in _COCO_KEYS)
        if not _is_integer(image_id) or image_id < 0:
            raise ParseError(path, None, f"{where}: image_id must be an integer >= 0 (the frame number), "
                             f"got {_short(image_id)}")
        if not _is_integer(category):
            raise ParseError(path, None, f"{where}: category_id must be an integer, got {_short(category)}")
        if not isinstance(kp, list) or len(kp) != 3 * len(COCO17) or not all(_is_number(x) for x in kp):
            got = f"{len(kp)} values" if isinstance(kp, list) else f"a JSON {_json_kind(kp)}"
            if isinstance(kp, list) and len(kp) == 3 * len(COCO17):
                bad = next(j for j, x in enumerate(kp) if not _is_number(x))
                got = f"{_short(kp[bad])} at keypoints[{bad}]"
            raise ParseError(path, None, f"{where}: keypoints must be {3 * len(COCO17)} numbers "
                             f"(x, y, v for each of the 17 COCO joints), got {got}")
        bad = next((j for j, x in enumerate(kp) if not math.isfinite(x)), None)
        if bad is not None:
            raise ParseError(path, None, f"{where}: keypoints[{bad}] is {kp[bad]}, expected a finite number")
        if not _is_number(score) or not math.isfinite(score):
            raise ParseError(path, None, f"{where}: score must be a finite number, got {_short(score)}")
        if category != PERSON_CATEGORY:
            continue
        if image_id not in best or score > best[image_id][0]:
            best[image_id] = (float(score), i, kp)
    if not best:
        raise ParseError(path, None, f"no person detections (category_id {PERSON_CATEGORY}) in "
                         f"{len(data)} entries")
    frames = sorted(best)
    values = np.asarray([best[f][2] for f in frames], dtype=np.float64).reshape(len(frames), len(COCO17), 3)
    return _keypoints(path, frames, values[..., :2], values[..., 2], "coco17", min_confidence)


def _json_kind(x) -> str:
    if isinstance(x, dict):
        return "object"
    if isinstance(x, list):
        return "list"
    if isinstance(x, str):
        return "string"
    if isinstance(x, bool):
        return "boolean"
    if x is None:
        return "null"
    return "number"


def _short(x) -> str:
    text = json.dumps(x) if not isinstance(x, float) or math.isfinite(x) else repr(x)
    return text if len(text) <= 40 else text[:37] + "..."


def _check_frames(frames, n: int) -> list[int]:
    frames = list(frames)
    if len(frames) != n:
        raise ValueError(f"{len(frames)} frame numbers for {n} frames of keypoints")
    for f in frames:
        if not _is_integer(f) or f < 0:
            raise ValueError(f"frame numbers must be integers >= 0, got {f!r}")
    out = [int(f) for f in frames]
    if len(set(out)) != len(out):
        raise ValueError("frame numbers must be distinct")
    return out


def _check_raw(raw17, what: str = "raw17") -> np.ndarray:
    raw17 = np.asarray(raw17, dtype=np.float64)
    if raw17.ndim != 3 or raw17.shape[1:] != (17, 2):
        raise ValueError(f"{what} must be (T, 17, 2), got shape {raw17.shape}")
    return raw17


def write_coco(path: str | os.PathLike, frames, raw17, visible, score: float = 1.0) -> None:
    """Write keypoints as a COCO results file (atomically), one person per
    frame: ``image_id`` = the frame number, ``category_id`` 1, ``score``.

    ``raw17`` (T, 17, 2) in COCO order (:data:`COCO17`), ``visible`` (T, 17)
    bool.  A visible keypoint is written ``x, y, 1``; any other ``0, 0, 0``
    (COCO's "not labelled").  A visible keypoint must be finite."""
    raw17 = _check_raw(raw17)
    frames = _check_frames(frames, raw17.shape[0])
    visible = np.asarray(visible, dtype=bool)
    if visible.shape != raw17.shape[:2]:
        raise ValueError(f"visible must be {raw17.shape[:2]}, got shape {visible.shape}")
    if not np.all(np.isfinite(raw17[visible])):
        raise ValueError("a visible keypoint is not finite")
    if not math.isfinite(float(score)):
        raise ValueError(f"score must be finite, got {score!r}")
    entries = []
    for n, xy, vis in zip(frames, raw17, visible):
        kp = []
        for (x, y), v in zip(xy.tolist(), vis.tolist()):
            kp.extend((round(x, 4), round(y, 4), 1) if v else (0, 0, 0))
        entries.append({"image_id": n, "category_id": PERSON_CATEGORY, "keypoints": kp, "score": float(score)})
    text = dumps_json(entries, path, indent=None)
    with atomic_write(path, "w") as fh:
        fh.write(text)


# ---------------------------------------------------------------- Human3.6M-17


def _array_problem(a: np.ndarray, shape: str, ok_shape: bool) -> str | None:
    if not ok_shape:
        return f"expected shape {shape}, got {a.shape}"
    if a.dtype.kind not in "iuf":
        return f"expected numbers, got dtype {a.dtype}"
    return None


def _load_problem(err: BaseException) -> str:
    if "pickle" in str(err):
        return "holds pickled (object) arrays, which are never loaded (expected numbers)"
    return f"truncated or corrupt .npy/.npz file ({' '.join(str(err).split())[:80]})"


def read_h36m(path: str | os.PathLike, *, min_confidence: float = 0.0) -> Keypoints:
    """Read Human3.6M-17 keypoints (:data:`H36M17` order, pixels).

    A ``.npy`` holds (T, 17, 2); an ``.npz`` holds ``keypoints`` (T, 17, 2)
    and, optionally, ``confidence`` (T, 17) and ``frames`` (T,) (increasing
    integers >= 0; default 0 .. T-1).  Which of the two a file is comes from
    its contents, not its name.  A point with a NaN coordinate, or a
    confidence <= 0 or below ``min_confidence``, is missing.  Pickled
    (object) arrays are never loaded.  A bad shape or dtype, a missing
    ``keypoints``, an infinite value or unreadable contents is a
    :class:`ParseError` naming the file (and the array)."""
    path = os.fspath(path)
    min_confidence = _check_min_confidence(min_confidence)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
    except OSError as err:
        raise ParseError(path, None, f"cannot read file ({err.strerror or err})") from None
    if magic != b"\x93NUMPY" and magic[:4] != b"PK\x03\x04":
        raise ParseError(path, None, "not a .npy or .npz file (expected keypoints (T, 17, 2))")
    try:
        loaded = np.load(path, allow_pickle=False)
    except OSError as err:
        raise ParseError(path, None, f"cannot read file ({err.strerror or err})") from None
    except (ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ParseError(path, None, _load_problem(err)) from None
    confidence = frames = None
    if isinstance(loaded, np.ndarray):
        keypoints, what = loaded, "the array"
    else:
        with loaded as z:
            if "keypoints" not in z.files:
                raise ParseError(path, None, f"no array 'keypoints' (expected keypoints (T, 17, 2) and optional "
                                 f"confidence (T, 17), frames (T,)); it has {', '.join(z.files) or 'none'}")
            try:
                keypoints = z["keypoints"]
                confidence = z["confidence"] if "confidence" in z.files else None
                frames = z["frames"] if "frames" in z.files else None
            except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
                raise ParseError(path, None, _load_problem(err)) from None
        what = "keypoints"
    problem = _array_problem(keypoints, "(T, 17, 2)", keypoints.ndim == 3 and keypoints.shape[1:] == (17, 2))
    if problem is None and keypoints.shape[0] == 0:
        problem = "no frames (T = 0)"
    if problem is None and np.isinf(keypoints).any():
        problem = "holds an infinite value (NaN marks a missing point)"
    if problem:
        raise ParseError(path, None, f"{what}: {problem}")
    T = keypoints.shape[0]
    if confidence is not None:
        problem = _array_problem(confidence, f"({T}, 17)", confidence.shape == (T, 17))
        if problem is None and not np.isfinite(confidence).all():
            problem = "holds a non-finite value"
        if problem:
            raise ParseError(path, None, f"confidence: {problem}")
    if frames is not None:
        problem = None
        if frames.shape != (T,):
            problem = f"expected shape ({T},), got {frames.shape}"
        elif frames.dtype.kind not in "iu":
            problem = f"expected integers, got dtype {frames.dtype}"
        elif T and (frames.min() < 0 or np.any(np.diff(frames) <= 0)):
            problem = "expected increasing integers >= 0"
        if problem:
            raise ParseError(path, None, f"frames: {problem}")
    points = keypoints.astype(np.float64)
    if confidence is None:
        confidence = np.all(np.isfinite(points), axis=-1).astype(np.float64)
    frames = range(T) if frames is None else frames.tolist()
    return _keypoints(path, frames, points, confidence, "h36m17", min_confidence)


def write_h36m(path: str | os.PathLike, frames, raw17, confidence) -> None:
    """Write Human3.6M-17 keypoints as an ``.npz`` (atomically, whatever the
    name): ``keypoints`` (T, 17, 2) float64, NaN where missing,
    ``confidence`` (T, 17) float64, ``frames`` (T,) int64 (increasing).
    Where ``confidence <= 0`` the point is written NaN."""
    raw17 = _check_raw(raw17).copy()
    frames = _check_frames(frames, raw17.shape[0])
    if any(b <= a for a, b in itertools.pairwise(frames)):
        raise ValueError("frame numbers must be increasing")
    confidence = np.asarray(confidence, dtype=np.float64)
    if confidence.shape != raw17.shape[:2]:
        raise ValueError(f"confidence must be {raw17.shape[:2]}, got shape {confidence.shape}")
    if not np.all(np.isfinite(confidence)):
        raise ValueError("confidence holds a non-finite value")
    raw17[confidence <= 0] = np.nan
    if np.isinf(raw17).any():
        raise ValueError("raw17 holds an infinite value")
    with atomic_write(path, "wb") as fh:
        np.savez(fh, keypoints=raw17, confidence=confidence, frames=np.asarray(frames, dtype=np.int64))


# ---------------------------------------------------------------- dispatch


def read_keypoints(path: str | os.PathLike, format: str, *, min_confidence: float = 0.0) -> Keypoints:
    """Read keypoints of ``format`` (``"coco17"``: :func:`read_coco`,
    ``"h36m17"``: :func:`read_h36m`)."""
    _check_format(format)
    reader = read_coco if format == "coco17" else read_h36m
    return reader(path, min_confidence=min_confidence)
