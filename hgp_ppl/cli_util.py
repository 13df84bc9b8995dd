"""Conventions every ``hgp-ppl`` subcommand shares.

* Bad input is exit status 2 with one line on stderr,
  ``hgp-ppl CMD: error: WHAT``, and no traceback: a malformed file
  (:class:`~hgp_ppl.errors.ParseError`), a request the data cannot meet
  (:class:`~hgp_ppl.errors.DataError`), a file that cannot be read or written
  (:class:`OSError`) or a bad command line (:class:`UsageError`).  Anything else
  is a bug and keeps its traceback.
* ``--data-dir DIR`` (:func:`add_data_dir`) overrides ``$HGP_PPL_DATA_DIR``.
* Frames are addressed by AMC frame number: ``--frames START:STOP[:STEP]``
  (:func:`frames_arg`) and trial specs ``TRIAL[:START:STOP[:STEP]]``
  (:func:`trial_spec_arg`), both ``START <= n < STOP``.
* A skeleton is given as a CMU subject id (``35``) or a path to an ASF
  (:func:`resolve_skeleton`).
* ``--compilation-cache DIR|off`` (:func:`add_compilation_cache`, before or
  after the subcommand) moves or turns off JAX's persistent compilation cache
  (:mod:`hgp_ppl.compilation_cache`); a folder it cannot use is a warning line.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

# Only light modules at import time: ``hgp-ppl --help`` and argument errors must
# not pay for NumPy and JAX (about a second and a half); the data readers are
# imported where they are used.
from .errors import DataError, ParseError
from .files import atomic_write, check_output

if TYPE_CHECKING:
    from .acclaim import Skeleton
    from .data import Trial

PROG = "hgp-ppl"
EXIT_OK = 0
EXIT_BAD_INPUT = 2


class UsageError(Exception):
    """A bad command line; ``str(err)`` is the one-line message, ``prog`` the
    (sub)command whose arguments were wrong."""

    def __init__(self, message: str, prog: str = PROG):
        super().__init__(message)
        self.prog = prog


#: What a subcommand may raise for bad input (exit status 2, one line).
BAD_INPUT: tuple[type[BaseException], ...] = (ParseError, DataError, OSError, UsageError)


class ArgumentParser(argparse.ArgumentParser):
    """argparse that raises :class:`UsageError` instead of printing the usage
    block and exiting, so that every error is one line (see :func:`run_guarded`)."""

    def error(self, message: str):
        raise UsageError(f"{message} (see '{self.prog} --help')", prog=self.prog)


def one_line(err: BaseException) -> str:
    """A single-line description of ``err``."""
    if isinstance(err, OSError) and not isinstance(err, (ParseError, DataError)):
        text = err.strerror or str(err)
        if err.filename is not None:
            text = f"{err.filename}: {text}"
    else:
        text = str(err)
    return " ".join(text.split()) or type(err).__name__


def report(prog: str, err: BaseException, stream: TextIO | None = None) -> int:
    """Print ``prog: error: ...`` on one line and return :data:`EXIT_BAD_INPUT`."""
    print(f"{prog}: error: {one_line(err)}", file=stream or sys.stderr)
    return EXIT_BAD_INPUT


def run_guarded(fn: Callable[[argparse.Namespace], int | None], args: argparse.Namespace,
                *, prog: str = PROG) -> int:
    """Run a subcommand; bad input (:data:`BAD_INPUT`) becomes exit status 2 and
    one line on stderr."""
    try:
        code = fn(args)
    except BAD_INPUT as err:
        return report(prog, err)
    return EXIT_OK if code is None else int(code)


# ---------------------------------------------------------------- argument types


def _typed(name: str) -> Callable[[str], object]:
    """An argparse ``type=`` from the parser ``name`` of :mod:`hgp_ppl.data`
    (imported on first use), raising DataError: argparse then reports our
    message, not a generic "invalid value"."""

    def convert(text: str):
        from . import data

        try:
            return getattr(data, name)(text)
        except (DataError, ParseError) as err:
            raise argparse.ArgumentTypeError(one_line(err)) from None

    convert.__name__ = name
    return convert


#: ``--frames START:STOP[:STEP]`` -> ``range`` of AMC frame numbers.
frames_arg = _typed("parse_frames")

#: ``TRIAL[:START:STOP[:STEP]]`` -> ``(trial, range | None)`` (docs/skeletons.md).
trial_spec_arg = _typed("parse_trial_spec")



def training_spec_arg(text: str):
    """argparse type of ``--train``: ``TRIAL[:START:STOP[:STEP]][:periodic|:rbf]``
    -> ``((trial, range | None), dynamics)``."""
    from .data import parse_training_spec

    head, dynamics = parse_training_spec(text)
    return trial_spec_arg(head), dynamics


SEED_MAX = 2**32 - 1


def seed_arg(text: str) -> int:
    """argparse type: a seed, an integer in [0, 2³² − 1]."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer seed") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"seed {text} out of range: expected an integer in [0, {SEED_MAX}]")
    return value


def existing_dir(text: str) -> Path:
    """argparse type: a directory that exists (the check ``$HGP_PPL_DATA_DIR``
    gets too, :func:`~hgp_ppl.data.check_data_dir`)."""
    from .data import check_data_dir

    try:
        return check_data_dir(text)
    except DataError as err:
        raise argparse.ArgumentTypeError(one_line(err)) from None


def add_data_dir(parser: argparse.ArgumentParser) -> None:
    """The shared ``--data-dir DIR`` option (``args.data_dir``, None if absent)."""
    parser.add_argument(
        "--data-dir", type=existing_dir, default=None, metavar="DIR",
        help="folder holding SS/SS.asf and SS/SS_NAME.amc (default: $HGP_PPL_DATA_DIR, "
        "then the download cache)",
    )


# ---------------------------------------------------------------- resolving data


def resolve_skeleton(value: str | os.PathLike, *, data_dir=None) -> Skeleton:
    """A skeleton from a CMU subject id (``"35"``, looked up with
    :func:`~hgp_ppl.data.load_skeleton`) or a path to an ASF file."""
    from .acclaim import parse_asf
    from .data import load_skeleton

    text = str(value)
    if text.isdigit():
        return load_skeleton(text, data_dir=data_dir)
    path = Path(text)
    if not path.is_file():
        raise DataError(f"{text}: no such skeleton file (expected an .asf path or a subject id such as 35)")
    return parse_asf(path)


def load_trial_spec(spec: tuple[str, range | None] | str, *, skeleton=None, data_dir=None) -> Trial:
    """The frames of a trial spec (as parsed by :data:`trial_spec_arg`, or its
    text), rendered on ``skeleton`` (subject id, path or Skeleton)."""
    from .acclaim import Skeleton
    from .data import load_trial, parse_trial_spec

    trial, frames = parse_trial_spec(spec) if isinstance(spec, str) else spec
    if skeleton is not None and not isinstance(skeleton, Skeleton):
        skeleton = resolve_skeleton(skeleton, data_dir=data_dir)
    return load_trial(trial, frames, skeleton=skeleton, data_dir=data_dir)


@contextlib.contextmanager
def output_stream(path: str | os.PathLike | None) -> Iterator[TextIO]:
    """``path`` opened for writing text, or stdout when ``path`` is None or ``-``.

    A file is written atomically (:func:`hgp_ppl.files.atomic_write`, missing
    folders created): if the block fails, ``path`` is left as it was."""
    if path is None or str(path) == "-":
        yield sys.stdout
        sys.stdout.flush()
        return
    with atomic_write(path, "w", make_parents=True) as fh:
        yield fh


def is_stdout(path) -> bool:
    """Whether an output option means stdout (absent or ``-``)."""
    return path is None or str(path) == "-"


def file_inputs(*values) -> list[str]:
    """The values of input options that name files (a skeleton given as a
    subject id names none), for :func:`hgp_ppl.files.check_output`."""
    return [str(v) for v in values if v is not None and not str(v).isdigit() and os.path.isfile(v)]


def check_cli_output(path, option: str, *inputs, make_parents: bool = False) -> None:
    """Before any work: ``path`` (the value of ``option``, e.g. ``--json``) can
    be written (its folder exists, or with ``make_parents`` can be made) and is
    none of ``inputs``; nothing to check for stdout."""
    if not is_stdout(path):
        check_output(path, inputs=file_inputs(*inputs), what=option, make_parents=make_parents)


# ---------------------------------------------------------------- the compilation cache


def add_compilation_cache(parser: argparse.ArgumentParser, *, after_command: bool = False) -> None:
    """The shared ``--compilation-cache DIR|off`` option (``args.compilation_cache``,
    None if absent: then ``$HGP_PPL_COMPILATION_CACHE``, else the user cache; see
    :mod:`hgp_ppl.compilation_cache`).  Accepted before the subcommand and after
    it (``after_command``: a subcommand's copy sets nothing unless given)."""
    parser.add_argument(
        "--compilation-cache", metavar="DIR|off", default=argparse.SUPPRESS if after_command else None,
        help="keep JAX's compiled programs in DIR so the next run skips compiling, or 'off' "
        "(default: $HGP_PPL_COMPILATION_CACHE, else ~/.cache/hgp-ppl/jax)",
    )


def use_compilation_cache(args: argparse.Namespace, stream: TextIO | None = None) -> None:
    """Turn the compilation cache on as ``args`` say; a folder that cannot be
    used is one warning line on stderr (``hgp-ppl: warning: ...``), and the
    command runs without the cache."""
    import warnings

    from .compilation_cache import CompilationCacheWarning, enable_compilation_cache

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", CompilationCacheWarning)
        folder = enable_compilation_cache(getattr(args, "compilation_cache", None))
    # Beside the compiled programs, the traced ones (samplers/sharding.py): a
    # second run then skips tracing the search too.
    from samplers.sharding import enable_export_cache

    enable_export_cache(None if folder is None else folder / "exported")
    for w in caught:
        if issubclass(w.category, CompilationCacheWarning):
            print(f"{PROG}: warning: {one_line(w.message)}", file=stream or sys.stderr)
        else:  # not ours: let it through as it came
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
