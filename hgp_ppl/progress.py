"""Progress that tells the truth: one labelled stage at a time, on stderr.

Every long piece of work (training, a search over frames, a refinement, an
animation) reports through a :class:`Stage`:

- on a terminal, a tqdm bar titled with the stage's label; while JAX compiles
  there is no bar (so no ETA computed from a compilation), only the line
  ``LABEL: compiling (slow on the first run on this machine; cached after)``;
- anywhere else (a log file, a pipe, CI), plain lines: the label when it
  starts, at most one line per tenth of the work and per :data:`LINE_SECONDS`,
  and a last line with the time taken; never a carriage return;
- with ``enabled=False`` (the command line's ``--quiet``), nothing at all.

A multi-stage command says its overall progress in its labels
(``search hgplvm_apf seed 3/5``) and in a first line of what is to come.
"""

from __future__ import annotations

import sys
import time

COMPILING = "compiling (slow on the first run on this machine; cached after)"
#: Plain-line progress: at least this many seconds between two lines of one stage.
LINE_SECONDS = 5.0


def is_terminal(stream) -> bool:
    """Whether ``stream`` is an interactive terminal."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


class Stage:
    """One labelled stage of ``total`` ``unit`` (module docstring).

    Call :meth:`compiling` before work that compiles, :meth:`update` as the
    work advances, :meth:`close` at the end (or use it as a context manager)."""

    def __init__(self, label: str, total: int | None = None, unit: str = "it", *, enabled: bool = True,
                 stream=None):
        self.label, self.total, self.unit, self.enabled = label, total, unit, enabled
        self.stream = stream if stream is not None else sys.stderr
        self.terminal = is_terminal(self.stream)
        self.n, self._bar, self._start = 0, None, time.perf_counter()
        self._compiling, self._last_tenth, self._closed = False, -1, False
        self._last_line = self._start
        self.postfix = ""
        if enabled and not self.terminal:
            self._line(f"{label}: started" + (f" ({total} {unit})" if total is not None else ""))

    # ------------------------------------------------------------ output

    def _line(self, text: str) -> None:
        self.stream.write(text + "\n")
        self.stream.flush()

    def _make_bar(self):
        from tqdm.auto import tqdm

        self._bar = tqdm(total=self.total, desc=self.label, unit=self.unit, initial=self.n, file=self.stream,
                         dynamic_ncols=True)

    # ------------------------------------------------------------ the stage

    def compiling(self) -> None:
        """Say that compilation runs now (no bar, no ETA until :meth:`update`)."""
        if not self.enabled or self._compiling:
            return
        self._compiling = True
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self._line(f"{self.label}: {COMPILING}")

    def update(self, n: int = 1, postfix: str = "") -> None:
        """``n`` more units done; ``postfix`` (e.g. ``objective=-8759``) is shown beside the count."""
        self.n += n
        self.postfix = postfix
        if not self.enabled:
            return
        self._compiling = False
        if self.terminal:
            if self._bar is None:  # the first update after compiling: the bar starts here
                self._make_bar()
            else:
                self._bar.update(n)
            if postfix:
                self._bar.set_postfix_str(postfix, refresh=False)
            return
        now = time.perf_counter()
        tenth = int(10 * self.n / self.total) if self.total else self.n
        # A line per tenth of the work at most, and only 5 s after the last one: a
        # short stage logs its start and its end, a long one how far it has got.
        if (tenth > self._last_tenth and now - self._last_line >= LINE_SECONDS
                and (not self.total or self.n < self.total)):
            self._last_tenth, self._last_line = tenth, now
            self._line(f"{self.label}: {self._count()}" + (f", {postfix}" if postfix else "")
                       + f" ({now - self._start:.1f} s)")

    def _count(self) -> str:
        return f"{self.n}/{self.total} {self.unit}" if self.total is not None else f"{self.n} {self.unit}"

    def close(self) -> None:
        """End the stage: the bar closes, or the last line says how long it took."""
        if self._closed:
            return
        self._closed = True
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.close()
        if not self.terminal:
            self._line(f"{self.label}: done, {self._count()}" + (f", {self.postfix}" if self.postfix else "")
                       + f" in {time.perf_counter() - self._start:.1f} s")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def stage_label(progress, default: str) -> tuple[bool, str]:
    """``progress`` as the library's functions take it — False, True, or a
    label (text) — as ``(enabled, label)``."""
    if isinstance(progress, str):
        return True, progress
    return bool(progress), default
