"""Reproductions of the paper's experiments, each as one function (and CLI command).

``novel_pose`` is §5.1: train an H-GPLVM and the GPDM baseline on the two
training cycles, estimate every test frame independently with the APF (100
particles, 10 layers, α = 0.5, Σ = 0.25 I) over several seeds, and compare the
optimistic, weighted and expected-pose errors with the paper's.

Trained models are cached by a content hash (the training files' bytes, the
specs and the training configuration), so a rerun skips training.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .data import cache_dir, parse_trial_spec
from .estimate import Estimate, estimate, prepare

PAPER_NOVEL_POSE = {
    "hgplvm_apf": {"optimistic_error_mm": 52.6, "weighted_error_mm": 62.0},
    "gpdm_apf": {"optimistic_error_mm": 92.7, "weighted_error_mm": 93.3},
}
#: Sanity references measured on the §5.1 frames (SPEC/issue): nearest single
#: training frame, and each of the six leaves choosing its own nearest frame.
REFERENCES_NOVEL_POSE = {"nearest_training_frame_mm": 83.0, "nearest_frame_per_leaf_mm": 42.8}


@dataclass(frozen=True)
class Protocol:
    name: str
    train: tuple[str, ...]
    test: str
    skeleton: str = "35"
    particles: int = 100
    layers: int = 10
    seeds: int = 5
    observation: str = "3d"
    missing: tuple[str, ...] = ()


NOVEL_POSE = Protocol("novel-pose", ("86_07:2052:2212:4", "91_26:1288:1448:4"), "35_01:1:358:4")


@dataclass
class StageTimes:
    seconds: dict = field(default_factory=dict)

    def add(self, name, start):
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start


def _hash(protocol: Protocol, trials, extra: dict) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"train": protocol.train, "skeleton": protocol.skeleton, **extra},
                        sort_keys=True, default=str).encode())
    for t in trials:
        for path in sorted({t.motion.path, t.source_skeleton.path, t.skeleton.path}):
            h.update(Path(path).read_bytes())
    return h.hexdigest()[:20]


def trained_models(protocol: Protocol, *, data_dir=None, progress=True, use_cache=True, times=None,
                   fit_config=None, gpdm_config=None):
    """(H-GPLVM, GPDM baseline, training trials), trained or taken from the cache."""
    from .gpdm import GPDMConfig, GPDMModel, fit_gpdm, load_gpdms, save_gpdms
    from .model import HGPLVM
    from .training import FitConfig, fit, load_training_trials

    times = times or StageTimes()
    fit_config = fit_config or FitConfig()
    gpdm_config = gpdm_config or GPDMConfig()
    trials = load_training_trials(protocol.train, skeleton=protocol.skeleton, data_dir=data_dir)
    key = _hash(protocol, trials, {"fit": dataclasses.asdict(fit_config), "gpdm": dataclasses.asdict(gpdm_config),
                                    "model_format": 1})
    folder = cache_dir() / "models"
    h_path, g_path = folder / f"hgplvm-{key}.npz", folder / f"gpdm-{key}.npz"
    if use_cache and h_path.is_file() and g_path.is_file():
        start = time.perf_counter()
        hg = HGPLVM.load(h_path)
        gpdms, skeleton = load_gpdms(g_path)
        times.add("load cached models", start)
        return hg, GPDMModel(gpdms, skeleton), trials, True
    start = time.perf_counter()
    hg = HGPLVM(fit(trials, config=fit_config, progress=progress), trials[0].skeleton)
    times.add("train H-GPLVM", start)
    start = time.perf_counter()
    gpdms = [fit_gpdm(t, gpdm_config) for t in trials]
    times.add("train GPDMs", start)
    if use_cache:
        folder.mkdir(parents=True, exist_ok=True)
        hg.save(h_path, extra={"train": list(protocol.train)})
        save_gpdms(g_path, gpdms, trials[0].skeleton)
    return hg, GPDMModel(gpdms, trials[0].skeleton), trials, False


def summarise(runs: list[Estimate], seeds: list[int]) -> dict:
    """Per-method JSON: the ``estimate`` shape averaged over seeds, plus ``*_sd``."""
    out = runs[0].to_json()
    for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
        means = [float(np.mean(getattr(r, key))) for r in runs]
        out[key] = float(np.mean(means))
        out[f"{key}_sd"] = float(np.std(means, ddof=1)) if len(means) > 1 else 0.0
        out[f"{key}_per_seed"] = means
        out["per_frame"][key] = np.mean([getattr(r, key) for r in runs], axis=0).tolist()
    for part in out.get("parts", {}):
        for key in ERRORS:
            out["parts"][part][key] = float(np.mean([np.mean(r.parts[part][key]) for r in runs]))
    if "reprojection_error_mm" in out:
        for key in ERRORS:
            out["reprojection_error_mm"][key] = float(np.mean([np.mean(r.reprojection[key]) for r in runs]))
    out["seeds"] = list(seeds)
    out["logdensity_evaluations"] = int(np.mean([r.logdensity_evaluations for r in runs]))
    out["seconds"] = float(np.mean([r.seconds for r in runs]))
    out["compile_seconds"] = float(runs[0].compile_seconds)
    return out


def run_methods(methods: dict, trial, masks, seeds, particles, layers, progress, times, noise_mm=None) -> dict:
    """Each method — ``label: (model, observation model or kind, sampler options)`` —
    over every seed on ``trial``, compiling its APF once; ``{label: [Estimate per seed]}``."""
    runs = {}
    for label, (model, obs_model, options) in methods.items():
        prepared = prepare(model, "apf", particles=particles, layers=layers, observation=obs_model,
                           options=options)
        runs[label] = []
        for s in seeds:
            start = time.perf_counter()
            runs[label].append(estimate(model, trial, seed=s, masks=masks, noise_mm=noise_mm, progress=progress,
                                        prepared=prepared))
            times.add(f"{label}: compile + search", start)
        times.seconds[f"{label}: search (per seed, after compilation)"] = float(
            np.mean([r.seconds for r in runs[label]]))
    return runs


def novel_pose(*, data_dir=None, test: str | None = None, seeds: int = 5, particles: int = 100,
               layers: int = 10, plots_dir=None, progress=True, use_cache=True, fit_config=None,
               gpdm_config=None) -> dict:
    """§5.1: the whole reproduction; returns the JSON-ready result."""
    from .data import load_trial

    protocol = dataclasses.replace(NOVEL_POSE, test=test or NOVEL_POSE.test, seeds=seeds,
                                   particles=particles, layers=layers)
    times = StageTimes()
    hg, gp, trials, cached = trained_models(protocol, data_dir=data_dir, progress=progress,
                                            use_cache=use_cache, times=times, fit_config=fit_config,
                                            gpdm_config=gpdm_config)
    name, frames = parse_trial_spec(protocol.test)
    test_trial = load_trial(name, frames, skeleton=trials[0].skeleton, data_dir=data_dir)
    seed_list = list(range(seeds))
    runs = run_methods({"hgplvm_apf": (hg, "3d", None), "gpdm_apf": (gp, "3d", None)}, test_trial, None,
                       seed_list, particles, layers, progress, times)
    methods = {m: summarise(rs, seed_list) for m, rs in runs.items()}
    refs = reference_errors(hg, test_trial)
    result = {
        "protocol": {**dataclasses.asdict(protocol), "apf": {"survival_rate": 0.5, "sigma": 0.25},
                     "models_from_cache": cached},
        "methods": methods,
        "paper": PAPER_NOVEL_POSE,
        "references": refs,
        "stage_seconds": times.seconds,
    }
    if plots_dir is not None:
        result["plots"] = novel_pose_plots(plots_dir, hg, test_trial, runs)
    return result


def reference_errors(model, test_trial) -> dict:
    """The sanity references of the protocol, recomputed on these frames.

    - nearest training frame: the smallest marker error of any training pose;
    - nearest frame per leaf: each leaf picks the training frame whose channels,
      put into the ground-truth pose in place of its own, best fit the markers
      that leaf moves; the six picks are then assembled into one pose.
    """
    import jax
    import jax.numpy as jnp

    train = np.asarray(model.trained.poses, np.float32)
    test = np.asarray(test_trial.poses, np.float32)
    markers = jax.jit(jax.vmap(model.markers))
    tm, gt = np.asarray(markers(jnp.asarray(train))), np.asarray(markers(jnp.asarray(test)))
    whole = float(np.linalg.norm(gt[:, None] - tm[None], axis=-1).mean(-1).min(1).mean())
    assembled = test.copy()
    for leaf in model.leaves:
        ch = np.asarray(model.trained.leaf_channels[leaf])
        idx = np.asarray(model.markers_of[leaf])
        errs = []
        for j in range(train.shape[0]):
            swapped = test.copy()
            swapped[:, ch] = train[j, ch]
            m = np.asarray(markers(jnp.asarray(swapped)))
            errs.append(np.linalg.norm(m[:, idx] - gt[:, idx], axis=-1).mean(-1))
        best = np.argmin(np.stack(errs, 1), 1)
        assembled[:, ch] = train[best][:, ch]
    per_leaf = float(np.linalg.norm(np.asarray(markers(jnp.asarray(assembled))) - gt, axis=-1).mean())
    return {"nearest_training_frame_mm": whole, "nearest_frame_per_leaf_mm": per_leaf,
            "stated": REFERENCES_NOVEL_POSE}


def novel_pose_plots(plots_dir, hg, test_trial, runs) -> list[str]:
    from . import plots

    out = plots.ensure_dir(plots_dir)
    frames = np.asarray(test_trial.frame_numbers)
    written = []
    p = out / "fig3_optimistic_error.png"
    plots.plot_errors_per_frame(p, frames, {m: np.mean([r.optimistic_error_mm for r in rs], 0)
                                            for m, rs in runs.items()},
                                title=f"Optimistic error per frame, {test_trial.name} (mean over seeds)",
                                ylabel="optimistic error (mm)")
    written.append(str(p))
    picks = np.linspace(0, len(frames) - 1, 5).round().astype(int)
    rows = {"truth": np.asarray(test_trial.poses)[picks]}
    for m, rs in runs.items():
        r = rs[0]
        best = [int(np.argmax(r.weights[i])) for i in picks]
        rows[m] = np.stack([r.poses[i, b] for i, b in zip(picks, best)])
    p = out / "fig2_stick_figures.png"
    plots.plot_stick_figures(p, hg.skeleton, hg.layout, frames[picks], rows,
                             title="Ground truth and each method's highest-weight particle (seed 0)")
    written.append(str(p))
    r = runs["hgplvm_apf"][0]
    i = int(picks[2])
    particles = {k: v[i] for k, v in r.particles.items()}
    p = out / "latent_particles.png"
    plots.plot_latent_particles(p, hg, particles, r.weights[i],
                                title=f"H-GPLVM latent spaces: training cycles and the final particles of frame {frames[i]}")
    written.append(str(p))
    return written


METHOD_LABELS = {"hgplvm_apf": "H-GPLVM + APF", "gpdm_apf": "GPDM + APF",
                 "hgplvm_apf_flat": "H-GPLVM, full back-off"}
ERRORS = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")


def format_table(result: dict) -> str:
    """The results table (mean ± sd over seeds), beside the paper's numbers where it has them."""
    paper = result.get("paper", {})
    head = f"{'method':<24}" + "".join(f"{h:>20}" for h in ("optimistic (mm)", "weighted (mm)", "expected (mm)"))
    lines = [head + ("   paper opt / wtd" if paper else "")]
    for key, r in result["methods"].items():
        row = f"{METHOD_LABELS.get(key, key):<24}" + "".join(
            f"{r[e]:>13.1f} ± {r[e + '_sd']:<4.1f}" for e in ERRORS)
        if key in paper:
            row += f"   {paper[key]['optimistic_error_mm']:.1f} / {paper[key]['weighted_error_mm']:.1f}"
        lines.append(row)
    first = next(iter(result["methods"].values()))
    if "reprojection_error_mm" in first:
        lines.append("2D reprojection error over observed markers (mm):")
        for key, r in result["methods"].items():
            lines.append(f"  {METHOD_LABELS.get(key, key):<22}" + "".join(
                f"{r['reprojection_error_mm'][e]:>20.1f}" for e in ERRORS))
    if first.get("parts"):
        lines.append("3D error by body part (mm, optimistic / weighted / expected):")
        for part in first["parts"]:
            cells = []
            for key, r in result["methods"].items():
                p = r["parts"][part]
                cells.append(f"{METHOD_LABELS.get(key, key)} {p[ERRORS[0]]:.1f} / {p[ERRORS[1]]:.1f} / {p[ERRORS[2]]:.1f}")
            lines.append(f"  {part:<12} " + "   ".join(cells))
    for label, value in result.get("highlights", {}).items():
        lines.append(f"{label}: {value}")
    refs = result.get("references")
    if refs:
        lines.append(f"references: nearest training frame {refs['nearest_training_frame_mm']:.1f} mm, "
                     f"nearest frame per leaf {refs['nearest_frame_per_leaf_mm']:.1f} mm "
                     f"(stated: {refs['stated']['nearest_training_frame_mm']} / "
                     f"{refs['stated']['nearest_frame_per_leaf_mm']})")
    lines.append("mean ± sd over seeds " + ", ".join(map(str, first["seeds"])) + "; stage wall times:")
    for stage, sec in result["stage_seconds"].items():
        lines.append(f"  {stage:<52} {sec:8.1f} s")
    return "\n".join(lines)
