"""The basis-activities study (§6): the pool's frames, the greedy rule on its own,
a reduced end-to-end run through the library and the command line, and the
docs tables generated from the committed result."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hgp_ppl import cli
from hgp_ppl.errors import DataError
from hgp_ppl.experiments import basis_activities as ba

ROOT = Path(__file__).resolve().parents[1]

#: Three small cycles (8 training, 4 validation frames each), all periodic so the
#: models of one size share one training compilation.
POOL = ("86_07:2052:2116:8", "91_26:1288:1352:8", "08_11:133:197:8")
#: A one-activity model (8 frames) is all full GPs; two activities (16 frames) have sparse nodes.
SMALL = {"pool": POOL, "seeds": 2, "particles": 16, "layers": 3, "inducing": 10,
         "fit_config": dataclasses.replace(ba.DEFAULT_FIT_CONFIG, iterations=30)}
#: Larger than any gain: the greedy search stops at its second step, so only models of
#: 1 and 2 activities are trained (the 2-activity ones are the leave-one-out models).
MIN_GAIN = 1000.0


# ---------------------------------------------------------------- the pool


def test_parse_activity_splits_training_and_validation_frames():
    a = ba.parse_activity("143_25:282:362:4:rbf")
    assert (a.trial, a.dynamics, a.train) == ("143_25", "rbf", range(282, 362, 4))
    assert list(a.validation) == list(range(284, 362, 8))  # 2 after every second training frame
    assert a.training_spec == "143_25:282:362:4:rbf"
    b = ba.parse_activity("86_07:2052:2212:8", validation_every=1)
    assert b.dynamics == "periodic" and b.training_spec == "86_07:2052:2212:8"
    assert list(b.validation) == list(range(2056, 2212, 8))
    for bad, match in (("86_07:2052:2212:3", "even STEP"), ("86_07:2052:2212", "even STEP"), ("86_07", "even STEP"),
                       ("86_07:2052:2060:4", "2 training frames")):
        with pytest.raises(DataError, match=match):
            ba.parse_activity(bad)


def test_the_default_pool_has_equal_sizes_and_existing_disjoint_frames(data_dir):
    from hgp_ppl.data import load_trial

    assert len(ba.DEFAULT_POOL) == 6
    for spec in ba.DEFAULT_POOL:
        a = ba.parse_activity(spec)
        assert (len(a.train), len(a.validation)) == (20, 10), spec
        assert not set(a.train) & set(a.validation), spec  # never trained on
        assert min(a.train) < min(a.validation) and max(a.validation) < max(a.train), spec  # interleaved
        for frames in (a.train, a.validation):  # every frame is in the data (load_trial refuses a missing one)
            assert list(load_trial(a.trial, frames, skeleton="35", data_dir=data_dir).frame_numbers) == list(frames)
    assert [ba.parse_activity(s).dynamics for s in ba.DEFAULT_POOL] == ["periodic"] * 3 + ["rbf"] * 3


def test_bad_arguments_fail_before_any_work(tmp_path, monkeypatch):
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    for kw, match in (({"pool": POOL[:1]}, "at least 2 activities"), ({"pool": (POOL[0], POOL[0])}, "more than once"),
                      ({"min_gain": -1.0}, "min_gain"), ({"min_gain": math.nan}, "min_gain"),
                      ({"inducing": -1}, "inducing"), ({"seeds": 0}, "seeds"), ({"particles": 1}, "particles")):
        with pytest.raises(DataError, match=match):
            ba.basis_activities(**{**SMALL, **kw}, progress=False)
    with pytest.raises(DataError, match="86_07.amc"):  # a frame the file lacks: refused before training
        ba.basis_activities(**{**SMALL, "pool": ("86_07:2052:2500:8", POOL[1])}, progress=False)
    assert not (tmp_path / "cache" / "models").exists()


# ---------------------------------------------------------------- the greedy rule


def _greedy(errors: dict, n: int, min_gain: float):
    calls = []

    def error_of(chosen):
        calls.append(chosen)
        return errors[frozenset(chosen)]

    return ba.greedy_selection(n, error_of, min_gain), calls


def test_greedy_takes_the_best_candidate_and_stops_on_a_small_gain():
    e = {frozenset(s): v for s, v in {
        (0,): 90.0, (1,): 80.0, (2,): 85.0, (3,): 99.0,
        (0, 1): 70.0, (1, 2): 60.0, (1, 3): 75.0,
        (0, 1, 2): 59.5, (1, 2, 3): 58.0,
        (0, 1, 2, 3): 57.5,
    }.items()}
    steps, calls = _greedy(e, 4, min_gain=0.5)
    assert [s["chosen"] for s in steps] == [(1,), (1, 2), (1, 2, 3), (1, 2, 3, 0)]
    assert [s["error"] for s in steps] == [80.0, 60.0, 58.0, 57.5]
    assert [s["gain"] for s in steps] == [None, 20.0, 2.0, 0.5]
    assert all(s["accepted"] for s in steps)  # the pool ran out
    assert len(calls) == 4 + 3 + 2 + 1  # every remaining candidate, at every step
    # A gain of 0.5 mm is too small for 1 mm: the fourth step is recorded, rejected.
    steps, calls = _greedy(e, 4, min_gain=1.0)
    assert [s["accepted"] for s in steps] == [True, True, True, False] and len(calls) == 10
    # A larger threshold rejects the third step, and the search ends there.
    steps, calls = _greedy(e, 4, min_gain=2.5)
    assert [s["accepted"] for s in steps] == [True, True, False]
    assert steps[-1]["gain"] == pytest.approx(2.0) and len(calls) == 4 + 3 + 2
    assert steps[-1]["candidates"] == {0: 59.5, 3: 58.0}


def test_greedy_rejects_a_worse_step_and_breaks_ties_by_pool_order():
    e = {frozenset((0,)): 50.0, frozenset((1,)): 50.0, frozenset((0, 1)): 55.0}
    steps, _ = _greedy(e, 2, min_gain=0.0)
    assert steps[0]["added"] == 0  # a tie: the first in the pool
    assert steps[1]["gain"] == -5.0 and not steps[1]["accepted"]


# ---------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def reduced(tmp_path_factory, data_dir):
    """The reduced study, run once through ``hgp-ppl reproduce basis-activities``
    (the experiment trains with few iterations): ``(result JSON, printed text, folder, title)``."""
    from hgp_ppl import experiments

    tmp = tmp_path_factory.mktemp("basis")
    out = tmp / "results" / "basis.json"
    argv = ["reproduce", "basis-activities", "--seeds", "2", "--particles", "16", "--layers", "3", "--inducing", "10",
            "--min-gain", str(MIN_GAIN), "--json", str(out), "--plots", str(tmp / "img"), "--quiet",
            "--data-dir", str(data_dir)]
    for spec in POOL:
        argv += ["--pool", spec]
    title = experiments.EXPERIMENTS["basis-activities"][1]
    printed = io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stdout(printed):
        mp.setenv("HGP_PPL_CACHE_DIR", str(tmp / "cache"))
        mp.setitem(experiments.EXPERIMENTS, "basis-activities",
                   (functools.partial(ba.basis_activities, fit_config=SMALL["fit_config"]), title))
        assert cli.main(argv) == 0
    return json.loads(out.read_text()), printed.getvalue(), tmp, title


@pytest.mark.slow
def test_reduced_study_schema_and_leave_one_out(reduced):
    r = reduced[0]
    json.loads(json.dumps(r, allow_nan=False))  # strict JSON
    assert r["pool"] == list(POOL)
    assert {"pool", "held_out", "greedy"} <= set(r)
    keys = {"trial", "optimistic_error_mm", "weighted_error_mm", "expected_error_mm", "nearest_frame_mm",
            "nearest_frame_per_leaf_mm"}
    # One held-out entry per pool activity, in pool order, each trained on all the others.
    assert [h["spec"] for h in r["held_out"]] == list(POOL)
    assert [h["trial"] for h in r["held_out"]] == [s.split(":")[0] for s in POOL]
    for h in r["held_out"]:
        assert keys <= set(h)
        assert h["trained_on"] == [s for s in POOL if s != h["spec"]]
        assert all(np.isfinite(h[k]) and h[k] > 0 for k in keys - {"trial"})
        assert len(h["validation_frames"]) == 4 and len(h["optimistic_error_mm_per_seed"]) == 2
        assert h["optimistic_error_mm"] == pytest.approx(np.mean(h["optimistic_error_mm_per_seed"]), rel=1e-12)
        # The best particle is never further from the truth than the particles' weighted mean error.
        assert h["optimistic_error_mm"] <= h["weighted_error_mm"] + 1e-9
    assert r["protocol"]["training_frames_per_activity"] == [8] and r["protocol"]["validation_frames_per_activity"] == [4]
    assert r["protocol"]["fit"]["inducing"] == 10 and r["protocol"]["fit"]["iterations"] == 30
    # 3 leave-one-out models of 2 activities (reused by the greedy search) and 3 of one; 2 seeds each:
    # 3 held-out runs, 3 × 3 at step 1, 2 × 2 more at step 2 (the other activities of two of those models).
    assert r["counts"] == {"models": 6, "trained": 6, "from_cache": 0, "apf_runs": 2 * (3 + 9 + 4)}
    assert len(r["plots"]) == 2


@pytest.mark.slow
def test_reduced_study_greedy_curve_and_stop_rule(reduced):
    r = reduced[0]
    greedy, min_gain = r["greedy"], r["protocol"]["min_gain_mm"]
    assert min_gain == MIN_GAIN
    by_spec = {h["spec"]: h for h in r["held_out"]}
    previous = []
    for k, step in enumerate(greedy, start=1):
        # Each step adds one activity to the basis the last step accepted, the best of the rest.
        assert len(step["activities"]) == k and step["activities"][:-1] == previous
        assert step["added"] == step["activities"][-1]
        cands = {c["added"]: c["validation_error_mm"] for c in step["candidates"]}
        assert set(cands) == set(POOL) - set(previous)
        assert step["validation_error_mm"] == min(cands.values()) == cands[step["added"]]
        for c in step["candidates"]:
            # The validation error is the mean over all the pool's validation frames (equal counts here).
            assert set(c["per_activity_optimistic_mm"]) == set(POOL)
            assert c["validation_error_mm"] == pytest.approx(np.mean(list(c["per_activity_optimistic_mm"].values())),
                                                             rel=1e-9)
            basis = set(previous) | {c["added"]}
            if len(basis) == len(POOL) - 1:  # a leave-one-out model: the same model, the same numbers
                (out,) = set(POOL) - basis
                assert c["per_activity_optimistic_mm"][out] == by_spec[out]["optimistic_error_mm"]
                # Frames interleaved with its training frames are recovered better than by a model
                # that never saw the activity.
                for spec in basis:
                    assert c["per_activity_optimistic_mm"][spec] < by_spec[spec]["optimistic_error_mm"], spec
        if step["accepted"]:
            previous = step["activities"]
    errors = [g["validation_error_mm"] for g in greedy]
    accepted = [g for g in greedy if g["accepted"]]
    # What we check: (a) the accepted steps are a prefix of the steps, at most one rejected step follows them,
    # and it is the last; (b) the validation error never increases along the accepted steps; (c) every gain is
    # the previous accepted error minus the step's own (None at step 1); (d) the stop rule: every accepted step
    # after the first gained at least min_gain, and the search stopped either at a rejected step whose gain is
    # below min_gain or because the pool ran out.
    assert greedy[: len(accepted)] == accepted and len(greedy) - len(accepted) <= 1
    assert all(b <= a for a, b in itertools.pairwise(errors[: len(accepted)]))
    assert greedy[0]["gain_mm"] is None and greedy[0]["accepted"]
    for prev, step in itertools.pairwise(greedy):
        assert step["gain_mm"] == pytest.approx(prev["validation_error_mm"] - step["validation_error_mm"], abs=1e-9)
    if len(accepted) > 1:
        assert accepted[-1]["gain_mm"] >= min_gain
    if greedy[-1]["accepted"]:
        assert len(accepted) == len(POOL) and r["stopped"] == "pool used up"
    else:
        assert greedy[-1]["gain_mm"] < min_gain and r["stopped"].startswith("gain below")
    # Here the threshold is out of reach: the second step is the rejected one.
    assert [g["accepted"] for g in greedy] == [True, False]
    assert r["basis"] == [greedy[0]["added"]]


@pytest.mark.slow
def test_reduced_study_command_line_output_and_model_cache(reduced):
    from hgp_ppl.hierarchy import cmu_tree
    from hgp_ppl.model import HGPLVM

    r, text, tmp, title = reduced
    assert text.startswith(f"{title}: pool {', '.join(POOL)}\n")
    assert "leave-one-out" in text and "greedy basis selection" in text and "rejected" in text
    assert text.rstrip().endswith(f"figures: {', '.join(r['plots'])}")
    assert "machine" in r and r["machine"]["cpus"] >= 1
    assert sorted(p.name for p in (tmp / "img").iterdir()) == sorted([ba.PLOT_GREEDY, ba.PLOT_LEAVE_ONE_OUT])
    assert all(Path(p).stat().st_size > 10_000 for p in r["plots"])
    # Six models cached, each with its activities in pool order; two activities make sparse nodes.
    cached = sorted((tmp / "cache" / "models").glob("basis-hgplvm-*.npz"))
    assert len(cached) == 6
    sizes = {}
    for path in cached:
        tr = HGPLVM.load(path).trained
        names = [a.name for a in tr.activities]
        assert names == sorted(names, key=[s.split(":")[0] for s in POOL].index)
        assert all(a.dynamics == "periodic" for a in tr.activities)
        sizes.setdefault(len(names), set()).add(tuple(sorted(len(z) for z in tr.inducing.values())))
    assert sizes[1] == {()} and sizes[2] == {(10,) * (len(cmu_tree().names) - 1)}  # every non-root node


def test_command_line_usage_errors(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    cases = [
        (["reproduce", "basis-activities", "--test", "35_01:1:358:4"], "no --test or --training-seeds"),
        (["reproduce", "basis-activities", "--training-seeds", "2"], "no --test or --training-seeds"),
        (["reproduce", "novel-pose", "--pool", POOL[0]], "--pool: only for basis-activities"),
        (["reproduce", "occlusion", "--min-gain", "2"], "--min-gain: only for basis-activities"),
        (["reproduce", "basis-activities", "--min-gain", "-1"], "--min-gain"),
        (["reproduce", "basis-activities", "--inducing", "-3"], "--inducing"),
        (["reproduce", "basis-activities", "--pool", "86_07:2052:2212:3", "--pool", POOL[1]], "even STEP"),
        (["reproduce", "basis-activities", "--pool", POOL[0]], "at least 2 activities"),
    ]
    for argv, match in cases:
        assert cli.main(argv + ["--quiet"]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], (argv, err)
    assert not (tmp_path / "cache" / "models").exists()


# ---------------------------------------------------------------- the docs


def test_the_docs_tables_are_generated_from_the_committed_json():
    result = json.loads(ba.RESULTS_JSON.read_text(encoding="utf-8"))
    assert ba.DOCS_PAGE.read_text(encoding="utf-8") == ba.published_page(), \
        "docs/basis-activities.md drifted: run python -m hgp_ppl.experiments.basis_activities --write"
    assert ba.main(["--check"]) == 0
    for p in result["plots"]:
        assert (ROOT / "docs" / "img" / Path(p).name).is_file()
    # The committed run is the default study.
    assert result["pool"] == list(ba.DEFAULT_POOL) and len(result["held_out"]) == len(ba.DEFAULT_POOL)
    assert result["protocol"]["min_gain_mm"] == ba.DEFAULT_MIN_GAIN_MM


def test_a_stale_docs_table_is_found(tmp_path):
    page, results = tmp_path / "page.md", tmp_path / "r.json"
    results.write_text(ba.RESULTS_JSON.read_text(encoding="utf-8"))
    page.write_text(ba.DOCS_PAGE.read_text(encoding="utf-8"))
    args = ["--page", str(page), "--results", str(results)]
    assert ba.main([*args, "--check"]) == 0
    r = json.loads(results.read_text())
    r["greedy"][0]["validation_error_mm"] += 0.5
    results.write_text(json.dumps(r))
    assert ba.main([*args, "--check"]) == 1
    assert ba.main([*args, "--write"]) == 0 and ba.main([*args, "--check"]) == 0
