"""JAX's persistent compilation cache: compile once per machine, not once per run.

XLA compiles every jitted program the first time a process runs it; on a CPU
the APF of one model takes 10–20 s, more than the search itself.  JAX can keep
the compiled executables on disk (``jax_compilation_cache_dir``) and load them
in the next process instead.  The ``hgp-ppl`` command line turns that on by
default; library code calls :func:`enable_compilation_cache` itself.

Where the cache lives, first match wins:

1. the ``setting`` argument (the CLI's ``--compilation-cache DIR|off``);
2. ``$HGP_PPL_COMPILATION_CACHE`` (a folder, or ``off``);
3. ``$JAX_COMPILATION_CACHE_DIR``, JAX's own setting, if set;
4. the user cache: ``$XDG_CACHE_HOME/hgp-ppl/jax``, else ``~/.cache/hgp-ppl/jax``.

``$HGP_PPL_CACHE_DIR`` (the data and model cache) does not move it, on purpose:
compiled programs belong to one machine (its CPU, its JAX), while a data cache
may be shared between machines, and a cache others can write into is one they
can run code from (below).

``off`` (also ``none``, ``no``, ``false``, ``0``) leaves JAX compiling in
memory only.  A folder that cannot be created or written is a warning
(:class:`CompilationCacheWarning`), never an error: the work goes on without
the cache.  Entries are keyed by the program, the JAX/XLA version and the
device, so an upgrade or another machine simply misses; JAX evicts nothing
(``jax_compilation_cache_max_size`` is left unlimited: an entry is tens of KB).

The cache is trusted code: whoever can write into the folder can make your JAX
process run their programs, so do not point it at a folder others may write.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

#: The environment variable: a folder, or ``off``.
ENV_VAR = "HGP_PPL_COMPILATION_CACHE"

#: Settings that mean "no persistent cache".
OFF = frozenset({"off", "none", "no", "false", "0"})

#: Programs that compile faster than this are not written (JAX's default is 1 s,
#: which would skip most of ours: each of the APF's programs compiles in well
#: under a second on its own, and they add up to the 10–20 s a run pays).
MIN_COMPILE_SECONDS = 0.0


#: XLA flags for cheaper compilation where the compiled code runs as fast:
#: LLVM at -O1 instead of -O3 compiles the §5.1 APF in about 9 CPU seconds
#: instead of 15 on a 2-core x86 machine, and the search runs no slower
#: (benchmarks/search.py prints both).
FAST_COMPILE_FLAGS = ("--xla_backend_optimization_level=1",)


def prefer_fast_compilation(flags: tuple[str, ...] = FAST_COMPILE_FLAGS) -> bool:
    """Add ``flags`` (:data:`FAST_COMPILE_FLAGS`) to ``$XLA_FLAGS`` unless it sets them already.

    XLA reads ``$XLA_FLAGS`` once, when JAX first starts a backend, so this
    works only before that (the CLI and the test suite call it first thing);
    returns whether the flags are in effect for this process.  Child
    processes inherit them.  ``HGP_PPL_FAST_COMPILE=off`` leaves XLA's defaults."""
    import sys

    if is_off(os.environ.get("HGP_PPL_FAST_COMPILE", "on")):
        return False
    current = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in flags if f.split("=")[0] not in current]
    if missing:
        backend_started = "jax" in sys.modules and _backend_started()
        if backend_started:
            return False
        os.environ["XLA_FLAGS"] = " ".join([current, *missing]).strip()
    return True


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except (ImportError, AttributeError):  # pragma: no cover - another JAX layout: assume it has
        return True


class CompilationCacheWarning(UserWarning):
    """The compilation cache folder cannot be used; JAX compiles without it."""


_active: Path | None = None  # the folder this process handed to JAX, None if none


def is_off(setting) -> bool:
    """Whether ``setting`` (text) means the cache is off."""
    return str(setting).strip().lower() in OFF


def default_folder() -> Path:
    """``$XDG_CACHE_HOME/hgp-ppl/jax``, else ``~/.cache/hgp-ppl/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hgp-ppl" / "jax"


def resolve(setting: str | os.PathLike | None = None) -> Path | None:
    """The folder the cache would use for ``setting`` (then
    ``$HGP_PPL_COMPILATION_CACHE``, ``$JAX_COMPILATION_CACHE_DIR``, then
    :func:`default_folder`); None if off.
    Nothing is created."""
    if setting is None or not str(setting).strip():
        setting = os.environ.get(ENV_VAR) or os.environ.get("JAX_COMPILATION_CACHE_DIR") or None
    if setting is None:
        return default_folder()
    if is_off(setting):
        return None
    return Path(os.path.expanduser(os.fspath(setting)))


def _usable(folder: Path) -> str | None:
    """None if ``folder`` exists (made if need be) and is writable, else why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return err.strerror or str(err)
    except ValueError as err:  # an embedded NUL byte
        return str(err)
    if not os.access(folder, os.W_OK | os.X_OK):
        return "not writable"
    return None


def _reset_jax_cache() -> None:
    """Make JAX reopen its cache: it opens the folder once per process, on the
    first compilation, so a later change of folder needs this (a private API;
    without it the change takes effect in the next process only)."""
    try:
        from jax._src import compilation_cache as jcc

        jcc.reset_cache()
    except (ImportError, AttributeError):  # pragma: no cover - another JAX layout
        pass


def enable_compilation_cache(setting: str | os.PathLike | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in the folder that ``setting``
    resolves to (:func:`resolve`), or off; returns the folder in use, or None.

    Safe to call again (the same folder is a no-op).  A folder that cannot be
    created or written warns (:class:`CompilationCacheWarning`) and leaves the
    cache off."""
    global _active
    import jax

    folder = resolve(setting)
    if folder is not None:
        why = _usable(folder)
        if why is not None:
            warnings.warn(f"compilation cache {folder}: cannot use it ({why}); compiling without it",
                          CompilationCacheWarning, stacklevel=2)
            folder = None
    if folder == _active:
        return folder
    if folder is None:
        jax.config.update("jax_compilation_cache_dir", None)
    else:
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)  # no size floor either
    _reset_jax_cache()
    _active = folder
    return folder


def active_folder() -> Path | None:
    """The folder :func:`enable_compilation_cache` last handed to JAX (None: off)."""
    return _active
