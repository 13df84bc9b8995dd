"""Saving and loading trained models, without pickle.

A model file is a NumPy ``.npz`` archive (read with ``allow_pickle=False``)
holding the arrays and one ``meta.json`` entry: the JSON description (format
name and version, the tree, the activities, the training configuration,
whether training converged, the skeleton and the caller's ``extra``
metadata).  The GPDM baseline has its own file format
(:func:`hgp_ppl.gpdm.save_gpdms`).  A corrupt, truncated or mismatched file raises
:class:`~hgp_ppl.errors.ParseError` naming the file and the problem.
"""

from __future__ import annotations

import dataclasses
import json
import os
import zipfile

import numpy as np

from .acclaim import Bone, Skeleton
from .errors import ParseError
from .hierarchy import TreeSpec
from .kernels import RBFBiasParams
from .state import Activity, FitConfig, TrainedHGPLVM

FORMAT = "hgp-ppl-model"
VERSION = 1


def skeleton_to_json(s: Skeleton) -> dict:
    return {
        "path": s.path, "name": s.name, "length_unit": s.length_unit, "angle_unit": s.angle_unit,
        "mass": s.mass, "root_order": list(s.root_order), "root_axis_order": s.root_axis_order,
        "root_position": list(s.root_position), "root_orientation": list(s.root_orientation),
        "bones": [
            {"name": b.name, "parent": b.parent, "direction": list(b.direction), "length": b.length,
             "axis": list(b.axis), "axis_order": b.axis_order, "dofs": list(b.dofs),
             "limits": [list(lim) for lim in b.limits], "id": b.id}
            for b in s.bones
        ],
    }


def skeleton_from_json(d: dict) -> Skeleton:
    bones = tuple(
        Bone(name=b["name"], parent=b["parent"], direction=tuple(b["direction"]), length=b["length"],
             axis=tuple(b["axis"]), axis_order=b["axis_order"], dofs=tuple(b["dofs"]),
             limits=tuple(tuple(lim) for lim in b["limits"]), id=b["id"])
        for b in d["bones"]
    )
    return Skeleton(
        path=d["path"], name=d["name"], bones=bones, length_unit=d["length_unit"],
        angle_unit=d["angle_unit"], mass=d["mass"], root_order=tuple(d["root_order"]),
        root_axis_order=d["root_axis_order"], root_position=tuple(d["root_position"]),
        root_orientation=tuple(d["root_orientation"]),
    )


def save_model(path: str | os.PathLike, trained: TrainedHGPLVM, skeleton: Skeleton,
               extra: dict | None = None) -> None:
    """Write ``trained`` (rendered on ``skeleton``) to ``path`` (.npz), atomically."""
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
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "tree": trained.tree.to_json(),
        "activities": [{"name": a.name, "rows": list(a.rows)} for a in trained.activities],
        "config": dataclasses.asdict(trained.config),
        "converged": trained.converged,
        "skeleton": skeleton_to_json(skeleton),
        "extra": extra or {},
    }
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    path = os.fspath(path)
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def load_model(path: str | os.PathLike) -> tuple[TrainedHGPLVM, Skeleton, dict]:
    """Read a model file: (trained model, skeleton, extra metadata)."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            files = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ParseError(path, None, "no such model file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as err:
        raise ParseError(path, None, f"not a readable hgp-ppl model file ({err})") from None
    if "meta.json" not in files:
        raise ParseError(path, None, "not an hgp-ppl model file (no meta.json entry)")
    try:
        meta = json.loads(files["meta.json"].tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ParseError(path, None, f"corrupt meta.json ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ParseError(path, None, f"expected format {FORMAT!r}, got {meta.get('format') if isinstance(meta, dict) else meta!r}")
    if meta.get("version") != VERSION:
        raise ParseError(path, None, f"model format version {meta.get('version')} is not supported "
                                     f"(this hgp-ppl reads version {VERSION}); retrain the model")
    try:
        tree = TreeSpec.from_json(meta["tree"])
        acts = [Activity(a["name"], files[f"frame_numbers/{i}"], tuple(a["rows"]))
                for i, a in enumerate(meta["activities"])]
        non_root = [n for n in tree.names if n != tree.root]
        leaves = tree.leaves
        trained = TrainedHGPLVM(
            tree=tree,
            activities=acts,
            poses=files["poses"],
            leaf_channels={l: files[f"leaf_channels/{l}"] for l in leaves},
            leaf_mean={l: files[f"leaf_mean/{l}"] for l in leaves},
            leaf_scale={l: files[f"leaf_scale/{l}"] for l in leaves},
            latents={n: files[f"latents/{n}"] for n in non_root},
            root_latents=[files[f"root_latents/{a}"] for a in range(len(acts))],
            kernels={n: RBFBiasParams(*files[f"kernels/{n}"]) for n in non_root},
            root_kernels=[RBFBiasParams(*files[f"root_kernels/{a}"]) for a in range(len(acts))],
            config=FitConfig(**meta["config"]),
            objective=files["objective"],
            converged=bool(meta["converged"]),
        )
        skeleton = skeleton_from_json(meta["skeleton"])
    except (KeyError, TypeError, ValueError) as err:
        raise ParseError(path, None, f"incomplete or mismatched model file (missing or bad {err})") from None
    n = trained.poses.shape[0]
    for name, x in trained.latents.items():
        if x.shape != (n, tree.node(name).latent_dim):
            raise ParseError(path, None, f"latents of {name!r} have shape {x.shape}, expected "
                                         f"({n}, {tree.node(name).latent_dim})")
    return trained, skeleton, meta.get("extra", {})
