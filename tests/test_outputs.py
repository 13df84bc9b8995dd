"""Output files: checked before the work starts, written atomically, strict JSON.

A bad output path (a directory, a missing folder, an input file) fails in a
second with one line, before any training or estimation; a write that fails
half-way (an error, Ctrl-C) leaves the previous file and no temporary; a NaN
in a result is a one-line error, not an invalid JSON file."""

from __future__ import annotations

import json
import os
import shutil
import stat
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hgp_ppl.cli import main
from hgp_ppl.errors import DataError

TRAIN = ["--train", "86_07:2052:2212:4", "--train", "91_26:1288:1448:4"]


def run_bad(capsys, argv, command) -> str:
    """Expect bad input: status 2, one line on stderr naming ``command``."""
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hgp-ppl {command}: error: "), err
    return lines[0]


def listing(folder: Path) -> list[str]:
    return sorted(os.listdir(folder))


# ---------------------------------------------------------------- the helpers


def test_atomic_write_replaces_the_file_only_when_complete(tmp_path):
    from hgp_ppl.files import atomic_write

    path = tmp_path / "out.txt"
    path.write_text("old")
    with atomic_write(path) as fh:
        fh.write("new")
        assert path.read_text() == "old"  # nothing visible until the block ends
    assert path.read_text() == "new" and listing(tmp_path) == ["out.txt"]
    for failure in (RuntimeError("disk on fire"), KeyboardInterrupt()):
        with pytest.raises(type(failure)), atomic_write(path, "wb") as fh:
            fh.write(b"half")
            raise failure
        assert path.read_text() == "new" and listing(tmp_path) == ["out.txt"]


def test_atomic_write_keeps_modes_and_writes_through_symlinks(tmp_path):
    from hgp_ppl.files import atomic_write

    fresh = tmp_path / "fresh.txt"
    with atomic_write(fresh) as fh:
        fh.write("x")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o666 & ~umask  # as open() would make it, not mkstemp's 0600
    private = tmp_path / "private.txt"
    private.write_text("x")
    private.chmod(0o600)
    with atomic_write(private) as fh:
        fh.write("y")
    assert stat.S_IMODE(private.stat().st_mode) == 0o600
    link = tmp_path / "link.txt"
    link.symlink_to(private)
    with atomic_write(link) as fh:
        fh.write("through")
    assert link.is_symlink() and private.read_text() == "through"


def test_a_failed_replace_names_the_output_not_the_temporary(tmp_path):
    from hgp_ppl.files import atomic_write

    target = tmp_path / "results"
    target.mkdir()
    (target / "keep").write_text("x")
    with pytest.raises(OSError) as info, atomic_write(target) as fh:
        fh.write("x")
    assert info.value.filename == str(target) and ".tmp" not in str(info.value)
    assert listing(tmp_path) == ["results"] and listing(target) == ["keep"]


def test_check_output_refuses_what_cannot_be_written(tmp_path):
    from hgp_ppl.files import check_output, check_output_dir

    folder = tmp_path / "folder"
    folder.mkdir()
    source = tmp_path / "in.amc"
    source.write_text("data")
    with pytest.raises(DataError, match=rf"^--out {folder}: is a directory \(expected a file name to write\)$"):
        check_output(folder, what="--out")
    with pytest.raises(DataError, match=rf"^--out {tmp_path}/nope/m.npz: directory {tmp_path}/nope does not exist$"):
        check_output(tmp_path / "nope" / "m.npz", what="--out")
    assert check_output(tmp_path / "new" / "deeper" / "r.json", make_parents=True) == tmp_path / "new/deeper/r.json"
    assert not (tmp_path / "new").exists()  # checked, not created
    with pytest.raises(DataError, match=r"in.amc is not a directory"):
        check_output(source / "r.json", make_parents=True)
    with pytest.raises(DataError, match=rf"is the same file as the input {source} \(write the output elsewhere\)"):
        check_output(source, inputs=[None, tmp_path / "absent", source])
    os.link(source, tmp_path / "hard.amc")
    with pytest.raises(DataError, match=r"is the same file as the input"):
        check_output(tmp_path / "hard.amc", inputs=[source])
    with pytest.raises(DataError, match=r"--plots .*in.amc: is not a directory"):
        check_output_dir(source, what="--plots")
    assert check_output_dir(tmp_path / "figs" / "a") == tmp_path / "figs" / "a"


def test_write_json_is_strict(tmp_path):
    from hgp_ppl.files import write_json

    path = tmp_path / "r.json"
    write_json(path, {"a": [1.0, 2.0]})
    assert json.loads(path.read_text()) == {"a": [1.0, 2.0]}
    with pytest.raises(DataError, match=r"r.json: not written: the result holds a non-finite number at "
                                        r"methods.x\[1\] \(inf\), and JSON has no NaN or infinity"):
        write_json(path, {"methods": {"x": [1.0, float("inf")]}})
    assert json.loads(path.read_text()) == {"a": [1.0, 2.0]}


# ---------------------------------------------------------------- train


def test_train_out_a_directory_fails_before_training_and_leaves_nothing(capsys, tmp_path, data_dir):
    """The issue's case: ``train --out results/`` trained, then left
    ``results/.tmp-PID`` and named it in the message."""
    results = tmp_path / "results"
    results.mkdir()
    line = run_bad(capsys, ["train", *TRAIN, "--out", str(results), "--iterations", "1", "--quiet",
                            "--data-dir", str(data_dir)], "train")
    assert line == f"hgp-ppl train: error: --out {results}: is a directory (expected a file name to write)"
    assert listing(results) == [] and listing(tmp_path) == ["results"]


def test_train_never_overwrites_its_input(capsys, tmp_path, data_dir):
    asf = tmp_path / "35.asf"
    shutil.copy(data_dir / "35" / "35.asf", asf)
    before = asf.read_bytes()
    line = run_bad(capsys, ["train", *TRAIN, "--skeleton", str(asf), "--out", str(asf), "--iterations", "1",
                            "--quiet", "--data-dir", str(data_dir)], "train")
    assert line == (f"hgp-ppl train: error: --out {asf}: is the same file as the input {asf} "
                    "(write the output elsewhere)")
    assert asf.read_bytes() == before


# ---------------------------------------------------------------- markers


@pytest.fixture
def trial_copy(tmp_path, data_dir):
    asf, amc = tmp_path / "35.asf", tmp_path / "35_01.amc"
    shutil.copy(data_dir / "35" / "35.asf", asf)
    shutil.copy(data_dir / "35" / "35_01.amc", amc)
    return asf, amc


@pytest.mark.parametrize("which", [0, 1])
def test_markers_never_overwrites_its_input(capsys, trial_copy, which):
    asf, amc = trial_copy
    target = trial_copy[which]
    before = target.read_bytes()
    line = run_bad(capsys, ["markers", "--asf", str(asf), "--amc", str(amc), "--frames", "1:5", "--out",
                            str(target)], "markers")
    assert line.endswith(f"--out {target}: is the same file as the input {target} (write the output elsewhere)")
    assert target.read_bytes() == before


def test_markers_out_a_directory_or_into_a_file_is_one_line(capsys, trial_copy, tmp_path):
    asf, amc = trial_copy
    base = ["markers", "--asf", str(asf), "--amc", str(amc), "--frames", "1:5"]
    assert run_bad(capsys, [*base, "--out", str(tmp_path)], "markers").endswith(
        f"--out {tmp_path}: is a directory (expected a file name to write)")
    assert run_bad(capsys, [*base, "--out", str(asf / "m.json")], "markers").endswith(
        f"{asf} is not a directory (expected an existing folder to write into)")
    out = tmp_path / "made" / "m.json"  # markers makes a missing folder, as before (test_cli.py)
    assert main([*base, "--out", str(out)]) == 0
    assert len(json.loads(out.read_text())["frames"]) == 4
    assert listing(out.parent) == ["m.json"]


# ---------------------------------------------------------------- estimate


class FakeEstimate:
    def __init__(self, value):
        self.value = value

    def to_json(self):
        v = self.value
        return {"sampler": "apf", "frames": [1, 5], "optimistic_error_mm": v, "weighted_error_mm": 1.0,
                "expected_error_mm": 1.0, "per_frame": {k: [v, 1.0] for k in ("optimistic_error_mm",
                                                                               "weighted_error_mm",
                                                                               "expected_error_mm")},
                "logdensity_evaluations": 8, "seconds": 0.1, "compile_seconds": 0.1, "parts": {}}


@pytest.fixture
def fake_estimation(monkeypatch, skel35, tmp_path):
    """``estimate`` without a trained model: HGPLVM.load gives a stand-in with
    the skeleton, and the estimation returns ``calls["result"]``."""
    from hgp_ppl import estimate as estimate_module
    from hgp_ppl.model import HGPLVM

    calls = {"result": FakeEstimate(np.nan), "n": 0}
    monkeypatch.setattr(HGPLVM, "load", classmethod(lambda cls, path, **kw: SimpleNamespace(skeleton=skel35)))

    def fake(*args, **kwargs):
        calls["n"] += 1
        return calls["result"]

    monkeypatch.setattr(estimate_module, "estimate", fake)
    # The command builds its sampler before estimating (to say how it spends the budget): a stand-in too.
    monkeypatch.setattr(estimate_module, "prepare", lambda m, sampler, **kw: (m, SimpleNamespace(name=sampler)))
    monkeypatch.setattr(estimate_module, "sampler_options", lambda *a, **kw: {})
    model = tmp_path / "m.npz"
    model.write_bytes(b"a model")
    return calls, model


def test_estimate_json_never_overwrites_the_model(capsys, fake_estimation, data_dir):
    calls, model = fake_estimation
    line = run_bad(capsys, ["estimate", "--model", str(model), "--test", "35_01:1:10:4", "--quiet", "--json",
                            str(model), "--data-dir", str(data_dir)], "estimate")
    assert line.endswith(f"--json {model}: is the same file as the input {model} (write the output elsewhere)")
    assert calls["n"] == 0 and model.read_bytes() == b"a model"


def test_estimate_json_a_directory_fails_before_estimating(capsys, fake_estimation, data_dir, tmp_path):
    calls, model = fake_estimation
    run_bad(capsys, ["estimate", "--model", str(model), "--test", "35_01:1:10:4", "--quiet", "--json",
                     str(tmp_path), "--data-dir", str(data_dir)], "estimate")
    assert calls["n"] == 0


def test_a_nan_result_is_an_error_not_invalid_json(capsys, fake_estimation, data_dir, tmp_path):
    calls, model = fake_estimation
    out = tmp_path / "r.json"
    code = main(["estimate", "--model", str(model), "--test", "35_01:1:10:4", "--quiet", "--json", str(out),
                 "--data-dir", str(data_dir)])
    _, err = capsys.readouterr()
    assert code == 2
    assert err.splitlines() == [(f"hgp-ppl estimate: error: {out}: not written: the result holds a non-finite "
                                 "number at optimistic_error_mm (nan), and JSON has no NaN or infinity")]
    assert not out.exists() and calls["n"] == 1
    calls["result"] = FakeEstimate(2.0)
    assert main(["estimate", "--model", str(model), "--test", "35_01:1:10:4", "--quiet", "--json", str(out),
                 "--data-dir", str(data_dir)]) == 0
    assert json.loads(out.read_text())["optimistic_error_mm"] == 2.0
    assert listing(tmp_path) == ["m.npz", "r.json"]


# ---------------------------------------------------------------- reproduce


@pytest.fixture
def fake_experiment(monkeypatch):
    """``reproduce novel-pose`` with a stand-in experiment returning ``calls["result"]``."""
    from hgp_ppl import experiments

    calls = {"n": 0, "result": {"protocol": {"train": ["a"], "test": "b"}, "methods": {"x": {"e": float("nan")}},
                                "plots": []}}

    def fake(**kwargs):
        calls["n"] += 1
        return calls["result"]

    monkeypatch.setitem(experiments.EXPERIMENTS, "novel-pose", (fake, "§5.1"))
    monkeypatch.setattr(experiments, "format_table", lambda result: "table")
    return calls


def test_reproduce_checks_its_outputs_before_running(capsys, fake_experiment, tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert run_bad(capsys, ["reproduce", "novel-pose", "--json", str(tmp_path)], "reproduce").endswith(
        f"--json {tmp_path}: is a directory (expected a file name to write)")
    assert run_bad(capsys, ["reproduce", "novel-pose", "--plots", str(afile)], "reproduce").endswith(
        f"--plots {afile}: is not a directory (expected a folder for the output files)")
    assert run_bad(capsys, ["reproduce", "novel-pose", "--json", str(afile / "r.json")], "reproduce").endswith(
        f"{afile} is not a directory (expected an existing folder to write into)")
    assert fake_experiment["n"] == 0
    fake_experiment["result"] = {"protocol": {"train": ["a"], "test": "b"}, "plots": []}
    out = tmp_path / "results" / "r.json"  # reproduce makes its results folder, as the docs run it
    assert main(["reproduce", "novel-pose", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["protocol"]["test"] == "b"


def test_reproduce_refuses_to_write_nan_as_json(capsys, fake_experiment, tmp_path):
    out = tmp_path / "r.json"
    code = main(["reproduce", "novel-pose", "--json", str(out)])
    _, err = capsys.readouterr()
    assert code == 2 and fake_experiment["n"] == 1
    assert err.splitlines() == [(f"hgp-ppl reproduce: error: {out}: not written: the result holds a non-finite "
                                 "number at methods.x.e (nan), and JSON has no NaN or infinity")]
    assert listing(tmp_path) == []


# ---------------------------------------------------------------- figures


def test_an_interrupted_figure_leaves_no_partial_image(tmp_path, monkeypatch):
    import matplotlib.figure

    from hgp_ppl import plots

    frames, errors = np.arange(5), {"hgplvm_apf": np.linspace(1.0, 2.0, 5)}
    good = tmp_path / "errors.png"
    plots.plot_errors_per_frame(good, frames, errors, title="t", ylabel="mm")
    assert good.read_bytes().startswith(b"\x89PNG") and listing(tmp_path) == ["errors.png"]

    def interrupted(self, fname, **kwargs):
        if isinstance(fname, (str, os.PathLike)):
            Path(fname).write_bytes(b"\x89PNG half")
        else:
            fname.write(b"\x89PNG half")
        raise KeyboardInterrupt

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", interrupted)
    before = good.read_bytes()
    with pytest.raises(KeyboardInterrupt):
        plots.plot_errors_per_frame(good, frames, errors, title="t", ylabel="mm")
    with pytest.raises(KeyboardInterrupt):
        plots.plot_errors_per_frame(tmp_path / "new.png", frames, errors, title="t", ylabel="mm")
    assert listing(tmp_path) == ["errors.png"] and good.read_bytes() == before
    assert plots._plt().get_fignums() == []  # closed all the same


# ---------------------------------------------------------------- the model cache


def test_the_model_cache_is_written_whole_and_a_damaged_entry_is_retrained(tmp_path, monkeypatch, capsys, data_dir):
    from hgp_ppl import gpdm, training
    from hgp_ppl.experiments.protocol import NOVEL_POSE, trained_models
    from hgp_ppl.gpdm import GPDMConfig
    from hgp_ppl.training import FitConfig

    # Train once; the retrainings below reuse the result (what is tested is the cache).
    for module, name in ((training, "fit"), (gpdm, "fit_gpdm")):
        real, memo = getattr(module, name), {}

        def once(trial_or_trials, *args, _real=real, _memo=memo, **kwargs):
            key = str([t.name for t in trial_or_trials] if isinstance(trial_or_trials, list) else trial_or_trials.name)
            if key not in _memo:
                _memo[key] = _real(trial_or_trials, *args, **kwargs)
            return _memo[key]

        monkeypatch.setattr(module, name, once)
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    kw = {"data_dir": data_dir, "progress": False, "fit_config": FitConfig(iterations=2),
          "gpdm_config": GPDMConfig(iterations=2)}
    folder = tmp_path / "cache" / "models"
    assert not trained_models(NOVEL_POSE, **kw).from_cache
    entries = listing(folder)
    assert len(entries) == 2 and all(e.endswith(".npz") for e in entries)  # no temporaries
    (folder / entries[0]).write_bytes(b"half a model")  # e.g. a copy cut short
    capsys.readouterr()
    again = trained_models(NOVEL_POSE, **kw)
    assert not again.from_cache
    assert "hgp-ppl: warning: ignoring a damaged cached model" in capsys.readouterr().err
    assert listing(folder) == entries
    assert trained_models(NOVEL_POSE, **kw).from_cache
    # A cache that cannot be written costs a warning, not the result.
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache" / "models" / entries[0]))
    third = trained_models(NOVEL_POSE, **kw)
    assert not third.from_cache and third.hgplvm is not None
    assert "hgp-ppl: warning: could not cache the trained models" in capsys.readouterr().err
