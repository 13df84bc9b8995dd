"""Finding CMU skeletons and trials: a data directory, else a download cache.

A trial id ``SS_NAME`` means ``SS/SS_NAME.amc`` with skeleton ``SS/SS.asf``.
Files are looked up, in order, in the data directory (the ``data_dir``
argument, else ``$HGP_PPL_DATA_DIR``) and in the user cache
(``$HGP_PPL_CACHE_DIR``, else ``$XDG_CACHE_HOME/hgp-ppl``, else
``~/.cache/hgp-ppl``).  A CMU id (``SS_TT``, digits only) missing from both is
downloaded from the CMU database (``$HGP_PPL_CMU_URL``, default
``http://mocap.cs.cmu.edu/subjects``) into the cache, atomically.
"""

from __future__ import annotations

import http.client
import os
import re
import tempfile
import urllib.error
import urllib.request
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .acclaim import Motion, Skeleton, parse_amc, parse_asf
from .errors import DataError
from .pose import PoseLayout, motion_channels, motion_root, pose_layout

DEFAULT_CMU_URL = "http://mocap.cs.cmu.edu/subjects"
_CMU_ID = re.compile(r"^(\d+)_(\d+)$")
_TRIAL_ID = re.compile(r"^(\d+)_([A-Za-z0-9][A-Za-z0-9_.-]*)$")


def data_dir(override: str | os.PathLike | None = None) -> Path | None:
    """The data directory in force: ``override``, else ``$HGP_PPL_DATA_DIR``."""
    value = override if override is not None else os.environ.get("HGP_PPL_DATA_DIR")
    return Path(value) if value else None


def cache_dir() -> Path:
    if os.environ.get("HGP_PPL_CACHE_DIR"):
        return Path(os.environ["HGP_PPL_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hgp-ppl"


def split_trial_id(trial: str) -> tuple[str, str]:
    """``"35_01"`` -> ``("35", "35_01")``: the subject and the file stem."""
    m = _TRIAL_ID.match(str(trial))
    if not m:
        raise DataError(f"trial id {trial!r}: expected SUBJECT_NAME such as 35_01 or 91_straight_walk")
    return m.group(1), str(trial)


def _download(url: str, dest: Path) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    try:
        with urllib.request.urlopen(url, timeout=float(os.environ.get("HGP_PPL_TIMEOUT_S", "30"))) as resp:
            payload = resp.read()
    except urllib.error.HTTPError as err:
        raise DataError(f"download of {url} failed: HTTP {err.code} {err.reason}") from None
    except http.client.HTTPException as err:  # cut off mid-transfer (IncompleteRead), bad reply
        raise DataError(f"download of {url} failed: {err!r}") from None
    except (urllib.error.URLError, OSError) as err:
        reason = getattr(err, "reason", err)
        raise DataError(
            f"cannot download {url} ({reason}); are you offline? Point HGP_PPL_DATA_DIR "
            "(or --data-dir) at a folder holding SS/SS.asf and SS/SS_TT.amc"
        ) from None
    # Write next to the destination, then rename: a reader never sees half a file.
    fd, tmp = tempfile.mkstemp(dir=dest.parent, prefix=dest.name, suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(payload)
        os.replace(tmp, dest)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def find_file(subject: str, filename: str, *, data_dir_override=None, downloadable: bool = True) -> Path:
    """Path of ``SUBJECT/FILENAME`` in the data directory or cache, downloading
    it into the cache if allowed."""
    tried = []
    for base in (data_dir(data_dir_override), cache_dir()):
        if base is None:
            continue
        candidate = base / subject / filename
        tried.append(str(candidate))
        if candidate.is_file():
            return candidate
    if not downloadable:
        raise DataError(f"{filename} not found (looked in {', '.join(tried)}); only CMU ids SS_TT download")
    url = f"{os.environ.get('HGP_PPL_CMU_URL', DEFAULT_CMU_URL).rstrip('/')}/{subject}/{filename}"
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
    else:
        if not subject.isdigit():
            raise DataError(f"subject {subject!r}: expected a CMU subject number such as 35, or an .asf path")
        path = find_file(subject, f"{subject}.asf", data_dir_override=data_dir, downloadable=downloadable)
    if not path.is_file():
        raise DataError(f"{path}: no such skeleton file")
    return _parse_asf_cached(str(path), path.stat().st_mtime)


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
        return self.motion.frame_numbers

    @property
    def poses(self) -> np.ndarray:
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
    any iterable, e.g. ``range(1, 358, 4)``; None for all), rendered on
    ``skeleton`` (a subject id, path or Skeleton; default the trial's own)."""
    subject, stem = split_trial_id(trial)
    downloadable = bool(_CMU_ID.match(stem))
    source = load_skeleton(subject, data_dir=data_dir, downloadable=downloadable)
    amc = find_file(subject, f"{stem}.amc", data_dir_override=data_dir, downloadable=downloadable)
    motion = _parse_amc_cached(str(amc), amc.stat().st_mtime, source)
    if frames is not None:
        motion = motion.select(list(frames))
    target = source if skeleton is None else load_skeleton(skeleton, data_dir=data_dir)
    return render_on(motion, target, name=stem, source=source)


@lru_cache(maxsize=32)
def _parse_amc_cached(path: str, mtime: float, skeleton: Skeleton) -> Motion:
    return parse_amc(path, skeleton)


def parse_frames(text: str, *, what: str = "frames") -> range:
    """``"START:STOP:STEP"`` (STEP optional) -> ``range(START, STOP, STEP)``."""
    parts = text.split(":")
    if len(parts) not in (2, 3) or not all(p.strip().lstrip("-").isdigit() for p in parts):
        raise DataError(f"{what} {text!r}: expected START:STOP[:STEP] with integers")
    start, stop = int(parts[0]), int(parts[1])
    step = int(parts[2]) if len(parts) == 3 else 1
    if step <= 0 or stop <= start:
        raise DataError(f"{what} {text!r}: expected START < STOP and STEP > 0")
    return range(start, stop, step)


def parse_trial_spec(spec: str) -> tuple[str, range | None]:
    """``"86_07:2052:2212:4"`` -> ``("86_07", range(2052, 2212, 4))``; a bare id
    means every frame."""
    trial, _, rest = spec.partition(":")
    split_trial_id(trial)
    return trial, (parse_frames(rest, what=f"trial spec {spec!r}") if rest else None)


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
