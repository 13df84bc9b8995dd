"""The ``hgp-ppl`` command line, run in-process through ``main``."""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from hgp_ppl import DataError, __version__, cli, load_trial
from hgp_ppl.cli import main
from hgp_ppl.cli_util import add_data_dir, trial_spec_arg
from hgp_ppl.kinematics import MARKER_NAMES, build_markers, markers


def direct_markers(trial) -> np.ndarray:
    """Markers computed with hgp_ppl.kinematics.markers, frame by frame."""
    kin = build_markers(trial.skeleton)
    f = jax.jit(markers)
    return np.stack([np.asarray(f(kin, c, r)) for c, r in zip(trial.channels, trial.root)])


@pytest.fixture
def files35(data_dir):
    return ["--asf", str(data_dir / "35" / "35.asf"), "--amc", str(data_dir / "35" / "35_01.amc")]


@pytest.fixture
def files86(data_dir):
    return ["--asf", str(data_dir / "86" / "86.asf"), "--amc", str(data_dir / "86" / "86_07.amc")]


def run_ok(capsys, argv):
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


def run_bad(capsys, argv) -> str:
    """Run expecting bad input: status 2, nothing on stdout, one line on stderr."""
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("hgp-ppl") and ": error: " in lines[0]
    assert "Traceback" not in err
    return lines[0]


# ---------------------------------------------------------------- markers, good input


def test_markers_json(capsys, data_dir, files35):
    doc = json.loads(run_ok(capsys, ["markers", *files35, "--frames", "1:20:4"]))
    assert list(doc) == ["markers", "frames", "positions_mm", "skeleton"]
    assert doc["markers"] == list(MARKER_NAMES)
    assert doc["frames"] == [1, 5, 9, 13, 17]
    assert doc["skeleton"] == str(data_dir / "35" / "35.asf")
    got = np.asarray(doc["positions_mm"])
    assert got.shape == (5, 15, 3)
    want = direct_markers(load_trial("35_01", range(1, 20, 4), data_dir=data_dir))
    np.testing.assert_allclose(got, want, atol=1e-3)
    # Rendered as recorded: the root translation is in there (35_01 starts ~1.2 m off the origin).
    assert abs(got[0, 0, 2]) > 1000


def test_markers_csv(capsys, data_dir, files35):
    out = run_ok(capsys, ["markers", *files35, "--frames", "1:20:4", "--format", "csv"])
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["frame", "marker", "x_mm", "y_mm", "z_mm"]
    body = rows[1:]
    assert len(body) == 5 * 15
    assert [int(r[0]) for r in body[::15]] == [1, 5, 9, 13, 17]
    assert [r[1] for r in body[:15]] == list(MARKER_NAMES)
    got = np.asarray([[float(v) for v in r[2:]] for r in body]).reshape(5, 15, 3)
    want = direct_markers(load_trial("35_01", range(1, 20, 4), data_dir=data_dir))
    np.testing.assert_allclose(got, want, atol=1e-3)


def test_markers_all_frames_and_out_file(capsys, tmp_path, data_dir, files86):
    out_file = tmp_path / "m.json"
    assert run_ok(capsys, ["markers", *files86, "--out", str(out_file)]) == ""
    doc = json.loads(out_file.read_text())
    assert doc["frames"] == list(range(2020, 2297, 4))
    assert np.asarray(doc["positions_mm"]).shape == (70, 15, 3)


@pytest.mark.parametrize("how", ["id", "path"])
def test_markers_on_other_skeleton(capsys, data_dir, files86, how):
    skel = "35" if how == "id" else str(data_dir / "35" / "35.asf")
    argv = ["markers", *files86, "--frames", "2052:2212:4", "--skeleton", skel, "--data-dir", str(data_dir)]
    doc = json.loads(run_ok(capsys, argv))
    assert doc["frames"] == list(range(2052, 2212, 4))
    assert Path(doc["skeleton"]) == data_dir / "35" / "35.asf"
    got = np.asarray(doc["positions_mm"])
    want = direct_markers(load_trial("86_07", range(2052, 2212, 4), skeleton="35", data_dir=data_dir))
    np.testing.assert_allclose(got, want, atol=1e-3)
    own = direct_markers(load_trial("86_07", range(2052, 2212, 4), data_dir=data_dir))
    assert np.abs(own - got).max() > 1.0


def test_version_and_help(capsys):
    assert run_ok(capsys, ["--version"]).strip() == f"hgp-ppl {__version__}"
    assert "--frames" in run_ok(capsys, ["markers", "--help"])
    assert "markers" in run_ok(capsys, ["--help"])


# ---------------------------------------------------------------- markers, bad input


def test_malformed_amc(capsys, tmp_path, data_dir):
    lines = (data_dir / "35" / "35_01.amc").read_text(encoding="latin-1").splitlines()[:40]
    assert lines[4].startswith("root")
    lines[4] = "root 4.40047 17.8934 oops -0.943965 -8.37963 -7.42612"
    bad = tmp_path / "bad.amc"
    bad.write_text("\n".join(lines) + "\n")
    out_file = tmp_path / "never.json"
    msg = run_bad(capsys, ["markers", "--asf", str(data_dir / "35" / "35.asf"), "--amc", str(bad),
                           "--out", str(out_file)])
    assert f"{bad}:5:" in msg and "oops" in msg
    assert not out_file.exists()


def test_missing_files(capsys, tmp_path, data_dir, files35):
    msg = run_bad(capsys, ["markers", "--asf", str(data_dir / "35" / "35.asf"), "--amc", str(tmp_path / "no.amc")])
    assert "no.amc" in msg
    msg = run_bad(capsys, ["markers", "--asf", str(tmp_path / "no.asf"), "--amc", files35[3]])
    assert "no.asf" in msg
    msg = run_bad(capsys, ["markers", *files35, "--skeleton", str(tmp_path / "other.asf")])
    assert "other.asf" in msg
    msg = run_bad(capsys, ["markers", *files35, "--data-dir", str(tmp_path / "nowhere")])
    assert "nowhere" in msg
    (tmp_path / "afile").write_text("")  # a file where the output's folder should be
    msg = run_bad(capsys, ["markers", *files35, "--frames", "1:3", "--out", str(tmp_path / "afile" / "x.json")])
    assert "afile" in msg
    # A missing output folder is created.
    assert main(["markers", *files35, "--frames", "1:3", "--out", str(tmp_path / "new" / "x.json")]) == 0
    assert (tmp_path / "new" / "x.json").is_file()


def test_unknown_subject_offline(capsys, tmp_path, monkeypatch, files35):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("HGP_PPL_CMU_URL", f"http://127.0.0.1:{port}")
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    msg = run_bad(capsys, ["markers", *files35, "--skeleton", "12345", "--data-dir", str(tmp_path)])
    assert "12345.asf" in msg and "offline" in msg


@pytest.mark.parametrize("frames", ["1:x", "20:1", "1:20:0", "5", "a:b:c"])
def test_bad_frames(capsys, files35, frames):
    msg = run_bad(capsys, ["markers", *files35, "--frames", frames])
    assert "--frames" in msg and repr(frames) in msg


def test_frame_not_in_file(capsys, files86):
    msg = run_bad(capsys, ["markers", *files86, "--frames", "2020:2030"])
    assert "86_07.amc" in msg and "2021" in msg


def test_usage_errors(capsys, files35):
    assert "--amc" in run_bad(capsys, ["markers", "--asf", files35[1]])
    assert "COMMAND" in run_bad(capsys, [])
    assert "bogus" in run_bad(capsys, ["bogus"])
    assert "json" in run_bad(capsys, ["markers", *files35, "--format", "xml"])


# ---------------------------------------------------------------- adding a subcommand


def test_a_new_subcommand_is_one_table_row(capsys, monkeypatch, data_dir):
    def configure(p):
        p.add_argument("trial", type=trial_spec_arg)
        add_data_dir(p)

    def run(args):
        trial = load_trial(*args.trial, data_dir=args.data_dir)
        print(len(trial))
        if len(trial) > 50:
            raise DataError("too many frames")

    monkeypatch.setitem(cli.COMMANDS, "count", cli.Command("count frames", configure, run))
    assert run_ok(capsys, ["count", "86_07:2052:2212:4", "--data-dir", str(data_dir)]).strip() == "40"
    code = main(["count", "86_07", "--data-dir", str(data_dir)])
    _, err = capsys.readouterr()
    assert code == 2 and err.strip() == "hgp-ppl count: error: too many frames"
    assert "trial spec" in run_bad(capsys, ["count", "86_07:1:x"])


# ---------------------------------------------------------------- as installed


def test_console_script_and_module(data_dir):
    script = Path(sys.executable).with_name("hgp-ppl")
    exe = str(script) if script.exists() else shutil.which("hgp-ppl")
    assert exe, "console script hgp-ppl not installed (pip install -e .)"
    done = subprocess.run([exe, "--version"], check=False, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == f"hgp-ppl {__version__}"

    base = [sys.executable, "-m", "hgp_ppl", "markers", "--asf", str(data_dir / "35" / "35.asf"),
            "--amc", str(data_dir / "35" / "35_01.amc")]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    done = subprocess.run([*base, "--frames", "1:3", "--format", "csv"], check=False, capture_output=True,
                          text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.splitlines()) == 1 + 2 * 15
    done = subprocess.run([*base, "--frames", "1:x"], check=False, capture_output=True, text=True,
                          timeout=120, env=env)
    assert done.returncode == 2 and done.stdout == ""
    assert len(done.stderr.splitlines()) == 1 and "Traceback" not in done.stderr
