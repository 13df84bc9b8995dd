"""Saving and loading trained models, without pickle.

A model file is a NumPy ``.npz`` archive holding the arrays and one
``meta.json`` entry: the JSON description (format name and version, the tree,
the activities, the training configuration, whether training converged, the
skeleton and the caller's ``extra`` metadata).  The GPDM baseline has its own
file format (:func:`hgp_ppl.gpdm.save_gpdms`), read with the same
:class:`Archive`.

Loading trusts nothing in the file:

* ``meta.json`` is read first, and only if its size is under
  :data:`MAX_META_BYTES`; the array entries the model needs are derived from
  it, and each is read only after its uncompressed size (the zip directory's
  and the ``.npy`` header's shape × item size) and its shape have been checked
  (:data:`MAX_ENTRY_BYTES`).  Entries the description does not name are
  ignored, never read: they cannot cost memory, and they cannot change the
  model either.
* every number must be finite and plausible (:func:`check_trained`): poses,
  latents and means within ±:data:`MAX_ABS`, kernel log-parameters within
  :data:`LOG_PARAM_RANGE`, scales within :data:`SCALE_RANGE`; shapes must agree
  with the tree, the activities and the skeleton's pose vector; leaf channels
  must be the pose channels of the leaf's bones; activity rows must be
  contiguous and cover the training frames; each activity's dynamics prior is
  one the trainer knows; a sparse node's inducing inputs (``inducing/NODE``)
  are there exactly for the nodes the configuration makes sparse, with the
  configured count.

Any failure raises :class:`~hgp_ppl.errors.ParseError` naming the file and
what was expected.  Saving checks the same (a model with a NaN is refused,
:class:`~hgp_ppl.errors.DataError`, rather than written) and writes atomically
(:func:`hgp_ppl.files.atomic_write`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import struct
import tokenize
import zipfile
import zlib

import numpy as np

from .acclaim import ROOT_CHANNELS, ROTATION_DOFS, Bone, Skeleton
from .errors import DataError, ParseError
from .files import atomic_write, dumps_json
from .hierarchy import NodeSpec, TreeSpec
from .kernels import RBFBiasParams
from .sparse import APPROXIMATIONS
from .state import DYNAMICS, Activity, FitConfig, TrainedHGPLVM

FORMAT = "hgp-ppl-model"
VERSION = 1

#: Largest ``meta.json`` entry read (bytes, uncompressed).
MAX_META_BYTES = 4 * 2**20
#: Largest array entry read (bytes, uncompressed): far above any real model
#: (the §5.1 model's largest entry, ``poses``, is 32 kB).
MAX_ENTRY_BYTES = 256 * 2**20
#: At most this many entries in an archive, tree nodes, skeleton bones and activities.
MAX_ENTRIES = 100_000
MAX_NODES = 1_000
MAX_BONES = 10_000
MAX_ACTIVITIES = 10_000
#: Bound on every pose angle (degrees), latent coordinate and channel mean.
MAX_ABS = 1e6
#: Kernel log-parameters outside this range make the GP factorisations
#: meaningless in float64 (trained models stay within about [-14, 2]).
LOG_PARAM_RANGE = (-30.0, 15.0)
#: Output scales (training floors them at 1e-4).
SCALE_RANGE = (1e-6, 1e6)
#: Bone offsets and the root position, in mm (1 km).
MAX_OFFSET_MM = 1e6

#: What reading a damaged archive can raise.
READ_ERRORS = (OSError, EOFError, ValueError, zipfile.BadZipFile, NotImplementedError, RuntimeError,
               zlib.error, struct.error, OverflowError, SyntaxError, TypeError, tokenize.TokenError)


# ---------------------------------------------------------------- the archive


class Archive:
    """An ``.npz`` archive read entry by entry, each entry's size and shape
    checked before its data is read.  Errors are :class:`ParseError` naming
    the file."""

    def __init__(self, path: str | os.PathLike, what: str = "hgp-ppl model file"):
        self.path, self.what = os.fspath(path), what
        try:
            self._zip = zipfile.ZipFile(self.path)
        except FileNotFoundError:
            raise ParseError(self.path, None, f"no such {what.removeprefix('hgp-ppl ')}") from None
        except IsADirectoryError:
            raise ParseError(self.path, None, f"is a directory, expected an {what} (.npz)") from None
        except READ_ERRORS as err:
            raise ParseError(self.path, None, f"not a readable {what} ({_brief(err)})") from None
        infos = self._zip.infolist()
        if len(infos) > MAX_ENTRIES:
            self.close()
            raise ParseError(self.path, None, f"not an {what}: {len(infos)} archive entries "
                                              f"(expected at most {MAX_ENTRIES})")
        self._entries = {i.filename: i for i in infos}

    def close(self) -> None:
        """Close the underlying zip file."""
        self._zip.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def fail(self, message: str) -> ParseError:
        """A :class:`ParseError` naming the archive's file, with ``message`` (returned, not raised)."""
        return ParseError(self.path, None, message)

    def meta(self, fmt: str, version: int) -> dict:
        """The ``meta.json`` entry, decoded, of format ``fmt`` and ``version``."""
        if "meta.json.npy" not in self._entries:
            raise self.fail(f"not an {self.what} (no meta.json entry)")
        raw = self._read("meta.json", (None,), "bytes", MAX_META_BYTES)
        try:
            meta = json.loads(raw.tobytes().decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError) as err:
            raise self.fail(f"corrupt meta.json ({_brief(err)})") from None
        if not isinstance(meta, dict) or meta.get("format") != fmt:
            got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
            raise self.fail(f"expected format {fmt!r} in meta.json, got {_short(got)}")
        if meta.get("version") != version or isinstance(meta.get("version"), bool):
            raise self.fail(f"{self.what} format version {_short(meta.get('version'))} is not supported "
                            f"(this hgp-ppl reads version {version}); retrain the model")
        return meta

    def array(self, key: str, shape: tuple[int | None, ...], kind: str) -> np.ndarray:
        """Entry ``key`` as float64 (``kind="float"``) or int64 (``"int"``), of
        ``shape`` (``None``: any length)."""
        return self._read(key, shape, kind, MAX_ENTRY_BYTES)

    def _read(self, key, shape, kind, cap) -> np.ndarray:
        info = self._entries.get(f"{key}.npy")
        if info is None:
            raise self.fail(f"entry {key} is missing (an incomplete or mismatched {self.what})")
        if info.file_size > cap + 4096:  # 4 kB: room for the .npy header
            raise self.fail(f"entry {key} is {info.file_size} bytes uncompressed, more than the {cap} "
                            f"an {self.what} may hold there")
        try:
            with self._zip.open(info) as fp:
                version = np.lib.format.read_magic(fp)
                if version == (1, 0):
                    got, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
                elif version == (2, 0):
                    got, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
                else:
                    raise self.fail(f"entry {key}: .npy format version {version} is not supported")
                _check_dtype(self, key, dtype, kind)
                if any(g < 0 for g in got):
                    raise self.fail(f"entry {key}: .npy header declares shape {tuple(got)}")
                if not _shape_ok(got, shape):
                    raise self.fail(f"{key} has shape {tuple(got)}, expected {_shape_text(shape)}")
                count = math.prod(int(g) for g in got)
                nbytes = count * dtype.itemsize
                if nbytes > cap:
                    raise self.fail(f"entry {key} declares {nbytes} bytes, more than the {cap} "
                                    f"an {self.what} may hold there")
                if nbytes > info.file_size:
                    raise self.fail(f"entry {key} is truncated ({info.file_size} bytes for {nbytes} of data)")
                buf = fp.read(nbytes)
                if len(buf) != nbytes:
                    raise self.fail(f"entry {key} is truncated ({len(buf)} of {nbytes} data bytes)")
                if fp.read(1):
                    raise self.fail(f"entry {key} holds more data than its header declares")
        except ParseError:
            raise
        except READ_ERRORS as err:
            raise self.fail(f"entry {key} is unreadable ({_brief(err)})") from None
        x = np.frombuffer(buf, dtype=dtype, count=count).reshape(got, order="F" if fortran else "C")
        if kind == "bytes":
            return x.copy()
        if kind == "int":
            if x.dtype.kind == "u" and x.size and int(x.max()) > np.iinfo(np.int64).max:
                raise self.fail(f"{key} holds integers beyond int64")
            return x.astype(np.int64)
        return x.astype(np.float64)


def _check_dtype(archive: Archive, key: str, dtype: np.dtype, kind: str) -> None:
    ok = {"float": "fiu", "int": "iu", "bytes": "u"}[kind]
    if dtype.hasobject or dtype.names is not None or dtype.subdtype is not None or dtype.kind not in ok \
            or (kind == "bytes" and dtype.itemsize != 1):
        want = {"float": "a real-number array", "int": "an integer array", "bytes": "a uint8 byte array"}[kind]
        raise archive.fail(f"{key} has dtype {dtype}, expected {want}")


def _shape_ok(got, shape) -> bool:
    return len(got) == len(shape) and all(e is None or g == e for g, e in zip(got, shape))


def _shape_text(shape) -> str:
    """``(80, 50)``, ``(any,)``: a shape with ``None`` for any length."""
    inner = ", ".join("any" if e is None else str(e) for e in shape)
    return f"({inner},)" if len(shape) == 1 else f"({inner})"


def _brief(err: BaseException) -> str:
    return " ".join(str(err).split())[:200] or type(err).__name__


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


# ---------------------------------------------------------------- checking JSON values


class Bad(ValueError):
    """A malformed description; the message says what was expected."""


def _type_name(t) -> str:
    return {int: "an integer", float: "a number", str: "a string", list: "a list", dict: "an object",
            bool: "true or false"}.get(t, getattr(t, "__name__", str(t)))


def json_field(d: dict, key: str, t, where: str):
    """``d[key]``, which must be of type ``t`` (a bool is not an int or a number)."""
    if not isinstance(d, dict):
        raise Bad(f"{where} is {_type_name(type(d))}, expected an object")
    if key not in d:
        raise Bad(f"{where} has no {key!r}")
    return json_value(d[key], t, f"{where}.{key}")


def json_value(v, t, where: str):
    """``v`` checked to be of type ``t`` (a bool is not a number; a float must be
    finite; an int is accepted for float and returned as a float); else :class:`Bad`
    naming ``where``."""
    types = (int, float) if t is float else (t,)
    if isinstance(v, bool) and t is not bool or not isinstance(v, types):
        raise Bad(f"{where} is {_short(v)}, expected {_type_name(t)}")
    if t is float and not math.isfinite(v):
        raise Bad(f"{where} is {v}, expected a finite number")
    return float(v) if t is float else v


def json_numbers(v, n: int, where: str) -> tuple[float, ...]:
    """``v`` checked to be a list of ``n`` finite numbers, as floats; else :class:`Bad` naming ``where``."""
    if not isinstance(v, list) or len(v) != n:
        raise Bad(f"{where} is {_short(v)}, expected a list of {n} numbers")
    return tuple(json_value(x, float, f"{where}[{i}]") for i, x in enumerate(v))


def _axis_order(v, where: str) -> str:
    if not isinstance(v, str) or sorted(v.upper()) != ["X", "Y", "Z"]:
        raise Bad(f"{where} is {_short(v)}, expected an axis order such as 'XYZ'")
    return v.upper()


def _limit(v, where: str) -> float:
    if isinstance(v, str) and v in ("inf", "-inf"):
        return float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
        raise Bad(f"{where} is {_short(v)}, expected a number (or 'inf', '-inf')")
    return float(v)


# ---------------------------------------------------------------- the skeleton


def _limit_json(v: float):
    return v if math.isfinite(v) else ("inf" if v > 0 else "-inf")  # strict JSON has no Infinity


def skeleton_to_json(s: Skeleton) -> dict:
    """``s`` as JSON: its fields and every bone's (infinite limits as ``"inf"``
    and ``"-inf"``), what :func:`skeleton_from_json` reads."""
    return {
        "path": s.path, "name": s.name, "length_unit": s.length_unit, "angle_unit": s.angle_unit,
        "mass": s.mass, "root_order": list(s.root_order), "root_axis_order": s.root_axis_order,
        "root_position": list(s.root_position), "root_orientation": list(s.root_orientation),
        "bones": [
            {"name": b.name, "parent": b.parent, "direction": list(b.direction), "length": b.length,
             "axis": list(b.axis), "axis_order": b.axis_order, "dofs": list(b.dofs),
             "limits": [[_limit_json(v) for v in lim] for lim in b.limits], "id": b.id}
            for b in s.bones
        ],
    }


def skeleton_from_json(d: dict) -> Skeleton:
    """The skeleton of :func:`skeleton_to_json`; a malformed description raises
    :class:`Bad` (a ValueError) saying what was expected."""
    w = "skeleton"
    length_unit = json_field(d, "length_unit", float, w)
    if not 1e-6 <= length_unit <= 1e6:
        raise Bad(f"skeleton.length_unit is {length_unit}, expected a positive number in [1e-6, 1e6]")
    angle_unit = json_field(d, "angle_unit", str, w)
    if angle_unit not in ("deg", "rad"):
        raise Bad(f"skeleton.angle_unit is {_short(angle_unit)}, expected 'deg' or 'rad'")
    mass = json_field(d, "mass", float, w)
    if mass <= 0:
        raise Bad(f"skeleton.mass is {mass}, expected a positive number")
    order = json_field(d, "root_order", list, w)
    if not order or any(c not in ROOT_CHANNELS for c in order) or len(set(order)) != len(order):
        raise Bad(f"skeleton.root_order is {_short(order)}, expected distinct channels among "
                  f"{', '.join(ROOT_CHANNELS)}")
    raw_bones = json_field(d, "bones", list, w)
    if len(raw_bones) > MAX_BONES:
        raise Bad(f"skeleton has {len(raw_bones)} bones, expected at most {MAX_BONES}")
    bones, seen = [], set()
    for i, b in enumerate(raw_bones):
        wb = f"skeleton.bones[{i}]"
        name = json_field(b, "name", str, wb)
        if not name or name == "root" or name in seen:
            raise Bad(f"{wb}.name is {name!r}, expected a new bone name other than 'root'")
        parent = json_field(b, "parent", str, wb)
        if parent != "root" and parent not in seen:
            raise Bad(f"{wb} ({name}) has parent {parent!r}, expected 'root' or a bone listed before it")
        dofs = json_field(b, "dofs", list, wb)
        if any(x not in ROTATION_DOFS for x in dofs) or len(set(dofs)) != len(dofs):
            raise Bad(f"{wb}.dofs is {_short(dofs)}, expected distinct dofs among rx, ry, rz")
        limits = json_field(b, "limits", list, wb)
        if limits and len(limits) != len(dofs):
            raise Bad(f"{wb}.limits has {len(limits)} pairs, expected one per dof ({len(dofs)}) or none")
        lims = []
        for k, lim in enumerate(limits):
            if not isinstance(lim, list) or len(lim) != 2:
                raise Bad(f"{wb}.limits[{k}] is {_short(lim)}, expected [MIN, MAX]")
            lims.append(tuple(_limit(v, f"{wb}.limits[{k}]") for v in lim))
        bone_id = b.get("id") if isinstance(b, dict) else None
        if bone_id is not None:
            json_value(bone_id, int, f"{wb}.id")
        length = json_field(b, "length", float, wb)
        if length < 0:
            raise Bad(f"{wb}.length is {length}, expected a non-negative length")
        bones.append(Bone(name=name, parent=parent, length=length, dofs=tuple(dofs), limits=tuple(lims), id=bone_id,
                          direction=json_numbers(json_field(b, "direction", list, wb), 3, f"{wb}.direction"),
                          axis=json_numbers(json_field(b, "axis", list, wb), 3, f"{wb}.axis"),
                          axis_order=_axis_order(json_field(b, "axis_order", str, wb), f"{wb}.axis_order")))
        seen.add(name)
    return Skeleton(
        path=json_field(d, "path", str, w), name=json_field(d, "name", str, w), bones=tuple(bones),
        length_unit=length_unit, angle_unit=angle_unit, mass=mass, root_order=tuple(order),
        root_axis_order=_axis_order(json_field(d, "root_axis_order", str, w), "skeleton.root_axis_order"),
        root_position=json_numbers(json_field(d, "root_position", list, w), 3, "skeleton.root_position"),
        root_orientation=json_numbers(json_field(d, "root_orientation", list, w), 3, "skeleton.root_orientation"),
    )


def check_skeleton(skeleton: Skeleton):
    """The pose layout of ``skeleton``, once it is checked to carry a model:
    every marker's bone and the pose vector's bones present, bone offsets and
    the root position within :data:`MAX_OFFSET_MM`.  Raises :class:`Bad`."""
    from .kinematics import MARKERS
    from .pose import pose_layout

    mm = skeleton.mm_per_unit
    for b in skeleton.bones:
        offset = math.hypot(*b.direction) * b.length * mm
        if not offset <= MAX_OFFSET_MM:
            raise Bad(f"skeleton bone {b.name!r} is {offset:.3g} mm long, expected at most {MAX_OFFSET_MM:.0g} mm")
    if not math.hypot(*skeleton.root_position) * mm <= MAX_OFFSET_MM:
        raise Bad(f"skeleton root position is beyond {MAX_OFFSET_MM:.0g} mm")
    missing = sorted({bone for _, bone, _ in MARKERS if bone != "root" and not skeleton.has_bone(bone)})
    if missing:
        raise Bad(f"skeleton lacks the marker bone(s) {', '.join(missing)}")
    try:
        return pose_layout(skeleton)
    except DataError as err:
        raise Bad(f"skeleton cannot carry the pose vector ({err})") from None


# ---------------------------------------------------------------- checking a trained model


def _real_array(x, name: str, shape, lo: float = -MAX_ABS, hi: float = MAX_ABS, what: str = "") -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise Bad(f"{name} has dtype {a.dtype}, expected real numbers")
    if not _shape_ok(a.shape, shape):
        raise Bad(f"{name} has shape {a.shape}, expected {_shape_text(shape)}{what}")
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        raise Bad(f"{name} holds {a[bad][0]} ({int(bad.sum())} non-finite value(s)), expected finite numbers")
    out = (a < lo) | (a > hi)
    if out.any():
        raise Bad(f"{name} holds {a[out][0]:.6g}, expected values in [{lo:.6g}, {hi:.6g}]")
    return a


def _int_array(x, name: str) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "iu" or a.ndim != 1:
        raise Bad(f"{name} is a {a.dtype} array of shape {a.shape}, expected a 1-D integer array")
    return a


def check_trained(tr: TrainedHGPLVM, skeleton: Skeleton) -> None:
    """Raise :class:`Bad` unless ``tr`` is a consistent, finite model on ``skeleton``
    (the checks are listed in the module docstring)."""
    tree = tr.tree
    layout = check_skeleton(skeleton)
    P = layout.dim
    acts = tr.activities
    if not 1 <= len(acts) <= MAX_ACTIVITIES:
        raise Bad(f"{len(acts)} activities, expected 1 to {MAX_ACTIVITIES}")
    start = 0
    for a, act in enumerate(acts):
        lo, hi = act.rows
        if lo != start or hi <= lo:
            raise Bad(f"activity {a} ({act.name}) has rows [{lo}, {hi}), expected [{start}, STOP) with STOP > "
                      f"{start}: activities' rows are contiguous, non-empty and start at 0")
        start = hi
    N = start
    _real_array(tr.poses, "poses", (N, P), what=f" ({N} frames from the activities' rows, "
                        f"{P} channels of the skeleton's pose vector)")
    _real_array(tr.objective, "objective", (None,), -math.inf, math.inf)
    names = [n for n in tree.names if n != tree.root]
    for n in names:
        q = tree.node(n).latent_dim
        if n not in tr.latents or n not in tr.kernels:
            raise Bad(f"no latents or kernel for node {n!r}")
        _real_array(tr.latents[n], f"latents/{n}", (N, q), what=f" (latent_dim {q})")
        _real_array(tr.kernels[n], f"kernels/{n}", (4,), *LOG_PARAM_RANGE)
    if len(tr.root_latents) != len(acts) or len(tr.root_kernels) != len(acts):
        raise Bad(f"{len(tr.root_latents)} root latents and {len(tr.root_kernels)} root kernels for "
                  f"{len(acts)} activities, expected one each")
    q_root = tree.node(tree.root).latent_dim
    for a, act in enumerate(acts):
        n_a = act.rows[1] - act.rows[0]
        _real_array(tr.root_latents[a], f"root_latents/{a}", (n_a, q_root),
                    what=f" (the {n_a} rows of activity {act.name}, latent_dim {q_root})")
        _real_array(tr.root_kernels[a], f"root_kernels/{a}", (4,), *LOG_PARAM_RANGE)
        frames = _int_array(act.frame_numbers, f"frame_numbers/{a}")
        if frames.shape != (n_a,):
            raise Bad(f"frame_numbers/{a} has {frames.shape[0]} entries, expected {n_a} (activity {act.name})")
        if act.dynamics not in DYNAMICS:
            raise Bad(f"activity {a} ({act.name}) has dynamics {act.dynamics!r}, expected one of "
                      f"{', '.join(DYNAMICS)}")
    _check_inducing(tr, names, N)
    owners = [c.split(".")[0] for c in layout.channel_names]
    taken = np.zeros(P, bool)
    for leaf in tree.leaves:
        if leaf not in tr.leaf_channels or leaf not in tr.leaf_mean or leaf not in tr.leaf_scale:
            raise Bad(f"no channels, mean or scale for leaf {leaf!r}")
        ch = _int_array(tr.leaf_channels[leaf], f"leaf_channels/{leaf}")
        if ch.size == 0 or ch.min() < 0 or ch.max() >= P:
            raise Bad(f"leaf_channels/{leaf} holds {ch.tolist()[:8]}, expected pose channels in [0, {P})")
        if len(np.unique(ch)) != len(ch) or taken[ch].any():
            raise Bad(f"leaf_channels/{leaf} repeats a channel or shares one with another leaf")
        taken[ch] = True
        bones = tree.node(leaf).bones
        unknown = [b for b in bones if b not in owners]
        if unknown:
            raise Bad(f"tree leaf {leaf!r} lists bone(s) {', '.join(unknown)}, which have no channels in the "
                      "skeleton's pose vector")
        expected = [i for i, o in enumerate(owners) if o in bones]
        if ch.tolist() != expected:
            raise Bad(f"leaf_channels/{leaf} are {ch.tolist()}, expected {expected}, the pose channels of "
                      f"its bones {', '.join(bones)}")
        k = len(ch)
        _real_array(tr.leaf_mean[leaf], f"leaf_mean/{leaf}", (k,))
        _real_array(tr.leaf_scale[leaf], f"leaf_scale/{leaf}", (k,), *SCALE_RANGE)


def inducing_sizes(tree: TreeSpec, config: FitConfig, frames: int) -> dict[str, int]:
    """The sparse non-root nodes of a model and their inducing-input counts, as the configuration makes them."""
    return {n: m for n in tree.names if n != tree.root and (m := config.inducing_for(n, frames))}


def root_inducing_sizes(tree: TreeSpec, config: FitConfig, activity_frames) -> dict[int, int]:
    """The activities whose root is sparse, and their roots' inducing-input counts."""
    return {a: m for a, n in enumerate(activity_frames) if (m := config.inducing_for(tree.root, n))}


def _check_inducing(tr: TrainedHGPLVM, names, N: int) -> None:
    cfg = tr.config
    if cfg.approximation not in APPROXIMATIONS:
        raise Bad(f"config.approximation is {cfg.approximation!r}, expected one of {', '.join(APPROXIMATIONS)}")
    for node, _ in cfg.inducing_per_node:
        if node not in tr.tree.names:
            raise Bad(f"config.inducing_per_node names {node!r}, which is not a node of the tree")
    sizes = inducing_sizes(tr.tree, cfg, N)
    extra = sorted(set(tr.inducing) - set(sizes))
    if extra:
        raise Bad(f"inducing inputs for {', '.join(extra)}, which the configuration makes full GPs")
    for n, m in sizes.items():
        if n not in tr.inducing:
            raise Bad(f"no inducing inputs for sparse node {n!r} ({m} configured)")
        q = tr.tree.node(n).latent_dim
        _real_array(tr.inducing[n], f"inducing/{n}", (m, q), what=f" ({m} inducing inputs, latent_dim {q})")
    roots = root_inducing_sizes(tr.tree, cfg, [len(x) for x in tr.root_latents])
    if sorted(tr.root_inducing) != sorted(roots):
        raise Bad(f"inducing inputs for the roots of activities {sorted(tr.root_inducing)}, expected "
                  f"{sorted(roots)} (the roots the configuration makes sparse)")
    q = tr.tree.node(tr.tree.root).latent_dim
    for a, m in roots.items():
        _real_array(tr.root_inducing[a], f"root_inducing/{a}", (m, q), what=f" ({m} inducing inputs of "
                    f"activity {tr.activities[a].name}'s root, latent_dim {q})")


# ---------------------------------------------------------------- saving


def save_model(path: str | os.PathLike, trained: TrainedHGPLVM, skeleton: Skeleton,
               extra: dict | None = None) -> None:
    """Write ``trained`` (rendered on ``skeleton``) to ``path`` (.npz), atomically.

    A model that :func:`load_model` would refuse (a NaN, a shape mismatch) is
    not written: :class:`~hgp_ppl.errors.DataError`."""
    path = os.fspath(path)
    try:
        check_trained(trained, skeleton)
    except Bad as err:
        raise DataError(f"{path}: model not written: {err}") from None
    arrays = {"poses": trained.poses, "objective": trained.objective}
    for n, x in trained.latents.items():
        arrays[f"latents/{n}"] = x
    for n, k in trained.kernels.items():
        arrays[f"kernels/{n}"] = np.asarray(k, dtype=np.float64)
    for a, x in enumerate(trained.root_latents):
        arrays[f"root_latents/{a}"] = x
    for a, k in enumerate(trained.root_kernels):
        arrays[f"root_kernels/{a}"] = np.asarray(k, dtype=np.float64)
    for leaf in trained.leaf_channels:
        arrays[f"leaf_channels/{leaf}"] = np.asarray(trained.leaf_channels[leaf], dtype=np.int64)
        arrays[f"leaf_mean/{leaf}"] = trained.leaf_mean[leaf]
        arrays[f"leaf_scale/{leaf}"] = trained.leaf_scale[leaf]
    for a, act in enumerate(trained.activities):
        arrays[f"frame_numbers/{a}"] = np.asarray(act.frame_numbers, dtype=np.int64)
    for n, z in trained.inducing.items():
        arrays[f"inducing/{n}"] = np.asarray(z, dtype=np.float64)
    for a, z in trained.root_inducing.items():
        arrays[f"root_inducing/{a}"] = np.asarray(z, dtype=np.float64)
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "tree": trained.tree.to_json(),
        "activities": [{"name": a.name, "rows": [int(r) for r in a.rows], "dynamics": a.dynamics}
                       for a in trained.activities],
        "config": dataclasses.asdict(trained.config),
        "converged": bool(trained.converged),
        "skeleton": skeleton_to_json(skeleton),
        "extra": extra or {},
    }
    text = dumps_json(meta, path, indent=None, what="the model's meta.json")
    arrays["meta.json"] = np.frombuffer(text.encode(), dtype=np.uint8)
    with atomic_write(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


# ---------------------------------------------------------------- loading


def _tree(items) -> TreeSpec:
    if not isinstance(items, list) or not 1 <= len(items) <= MAX_NODES:
        raise Bad(f"tree is {_short(items)}, expected a list of 1 to {MAX_NODES} nodes")
    nodes = []
    for i, d in enumerate(items):
        w = f"tree[{i}]"
        name = json_field(d, "name", str, w)
        if "parent" not in d:
            raise Bad(f"{w} has no 'parent'")
        parent = d["parent"]
        if parent is not None and not isinstance(parent, str):
            raise Bad(f"{w}.parent is {_short(parent)}, expected a node name or null")
        dim = json_field(d, "latent_dim", int, w)
        if not 1 <= dim <= 10_000:
            raise Bad(f"{w}.latent_dim is {dim}, expected 1 to 10000")
        bones = json_field(d, "bones", list, w)
        for k, b in enumerate(bones):
            json_value(b, str, f"{w}.bones[{k}]")
        nodes.append(NodeSpec(name, parent, dim, tuple(bones)))
    try:
        return TreeSpec(tuple(nodes))
    except ValueError as err:
        raise Bad(f"bad tree in meta.json ({err})") from None


def _activities(items) -> list[tuple[str, tuple[int, int], str]]:
    if not isinstance(items, list) or not 1 <= len(items) <= MAX_ACTIVITIES:
        raise Bad(f"activities is {_short(items)}, expected a list of 1 to {MAX_ACTIVITIES}")
    out, start = [], 0
    for a, d in enumerate(items):
        w = f"activities[{a}]"
        name = json_field(d, "name", str, w)
        rows = json_field(d, "rows", list, w)
        if len(rows) != 2:
            raise Bad(f"{w}.rows is {_short(rows)}, expected [START, STOP]")
        lo, hi = (json_value(r, int, f"{w}.rows") for r in rows)
        if lo != start or hi <= lo:
            raise Bad(f"{w}.rows is [{lo}, {hi}], expected [{start}, STOP] with STOP > {start}: activities' "
                      "rows are contiguous, non-empty and start at 0")
        dynamics = json_field(d, "dynamics", str, w) if "dynamics" in d else "periodic"  # older files: cycles
        if dynamics not in DYNAMICS:
            raise Bad(f"{w}.dynamics is {_short(dynamics)}, expected one of {', '.join(DYNAMICS)}")
        out.append((name, (lo, hi), dynamics))
        start = hi
    return out


def _config(d) -> FitConfig:
    if not isinstance(d, dict):
        raise Bad(f"config is {_short(d)}, expected an object")
    types = {f.name: f.type for f in dataclasses.fields(FitConfig)}
    d = dict(d)
    for key, value in d.items():
        if key not in types:
            raise Bad(f"config has unknown field {key!r} (expected some of {', '.join(types)})")
        if key == "inducing_per_node":
            d[key] = _inducing_per_node(value)
        elif types[key] in ("str", str):
            json_value(value, str, f"config.{key}")
        else:
            json_value(value, int if types[key] in ("int", int) else float, f"config.{key}")
    return FitConfig(**d)


def _inducing_per_node(value) -> tuple[tuple[str, int], ...]:
    if not isinstance(value, list) or len(value) > MAX_NODES:
        raise Bad(f"config.inducing_per_node is {_short(value)}, expected a list of [NODE, M] pairs")
    out = []
    for k, item in enumerate(value):
        w = f"config.inducing_per_node[{k}]"
        if not isinstance(item, list) or len(item) != 2:
            raise Bad(f"{w} is {_short(item)}, expected [NODE, M]")
        node, m = json_value(item[0], str, w), json_value(item[1], int, w)
        if m < 0:
            raise Bad(f"{w} gives {node!r} {m} inducing inputs, expected 0 (a full GP) or more")
        out.append((node, m))
    return tuple(out)


def load_model(path: str | os.PathLike) -> tuple[TrainedHGPLVM, Skeleton, dict]:
    """Read a model file: (trained model, skeleton, extra metadata).

    Raises :class:`~hgp_ppl.errors.ParseError` naming the file for anything
    that is not a consistent, finite model (see the module docstring)."""
    with Archive(path) as z:
        meta = z.meta(FORMAT, VERSION)
        try:
            tree = _tree(meta.get("tree"))
            acts = _activities(meta.get("activities"))
            config = _config(meta.get("config"))
            converged = json_field(meta, "converged", bool, "meta.json")
            extra = meta.get("extra", {})
            if not isinstance(extra, dict):
                raise Bad(f"extra is {_short(extra)}, expected an object")
            skeleton = skeleton_from_json(meta.get("skeleton"))
            P = check_skeleton(skeleton).dim
        except Bad as err:
            raise z.fail(str(err)) from None
        N = acts[-1][1][1]
        non_root = [n for n in tree.names if n != tree.root]
        q_root = tree.node(tree.root).latent_dim
        poses = z.array("poses", (N, P), "float")
        activities = [Activity(name, z.array(f"frame_numbers/{a}", (hi - lo,), "int"), (lo, hi), dynamics)
                      for a, (name, (lo, hi), dynamics) in enumerate(acts)]
        channels = {leaf: z.array(f"leaf_channels/{leaf}", (None,), "int") for leaf in tree.leaves}
        trained = TrainedHGPLVM(
            tree=tree,
            activities=activities,
            poses=poses,
            leaf_channels=channels,
            leaf_mean={leaf: z.array(f"leaf_mean/{leaf}", ch.shape, "float") for leaf, ch in channels.items()},
            leaf_scale={leaf: z.array(f"leaf_scale/{leaf}", ch.shape, "float") for leaf, ch in channels.items()},
            latents={n: z.array(f"latents/{n}", (N, tree.node(n).latent_dim), "float") for n in non_root},
            root_latents=[z.array(f"root_latents/{a}", (hi - lo, q_root), "float")
                          for a, (_, (lo, hi), _) in enumerate(acts)],
            kernels={n: RBFBiasParams(*z.array(f"kernels/{n}", (4,), "float")) for n in non_root},
            root_kernels=[RBFBiasParams(*z.array(f"root_kernels/{a}", (4,), "float")) for a in range(len(acts))],
            config=config,
            inducing={n: z.array(f"inducing/{n}", (m, tree.node(n).latent_dim), "float")
                      for n, m in inducing_sizes(tree, config, N).items()},
            root_inducing={a: z.array(f"root_inducing/{a}", (m, q_root), "float") for a, m in
                           root_inducing_sizes(tree, config, [hi - lo for _, (lo, hi), _ in acts]).items()},
            objective=z.array("objective", (None,), "float"),
            converged=converged,
        )
        try:
            check_trained(trained, skeleton)
        except Bad as err:
            raise z.fail(str(err)) from None
    return trained, skeleton, extra
