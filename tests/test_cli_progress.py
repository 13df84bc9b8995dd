"""The command line as a researcher meets it: labelled progress, budgets by name,
per-frame output as frames finish, and help that answers."""

from __future__ import annotations

import argparse
import io
import json
import re

import numpy as np
import pytest

from hgp_ppl import cli
from hgp_ppl.progress import COMPILING, Stage

#: What a progress bar's time estimate looks like ("[00:11<58:58]", "?it/s", "ETA").
ETA = re.compile(r"<\d\d:\d\d|\d\d:\d\d<|\?it/s|ETA", re.IGNORECASE)


class Terminal(io.StringIO):
    def isatty(self):
        return True


# ---------------------------------------------------------------- Stage


def test_plain_progress_has_no_carriage_returns_and_no_eta_while_compiling(monkeypatch):
    from hgp_ppl import progress

    monkeypatch.setattr(progress, "LINE_SECONDS", 0.0)  # every tenth gets its line
    out = io.StringIO()
    with Stage("search apf seed 1/2", total=90, unit="frames", stream=out) as st:
        st.compiling()
        for _ in range(9):
            st.update(10)
    text = out.getvalue()
    lines = text.splitlines()
    assert "\r" not in text
    assert all(line.startswith("search apf seed 1/2: ") for line in lines)
    assert lines[0].endswith("started (90 frames)") and lines[1].endswith(COMPILING)
    assert lines[-1].startswith("search apf seed 1/2: done, 90/90 frames in ")
    assert len(lines) == 2 + 8 + 1  # started, compiling, 10..80 frames, done
    assert not any(ETA.search(line) for line in lines)


def test_plain_progress_is_rate_limited():
    out = io.StringIO()
    with Stage("train", total=300, stream=out) as st:
        for _ in range(300):
            st.update(1)
    assert len(out.getvalue().splitlines()) == 2  # a fast stage: its start and its end


def test_terminal_progress_shows_no_bar_until_compilation_is_over():
    out = Terminal()
    st = Stage("train H-GPLVM", total=300, stream=out)
    st.compiling()
    before = out.getvalue()
    assert before == f"train H-GPLVM: {COMPILING}\n"  # no bar, so no rate and no ETA from the compilation
    st.update(25, postfix="objective -100")
    st.close()
    after = out.getvalue()[len(before):]
    assert "train H-GPLVM" in after and "25/300" in after  # the bar starts at the first iterations


def test_disabled_progress_writes_nothing():
    out = io.StringIO()
    with Stage("x", total=3, stream=out, enabled=False) as st:
        st.compiling()
        st.update(3)
    assert out.getvalue() == ""


# ---------------------------------------------------------------- a reproduce run, stderr not a terminal


@pytest.mark.slow
def test_reproduce_logs_one_labelled_line_per_stage(tmp_path, data_dir, monkeypatch, capsys):
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    argv = ["reproduce", "novel-pose", "--test", "35_01:1:358:60", "--seeds", "2", "--particles", "16", "--layers",
            "3", "--no-cache", "--data-dir", str(data_dir)]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = err.splitlines()
    stages = ["train H-GPLVM (2 activities, seed 0)", "train GPDM (2 activities, seed 0)",
              "search hgplvm_apf seed 1/2", "search hgplvm_apf seed 2/2", "search gpdm_apf seed 1/2",
              "search gpdm_apf seed 2/2"]
    for stage in stages:
        mine = [line for line in lines if line.startswith(stage + ": ")]
        assert mine, (stage, err)
        assert mine[-1].startswith(f"{stage}: done"), mine
    assert any(line.startswith("to do: 4 searches (2 methods × 2 seeds)") for line in lines), err
    assert not [line for line in lines if COMPILING in line and ETA.search(line)]
    assert cli.main([*argv, "--quiet"]) == 0
    assert capsys.readouterr().err == ""  # --quiet: nothing but errors


# ---------------------------------------------------------------- budgets by name


@pytest.fixture(scope="module")
def model_file(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "model.npz"
    model.save(path)
    return path


@pytest.mark.slow
@pytest.mark.parametrize("sampler, split", [
    ("apf", r"apf: 100 particles × 10 layers = 1000 evaluations per frame"),
    ("emcee", r"emcee: \d+ walkers × \d+ ensembles .* × 2 activities = \d+ evaluations per frame"),
    ("smc", r"smc: 100 particles; .* ≤ 1000 evaluations per frame"),
    ("nuts", r"nuts: \d chains × 2 activities × .* ≤ \d+ evaluations per frame"),
    ("mala", r"mala: \d chains × 2 activities × .* ≤ \d+ evaluations per frame"),
])
def test_budget_is_spent_within_and_its_split_said(model_file, tmp_path, capsys, sampler, split):
    out = tmp_path / "r.json"
    assert cli.main(["estimate", "--model", str(model_file), "--test", "35_01:1:30:12", "--sampler", sampler,
                     "--budget", "1000", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if x.startswith("budget: "))
    assert re.match(r"budget: " + split, line) and line.endswith(" (asked: 1000)"), line
    result = json.loads(out.read_text())
    frames = len(result["frames"])
    assert 0 < result["logdensity_evaluations"] <= 1000 * frames
    said = int(re.search(r"(\d+) evaluations per frame", line).group(1))
    assert result["logdensity_evaluations"] <= said * frames  # never more than the split says


def test_budget_errors_are_usage_errors(model_file, capsys):
    base = ["estimate", "--model", str(model_file), "--test", "35_01:1:30:12"]
    assert cli.main([*base, "--budget", "10"]) == 2
    assert cli.main([*base, "--budget", "1000", "--particles", "50"]) == 2
    assert cli.main([*base, "--sampler", "emcee", "--budget", "100"]) == 2
    err = capsys.readouterr().err
    assert "smallest run" in err  # emcee says why 100 is too few


def test_emcee_budget_split_matches_its_options(model):
    from samplers import base, emcee

    options = emcee.budget_options(model, particles=100, layers=10)
    walkers, steps = options["num_walkers"], options["num_steps"]
    assert walkers * (steps + 1) * 2 <= 1000 < walkers * (steps + 2) * 2  # as many steps as fit
    text = base.describe_budget("emcee", model, options)
    assert f"= {walkers * (steps + 1) * 2} evaluations per frame" in text


# ---------------------------------------------------------------- streaming


def test_frames_are_reported_as_their_chunks_finish(model, data_dir):
    from hgp_ppl import load_trial
    from hgp_ppl.estimate import estimate

    chunks = []
    trial = load_trial("35_01", range(1, 30, 12), data_dir=data_dir)  # 3 frames: chunks of 2 and 1
    result = estimate(model, trial, particles=10, layers=2, progress=False,
                      on_frames=lambda frames, errors: chunks.append((frames, errors)))
    assert len(chunks) >= 2  # the search runs in chunks, and each is reported when it is done
    frames = [f for c in chunks for f in c[0]]
    assert frames == [int(f) for f in trial.frame_numbers]
    for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
        np.testing.assert_allclose(np.concatenate([c[1][key] for c in chunks]), getattr(result, key), rtol=1e-5)


def test_estimate_prints_rows_before_its_summary(model_file, capsys):
    assert cli.main(["estimate", "--model", str(model_file), "--test", "35_01:1:30:12", "--particles", "10",
                     "--layers", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["frame", "optimistic", "weighted", "expected", "(mm)"]
    assert [line.split()[0] for line in out[1:4]] == ["1", "13", "25"]
    assert out[-1].startswith("apf: 3 frames, mean optimistic")


# ---------------------------------------------------------------- help


def _options():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.option_strings and not isinstance(a, argparse._HelpAction):
                yield name, a


def test_every_option_says_its_default():
    missing = [f"{name} {a.option_strings[0]}" for name, a in _options()
               if not (a.required or isinstance(a, (argparse._StoreTrueAction, argparse._StoreFalseAction)))
               and "default" not in (a.help or "").lower()]
    assert not missing, missing


def test_missing_lists_the_marker_names():
    from hgp_ppl.kinematics import MARKER_NAMES

    assert cli.MARKERS == MARKER_NAMES
    helps = [a.help for name, a in _options() if a.option_strings[0] == "--missing"]
    assert helps and all(", ".join(MARKER_NAMES) in h for h in helps)


def test_samplers_lists_every_registered_sampler(capsys, tmp_path):
    from samplers import base

    assert cli.main(["samplers"]) == 0
    out = capsys.readouterr().out
    for name in base.available():
        assert re.search(rf"^{name}: ", out, re.MULTILINE), name
    assert "apf: built-in (samplers.apf:make)" in out
    assert "num_particles=100, num_layers=10" in out
    path = tmp_path / "s.json"
    assert cli.main(["samplers", "--json", str(path)]) == 0
    rows = {r["name"]: r for r in json.loads(path.read_text())["samplers"]}
    assert rows["smc"]["options"]["num_particles"] == 200 and rows["smc"]["origin"].startswith("built-in")
    assert set(rows) == set(base.available())
