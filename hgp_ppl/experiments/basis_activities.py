"""Basis activities (the paper's §6): which activities, combined in one H-GPLVM, recover the most poses.

The paper ends on "compiling a compact set of complementary basis activities
that combine to give a single H-GPLVM capable of recreating a range of human
poses".  This study measures that on a *pool* of activities, each split into
training frames and interleaved validation frames that no model is trained on:

1. **leave-one-out**: for each activity of the pool, an H-GPLVM trained on all
   the others (one root each; sparse nodes with ``inducing`` inputs, FITC)
   recovers the held-out activity's validation frames from their 3D markers
   with the APF (§5.1's method: 100 particles, 10 layers, α = 0.5,
   Σ = 0.25 I, several seeds); reported beside
   the nearest-training-frame references (whole body, and each leaf choosing
   its own frame, :func:`.report.reference_errors`);
2. **greedy basis selection**: from the empty set, add at each step the
   candidate whose model (chosen set + candidate) has the lowest *validation
   error*, the mean optimistic error (mm) over the validation frames of every
   pool activity; stop when the best candidate improves the validation error
   by less than ``min_gain`` mm, or the pool is used up.

A pool entry is a training spec ``TRIAL:START:STOP:STEP[:periodic|:rbf]``
(:func:`parse_activity`): the training frames are ``START, START + STEP, ...
< STOP``; the validation frames lie ``STEP / 2`` after every
``validation_every``-th training frame (so STEP must be even).  Every model
is trained on its activities in pool order, so a set of activities always
gives the same model (the leave-one-out models are the greedy search's
candidates of the pool's size less one, trained once).  Pool activities of
equal sizes let every training and every APF search of the same number of
activities share one compilation.

Trained models are cached like the reproductions' (``cache_dir()/models``,
keyed by the training files' bytes, the specs, the configuration, the package
version and the training code).

``python -m hgp_ppl.experiments.basis_activities --write`` puts the tables of
``docs/results/basis_activities.json`` into ``docs/basis-activities.md``
(between ``<!-- results: basis_activities -->`` and ``<!-- /results -->``);
``--check`` exits 1 if they differ.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import itertools
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import DataError, ParseError
from ..state import FitConfig
from .published import machine_text, mean_sd
from .runner import ERRORS, StageTimes

#: The default pool: 20 training and 10 validation frames each, on skeleton 35.
#: The three walks are one gait cycle each at 15 fps (every 8th AMC frame):
#: the §5.1 training cycles (86_07, 91_26) and the §5.2 slow walk (08_11);
#: the wave of 143_25 (60 fps, every 4th frame) and the one-off motions of
#: 49_18 (standing, raising the left arm: frames 121-425, where it moves) and
#: 143_unknown (both arms moving, a step near frame 560), at 7.5 fps, take the
#: one-off RBF dynamics prior.
DEFAULT_POOL = (
    "86_07:2052:2212:8",
    "91_26:1288:1448:8",
    "08_11:133:293:8",
    "143_25:282:362:4:rbf",
    "49_18:121:441:16:rbf",
    "143_unknown:281:601:16:rbf",
)
#: Inducing inputs per non-root node (0: full GPs); a node with no more training
#: frames than this is a full GP (so is every node of a one-activity model).
#: Measured on the default pool, on the model without 08_11 (100 frames, 300
#: iterations, APF seeds 0-1): trained-on activities' validation frames / the
#: held-out 08_11 / training compile / one 10-frame APF run after compilation:
#: full GPs 36 / 62 mm, 9 s, 0.30 s; FITC M=20 35 / 64 mm, 24 s, 0.15 s; FITC M=40
#: 34 / 60 mm, 28 s, 0.09 s; VFE M=20 50 / 66 mm, 44 s, 0.20 s; VFE M=40 41 / 59 mm.
#: So FITC with 20: as accurate as full GPs, the search twice as fast.
DEFAULT_INDUCING = 20
DEFAULT_MIN_GAIN_MM = 1.0
DEFAULT_SEEDS = 3
#: The training configuration (``inducing`` is set from the ``inducing`` argument):
#: FITC, whatever the library's default approximation (see :data:`DEFAULT_INDUCING`).
DEFAULT_FIT_CONFIG = FitConfig(approximation="fitc")

PLOT_GREEDY = "basis_activities_greedy.png"
PLOT_LEAVE_ONE_OUT = "basis_activities_leave_one_out.png"

ROOT = Path(__file__).resolve().parents[2]
RESULTS_JSON = ROOT / "docs" / "results" / "basis_activities.json"
DOCS_PAGE = ROOT / "docs" / "basis-activities.md"
BLOCK_BEGIN = "<!-- results: basis_activities -->"


# ---------------------------------------------------------------- the pool


@dataclass(frozen=True)
class Activity:
    """One pool activity: the ``spec`` as given, the ``trial`` id, its
    ``train`` and ``validation`` AMC frame numbers and its root's ``dynamics``."""

    spec: str
    trial: str
    train: range
    validation: range
    dynamics: str

    @property
    def training_spec(self) -> str:
        """``TRIAL:START:STOP:STEP`` plus ``:rbf`` for a one-off motion: what the model file records."""
        r = self.train
        return f"{self.trial}:{r.start}:{r.stop}:{r.step}" + ("" if self.dynamics == "periodic" else
                                                              f":{self.dynamics}")


def parse_activity(spec: str, validation_every: int = 2) -> Activity:
    """A pool entry ``TRIAL:START:STOP:STEP[:periodic|:rbf]``: training frames
    ``range(START, STOP, STEP)``, validation frames ``STEP // 2`` after every
    ``validation_every``-th of them; a spec without an even STEP, or with fewer
    than 3 training frames, is a :class:`DataError`."""
    from ..data import parse_trial_spec
    from ..training import parse_training_spec

    if not isinstance(spec, str):
        raise DataError(f"pool activity {spec!r}: expected TRIAL:START:STOP:STEP[:periodic|:rbf] text")
    head, dynamics = parse_training_spec(spec)
    trial, frames = parse_trial_spec(head)
    if frames is None or frames.step < 2 or frames.step % 2:
        raise DataError(f"pool activity {spec!r}: expected TRIAL:START:STOP:STEP with an even STEP >= 2, so "
                        "that the validation frames (STEP/2 after the training frames) lie between them")
    if len(frames) < 3:
        raise DataError(f"pool activity {spec!r}: {len(frames)} training frames; need at least 3")
    if validation_every < 1:
        raise DataError(f"validation_every must be at least 1, got {validation_every!r}")
    validation = range(frames.start + frames.step // 2, frames.stop, frames.step * validation_every)
    return Activity(spec, trial, frames, validation, dynamics)


def _labels(activities: Sequence[Activity]) -> list[str]:
    """Short names for tables: the trial id, or the spec where two activities share a trial."""
    names = [a.trial for a in activities]
    return [a.trial if names.count(a.trial) == 1 else a.spec for a in activities]


# ---------------------------------------------------------------- greedy selection (pure)


def greedy_selection(n: int, error_of: Callable[[tuple[int, ...]], float], min_gain: float,
                     on_step: Callable[[dict], None] | None = None) -> list[dict]:
    """Greedy forward selection over candidates ``0..n-1``.

    ``error_of(chosen)`` is the validation error of a basis (a tuple of
    candidate indices in the order chosen).  From the empty set, each step
    scores every candidate not yet chosen and takes the one with the lowest
    error (ties: the lowest index).  The first step is always accepted (the
    empty set has no model); a later step is accepted when its gain, the
    previous accepted error minus its own, is at least ``min_gain``.  The
    search ends at the first rejected step (recorded, ``accepted`` False) or
    when every candidate is chosen.

    Returns one dict per step: ``chosen`` (the basis after the step,
    selection order), ``added``, ``error``, ``gain`` (None at the first step),
    ``accepted`` and ``candidates`` (candidate -> error).  ``on_step`` is
    called with each step as it is decided."""
    steps: list[dict] = []
    chosen: tuple[int, ...] = ()
    previous = None
    while len(chosen) < n:
        scores = {c: float(error_of(chosen + (c,))) for c in range(n) if c not in chosen}
        best = min(scores, key=lambda c: (scores[c], c))
        err = scores[best]
        gain = None if previous is None else previous - err
        accepted = gain is None or gain >= min_gain
        step = {"chosen": chosen + (best,), "added": best, "error": err, "gain": gain, "accepted": accepted,
                "candidates": scores}
        steps.append(step)
        if on_step is not None:
            on_step(step)
        if not accepted:
            break
        chosen, previous = chosen + (best,), err
    return steps


# ---------------------------------------------------------------- the study


def _say(progress: bool, text: str, end: str = "\n") -> None:
    if progress:
        print(text, end=end, file=sys.stderr, flush=True)


def _warn(message: str) -> None:
    print(f"hgp-ppl: warning: {message}", file=sys.stderr)


class _Study:
    """The pool's trials, and every model and APF result computed so far (each once)."""

    def __init__(self, activities, train, validation, *, config, seeds, particles, layers, skeleton, use_cache,
                 progress, times):
        self.activities, self.train, self.validation = activities, train, validation
        self.config, self.seeds, self.particles, self.layers = config, list(seeds), particles, layers
        self.skeleton, self.use_cache, self.progress, self.times = skeleton, use_cache, progress, times
        self.labels = _labels(activities)
        self.models: dict = {}  # key (sorted indices) -> (model, prepared APF)
        self.errors: dict = {}  # (key, activity index) -> {error name: (seeds, frames)}
        self.trainings = {"trained": 0, "from_cache": 0, "seconds": 0.0}
        self.apf_runs = 0

    # -- models

    def _cache_path(self, key: tuple[int, ...]) -> Path:
        from ..data import cache_dir
        from .protocol import training_code_hash

        h = hashlib.sha256()
        h.update(json.dumps({"experiment": "basis-activities", "model_format": 1,
                             "train": [self.activities[i].training_spec for i in key], "skeleton": self.skeleton,
                             "fit": dataclasses.asdict(self.config), "version": __version__,
                             "code": training_code_hash()}, sort_keys=True, default=str).encode())
        for i in key:
            t = self.train[i]
            for path in sorted({t.motion.path, t.source_skeleton.path, t.skeleton.path}):
                h.update(Path(path).read_bytes())
        return cache_dir() / "models" / f"basis-hgplvm-{h.hexdigest()[:20]}.npz"

    def model(self, key: tuple[int, ...], label: str):
        """The H-GPLVM of the activities ``key`` (pool order) and its APF, trained, loaded or remembered."""
        from ..estimate import prepare
        from ..model import HGPLVM
        from ..training import fit

        key = tuple(sorted(key))
        if key in self.models:
            return self.models[key]
        frames = sum(len(self.train[i]) for i in key)
        _say(self.progress, f"{label} ({len(key)} activit{'y' if len(key) == 1 else 'ies'}, {frames} frames) ...",
             end="")
        path = self._cache_path(key)
        start = time.perf_counter()
        model = None
        if self.use_cache and path.is_file():
            try:
                model = HGPLVM.load(path)
            except ParseError as err:
                _warn(f"ignoring a damaged cached model ({' '.join(str(err).split())}); retraining")
            else:
                self.times.add("load cached models", start)
                self.trainings["from_cache"] += 1
                _say(self.progress, f" loaded from the cache ({time.perf_counter() - start:.1f} s)")
        if model is None:
            trained = fit([self.train[i] for i in key], config=self.config,
                          dynamics=[self.activities[i].dynamics for i in key], progress=False)
            model = HGPLVM(trained, self.train[key[0]].skeleton)
            seconds = time.perf_counter() - start
            self.times.add("train H-GPLVMs", start)
            self.trainings["trained"] += 1
            self.trainings["seconds"] += seconds
            _say(self.progress, f" {seconds:.1f} s")
            if self.use_cache:
                try:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    model.save(path, extra={"train": [self.activities[i].training_spec for i in key]})
                except OSError as err:
                    _warn(f"could not cache a trained model in {path.parent} ({err.strerror or err}); continuing")
        start = time.perf_counter()
        prepared = prepare(model, "apf", particles=self.particles, layers=self.layers, observation="3d")
        self.times.add("APF (build, compile, search)", start)
        self.models[key] = (model, prepared)
        return self.models[key]

    # -- APF results

    def errors_on(self, key: tuple[int, ...], j: int, label: str) -> dict:
        """``{error name: (seeds, frames) mm}`` of the model of ``key`` on activity ``j``'s validation frames."""
        from ..estimate import estimate

        key = tuple(sorted(key))
        if (key, j) not in self.errors:
            model, prepared = self.model(key, label)
            start = time.perf_counter()
            runs = [estimate(model, self.validation[j], seed=s, progress=False, prepared=prepared)
                    for s in self.seeds]
            self.times.add("APF (build, compile, search)", start)
            self.apf_runs += len(runs)
            self.errors[(key, j)] = {e: np.stack([np.asarray(getattr(r, e), np.float64) for r in runs])
                                     for e in ERRORS}
        return self.errors[(key, j)]

    def validation_error(self, key: tuple[int, ...], label: str) -> tuple[float, dict]:
        """The mean optimistic error (mm) over every pool activity's validation
        frames (each frame's mean over the seeds), and each activity's."""
        per, total, frames = {}, 0.0, 0
        for j, act in enumerate(self.activities):
            opt = self.errors_on(key, j, label)["optimistic_error_mm"].mean(0)  # (frames,)
            per[act.spec] = float(opt.mean())
            total += float(opt.sum())
            frames += opt.size
        return total / frames, per


def _summary(errs: dict) -> dict:
    """The three errors' means over seeds (of each seed's mean over frames), sds and per-seed values."""
    out = {}
    for e in ERRORS:
        per_seed = errs[e].mean(1)
        out[e] = float(per_seed.mean())
        out[f"{e}_sd"] = float(per_seed.std(ddof=1)) if per_seed.size > 1 else 0.0
        out[f"{e}_per_seed"] = per_seed.tolist()
    return out


def _check_arguments(pool, seeds, particles, layers, inducing, min_gain, validation_every):
    if not isinstance(seeds, int) or seeds < 1:
        raise DataError(f"seeds must be at least 1, got {seeds!r}")
    if not isinstance(particles, int) or particles < 2 or not isinstance(layers, int) or layers < 1:
        raise DataError(f"particles must be at least 2 and layers at least 1, got {particles!r} and {layers!r}")
    if isinstance(inducing, bool) or not isinstance(inducing, int) or inducing < 0:
        raise DataError(f"inducing must be a whole number >= 0 (0: full GPs), got {inducing!r}")
    if not isinstance(min_gain, (int, float)) or not math.isfinite(min_gain) or min_gain < 0:
        raise DataError(f"min_gain must be a finite number of mm >= 0, got {min_gain!r}")
    activities = [parse_activity(s, validation_every) for s in pool]
    if len(activities) < 2:
        raise DataError(f"the pool needs at least 2 activities (leave-one-out trains on the others), "
                        f"got {len(activities)}")
    specs = [a.spec for a in activities]
    dup = sorted({s for s in specs if specs.count(s) > 1})
    if dup:
        raise DataError(f"the pool names {', '.join(dup)} more than once")
    return activities


def basis_activities(*, pool: Sequence[str] | None = None, data_dir=None, seeds: int = DEFAULT_SEEDS,
                     particles: int = 100, layers: int = 10, inducing: int = DEFAULT_INDUCING,
                     min_gain: float = DEFAULT_MIN_GAIN_MM, fit_config: FitConfig | None = None,
                     validation_every: int = 2, skeleton: str = "35", plots_dir=None, progress=True,
                     use_cache=True) -> dict:
    """The basis-activities study over ``pool`` (default :data:`DEFAULT_POOL`);
    returns the JSON-ready result: ``pool``, ``held_out`` (one entry per pool
    activity), ``greedy`` (one entry per step, the last one rejected unless
    the pool ran out), ``protocol``, ``activities``, ``counts`` and
    ``stage_seconds`` (and ``plots`` with ``plots_dir``).

    ``inducing``: inducing inputs per non-root node (0: full GPs), set on
    ``fit_config`` (default :data:`DEFAULT_FIT_CONFIG`); ``min_gain``: mm;
    ``seeds``: APF seeds 0..seeds-1.  Bad arguments, and frames a trial
    lacks, are :class:`DataError` before anything is trained."""
    from ..data import load_trial
    from .report import reference_errors

    began = time.perf_counter()
    pool = list(DEFAULT_POOL if pool is None else pool)
    activities = _check_arguments(pool, seeds, particles, layers, inducing, min_gain, validation_every)
    config = dataclasses.replace(fit_config or DEFAULT_FIT_CONFIG, inducing=inducing)
    times = StageTimes()
    start = time.perf_counter()
    train = [load_trial(a.trial, a.train, skeleton=skeleton, data_dir=data_dir) for a in activities]
    validation = [load_trial(a.trial, a.validation, skeleton=skeleton, data_dir=data_dir) for a in activities]
    times.add("load trials", start)
    study = _Study(activities, train, validation, config=config, seeds=range(seeds), particles=particles,
                   layers=layers, skeleton=skeleton, use_cache=use_cache, progress=progress, times=times)
    n, labels = len(activities), study.labels

    # 1. leave-one-out
    held_out = []
    for j, act in enumerate(activities):
        key = tuple(i for i in range(n) if i != j)
        stage = f"leave-one-out {j + 1}/{n}"
        study.model(key, f"{stage}: train without {labels[j]}")
        _say(progress, f"{stage}: APF on {labels[j]}'s {len(act.validation)} validation frames, "
             f"{seeds} seed(s) ...", end="")
        start = time.perf_counter()
        errs = study.errors_on(key, j, stage)
        summary = _summary(errs)
        _say(progress, f" optimistic {summary['optimistic_error_mm']:.1f} mm ({time.perf_counter() - start:.1f} s)")
        start = time.perf_counter()
        refs = reference_errors(study.models[key][0], validation[j])
        times.add("nearest-frame references", start)
        held_out.append({
            "trial": act.trial, "spec": act.spec, "trained_on": [activities[i].spec for i in key],
            **summary,
            "nearest_frame_mm": float(refs["nearest_training_frame_mm"]),
            "nearest_frame_per_leaf_mm": float(refs["nearest_frame_per_leaf_mm"]),
            "validation_frames": [int(f) for f in validation[j].frame_numbers],
        })

    # 2. greedy basis selection
    per_activity: dict = {}

    def error_of(chosen: tuple[int, ...]) -> float:
        remaining = [c for c in range(n) if c not in chosen[:-1]]
        names = " + ".join(labels[i] for i in chosen)
        prefix = f"greedy step {len(chosen)}, candidate {remaining.index(chosen[-1]) + 1}/{len(remaining)}"
        study.model(chosen, f"{prefix}: train on {names}")
        start = time.perf_counter()
        err, per = study.validation_error(chosen, prefix)
        _say(progress, f"{prefix}: {names}: validation error {err:.1f} mm ({time.perf_counter() - start:.1f} s)")
        per_activity[tuple(sorted(chosen))] = per
        return err

    def on_step(step: dict) -> None:
        gain = "" if step["gain"] is None else f", gain {step['gain']:.2f} mm"
        verdict = "accepted" if step["accepted"] else f"rejected (gain < {min_gain:g} mm): stop"
        _say(progress, f"greedy step {len(step['chosen'])}: best {labels[step['added']]}, validation "
             f"{step['error']:.1f} mm{gain}: {verdict}")

    steps = greedy_selection(n, error_of, float(min_gain), on_step)
    greedy = []
    for s in steps:
        candidates = sorted(s["candidates"].items(), key=lambda kv: (kv[1], kv[0]))
        greedy.append({
            "activities": [activities[i].spec for i in s["chosen"]],
            "added": activities[s["added"]].spec,
            "validation_error_mm": s["error"],
            "gain_mm": s["gain"],
            "accepted": s["accepted"],
            "per_activity_optimistic_mm": per_activity[tuple(sorted(s["chosen"]))],
            "candidates": [{"added": activities[c].spec, "validation_error_mm": e,
                            "per_activity_optimistic_mm": per_activity[tuple(sorted(s["chosen"][:-1] + (c,)))]}
                           for c, e in candidates],
        })
    basis = [g["added"] for g in greedy if g["accepted"]]
    stopped = "pool used up" if greedy[-1]["accepted"] else f"gain below {min_gain:g} mm"

    result = {
        "pool": [a.spec for a in activities],
        "held_out": held_out,
        "greedy": greedy,
        "basis": basis,
        "stopped": stopped,
        "protocol": {
            "skeleton": skeleton,
            "training_frames_per_activity": sorted({len(a.train) for a in activities}),
            "validation_frames_per_activity": sorted({len(a.validation) for a in activities}),
            "validation": f"STEP/2 after every {validation_every}{'th' if validation_every > 1 else 'st'} "
                          "training frame; never trained on",
            "observation": "3d markers (all 15, zero root, no noise)",
            "seeds": list(range(seeds)), "particles": particles, "layers": layers,
            "apf": {"survival_rate": 0.5, "sigma": 0.25},
            "min_gain_mm": float(min_gain),
            "validation_error": "mean optimistic error over the validation frames of every pool activity "
                                "(each frame's mean over the seeds)",
            "model_order": "each model's activities in pool order",
            "fit": dataclasses.asdict(config),
        },
        "activities": [{"spec": a.spec, "trial": a.trial, "dynamics": a.dynamics,
                        "training_frames": [int(f) for f in t.frame_numbers],
                        "validation_frames": [int(f) for f in v.frame_numbers]}
                       for a, t, v in zip(activities, train, validation)],
        "counts": {"models": len(study.models), "trained": study.trainings["trained"],
                   "from_cache": study.trainings["from_cache"], "apf_runs": study.apf_runs},
        "stage_seconds": times.seconds,
    }
    if plots_dir is not None:
        start = time.perf_counter()
        result["plots"] = plots(plots_dir, result)
        times.add("figures", start)
    result["total_seconds"] = time.perf_counter() - began
    return result


# ---------------------------------------------------------------- table, figures, docs


def _short(spec: str, result: dict) -> str:
    acts = result.get("activities") or [{"spec": s, "trial": s.split(":")[0]} for s in result["pool"]]
    by_spec = dict(zip((a["spec"] for a in acts), _labels([_Named(a["spec"], a["trial"]) for a in acts])))
    return by_spec.get(spec, spec)


@dataclass(frozen=True)
class _Named:
    spec: str
    trial: str


def format_basis_table(result: dict) -> str:
    """The study's text tables: leave-one-out (mean ± sd over seeds, beside the
    nearest-frame references) and every greedy step."""
    proto = result.get("protocol", {})
    seeds = proto.get("seeds", [])
    lines = [f"pool: {', '.join(result['pool'])}"]
    if proto:
        lines.append(f"{'/'.join(map(str, proto['training_frames_per_activity']))} training and "
                     f"{'/'.join(map(str, proto['validation_frames_per_activity']))} validation frames per activity; "
                     f"{_nodes(proto['fit'])}; APF {proto['particles']} particles × "
                     f"{proto['layers']} layers, seeds {', '.join(map(str, seeds))}")
    lines += ["", ("leave-one-out: trained on the other activities, the held-out one's validation frames "
                   "from 3D markers (mm)"),
              (f"{'held out':<14}{'optimistic':>15}{'weighted':>15}{'expected':>15}{'nearest frame':>15}"
               f"{'per leaf':>10}")]
    for h in result["held_out"]:
        lines.append(f"{_short(h['spec'], result):<14}" + "".join(
            f"{h[e]:>8.1f} ± {h[e + '_sd']:<4.1f}" for e in ERRORS)
            + f"{h['nearest_frame_mm']:>15.1f}{h['nearest_frame_per_leaf_mm']:>10.1f}")
    gain_rule = f"; stop when the gain < {proto['min_gain_mm']:g} mm" if proto else ""
    lines += ["", ("greedy basis selection: validation error = mean optimistic error over every pool activity's "
                   f"validation frames (mm){gain_rule}"),
              f"{'size':>4}  {'added':<14}{'validation':>11}{'gain':>8}  decision"]
    for g in result["greedy"]:
        gain = "–" if g["gain_mm"] is None else f"{g['gain_mm']:.2f}"
        lines.append(f"{len(g['activities']):>4}  {_short(g['added'], result):<14}{g['validation_error_mm']:>11.1f}"
                     f"{gain:>8}  {'accepted' if g['accepted'] else 'rejected'}")
    if "basis" in result:
        lines.append(f"basis: {', '.join(_short(s, result) for s in result['basis'])} ({result.get('stopped', '')})")
    if "counts" in result:
        c = result["counts"]
        lines.append(f"{c['models']} models ({c['trained']} trained, {c['from_cache']} from the cache), "
                     f"{c['apf_runs']} APF runs; stage wall times:")
    for stage, sec in result.get("stage_seconds", {}).items():
        lines.append(f"  {stage:<52} {sec:8.1f} s")
    if "total_seconds" in result:
        lines.append(f"  {'total':<52} {result['total_seconds']:8.1f} s")
    return "\n".join(lines)


def plots(plots_dir, result: dict) -> list[str]:
    """The greedy curve (validation error against basis size, each point
    labelled with the activity added) and the leave-one-out errors beside
    their references; the paths written."""
    from .. import plots as plotting

    plt = plotting._plt()
    out = plotting.ensure_dir(plots_dir)
    greedy = result["greedy"]
    sizes = [len(g["activities"]) for g in greedy]
    errs = [g["validation_error_mm"] for g in greedy]
    acc = [i for i, g in enumerate(greedy) if g["accepted"]]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot([sizes[i] for i in acc], [errs[i] for i in acc], "o-", color="tab:blue", label="accepted")
    rejected = [i for i, g in enumerate(greedy) if not g["accepted"]]
    for i in rejected:
        ax.plot([sizes[i - 1], sizes[i]], [errs[i - 1], errs[i]], "--", color="tab:red", lw=1)
        ax.plot(sizes[i], errs[i], "o", mfc="none", color="tab:red",
                label=f"rejected (gain < {result['protocol']['min_gain_mm']:g} mm)")
    for s, e, g in zip(sizes, errs, greedy):
        ax.annotate(f"+{_short(g['added'], result)}", (s, e), textcoords="offset points", xytext=(6, 6), fontsize=8)
    ax.set_xlabel("basis size (activities)")
    ax.set_ylabel("validation error, mean optimistic (mm)")
    ax.set_xticks(range(1, max(sizes) + 1))
    ax.set_xlim(0.5, max(sizes) + 0.9)
    ax.set_title("Greedy basis selection over the pool")
    if rejected:
        ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p1 = out / PLOT_GREEDY
    plotting.save_figure(fig, p1, dpi=110)

    held = result["held_out"]
    x = np.arange(len(held))
    series = [("optimistic_error_mm", "optimistic"), ("weighted_error_mm", "weighted"),
              ("expected_error_mm", "expected pose"), ("nearest_frame_mm", "nearest training frame"),
              ("nearest_frame_per_leaf_mm", "nearest frame per leaf")]
    w = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (key, label) in enumerate(series):
        ax.bar(x + (k - (len(series) - 1) / 2) * w, [h[key] for h in held], w, label=label,
               yerr=[h.get(key + "_sd", 0.0) for h in held] if key in ERRORS else None, capsize=2)
    ax.set_xticks(x)
    ax.set_xticklabels([_short(h["spec"], result) for h in held], fontsize=8)
    ax.set_xlabel("held-out activity (trained on the others)")
    ax.set_ylabel("3D marker error on its validation frames (mm)")
    ax.set_title("Leave-one-out: H-GPLVM + APF against the nearest-frame references")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    p2 = out / PLOT_LEAVE_ONE_OUT
    plotting.save_figure(fig, p2, dpi=110)
    return [str(p1), str(p2)]


def _frames(frames: list[int]) -> str:
    if len(frames) > 1:
        step = frames[1] - frames[0]
        if all(b - a == step for a, b in itertools.pairwise(frames)):
            return f"{frames[0]}–{frames[-1]}, every {step} ({len(frames)})"
    return ", ".join(map(str, frames)) + f" ({len(frames)})"


def _nodes(fit: dict) -> str:
    if not fit["inducing"]:
        return "full GP nodes"
    return (f"{fit['inducing']} inducing inputs per node ({fit['approximation'].upper()}; a node with no more "
            "frames than that a full GP)")


def docs_block(result: dict) -> str:
    """The Markdown block of ``docs/basis-activities.md``: the pool, the
    leave-one-out and greedy tables, the figures and where it was measured."""
    proto = result["protocol"]
    seeds = proto["seeds"]
    fit = proto["fit"]
    lines = [
        (f"Pool of {len(result['pool'])} activities, {'/'.join(map(str, proto['training_frames_per_activity']))} "
         f"training and {'/'.join(map(str, proto['validation_frames_per_activity']))} validation frames each, on "
         f"skeleton {proto['skeleton']}; H-GPLVMs with {_nodes(fit)}, {fit['iterations']} L-BFGS iterations; "
         f"APF {proto['particles']} "
         f"particles × {proto['layers']} layers, α = {proto['apf']['survival_rate']}, "
         f"Σ = {proto['apf']['sigma']} I, seeds {seeds[0]}–{seeds[-1]}:"), "",
        "| activity | dynamics | training frames | validation frames |", "|---|---|---|---|"]
    for a in result["activities"]:
        lines.append(f"| `{a['spec']}` | {a['dynamics']} | {_frames(a['training_frames'])} | "
                     f"{_frames(a['validation_frames'])} |")
    lines += ["", "### Leave-one-out", "",
              (f"Each row: an H-GPLVM trained on the other {len(result['pool']) - 1} activities recovers the "
               f"held-out activity's validation frames from their 3D markers; mean ± sd over the "
               f"{len(seeds)} APF seeds (mm), beside the nearest training frame of that model and the "
               "nearest frame chosen leaf by leaf."), "",
              ("| held out | optimistic (mm) | weighted (mm) | expected pose (mm) | nearest training frame (mm) "
               "| nearest frame per leaf (mm) |"), "|---|---|---|---|---|---|"]
    for h in result["held_out"]:
        lines.append(f"| {_short(h['spec'], result)} | " + " | ".join(mean_sd(h, e) for e in ERRORS)
            + f" | {h['nearest_frame_mm']:.1f} | {h['nearest_frame_per_leaf_mm']:.1f} |")
    lines += ["", "### Greedy basis selection", "",
              ("Validation error: the mean optimistic error over the validation frames of every pool activity "
               f"(mm, each frame's mean over the seeds); a step is accepted when it gains at least "
               f"{proto['min_gain_mm']:g} mm."), "",
              "| basis size | added | basis | validation error (mm) | gain (mm) | decision |", "|---|---|---|---|---|---|"]
    for g in result["greedy"]:
        gain = "–" if g["gain_mm"] is None else f"{g['gain_mm']:.2f}"
        lines.append(f"| {len(g['activities'])} | {_short(g['added'], result)} | "
                     f"{', '.join(_short(s, result) for s in g['activities'])} | {g['validation_error_mm']:.1f} | "
                     f"{gain} | {'accepted' if g['accepted'] else 'rejected'} |")
    lines += ["", (f"Basis: {', '.join(_short(s, result) for s in result['basis'])} ({result['stopped']}). "
                   "Every candidate's error at every step is in the JSON (`greedy[].candidates`).")]
    names = [Path(p).name for p in result.get("plots", [])]
    if names:
        lines += [""] + [f"![{n.removesuffix('.png').replace('_', ' ')}](img/{n})" for n in names]
    c = result["counts"]
    lines += ["", (f"{c['models']} models ({c['trained']} trained, {c['from_cache']} from the cache) and "
                   f"{c['apf_runs']} APF runs in {result['total_seconds'] / 60:.1f} min on {machine_text(result)}; "
                   "printed from `docs/results/basis_activities.json` by "
                   "`python -m hgp_ppl.experiments.basis_activities --write`.")]
    return "\n".join(lines)


def published_page(page: str | Path = DOCS_PAGE, results: str | Path = RESULTS_JSON) -> str:
    """The text of ``page`` with its block replaced by the one ``results`` gives."""
    from .published import replace_block

    with open(results, encoding="utf-8") as fh:
        result = json.load(fh)
    return replace_block(Path(page).read_text(encoding="utf-8"), docs_block(result), begin=BLOCK_BEGIN)


def main(argv=None) -> int:
    """Print the docs block of the results JSON, or with ``--write`` put it in
    the page, or with ``--check`` exit 1 if the page's block is stale."""
    p = argparse.ArgumentParser(description="The basis-activities tables of docs/basis-activities.md, "
                                "printed from docs/results/basis_activities.json.")
    p.add_argument("--page", default=str(DOCS_PAGE))
    p.add_argument("--results", default=str(RESULTS_JSON))
    g = p.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help="put the block in the page")
    g.add_argument("--check", action="store_true", help="exit 1 if the page's block is not the generated one")
    args = p.parse_args(argv)
    if not (args.write or args.check):
        with open(args.results, encoding="utf-8") as fh:
            print(docs_block(json.load(fh)))
        return 0
    text = published_page(args.page, args.results)
    if Path(args.page).read_text(encoding="utf-8") == text:
        return 0
    if args.write:
        Path(args.page).write_text(text, encoding="utf-8")
        return 0
    print(f"stale basis-activities tables in {args.page}: run python -m hgp_ppl.experiments.basis_activities "
          "--write", file=sys.stderr)
    return 1


if __name__ == "__main__":
    raise SystemExit(main())
