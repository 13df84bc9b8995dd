"""A table of hostile command lines: each must exit with status 2, print one line
on stderr (``hgp-ppl CMD: error: ...``) and no traceback, and leave no file
behind but the outputs it was asked for (here: none, since every probe fails).

The probes run in-process through ``hgp_ppl.cli.main`` (a traceback would be an
exception escaping it), in a scratch working directory with a scratch cache.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from hgp_ppl import cli

TEST = "35_01:1:20:4"


@pytest.fixture(scope="module")
def files(tmp_path_factory, model):
    """A good model file, bad ones made from it, a plain file and a folder."""
    d = tmp_path_factory.mktemp("inputs")
    good = d / "good.npz"
    model.save(good)
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}

    def variant(name, **changes):
        a = dict(arrays)
        for k, v in changes.items():
            if v is None:
                a.pop(k)
            else:
                a[k] = v
        np.savez(d / name, **a)
        return d / name

    nan_kernel = arrays["kernels/head"].copy()
    nan_kernel[0] = np.nan
    channels = arrays["leaf_channels/head"].copy()
    channels[0] = 999
    out = {
        "good": good,
        "nan_kernel": variant("nan_kernel.npz", **{"kernels/head": nan_kernel}),
        "bad_channels": variant("bad_channels.npz", **{"leaf_channels/head": channels}),
        "no_meta": variant("no_meta.npz", **{"meta.json": None}),
        "folder": d / "a_folder",
        "text": d / "notes.txt",
    }
    (d / "truncated.npz").write_bytes(good.read_bytes()[:300])
    out["truncated"] = d / "truncated.npz"
    out["folder"].mkdir()
    out["text"].write_text("not a model\n")
    return out


def probes(f):
    """(name, argv, environment changes) — every one is bad input."""
    m = str(f["good"])
    est = ["estimate", "--model", m, "--test", TEST, "--quiet"]
    return [
        # malformed specs
        ("reversed frames", ["estimate", "--model", m, "--test", "35_01:20:1"], {}),
        ("non-numeric frames", ["estimate", "--model", m, "--test", "35_01:a:b"], {}),
        ("bad trial id", ["estimate", "--model", m, "--test", "35-01:1:20"], {}),
        ("frame not in file", ["estimate", "--model", m, "--test", "35_01:1000:1010"], {}),
        ("train spec too short", ["train", "--train", "86_07:2052:2056:4", "--out", "m.npz"], {}),
        # bad numbers
        ("zero particles", [*est, "--particles", "0"], {}),
        ("zero layers", [*est, "--layers", "0"], {}),
        ("a billion particles", [*est, "--particles", "1000000000"], {}),
        ("smc budget below one stage", [*est, "--sampler", "smc", "--particles", "100", "--layers", "5"], {}),
        ("unknown sampler", [*est, "--sampler", "nope"], {}),
        ("unknown marker", [*est, "--missing", "elbow"], {}),
        ("negative training seed", ["train", "--train", "86_07:2052:2212:4", "--out", "m.npz", "--seed", "-1"],
         {}),
        ("huge training seed", ["train", "--train", "86_07:2052:2212:4", "--out", "m.npz",
                                "--seed", "1180591620717411303424"], {}),
        ("zero iterations", ["train", "--train", "86_07:2052:2212:4", "--out", "m.npz", "--iterations", "0"], {}),
        ("zero seeds", ["reproduce", "novel-pose", "--seeds", "0"], {}),
        ("zero training seeds", ["reproduce", "novel-pose", "--training-seeds", "0"], {}),
        # bad paths
        ("missing model", ["estimate", "--model", "nope.npz", "--test", TEST], {}),
        ("model is a folder", ["estimate", "--model", str(f["folder"]), "--test", TEST], {}),
        ("model is text", ["estimate", "--model", str(f["text"]), "--test", TEST], {}),
        ("json into a folder", [*est, "--json", str(f["folder"])], {}),
        ("json into a missing folder", [*est, "--json", "missing/dir/out.json"], {}),
        ("train out is a folder", ["train", "--train", "86_07:2052:2212:4", "--out", str(f["folder"])], {}),
        ("json overwrites the model", ["estimate", "--model", m, "--test", TEST, "--json", m], {}),
        ("missing asf", ["markers", "--asf", "nope.asf", "--amc", "nope.amc"], {}),
        # bad model files
        ("NaN kernel parameter", ["estimate", "--model", str(f["nan_kernel"]), "--test", TEST], {}),
        ("leaf channel out of range", ["estimate", "--model", str(f["bad_channels"]), "--test", TEST], {}),
        ("no meta.json", ["estimate", "--model", str(f["no_meta"]), "--test", TEST], {}),
        ("truncated model", ["estimate", "--model", str(f["truncated"]), "--test", TEST], {}),
        # bad environment variables
        ("data dir missing", ["estimate", "--model", m, "--test", TEST], {"HGP_PPL_DATA_DIR": "/no/such/dir"}),
        ("data dir is a file", ["estimate", "--model", m, "--test", TEST], {"HGP_PPL_DATA_DIR": str(f["text"])}),
        ("timeout not a number", ["estimate", "--model", m, "--test", "02_01:1:5"],
         {"HGP_PPL_TIMEOUT_S": "abc"}),
    ]


def snapshot(*roots: Path) -> dict:
    out = {}
    for root in roots:
        for p in root.rglob("*"):
            out[p] = p.stat().st_mtime_ns if p.is_file() else None
    return out


def test_every_probe_is_one_line_exit_2_and_leaves_nothing(files, data_dir, tmp_path, monkeypatch, capsys):
    work, cache = tmp_path / "work", tmp_path / "cache"
    work.mkdir()
    cache.mkdir()
    monkeypatch.chdir(work)
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(cache))
    monkeypatch.setenv("HGP_PPL_CMU_URL", "http://127.0.0.1:9")  # nothing is downloaded from anywhere
    inputs = files["good"].parent
    failures = []
    for name, argv, env in probes(files):
        monkeypatch.setenv("HGP_PPL_DATA_DIR", str(data_dir))
        for k, v in env.items():
            monkeypatch.setenv(k, v)
        before = snapshot(work, cache, inputs)
        try:
            code = cli.main(argv)
        except BaseException as err:  # noqa: BLE001 - a probe must not raise at all
            failures.append(f"{name}: raised {type(err).__name__}: {err}")
            continue
        captured = capsys.readouterr()
        err_lines = [line for line in captured.err.splitlines() if line.strip()]
        after = snapshot(work, cache, inputs)
        if code != 2:
            failures.append(f"{name}: exit {code}, stderr {captured.err!r}")
        elif len(err_lines) != 1 or "error:" not in err_lines[0] or "Traceback" in captured.err:
            failures.append(f"{name}: stderr is not one error line: {captured.err!r}")
        elif after != before:
            changed = sorted(str(p) for p in set(after) ^ set(before)) + sorted(
                str(p) for p in after if p in before and after[p] != before[p])
            failures.append(f"{name}: files changed: {changed}")
    assert not failures, "\n".join(failures)


def test_json_outputs_refuse_nan(files, data_dir, tmp_path, monkeypatch, capsys):
    """A model with a NaN is refused on load, so no JSON file ever holds NaN."""
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(data_dir))
    out = tmp_path / "out.json"
    code = cli.main(["estimate", "--model", str(files["nan_kernel"]), "--test", TEST, "--json", str(out), "--quiet"])
    assert code == 2 and not out.exists()
    assert "nan_kernel.npz" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == []  # no temp file either
