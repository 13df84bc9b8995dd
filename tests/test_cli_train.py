"""``hgp-ppl train`` end to end, run in-process through ``hgp_ppl.cli.main``."""

from __future__ import annotations

import contextlib
import io
import json
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from hgp_ppl.cli import main
from hgp_ppl.io import load_model
from hgp_ppl.model import HGPLVM

TRAIN = ["--train", "86_07:2052:2212:4", "--train", "91_26:1288:1448:4"]
REC = re.compile(r"^training reconstruction error: ([0-9.]+) mm mean, ([0-9.]+) mm max$", re.MULTILINE)
OBJ = re.compile(r"^final objective: (\S+) after (\d+) iterations", re.MULTILINE)


class Run(NamedTuple):
    code: int
    out: str
    err: str
    path: Path
    json: Path


@pytest.fixture(scope="module")
def trained_run(data_dir, tmp_path_factory) -> Run:
    """One 30-iteration training run for the module, with --json."""
    folder = tmp_path_factory.mktemp("train")
    path, stats = folder / "model.npz", folder / "fit.json"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["train", *TRAIN, "--out", str(path), "--iterations", "30", "--quiet",
                     "--data-dir", str(data_dir), "--json", str(stats)])
    return Run(code, out.getvalue(), err.getvalue(), path, stats)


def test_train_writes_a_loadable_model(trained_run):
    run = trained_run
    assert run.code == 0, run.err
    assert "Traceback" not in run.err and "training H-GPLVM" not in run.err  # --quiet: no progress bar
    model = HGPLVM.load(run.path)
    assert model.activities == ("86_07", "91_26")
    assert model.trained.poses.shape == (80, 50)
    t, _ = model.training_position(3)
    assert model.decode(t).shape == (50,)
    assert np.all(np.isfinite(np.asarray(model.markers(model.decode(t)))))
    _, _, extra = load_model(run.path)
    assert extra == {"train": ["86_07:2052:2212:4", "91_26:1288:1448:4"]}


def test_train_prints_what_it_did(trained_run):
    out, path = trained_run.out, trained_run.path
    lines = out.splitlines()
    assert lines[0] == "trained on 86_07:2052:2212:4, 91_26:1288:1448:4 (80 frames, 2 roots)"
    assert lines[-1] == f"model written to {path}"
    m = OBJ.search(out)
    assert m, out
    trained, _, _ = load_model(path)
    assert int(m.group(2)) == len(trained.objective) - 1 == 30
    assert float(m.group(1)) == pytest.approx(trained.objective[-1], rel=1e-5)
    assert trained.objective[-1] < trained.objective[0]


def test_reconstruction_error_line_parses_and_is_small(trained_run):
    out, path = trained_run.out, trained_run.path
    m = REC.search(out)
    assert m, out
    mean, worst = float(m.group(1)), float(m.group(2))
    assert 0.0 < mean <= worst
    assert mean < 50.0
    # The printed figure is the model's own measure.
    err_mm = np.asarray(HGPLVM.load(path).reconstruction_error_mm())
    assert mean == pytest.approx(err_mm.mean(), abs=0.01)


def test_train_json_says_how_the_fit_went(trained_run):
    assert trained_run.code == 0, trained_run.err
    stats = json.loads(trained_run.json.read_text())
    assert set(stats) == {"iterations", "objective", "fit_seconds", "compile_seconds", "converged"}
    assert type(stats["iterations"]) is int and type(stats["converged"]) is bool
    assert all(type(stats[k]) is float for k in ("objective", "fit_seconds", "compile_seconds"))
    assert stats["fit_seconds"] > 0 and stats["compile_seconds"] >= 0
    trained, _, _ = load_model(trained_run.path)  # what was saved agrees
    assert stats["iterations"] == len(trained.objective) - 1 == 30
    assert stats["objective"] == pytest.approx(trained.objective[-1], rel=1e-12)
    assert stats["converged"] == bool(trained.converged)
    m = OBJ.search(trained_run.out)
    assert int(m.group(2)) == stats["iterations"]


def test_train_json_without_fit_stats_falls_back_on_the_objective_trace():
    from types import SimpleNamespace

    from hgp_ppl.cli import fit_stats_json

    trained = SimpleNamespace(stats=None, objective=np.array([3.0, 2.0, 1.5]), converged=np.bool_(True))
    assert fit_stats_json(trained, 2.5) == {"iterations": 2, "objective": 1.5, "fit_seconds": 2.5,
                                            "compile_seconds": 0.0, "converged": True}


def test_train_json_is_checked_before_training(capsys, tmp_path, data_dir):
    base = ["train", *TRAIN, "--iterations", "1", "--quiet", "--data-dir", str(data_dir)]
    model = tmp_path / "m.npz"
    assert "--json" in run_bad(capsys, [*base, "--out", str(model), "--json", str(tmp_path / "no" / "f.json")])
    assert "same file" in run_bad(capsys, [*base, "--out", str(model), "--json", str(model)])
    assert "--json" in run_bad(capsys, [*base, "--out", str(model), "--json", str(tmp_path)])
    assert not model.exists()


def run_bad(capsys, argv) -> str:
    """Expect bad input: status 2, nothing on stdout, one line on stderr, no traceback."""
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hgp-ppl train: error: ")
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("spec, message", [
    # frames the excerpt lacks
    ("86_07:2053:2212:4", r"86_07\.amc: frame number\(s\) 2053, 2057.* not in the file"),
    ("86_07:1:2100:4", r"frame number\(s\) 1, 5, 9"),
    ("86_07:2212:2052:4", r"START < STOP"),  # STOP < START
    ("86_07:2052:2052:4", r"START < STOP"),  # empty window
    ("91_no_such_walk:1:10:1", r"91_no_such_walk\.amc not found"),  # unknown trial, not a CMU id
    ("35_99:1:10:1", r"cannot download .*35_99\.amc"),  # unknown CMU trial, download refused
    ("99_01:1:10:1", r"cannot download .*99/99\.asf"),  # unknown subject
    ("nosuch", r"trial id 'nosuch'"),
    ("86_07:2052:2060:4", r"has 2 frames; need at least 3"),
])
def test_bad_training_specs_exit_2_with_one_line(capsys, monkeypatch, tmp_path, data_dir, spec, message):
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("HGP_PPL_CMU_URL", "http://127.0.0.1:9")  # nothing listens: no real download
    out = tmp_path / "model.npz"
    line = run_bad(capsys, ["train", "--train", spec, "--train", "91_26:1288:1448:4", "--out", str(out),
                            "--iterations", "2", "--quiet", "--data-dir", str(data_dir)])
    assert re.search(message, line), line
    assert not out.exists()


def test_bad_options_exit_2(capsys, tmp_path, data_dir):
    base = ["train", *TRAIN, "--quiet", "--data-dir", str(data_dir)]
    assert "--iterations must be at least 1" in run_bad(capsys, [*base, "--out", str(tmp_path / "m.npz"),
                                                                 "--iterations", "0"])
    assert "--out" in run_bad(capsys, ["train", *TRAIN])  # --out is required
    assert "--train" in run_bad(capsys, ["train", "--out", str(tmp_path / "m.npz")])
    assert "no such skeleton file" in run_bad(capsys, [*base, "--out", str(tmp_path / "m.npz"),
                                                       "--skeleton", str(tmp_path / "none.asf")])


def test_unwritable_output_exits_2(capsys, tmp_path, data_dir):
    out = tmp_path / "missing-dir" / "model.npz"
    line = run_bad(capsys, ["train", *TRAIN, "--out", str(out), "--iterations", "1", "--quiet",
                            "--data-dir", str(data_dir)])
    assert "missing-dir" in line
    assert not out.parent.exists()
