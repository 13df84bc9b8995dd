"""Finding CMU skeletons and trials: a data directory, else a download cache.

A trial id ``SS_NAME`` means ``SS/SS_NAME.amc`` with skeleton ``SS/SS.asf``.
Files are looked up, in order, in the data directory (the ``data_dir``
argument, else ``$HGP_PPL_DATA_DIR``; either must be an existing folder) and in
the user cache (``$HGP_PPL_CACHE_DIR``, else ``$XDG_CACHE_HOME/hgp-ppl``, else
``~/.cache/hgp-ppl``).  A CMU id (``SS_TT``, digits only) missing from both is
downloaded from the CMU database (``$HGP_PPL_CMU_URL``, default
``https://mocap.cs.cmu.edu/subjects``) into the cache, atomically.

A download has ``$HGP_PPL_TIMEOUT_S`` seconds in all (default 30: connecting,
the reply and the whole body together, not per read) and at most
``$HGP_PPL_MAX_DOWNLOAD_MB`` MiB (default 64; a larger ``Content-Length`` is
refused before the body is read).  The body is held in memory and only then
written to the cache, so a failed download creates neither a file nor a folder.
The CMU server serves the same files over HTTPS and HTTP; HTTPS is the default,
and ``HGP_PPL_CMU_URL=http://mocap.cs.cmu.edu/subjects`` goes back to plain HTTP
where TLS is unavailable.  Redirects may only lead to http(s) URLs, and never
from https down to http.
"""

from __future__ import annotations

import errno
import functools
import http.client
import math
import numbers
import os
import re
import reprlib
import socket
import stat
import tempfile
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .acclaim import Motion, Skeleton, parse_amc, parse_asf
from .errors import DataError
from .pose import PoseLayout, motion_channels, motion_root, pose_layout

DEFAULT_CMU_URL = "https://mocap.cs.cmu.edu/subjects"
DEFAULT_TIMEOUT_S = 30.0  # $HGP_PPL_TIMEOUT_S: the whole download, not one read
DEFAULT_MAX_DOWNLOAD_MB = 64.0  # $HGP_PPL_MAX_DOWNLOAD_MB (MiB); CMU's largest AMC is a few MiB
_MAX_TIMEOUT_S = 86400.0
_MAX_DOWNLOAD_MB = 4096.0
_CHUNK = 64 * 1024
# ASCII only (re.ASCII): str.isdigit() and \d also accept other scripts' digits,
# which are no CMU id and cannot go into a URL.
_CMU_ID = re.compile(r"([0-9]+)_([0-9]+)", re.ASCII)
_TRIAL_ID = re.compile(r"([0-9]+)_([A-Za-z0-9][A-Za-z0-9_.-]*)", re.ASCII)
_SUBJECT = re.compile(r"[0-9]+", re.ASCII)
_INTEGER = re.compile(r"-?[0-9]+", re.ASCII)
# One path component that cannot climb out of its folder: no separator, no leading dot.
_FILE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*", re.ASCII)


def check_data_dir(value: str | os.PathLike, *, name: str | None = None) -> Path:
    """``value`` as a data directory: an existing folder, else a :class:`DataError`
    reading ``NAME=VALUE: no such directory`` (or ``not a directory``).

    ``name`` says where the value came from (``HGP_PPL_DATA_DIR``,
    ``data_dir``); without it the message starts with the value alone.  The
    CLI's ``--data-dir`` goes through this check too."""
    path = Path(value)
    label = f"{name}={value}" if name else str(value)
    try:
        mode = path.stat().st_mode
    except (FileNotFoundError, NotADirectoryError):
        raise DataError(f"{label}: no such directory") from None
    except OSError as err:
        raise DataError(f"{label}: cannot access it ({err.strerror or err})") from None
    except ValueError as err:  # an embedded NUL byte
        raise DataError(f"{label}: not a valid path ({err})") from None
    if not stat.S_ISDIR(mode):
        raise DataError(f"{label}: not a directory")
    return path


def data_dir(override: str | os.PathLike | None = None) -> Path | None:
    """The data directory in force: ``override``, else ``$HGP_PPL_DATA_DIR``
    (unset or empty: none).  Either must name an existing folder, else a
    :class:`DataError` names it (``HGP_PPL_DATA_DIR=/x: no such directory``)."""
    if override is not None:
        return check_data_dir(override, name="data_dir")
    value = os.environ.get("HGP_PPL_DATA_DIR")
    return check_data_dir(value, name="HGP_PPL_DATA_DIR") if value else None


def cache_dir() -> Path:
    """The download cache: ``$HGP_PPL_CACHE_DIR`` if set, else
    ``$XDG_CACHE_HOME/hgp-ppl`` (default ``~/.cache/hgp-ppl``).  Not created here."""
    if os.environ.get("HGP_PPL_CACHE_DIR"):
        return Path(os.environ["HGP_PPL_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hgp-ppl"


def split_trial_id(trial: str) -> tuple[str, str]:
    """``"35_01"`` -> ``("35", "35_01")``: the subject and the file stem."""
    m = _TRIAL_ID.fullmatch(trial) if isinstance(trial, str) else None
    if not m:
        raise DataError(f"trial id {trial!r}: expected SUBJECT_NAME such as 35_01 or 91_straight_walk")
    return m.group(1), trial


# ---------------------------------------------------------------- settings from the environment


def _env_number(name: str, default: float, *, unit: str, upper: float) -> float:
    """A positive number from ``$NAME`` (unset or empty: ``default``)."""
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= upper:  # NaN fails too
        raise DataError(f"{name}={text!r}: expected a number of {unit} above 0 and at most {upper:g} "
                        f"(default {default:g})")
    return value


def download_timeout() -> float:
    """``$HGP_PPL_TIMEOUT_S``: seconds one download may take in all."""
    return _env_number("HGP_PPL_TIMEOUT_S", DEFAULT_TIMEOUT_S, unit="seconds", upper=_MAX_TIMEOUT_S)


def download_limit() -> int:
    """``$HGP_PPL_MAX_DOWNLOAD_MB`` in bytes: the largest body a download may have."""
    mb = _env_number("HGP_PPL_MAX_DOWNLOAD_MB", DEFAULT_MAX_DOWNLOAD_MB, unit="MiB", upper=_MAX_DOWNLOAD_MB)
    return max(1, int(mb * 1024 * 1024))


def cmu_url() -> str:
    """``$HGP_PPL_CMU_URL`` (default :data:`DEFAULT_CMU_URL`), checked to be an
    http(s) URL, without its trailing slash."""
    base = os.environ.get("HGP_PPL_CMU_URL") or DEFAULT_CMU_URL
    parts = urllib.parse.urlsplit(base) if base.isascii() and base.isprintable() else None
    if parts is None or parts.scheme.lower() not in ("http", "https") or not parts.netloc:
        raise DataError(f"HGP_PPL_CMU_URL={base!r}: expected an http:// or https:// URL such as {DEFAULT_CMU_URL}")
    return base.rstrip("/")


# ---------------------------------------------------------------- downloads


def _shut(sock) -> None:
    # socket.socket's own shutdown, also for an SSL socket: it wakes a read
    # blocked in another thread (close() would not).
    try:
        socket.socket.shutdown(sock, socket.SHUT_RDWR)
    except (OSError, ValueError):
        pass


class _Deadline:
    """The time budget of one download: when it runs out a timer shuts the
    connection's socket, so that a blocked read (a server that sends a byte now
    and then) returns at once."""

    def __init__(self, seconds: float):
        self.seconds = seconds
        self.expired = False
        self._end = time.monotonic() + seconds
        self._lock = threading.Lock()
        self._socks: list = []
        self._timer = threading.Timer(seconds, self._expire)
        self._timer.daemon = True

    def __enter__(self):
        self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        self._timer.cancel()

    def passed(self) -> bool:
        return self.expired or time.monotonic() >= self._end

    def track(self, sock) -> None:
        with self._lock:
            self._socks.append(sock)
            if self.expired:
                _shut(sock)

    def _expire(self) -> None:
        with self._lock:
            self.expired = True
            for sock in self._socks:
                _shut(sock)


class _Tracked:
    """An HTTP(S) connection whose socket the deadline can shut."""

    def __init__(self, *args, deadline: _Deadline, **kwargs):
        super().__init__(*args, **kwargs)
        self._deadline = deadline

    def connect(self):
        super().connect()
        self._deadline.track(self.sock)


class _HTTPConnection(_Tracked, http.client.HTTPConnection):
    pass


class _HTTPHandler(urllib.request.HTTPHandler):
    def __init__(self, deadline: _Deadline):
        super().__init__()
        self._deadline = deadline

    def http_open(self, req):
        return self.do_open(functools.partial(_HTTPConnection, deadline=self._deadline), req)


_HANDLERS = [_HTTPHandler]
if hasattr(http.client, "HTTPSConnection"):  # Python built with ssl

    class _HTTPSConnection(_Tracked, http.client.HTTPSConnection):
        pass

    class _HTTPSHandler(urllib.request.HTTPSHandler):
        def __init__(self, deadline: _Deadline):
            super().__init__()
            self._deadline = deadline

        def https_open(self, req):
            return self.do_open(functools.partial(_HTTPSConnection, deadline=self._deadline), req,
                                context=getattr(self, "_context", None))

    _HANDLERS.append(_HTTPSHandler)


class _RedirectHandler(urllib.request.HTTPRedirectHandler):
    """Redirects to http(s) only, and never from https down to http."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        old = urllib.parse.urlsplit(req.full_url).scheme.lower()
        new = urllib.parse.urlsplit(urllib.parse.urljoin(req.full_url, newurl)).scheme.lower()
        if new not in ("http", "https") or (old == "https" and new == "http"):
            raise DataError(f"download of {req.full_url} failed: refused a redirect (HTTP {code}) to {newurl}")
        return super().redirect_request(req, fp, code, msg, headers, newurl)


def _fetch(url: str, *, seconds: float, limit: int) -> bytes:
    """The body at ``url``, within ``seconds`` in all and ``limit`` bytes."""
    mib = f"{limit / 2**20:.4g} MiB"
    with _Deadline(seconds) as deadline:
        opener = urllib.request.build_opener(*(h(deadline) for h in _HANDLERS), _RedirectHandler())
        try:
            with opener.open(url, timeout=seconds) as resp:
                declared = resp.length  # Content-Length, None when absent or invalid
                if declared is not None and declared > limit:
                    raise DataError(f"download of {url} refused: Content-Length {declared} bytes is more than "
                                    f"the {mib} allowed (HGP_PPL_MAX_DOWNLOAD_MB)")
                body = bytearray()
                while True:
                    chunk = resp.read1(_CHUNK)
                    if deadline.passed():
                        break
                    if not chunk:
                        if declared is not None and len(body) < declared:
                            raise DataError(f"download of {url} failed: cut off after {len(body)} of "
                                            f"{declared} bytes")
                        return bytes(body)
                    body += chunk
                    if len(body) > limit:
                        raise DataError(f"download of {url} stopped: more than the {mib} allowed "
                                        "(HGP_PPL_MAX_DOWNLOAD_MB)")
        except DataError:
            raise
        except urllib.error.HTTPError as err:
            err.close()
            if not deadline.passed():
                raise DataError(f"download of {url} failed: HTTP {err.code} {err.reason}") from None
        except (http.client.HTTPException, urllib.error.URLError, OSError, ValueError) as err:
            if not deadline.passed():
                if isinstance(err, http.client.HTTPException):  # IncompleteRead, a bad reply
                    raise DataError(f"download of {url} failed: {err!r}") from None
                reason = getattr(err, "reason", err)
                raise DataError(
                    f"cannot download {url} ({reason}); are you offline? Point HGP_PPL_DATA_DIR "
                    "(or --data-dir) at a folder holding SS/SS.asf and SS/SS_TT.amc"
                ) from None
    raise DataError(f"download of {url} failed: not finished within {seconds:g} s "
                    "(HGP_PPL_TIMEOUT_S, the time allowed for the whole download)")


def _store(payload: bytes, dest: Path) -> None:
    """Write ``payload`` to ``dest`` atomically, creating its folders; on failure
    remove what was created here (the part file, the folders)."""
    created: list[Path] = []
    tmp = None
    try:
        missing = []
        folder = dest.parent
        while not folder.exists() and folder.parent != folder:
            missing.append(folder)
            folder = folder.parent
        for folder in reversed(missing):
            try:
                folder.mkdir()
            except FileExistsError:  # made meanwhile by someone else: not ours to remove
                continue
            created.append(folder)
        # Write next to the destination, then rename: a reader never sees half a file.
        fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=dest.name, suffix=".part")
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
        os.replace(tmp, dest)
        tmp = None
    except BaseException as err:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        for folder in reversed(created):
            try:
                folder.rmdir()
            except OSError:  # not empty: someone else's file landed there
                pass
        if isinstance(err, OSError):
            raise DataError(f"cannot write {dest} into the download cache ({err.strerror or err}); "
                            "point HGP_PPL_CACHE_DIR at a writable folder") from None
        raise


def _download(url: str, dest: Path) -> None:
    payload = _fetch(url, seconds=download_timeout(), limit=download_limit())
    _store(payload, dest)


def _is_file(path: Path, where: str = "") -> bool:
    """Whether ``path`` is a regular file; False when nothing is there, a
    :class:`DataError` when something else is (a folder, a socket) or it cannot
    be looked at.  ``where`` (e.g. " in the data directory") goes into the message."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return False
    except OSError as err:
        if err.errno == errno.ENOTDIR:
            raise DataError(f"{path}{where}: cannot be reached, a folder on its way is a file") from None
        raise DataError(f"{path}{where}: cannot access it ({err.strerror or err})") from None
    if not stat.S_ISREG(mode):
        raise DataError(f"{path}{where}: not a regular file")
    return True


def find_file(subject: str, filename: str, *, data_dir_override=None, downloadable: bool = True) -> Path:
    """Path of ``SUBJECT/FILENAME`` in the data directory or cache, downloading
    it into the cache if allowed.  ``subject`` is a CMU subject number and
    ``filename`` one plain file name, so that nothing outside those folders
    is reached."""
    if not (isinstance(subject, str) and _SUBJECT.fullmatch(subject)):
        raise DataError(f"subject {subject!r}: expected a CMU subject number such as 35")
    if not (isinstance(filename, str) and _FILE_NAME.fullmatch(filename)):
        raise DataError(f"file name {filename!r}: expected a plain file name such as 35_01.amc")
    tried = []
    places = [(data_dir(data_dir_override), " (in the data directory)"),
              (cache_dir(), " (in the download cache, HGP_PPL_CACHE_DIR)")]
    for base, where in places:
        if base is None:
            continue
        candidate = base / subject / filename
        tried.append(str(candidate))
        if _is_file(candidate, where):
            return candidate
    if not downloadable:
        raise DataError(f"{filename} not found (looked in {', '.join(tried)}); only CMU ids SS_TT download")
    url = f"{cmu_url()}/{subject}/{filename}"
    dest = cache_dir() / subject / filename
    _download(url, dest)
    return dest


@lru_cache(maxsize=64)
def _parse_asf_cached(path: str, mtime: float) -> Skeleton:
    return parse_asf(path)


def load_skeleton(subject: str | Skeleton, *, data_dir: str | os.PathLike | None = None,
                  downloadable: bool = True) -> Skeleton:
    """The ASF skeleton of CMU subject ``subject`` (e.g. ``"35"``), or a path to an ASF.
    With ``downloadable=False`` a skeleton missing locally is an error, not a download."""
    if isinstance(subject, Skeleton):
        return subject
    subject = str(subject)
    if subject.lower().endswith(".asf"):
        path = Path(subject)
        if not os.path.isfile(path):
            what = "not a regular file" if os.path.exists(path) else "no such skeleton file"
            raise DataError(f"{path}: {what}")
    else:
        if not _SUBJECT.fullmatch(subject):
            raise DataError(f"subject {subject!r}: expected a CMU subject number such as 35, or an .asf path")
        path = find_file(subject, f"{subject}.asf", data_dir_override=data_dir, downloadable=downloadable)
    return _parse_asf_cached(str(path), _mtime(path))


def _mtime(path: Path) -> float:
    try:
        return path.stat().st_mtime
    except OSError as err:
        raise DataError(f"{path}: cannot access it ({err.strerror or err})") from None


@dataclass(frozen=True)
class Trial:
    """Frames of one trial rendered on ``skeleton`` (default: its own).

    ``poses`` (frames, 50) in degrees, ``root`` (frames, 6) in the AMC root
    order and units, ``channels`` the full kinematics channel vectors.
    """

    name: str
    skeleton: Skeleton
    source_skeleton: Skeleton
    motion: Motion
    layout: PoseLayout
    channels: np.ndarray
    root: np.ndarray

    @property
    def frame_numbers(self) -> np.ndarray:
        """The AMC frame number of each frame (frames,)."""
        return self.motion.frame_numbers

    @property
    def poses(self) -> np.ndarray:
        """The 50-D pose of each frame (frames, 50) in degrees: the channels in pose-layout order."""
        return self.channels[:, np.asarray(self.layout.kinematic_index)]

    def __len__(self) -> int:
        return len(self.motion)


def render_on(motion: Motion, skeleton: Skeleton, *, name: str, source: Skeleton) -> Trial:
    """A :class:`Trial` of ``motion`` (parsed against ``source``) on ``skeleton``."""
    return Trial(
        name=name,
        skeleton=skeleton,
        source_skeleton=source,
        motion=motion,
        layout=pose_layout(skeleton),
        channels=motion_channels(skeleton, motion),
        root=motion_root(skeleton, motion),
    )


def load_trial(
    trial: str,
    frames=None,
    *,
    skeleton: str | Skeleton | None = None,
    data_dir: str | os.PathLike | None = None,
) -> Trial:
    """Frames of trial ``trial`` (``"35_01"``) by AMC frame number (``frames``:
    a range such as ``range(1, 358, 4)`` or any iterable of integers, numpy's
    included, in the order wanted; None for all), rendered on ``skeleton`` (a
    subject id, path or Skeleton; default the trial's own).  A string, a
    float, a bool or a negative number is no frame number: a :class:`DataError`
    says so (for ``"START:STOP:STEP"`` text use :func:`parse_frames`)."""
    subject, stem = split_trial_id(trial)
    _check_frames(frames)
    downloadable = bool(_CMU_ID.fullmatch(stem))
    source = load_skeleton(subject, data_dir=data_dir, downloadable=downloadable)
    amc = find_file(subject, f"{stem}.amc", data_dir_override=data_dir, downloadable=downloadable)
    motion = _parse_amc_cached(str(amc), _mtime(amc), source)
    if frames is not None:
        motion = motion.select(_frame_numbers(motion, frames))
    target = source if skeleton is None else load_skeleton(skeleton, data_dir=data_dir)
    return render_on(motion, target, name=stem, source=source)


_FRAMES_HINT = "expected AMC frame numbers: a range such as range(1, 358, 4) or integers such as [1, 5]"


def _check_frames(frames) -> None:
    """Reject, before any file is read, a ``frames`` that is no collection of numbers."""
    if frames is None or isinstance(frames, range):
        return
    if isinstance(frames, (str, bytes)):
        hint = f"; for START:STOP:STEP text use parse_frames({frames!r})" if isinstance(frames, str) else ""
        raise DataError(f"frames {reprlib.repr(frames)}: {_FRAMES_HINT}, not a string{hint}")
    try:
        iter(frames)
    except TypeError:
        raise DataError(f"frames {reprlib.repr(frames)}: {_FRAMES_HINT}, not a single "
                        f"{type(frames).__name__}") from None


def _frame_number(item) -> int:
    if isinstance(item, (bool, np.bool_)) or not isinstance(item, numbers.Integral):
        raise DataError(f"frames: {reprlib.repr(item)} ({type(item).__name__}) is not a frame number; "
                        f"{_FRAMES_HINT}")
    number = int(item)
    if number < 0:
        raise DataError(f"frames: {number} is not a frame number; AMC frame numbers are integers from 0 up")
    return number


def _frame_numbers(motion: Motion, frames) -> list[int]:
    """``frames`` checked one by one; frame numbers the file lacks are a
    DataError naming them (the first few: a huge range stops early)."""
    have = {int(n) for n in motion.frame_numbers}
    wanted, missing = [], []
    for item in frames:
        number = _frame_number(item)
        (wanted if number in have else missing).append(number)
        if len(missing) > 8:
            break
    if missing:
        motion.rows(missing)  # raises the DataError naming file and frames
    return wanted


@lru_cache(maxsize=32)
def _parse_amc_cached(path: str, mtime: float, skeleton: Skeleton) -> Motion:
    return parse_amc(path, skeleton)


def parse_frames(text: str, *, what: str = "frames") -> range:
    """``"START:STOP:STEP"`` (STEP optional) -> ``range(START, STOP, STEP)``."""
    if not isinstance(text, str):
        raise DataError(f"{what} {reprlib.repr(text)}: expected START:STOP[:STEP] text such as '1:358:4'")
    parts = text.split(":")
    if len(parts) not in (2, 3) or not all(_INTEGER.fullmatch(p.strip()) for p in parts):
        raise DataError(f"{what} {text!r}: expected START:STOP[:STEP] with integers")
    start, stop = int(parts[0]), int(parts[1])
    step = int(parts[2]) if len(parts) == 3 else 1
    if step <= 0 or stop <= start:
        raise DataError(f"{what} {text!r}: expected START < STOP and STEP > 0")
    return range(start, stop, step)


def parse_trial_spec(spec: str) -> tuple[str, range | None]:
    """``"86_07:2052:2212:4"`` -> ``("86_07", range(2052, 2212, 4))``; a bare id
    means every frame."""
    if not isinstance(spec, str):
        raise DataError(f"trial spec {reprlib.repr(spec)}: expected TRIAL[:START:STOP[:STEP]] text such as "
                        "'86_07:2052:2212:4'")
    trial, _, rest = spec.partition(":")
    split_trial_id(trial)
    return trial, (parse_frames(rest, what=f"trial spec {spec!r}") if rest else None)


#: The roots' dynamics priors a training spec may name: a periodic RBF over one
#: cycle, or an RBF over a one-off motion (:func:`hgp_ppl.training.dynamics_covariance`).
DYNAMICS = ("periodic", "rbf")


def parse_training_spec(spec: str) -> tuple[str, str]:
    """``"49_18:1:600:4:rbf"`` -> ``("49_18:1:600:4", "rbf")``: a training trial
    spec, ``TRIAL[:START:STOP[:STEP]][:periodic|:rbf]``, and its root's dynamics
    prior (``"periodic"`` when the spec names none)."""
    if isinstance(spec, str):
        head, _, last = spec.rpartition(":")
        if head and last in DYNAMICS:
            return head, last
    return spec, "periodic"


def splice(base: Trial, donor: Trial, bones, *, name: str | None = None) -> Trial:
    """A composite trial: ``base`` with the channels of ``bones`` replaced, frame
    by frame, by those of ``donor`` (cycled when ``donor`` is shorter).

    Both trials must be rendered on the same skeleton.  Root values, frame
    numbers and every other channel stay ``base``'s.  For §5.2's "walking whilst
    waving"::

        walk = load_trial("35_01", range(1, 358, 4), skeleton="35")
        wave = load_trial("143_25", range(202, 263, 2), skeleton="35")
        test = splice(walk, wave, LEAF_BONES["left_arm"])
    """
    from dataclasses import replace

    if base.skeleton.bone_names != donor.skeleton.bone_names:
        raise DataError(f"splice: {base.name} and {donor.name} are rendered on different skeletons")
    if len(donor) == 0:
        raise DataError(f"splice: donor trial {donor.name} has no frames")
    kin_names = [f"{b.name}.{d}" for b in base.skeleton.bones for d in b.dofs]
    cols = [i for i, n in enumerate(kin_names) if n.split(".")[0] in set(bones)]
    unknown = set(bones) - {n.split(".")[0] for n in kin_names}
    if unknown:
        raise DataError(f"splice: bones without channels in {base.skeleton.path}: {', '.join(sorted(unknown))}")
    rows = np.arange(len(base)) % len(donor)
    channels = base.channels.copy()
    channels[:, cols] = donor.channels[rows][:, cols]
    return replace(base, name=name or f"{base.name}+{donor.name}", channels=channels)
