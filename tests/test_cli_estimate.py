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
    for argv in (["--missing", "elbow"], ["--sampler", "nuts"], ["--test", "35_01:1:9999:4"], ["--particles", "1"]):
        rc = cli.main(["estimate", "--model", str(model_file), "--test", "35_01:1:30:12", "--quiet", *argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, argv
    assert cli.main(["estimate", "--model", "/nonexistent.npz", "--test", "35_01:1:30:12"]) == 2
