"""The three protocols of the paper's experiments, and the trained-model cache.

A :class:`Protocol` names what an experiment trains on and tests on; the
constants beside each say which markers it observes and how.  The paper's
numbers, and the sanity references stated for §5.1, live here too so that
every experiment and report reads them from one place.

Trained models are cached under ``cache_dir()/models`` by a content hash:
the training files' bytes, the specs, the training configuration, the package
version and the source of the training code, so a rerun skips training and a
change to any of them retrains.  Entries are written atomically (a whole file
or none); a damaged entry is a cache miss (a warning, then retraining), and a
cache that cannot be written is a warning, not a lost result.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..data import cache_dir, parse_training_spec, parse_trial_spec
from ..errors import DataError, ParseError
from ..kinematics import MARKER_NAMES
from ..progress import Stage
from .runner import StageTimes


@dataclass(frozen=True)
class Protocol:
    """What an experiment trains on (``train``: trial specs, one root each) and
    tests on (``test``: one trial spec), and the search settings."""

    name: str
    train: tuple[str, ...]
    test: str
    skeleton: str = "35"
    particles: int = 100
    layers: int = 10
    seeds: int = 5
    observation: str = "3d"
    missing: tuple[str, ...] = ()


# ---------------------------------------------------------------- §5.1

NOVEL_POSE = Protocol("novel-pose", ("86_07:2052:2212:4", "91_26:1288:1448:4"), "35_01:1:358:4")

PAPER_NOVEL_POSE = {
    "hgplvm_apf": {"optimistic_error_mm": 52.6, "weighted_error_mm": 62.0},
    "gpdm_apf": {"optimistic_error_mm": 92.7, "weighted_error_mm": 93.3},
}
#: Sanity references measured on the §5.1 frames (the protocol's statement): nearest single
#: training frame, and each of the six leaves choosing its own nearest frame.
REFERENCES_NOVEL_POSE = {"nearest_training_frame_mm": 83.0, "nearest_frame_per_leaf_mm": 42.8}

# ---------------------------------------------------------------- §5.2 and §5.3, in 2D

#: The paper's 9 WSL feature points (§5.2): hands, feet, knees, head, right shoulder, pelvis.
NINE_POINTS = ("lwrist", "rwrist", "lfoot", "rfoot", "lknee", "rknee", "head", "rshoulder", "pelvis")
RIGHT_ARM = ("rshoulder", "relbow", "rwrist")

COMBINED_POSE = Protocol("combined-pose", ("08_11:133:313:4", "143_25:282:362:2"), "35_01:1:358:4",
                         observation="2d")
WAVE_DONOR = "143_25:202:263:2"  # the earlier, hand-flapping part of the wave: outside the training window
OCCLUSION = Protocol("occlusion", ("08_11:133:313:4",), "35_01:1:358:4", observation="2d",
                     missing=RIGHT_ARM)
TRUNCATE_MM = 300.0

#: How the 2D experiments' observations are made (see :mod:`hgp_ppl.synthesis`).
CAMERA = "orthographic (z, y), zero root rotation, true z translation, scale 1"


def marker_mask(visible=None, missing=()) -> np.ndarray:
    """Observation mask (15,): only ``visible`` markers (default all), less ``missing``."""
    m = np.zeros(len(MARKER_NAMES)) if visible is not None else np.ones(len(MARKER_NAMES))
    for name in visible or ():
        m[MARKER_NAMES.index(name)] = 1.0
    for name in missing:
        m[MARKER_NAMES.index(name)] = 0.0
    return m


# ---------------------------------------------------------------- trial specs


@dataclass(frozen=True)
class TrialSpec:
    """One trial spec, parsed: ``name``, ``frames`` (a range, or None for every
    frame) and ``text``, the ``TRIAL[:START:STOP[:STEP]]`` form results record."""

    name: str
    frames: range | None
    text: str


def trial_spec(spec) -> TrialSpec:
    """A :class:`TrialSpec` from its text (``"35_01:1:358:4"``) or from the
    ``(name, frames)`` pair that :func:`~hgp_ppl.cli_util.trial_spec_arg` parses.

    Text is kept as given; a pair is written ``name:start:stop:step``."""
    if isinstance(spec, TrialSpec):
        return spec
    if isinstance(spec, str):
        name, frames = parse_trial_spec(spec)
        return TrialSpec(name, frames, spec)
    name, frames = spec
    if frames is not None and not isinstance(frames, range):  # only a range has a spec text
        raise DataError(f"trial spec {name!r}: frames must be a range or None, got {frames!r}")
    text = name if frames is None else f"{name}:{frames.start}:{frames.stop}:{frames.step}"
    return TrialSpec(name, frames, text)


# ---------------------------------------------------------------- the model cache

#: The modules whose source determines a trained model; optional ones may be absent.
TRAINING_MODULES = ("hgp_ppl.training", "hgp_ppl.gpdm", "hgp_ppl.gp", "hgp_ppl.kernels",
                    "hgp_ppl.optimise", "hgp_ppl.state", "hgp_ppl.sparse")


def protocol_with_test(base: Protocol, test, *, seeds: int, particles: int, layers: int,
                       data_dir=None) -> tuple[Protocol, object]:
    """``base`` with this run's test frames (``test``, a trial spec, or the
    protocol's) and search settings, and the test trial, loaded before anything
    is trained: a frame the file lacks fails in a second, not after training."""
    from ..data import load_trial

    spec = trial_spec(test or base.test)
    protocol = dataclasses.replace(base, test=spec.text, seeds=seeds, particles=particles, layers=layers)
    return protocol, load_trial(spec.name, spec.frames, skeleton=protocol.skeleton, data_dir=data_dir)


def training_code_hash() -> str:
    """SHA-256 of the source of :data:`TRAINING_MODULES`; a module that is not
    there (an optional one) is recorded as absent, not an error."""
    h = hashlib.sha256()
    for name in TRAINING_MODULES:
        spec = importlib.util.find_spec(name)
        if spec is None or not spec.origin or not Path(spec.origin).is_file():
            h.update(f"{name}: absent\n".encode())
            continue
        h.update(f"{name}\n".encode())
        h.update(Path(spec.origin).read_bytes())
    return h.hexdigest()


def _hash(protocol: Protocol, trials, extra: dict) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"train": protocol.train, "skeleton": protocol.skeleton, **extra},
                        sort_keys=True, default=str).encode())
    for t in trials:
        for path in sorted({t.motion.path, t.source_skeleton.path, t.skeleton.path}):
            h.update(Path(path).read_bytes())
    return h.hexdigest()[:20]


def _warn(message: str) -> None:
    print(f"hgp-ppl: warning: {message}", file=sys.stderr)


@dataclass(frozen=True)
class TrainedModels:
    """What :func:`trained_models` returns; unpacks as the 4-tuple
    ``hgplvm, gpdm, trials, from_cache`` it used to be."""

    hgplvm: object  # HGPLVM
    gpdm: object  # GPDMModel: the baseline, one GPDM per training trial
    trials: list  # the training trials, on the protocol's skeleton
    from_cache: bool  # True when both models were loaded, not trained
    #: ``"hgplvm"``, ``"gpdm"`` -> wall seconds spent getting that model: training
    #: it (compilation included), or loading it from the cache.
    seconds: dict = dataclasses.field(default_factory=dict)

    def __iter__(self):
        return iter((self.hgplvm, self.gpdm, self.trials, self.from_cache))


def trained_models(protocol: Protocol, *, data_dir=None, progress=True, use_cache=True, times=None,
                   fit_config=None, gpdm_config=None) -> TrainedModels:
    """The H-GPLVM and the GPDM baseline trained on ``protocol.train``, taken from
    the cache when a matching pair is there (and, with ``use_cache``, stored
    there once trained); stage wall times are added to ``times``."""
    from ..gpdm import GPDMConfig, GPDMModel, fit_gpdm, load_gpdms, save_gpdms
    from ..model import HGPLVM
    from ..training import FitConfig, fit, load_training_trials

    times = times or StageTimes()
    fit_config = fit_config or FitConfig()
    gpdm_config = gpdm_config or GPDMConfig()
    trials = load_training_trials(protocol.train, skeleton=protocol.skeleton, data_dir=data_dir)
    key = _hash(protocol, trials, {"fit": dataclasses.asdict(fit_config), "gpdm": dataclasses.asdict(gpdm_config),
                                    "model_format": 1, "version": __version__, "code": training_code_hash()})
    folder = cache_dir() / "models"
    h_path, g_path = folder / f"hgplvm-{key}.npz", folder / f"gpdm-{key}.npz"
    if use_cache and h_path.is_file() and g_path.is_file():
        start = time.perf_counter()
        try:
            hg = HGPLVM.load(h_path)
            middle = time.perf_counter()
            gpdms, skeleton = load_gpdms(g_path)
        except ParseError as err:  # a damaged entry is a miss: retrain and replace it
            _warn(f"ignoring a damaged cached model ({' '.join(str(err).split())}); retraining")
        else:
            end = time.perf_counter()
            times.add("load cached models", start)
            return TrainedModels(hg, GPDMModel(gpdms, skeleton), trials, True,
                                 {"hgplvm": middle - start, "gpdm": end - middle})
    start = time.perf_counter()
    dynamics = [parse_training_spec(spec)[1] for spec in protocol.train]
    label = f"train H-GPLVM ({len(trials)} activities, seed {fit_config.seed})"
    hg = HGPLVM(fit(trials, config=fit_config, dynamics=dynamics, progress=progress and label), trials[0].skeleton)
    seconds = {"hgplvm": time.perf_counter() - start}
    times.add("train H-GPLVM", start)
    start = time.perf_counter()
    with Stage(f"train GPDM ({len(trials)} activities, seed {gpdm_config.seed})", total=len(trials),
               unit="activities", enabled=bool(progress)) as stage:
        gpdms = []
        for t in trials:
            if not gpdms:
                stage.compiling()
            gpdms.append(fit_gpdm(t, gpdm_config))
            stage.update(1, postfix=f"last: {t.name}" if stage.terminal else "")
    seconds["gpdm"] = time.perf_counter() - start
    times.add("train GPDMs", start)
    if use_cache:
        # Each entry is written atomically (a complete file or none); a cache that
        # cannot be written costs the next run a retraining, not this run its result.
        try:
            folder.mkdir(parents=True, exist_ok=True)
            hg.save(h_path, extra={"train": list(protocol.train)})
            save_gpdms(g_path, gpdms, trials[0].skeleton)
        except OSError as err:
            _warn(f"could not cache the trained models in {folder} ({err.strerror or err}); continuing")
    return TrainedModels(hg, GPDMModel(gpdms, trials[0].skeleton), trials, False, seconds)
