"""Frames over devices: one ``run_frames`` call uses every device JAX sees.

Frames are independent, so the frame axis is split over a 1-D
:class:`~jax.sharding.Mesh` of all of ``jax.devices()`` (axis ``"frames"``):
keys, observations and every field of the result are sharded
``NamedSharding(mesh, P("frames"))``, the model is replicated, and each device
runs the sampler's own frame-vmapped search on its block of frames
(``jax.shard_map``: no communication between devices during the search).

- **One device**: the jitted batched function is called as it is, with no
  padding and no placement: results and speed are those of a plain ``jit``.
- **Several devices** (GPUs of one machine, or host CPUs with
  ``XLA_FLAGS=--xla_force_host_platform_device_count=D``): the frames are padded
  to a multiple of the device count with copies of the last frame, and the
  padded frames are dropped from the result (the counts of log-density
  evaluations are per frame, so they are not changed).
- **Several hosts**: after ``jax.distributed.initialize()`` (called before
  anything else touches JAX), ``jax.devices()`` spans every host.  Every host
  must call ``run_frames`` with the same keys and observations (host arrays:
  NumPy, or JAX arrays not committed to a device; ``jax.device_put`` checks
  that they are equal on every host); each gets the whole result back as NumPy
  arrays.

See docs/gpus.md.

**Exported programs** (:func:`enable_export_cache`, on in the ``hgp-ppl``
command line): the persistent compilation cache spares XLA's compilation, not
JAX's tracing and lowering, which for the APF take about 2 s of every new
process.  With a folder set, the one-device search is also kept there as a
serialised :mod:`jax.export` program, keyed by the sampler's settings, the
shapes of its arguments, the JAX version, ``$XLA_FLAGS`` and the source of
``hgp_ppl`` and ``samplers``; the next process loads it instead of tracing.  A
setting that has no stable name (a lambda as an operator) or a result type
that cannot be serialised is simply not kept.  Like the compilation cache it
is trusted code: keep it in a folder only you can write.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from collections.abc import Callable
from functools import partial, wraps
from pathlib import Path

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "frames"


def frame_mesh(devices=None) -> Mesh:
    """A 1-D mesh, axis ``"frames"``, over ``devices`` (default: ``jax.devices()``)."""
    return Mesh(np.asarray(jax.devices() if devices is None else devices), (AXIS,))


def frames_sharding(mesh: Mesh | None = None) -> NamedSharding:
    """The sharding of per-frame arrays: the leading (frame) axis split over ``mesh``."""
    return NamedSharding(frame_mesh() if mesh is None else mesh, P(AXIS))


def padded_frames(num_frames: int, num_devices: int) -> int:
    """``num_frames`` rounded up to a multiple of ``num_devices``."""
    return -(-num_frames // num_devices) * num_devices


@partial(jax.jit, static_argnums=(0, 1, 2))
def _sharded(batched, static, mesh, model, keys, observations):
    # Each device runs ``batched`` on its own frames.  check_vma=False: the
    # samplers' loops start from constants (invariant over devices) and carry
    # per-frame values; nothing here is differentiated, so there is nothing to check.
    spec = P(AXIS)
    body = jax.shard_map(partial(batched, static), mesh=mesh, in_specs=(P(), spec, spec), out_specs=spec,
                         check_vma=False)
    return body(model, keys, observations)


def _replicated(model, mesh):
    """``model`` with any array committed to one device put on every device of
    ``mesh`` (jit refuses to mix it with arrays sharded over the mesh); arrays
    not committed, NumPy arrays and numbers go into ``jit`` as they are."""
    leaves = jax.tree.leaves(model)
    if not any(isinstance(x, jax.Array) and x.committed for x in leaves):
        return model
    everywhere = NamedSharding(mesh, P())
    return jax.tree.map(lambda x: jax.device_put(x, everywhere) if isinstance(x, jax.Array) and x.committed else x,
                        model)


def _gathered(x):
    """The whole of ``x`` on this host (across hosts, only a block of it is here)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(x, tiled=True)
    return x


# ---------------------------------------------------------------- exported programs

_EXPORT_FOLDER: Path | None = None
_LOADED: dict = {}  # (folder, key) -> jitted call of the exported program, this process
_SOURCE_HASH: list = []


def enable_export_cache(folder) -> None:
    """Keep one-device searches in ``folder`` as exported programs (None: off)."""
    global _EXPORT_FOLDER
    _EXPORT_FOLDER = None if folder is None else Path(folder)


def _stable_name(x):
    """A name for ``x`` that is the same in every process, or None."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        parts = [_stable_name(getattr(x, f.name)) for f in dataclasses.fields(x)]
        return None if None in parts else f"{type(x).__qualname__}({', '.join(parts)})"
    if callable(x):
        name = f"{getattr(x, '__module__', '?')}.{getattr(x, '__qualname__', '?')}"
        return None if "<" in name else name
    text = repr(x)
    return None if " at 0x" in text else text


def _source_hash() -> str:
    if not _SOURCE_HASH:
        h = hashlib.sha256()
        for package in ("hgp_ppl", "samplers"):
            root = Path(__file__).resolve().parent.parent / package
            for path in sorted(root.rglob("*.py")):
                h.update(str(path.relative_to(root.parent)).encode())
                h.update(path.read_bytes())
        _SOURCE_HASH.append(h.hexdigest())
    return _SOURCE_HASH[0]


def _export_key(batched, static, leaves, treedef) -> str | None:
    name, structure = _stable_name(static), str(treedef)
    if name is None or " at 0x" in structure:
        return None
    avals = [(tuple(np.shape(v)), str(jax.numpy.result_type(v))) for v in leaves]
    text = "\n".join([f"{batched.__module__}.{batched.__qualname__}", name, structure, repr(avals), jax.__version__,
                      os.environ.get("XLA_FLAGS", ""), jax.default_backend(), _source_hash()])
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _exported_call(batched, static, args):
    """The result of ``batched(static, *args)`` through a kept exported program,
    or None when it cannot be kept (then the caller runs it the usual way)."""
    try:
        leaves, treedef = jax.tree.flatten(args)
        key = _export_key(batched, static, leaves, treedef)
        if key is None:
            return None
        call = _LOADED.get((_EXPORT_FOLDER, key))
        if call is None:
            path = _EXPORT_FOLDER / f"{batched.__module__}-{key}.jax-export"
            if path.is_file():
                exported = jax.export.deserialize(bytearray(path.read_bytes()))
            else:
                flat = lambda *xs: batched(static, *jax.tree.unflatten(treedef, xs))
                exported = jax.export.export(jax.jit(flat))(*leaves)
                data = exported.serialize()
                _EXPORT_FOLDER.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".tmp{os.getpid()}")
                tmp.write_bytes(data)
                os.replace(tmp, path)  # complete or absent, never half written
            call = _LOADED[(_EXPORT_FOLDER, key)] = jax.jit(exported.call)
        return call(*leaves)
    except (ImportError, ValueError, TypeError, OSError):  # not serialisable here: run it the usual way
        return None


def shard_frames(batched: Callable) -> Callable:
    """``batched(static, model, keys, observations)``, a (not jitted) search
    vmapped over the leading frame axis of ``keys`` and ``observations``, as a
    compiled function of the same arguments that splits the frames over every
    device of ``jax.devices()`` (see the module docstring).  ``static`` must be
    hashable; it is a static argument of the compiled function."""
    single = jax.jit(batched, static_argnums=0)

    @wraps(batched)
    def run(static, model, keys, observations):
        devices = jax.devices()
        if len(devices) == 1:
            if _EXPORT_FOLDER is not None and jax.process_count() == 1:
                out = _exported_call(batched, static, (model, keys, observations))
                if out is not None:
                    return out
            return single(static, model, keys, observations)
        mesh = frame_mesh(devices)
        n = jax.tree.leaves(observations)[0].shape[0]
        size = padded_frames(n, len(devices))
        if size != n:  # pad with copies of the last frame: their results are dropped below
            idx = np.concatenate([np.arange(n), np.full(size - n, n - 1)])
            keys, observations = jax.tree.map(lambda x: x[idx], (keys, observations))
        keys, observations = jax.device_put((keys, observations), frames_sharding(mesh))
        out = _sharded(batched, static, mesh, _replicated(model, mesh), keys, observations)
        if jax.process_count() > 1:
            out = jax.tree.map(_gathered, out)
        return out if size == n else jax.tree.map(lambda x: x[:n], out)

    run.single = single  # the one-device function (jitted), e.g. to lower it
    run.batched = batched
    return run
