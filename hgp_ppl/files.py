"""Writing output files safely: checked before the work, written atomically.

Every file hgp-ppl writes (model files, ``--json`` results, ``--out``
markers, figures, cache entries) goes through :func:`atomic_write`: the bytes
go to a temporary file in the target's own directory, which replaces the
target (``os.replace``) only once it is complete.  On any failure, a
``KeyboardInterrupt`` included, the temporary file is removed and the target
is left as it was: a half-written file never takes the place of a good one.

Commands call :func:`check_output` (and :func:`check_output_dir`) on their
output paths *before* the work starts, so that a typo in ``--out`` fails in a
second, not after an hour of training, and never overwrites an input.
:func:`write_json` writes strict JSON (no ``NaN``/``Infinity``).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from .errors import DataError


def _label(path, what: str | None) -> str:
    return f"{what} {os.fspath(path)}" if what else os.fspath(path)


def _writable_dir(directory: Path, label: str) -> None:
    if not directory.is_dir():
        raise DataError(f"{label}: {directory} is not a directory (expected an existing folder to write into)")
    if not os.access(directory, os.W_OK | os.X_OK):
        raise DataError(f"{label}: directory {directory} is not writable")


def _nearest_existing(directory: Path) -> Path:
    while not directory.exists() and directory != directory.parent:
        directory = directory.parent
    return directory


def check_output(path: str | os.PathLike, *, inputs: Iterable[str | os.PathLike | None] = (),
                 what: str | None = None, make_parents: bool = False) -> Path:
    """Check, before any work, that ``path`` can be written as a file.

    Raises :class:`~hgp_ppl.errors.DataError` (one line, naming ``what``, e.g.
    ``"--out"``, and the path) if ``path`` is a directory or another non-file,
    its folder does not exist (unless ``make_parents``: then the nearest
    existing ancestor must be a writable folder) or is not writable, or it is
    the same file as one of ``inputs`` (``None`` entries are skipped).
    Returns the path that will be written (symbolic links resolved).
    """
    text = os.fspath(path)
    label = _label(text, what)
    if not text:
        raise DataError(f"{what or 'output'}: empty path (expected a file name)")
    p = Path(text)
    if p.is_dir():
        raise DataError(f"{label}: is a directory (expected a file name to write)")
    if p.exists() and not p.is_file():
        raise DataError(f"{label}: exists and is not a regular file (expected a file name to write)")
    target = Path(os.path.realpath(text))
    parent = target.parent
    if not parent.exists():
        if not make_parents:
            raise DataError(f"{label}: directory {Path(text).parent} does not exist")
        _writable_dir(_nearest_existing(parent), label)
    else:
        _writable_dir(parent, label)
    if target.exists():
        for source in inputs:
            if source is None or not os.path.exists(source):
                continue
            with contextlib.suppress(OSError):
                if os.path.samefile(target, source):
                    raise DataError(f"{label}: is the same file as the input {os.fspath(source)} "
                                    "(write the output elsewhere)")
    return target


def check_output_dir(path: str | os.PathLike, *, what: str | None = None) -> Path:
    """Check, before any work, that ``path`` is a folder that exists or can be
    created (its nearest existing ancestor a writable folder)."""
    text = os.fspath(path)
    label = _label(text, what)
    if not text:
        raise DataError(f"{what or 'output'}: empty path (expected a folder)")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise DataError(f"{label}: is not a directory (expected a folder for the output files)")
    _writable_dir(_nearest_existing(p.resolve()), label)
    return p


def _new_file_mode(target: Path) -> int:
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", *, make_parents: bool = False,
                 encoding: str | None = "utf-8", newline: str | None = "") -> Iterator[IO]:
    """``with atomic_write(path, "wb") as fh: ...`` writes ``path`` atomically.

    ``fh`` is a temporary file beside ``path`` (``.NAME.XXXX.tmp``); when the
    block ends normally it replaces ``path`` (a symbolic link is written
    through to its target), with ``path``'s permissions if it existed.  If the
    block raises anything (``KeyboardInterrupt`` included), the temporary file
    is removed, ``path`` is untouched and the exception propagates; an
    :class:`OSError` of the write itself names ``path``, not the temporary file.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    target = Path(os.path.realpath(os.fspath(path)))
    shown = os.fspath(path)
    try:
        if make_parents:
            target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:
        raise OSError(err.errno, err.strerror or str(err), shown) from None
    done = False
    try:
        kwargs = {} if "b" in mode else {"encoding": encoding, "newline": newline}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _new_file_mode(target))
        os.replace(tmp, target)
        done = True
    except OSError as err:
        if err.filename not in (None, tmp, os.fspath(target)):
            raise  # an error of the caller's own (reading an input, ...): keep it
        raise OSError(err.errno, err.strerror or str(err), shown) from None
    finally:
        if not done:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _first_nonfinite(obj, where: str = "") -> tuple[str, float] | None:
    if isinstance(obj, float):
        return None if math.isfinite(obj) else (where or "the value", obj)
    if isinstance(obj, dict):
        items = ((f"{where}.{k}" if where else str(k), v) for k, v in obj.items())
    elif isinstance(obj, (list, tuple)):
        items = ((f"{where}[{i}]", v) for i, v in enumerate(obj))
    else:
        return None
    for key, value in items:
        found = _first_nonfinite(value, key)
        if found is not None:
            return found
    return None


def dumps_json(obj, path: str | os.PathLike, *, indent: int | None = 1, what: str = "the result") -> str:
    """``obj`` as strict JSON text (with a final newline); a NaN or infinity in
    it raises :class:`~hgp_ppl.errors.DataError` naming ``path`` and where."""
    try:
        return json.dumps(obj, indent=indent, allow_nan=False) + "\n"
    except ValueError:
        found = _first_nonfinite(obj)
        where = f" at {found[0]} ({found[1]})" if found else ""
        raise DataError(f"{os.fspath(path)}: not written: {what} holds a non-finite number{where}, "
                        "and JSON has no NaN or infinity") from None


def write_json(path: str | os.PathLike, obj, *, indent: int | None = 1, make_parents: bool = False) -> None:
    """Write ``obj`` to ``path`` as strict JSON, atomically (see :func:`dumps_json`)."""
    text = dumps_json(obj, path, indent=indent)
    with atomic_write(path, "w", make_parents=make_parents) as fh:
        fh.write(text)


def read_json(path: str | os.PathLike, expected: str):
    """The JSON value in ``path``; an unreadable, non-UTF-8, empty or malformed
    file is one :class:`~hgp_ppl.errors.ParseError` naming the file (and the
    line of a JSON error) and ``expected`` (e.g. "a camera JSON object")."""
    import json

    from .errors import ParseError

    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as err:
        raise ParseError(path, None, f"cannot read file ({err.strerror or err})") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise ParseError(path, None, f"not UTF-8 text (byte {err.start}); expected {expected}") from None
    if not text.strip():
        raise ParseError(path, None, f"empty file (expected {expected})")
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ParseError(path, err.lineno, f"bad JSON at column {err.colno}: {err.msg}") from None
    except RecursionError:
        raise ParseError(path, None, "bad JSON: nested too deeply") from None
