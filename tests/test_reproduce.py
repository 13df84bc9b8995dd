"""A reduced §5.1 reproduction: H-GPLVM + APF must beat the GPDM baseline."""

import json

import numpy as np
import pytest

from hgp_ppl import cli
from hgp_ppl.experiments import format_table, novel_pose
from hgp_ppl.gpdm import GPDMConfig
from hgp_ppl.training import FitConfig


@pytest.fixture(scope="module")
def reduced(tmp_path_factory, data_dir):
    import os

    cache = tmp_path_factory.mktemp("cache")
    old = os.environ.get("HGP_PPL_CACHE_DIR")
    os.environ["HGP_PPL_CACHE_DIR"] = str(cache)
    try:
        kw = {"data_dir": data_dir, "test": "35_01:1:358:24", "seeds": 2, "particles": 60, "layers": 6,
              "progress": False, "fit_config": FitConfig(iterations=200), "gpdm_config": GPDMConfig(iterations=100)}
        first = novel_pose(**kw)
        second = novel_pose(**kw, plots_dir=tmp_path_factory.mktemp("plots"))
    finally:
        if old is None:
            os.environ.pop("HGP_PPL_CACHE_DIR")
        else:
            os.environ["HGP_PPL_CACHE_DIR"] = old
    return first, second


@pytest.mark.slow
def test_hgplvm_beats_gpdm_on_novel_poses(reduced):
    first, _ = reduced
    h, g = first["methods"]["hgplvm_apf"], first["methods"]["gpdm_apf"]
    assert len(h["frames"]) == 15
    assert h["optimistic_error_mm"] + 10 < g["optimistic_error_mm"]
    assert h["weighted_error_mm"] < g["weighted_error_mm"]
    # The GPDM cannot beat the best single training frame by much: it searches whole training poses.
    assert g["optimistic_error_mm"] > 0.9 * first["references"]["nearest_training_frame_mm"]


@pytest.mark.slow
def test_reproduction_json_shape_cache_and_plots(reduced):
    first, second = reduced
    assert not first["protocol"]["models_from_cache"] and second["protocol"]["models_from_cache"]
    assert "train H-GPLVM" in first["stage_seconds"] and "train H-GPLVM" not in second["stage_seconds"]
    for m in ("hgplvm_apf", "gpdm_apf"):
        r = second["methods"][m]
        for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
            assert np.isfinite(r[key]) and f"{key}_sd" in r and len(r["per_frame"][key]) == 15
        assert r["seeds"] == [0, 1] and r["logdensity_evaluations"] == 15 * 60 * 6
        # Same seeds, same cached models: the second run repeats the first.
        assert r["optimistic_error_mm"] == pytest.approx(first["methods"][m]["optimistic_error_mm"], rel=1e-5)
    assert second["paper"]["hgplvm_apf"]["optimistic_error_mm"] == 52.6
    for run, cached in ((first, False), (second, True)):
        for r in run["methods"].values():
            t = r["timings"]
            assert set(t) == {"train_seconds", "from_cache", "compile_seconds", "search_seconds"}
            assert t["from_cache"] is cached and t["train_seconds"] > 0
            assert t["compile_seconds"] >= 0 and t["search_seconds"] > 0
            # The search over both seeds, after compilation: each seed's own figure, summed.
            assert t["search_seconds"] == pytest.approx(2 * r["seconds"], rel=1e-9)
    # Loading a model is quicker than training it.
    assert second["methods"]["hgplvm_apf"]["timings"]["train_seconds"] < \
        first["methods"]["hgplvm_apf"]["timings"]["train_seconds"]
    assert len(second["plots"]) == 3
    json.dumps(second)
    assert "H-GPLVM + APF" in format_table(second)


def test_reference_nearest_training_frame_matches_the_stated_figure(model, walk35):
    """On the exact §5.1 frames the nearest training frame is 83.0 mm away (SPEC)."""
    from hgp_ppl.experiments.report import reference_errors

    refs = reference_errors(model, walk35)
    assert refs["nearest_training_frame_mm"] == pytest.approx(83.0, abs=0.1)


def test_reproduce_cli_bad_input(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    assert cli.main(["reproduce", "novel-pose", "--seeds", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--seeds" in err[0]
    for name in ("novel-pose", "combined-pose", "occlusion"):
        assert cli.main(["reproduce", name, "--test", "35_01:1:2000:4", "--seeds", "1", "--quiet"]) == 2
        assert "35_01.amc" in capsys.readouterr().err
    assert not (tmp_path / "cache" / "models").exists()  # refused before any training


def test_trial_spec_from_text_or_parsed_pair():
    from hgp_ppl.experiments.protocol import trial_spec

    assert trial_spec("35_01:1:358:24") == trial_spec(("35_01", range(1, 358, 24)))
    s = trial_spec(("35_01", range(1, 358, 24)))
    assert (s.name, s.frames, s.text) == ("35_01", range(1, 358, 24), "35_01:1:358:24")
    assert trial_spec("35_01:1:358").text == "35_01:1:358"  # text is kept as given
    assert trial_spec(("86_07", None)).text == "86_07"


def test_training_code_hash_covers_the_training_modules(monkeypatch):
    from hgp_ppl.experiments import protocol

    base = protocol.training_code_hash()
    assert len(base) == 64 and base == protocol.training_code_hash()
    monkeypatch.setattr(protocol, "TRAINING_MODULES", (*protocol.TRAINING_MODULES, "hgp_ppl.no_such_module"))
    assert protocol.training_code_hash() != base  # an absent optional module is tolerated, and counted
    monkeypatch.setattr(protocol, "TRAINING_MODULES", ("hgp_ppl.training",))
    assert protocol.training_code_hash() != base


def test_reproduce_cli_passes_the_parsed_test_spec_through(monkeypatch, capsys):
    from hgp_ppl import experiments

    calls = []

    def fake(**kw):
        calls.append(kw)
        errs = {f"{e}{s}": 1.0 for e in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")
                for s in ("", "_sd")}
        return {"protocol": {"train": ["86_07"], "test": "t"}, "methods": {"m": {**errs, "seeds": [0]}},
                "stage_seconds": {}}

    monkeypatch.setitem(experiments.EXPERIMENTS, "novel-pose", (fake, "fake"))
    assert cli.main(["reproduce", "novel-pose", "--test", "35_01:1:358:24", "--seeds", "1", "--quiet"]) == 0
    assert calls[0]["test"] == ("35_01", range(1, 358, 24))
    assert "fake: train 86_07; test t" in capsys.readouterr().out


def test_training_seeds_pool_runs_and_report_their_spread(tmp_path, data_dir, monkeypatch):
    """Two training seeds give two models (different trained latents) and a
    summary whose per-training-seed means average to the overall mean."""
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    out = novel_pose(data_dir=data_dir, test="35_01:1:358:60", seeds=1, particles=16, layers=3, progress=False,
                     fit_config=FitConfig(iterations=20), gpdm_config=GPDMConfig(iterations=20), training_seeds=2)
    assert out["protocol"]["training_seeds"] == 2
    for m in ("hgplvm_apf", "gpdm_apf"):
        r = out["methods"][m]
        assert r["training_seeds"] == [0, 1] and len(r["optimistic_error_mm_per_seed"]) == 2
        per = r["optimistic_error_mm_per_training_seed"]
        assert np.mean(per) == pytest.approx(r["optimistic_error_mm"], rel=1e-9)
        assert r["optimistic_error_mm_sd_training"] == pytest.approx(np.std(per, ddof=1), rel=1e-9)
        assert not r["timings"]["from_cache"] and r["timings"]["train_seconds"] > 0  # both models trained
    h = out["methods"]["hgplvm_apf"]["optimistic_error_mm_per_training_seed"]
    assert h[0] != h[1]  # another initialisation, another model, another answer
    assert "spread over the 2 training seeds" in format_table(out)
    assert len(list((tmp_path / "cache" / "models").glob("hgplvm-*.npz"))) == 2
