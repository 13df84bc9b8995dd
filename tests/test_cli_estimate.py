"""`hgp-ppl estimate` end to end on a saved model."""

import json

import pytest

from hgp_ppl import cli


@pytest.fixture(scope="module")
def model_file(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("m") / "model.npz"
    model.save(path)
    return path


def test_estimate_apf_json(model_file, tmp_path, capsys):
    out = tmp_path / "e.json"
    rc = cli.main(["estimate", "--model", str(model_file), "--test", "35_01:1:100:12", "--particles", "30",
                   "--layers", "4", "--json", str(out), "--quiet"])
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["sampler"] == "apf" and r["frames"] == list(range(1, 100, 12))
    assert r["logdensity_evaluations"] == 9 * 30 * 4
    for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
        assert len(r["per_frame"][key]) == 9
        assert r[key] == pytest.approx(sum(r["per_frame"][key]) / 9, rel=1e-5)
    assert r["optimistic_error_mm"] <= r["weighted_error_mm"] + 1e-6
    assert 20 < r["optimistic_error_mm"] < 150
    assert "mean optimistic" in capsys.readouterr().out


def test_estimate_missing_markers_and_bad_input(model_file, capsys):
    rc = cli.main(["estimate", "--model", str(model_file), "--test", "35_01:1:30:12", "--particles", "20",
                   "--layers", "3", "--missing", "rshoulder,relbow,rwrist", "--quiet"])
    assert rc == 0
    capsys.readouterr()
    for argv in (["--missing", "elbow"], ["--sampler", "nope"], ["--test", "35_01:1:9999:4"], ["--particles", "1"]):
        rc = cli.main(["estimate", "--model", str(model_file), "--test", "35_01:1:30:12", "--quiet", *argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, argv
    assert cli.main(["estimate", "--model", "/nonexistent.npz", "--test", "35_01:1:30:12"]) == 2



def test_estimate_renders_the_test_trial_on_the_models_skeleton(model, data_dir, tmp_path, monkeypatch, capsys):
    """Without --skeleton the test trial is rendered on the skeleton saved in the
    model file: here subject 86's, in a data folder (offline) that has no subject 35."""
    import socket

    from hgp_ppl import estimate as estimate_module
    from hgp_ppl import load_skeleton
    from hgp_ppl.model import HGPLVM

    only86 = tmp_path / "data" / "86"
    only86.mkdir(parents=True)
    for name in ("86.asf", "86_07.amc"):
        (only86 / name).symlink_to(data_dir / "86" / name)
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    monkeypatch.setenv("HGP_PPL_CMU_URL", f"http://127.0.0.1:{port}")  # nothing listens: no download
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    path = tmp_path / "model86.npz"
    HGPLVM(model.trained, load_skeleton("86", data_dir=data_dir)).save(path)
    seen = []
    real = estimate_module.estimate

    def spy(m, trial, **kw):
        seen.append(trial)
        return real(m, trial, **kw)

    monkeypatch.setattr(estimate_module, "estimate", spy)
    argv = ["estimate", "--model", str(path), "--test", "86_07:2052:2100:24", "--particles", "10",
            "--layers", "2", "--quiet", "--data-dir", str(tmp_path / "data")]
    assert cli.main(argv) == 0, capsys.readouterr().err
    assert seen[0].skeleton == HGPLVM.load(path).skeleton and seen[0].frame_numbers.tolist() == [2052, 2076]
    # --skeleton still overrides: 35 is looked up, and is not there.
    assert cli.main([*argv, "--skeleton", "35"]) == 2
    assert "35.asf" in capsys.readouterr().err and len(seen) == 1


def test_a_second_run_loads_the_kept_search_and_answers_the_same(model_file, tmp_path):
    from samplers import sharding

    def run(cache, name):
        out = tmp_path / name
        assert cli.main(["--compilation-cache", str(cache), "estimate", "--model", str(model_file), "--test",
                         "35_01:1:100:12", "--particles", "30", "--layers", "4", "--json", str(out), "--quiet"]) == 0
        r = json.loads(out.read_text())
        return {k: v for k, v in r.items() if k not in ("seconds", "compile_seconds")}

    cache = tmp_path / "cache"
    first = run(cache, "first.json")
    kept = sorted((cache / "exported").glob("samplers.apf-*.jax-export"))
    assert len(kept) == 1  # the traced search, kept beside the compiled programs
    sharding._LOADED.clear()  # as in a new process: the program comes from the file
    assert run(cache, "second.json") == first  # the same program: the same answer, bit for bit
    # No cache at all: the search compiled from a plain jit, which XLA may fuse
    # and round differently (bit-for-bit at the CLI's flags, last bits at the suite's).
    off = run("off", "off.json")
    assert off["frames"] == first["frames"] and off["logdensity_evaluations"] == first["logdensity_evaluations"]
    for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
        assert off["per_frame"][key] == pytest.approx(first["per_frame"][key], rel=1e-4)
    assert sorted((cache / "exported").glob("*.jax-export")) == kept
    assert sharding._EXPORT_FOLDER is None  # the command's setting does not outlive it
