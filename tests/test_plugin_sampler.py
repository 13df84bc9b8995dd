"""The "write your own sampler" tutorial (docs/tutorial-write-your-own-sampler.md): its plug-in package
``tests/plugins/hgp_ppl_rwm`` installs with pip, registers through the ``hgp_ppl.samplers`` entry point,
runs under ``hgp-ppl estimate``, agrees with a closed-form posterior, and is the code the page shows."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = ROOT / "tests" / "plugins" / "hgp_ppl_rwm"
SOURCE = PLUGIN / "hgp_ppl_rwm" / "rwm.py"
DOC = ROOT / "docs" / "tutorial-write-your-own-sampler.md"
MAX_LINES = 60  # the tutorial's promise: the sampler module in at most 60 non-blank lines, docstrings included


def _pip_install(*flags):
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", *flags, "-e", str(PLUGIN)]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def plugin(monkeypatch_module):
    """The plug-in installed (editable) into this interpreter's environment, and imported here."""
    if importlib.util.find_spec("pip") is None:
        pytest.skip(f"pip is not available to {sys.executable}: cannot install the plug-in package")
    done = _pip_install("--no-build-isolation")
    if done.returncode != 0 and "bdist_wheel" in done.stderr:
        # setuptools < 70.1 without the 'wheel' package (a fresh Python 3.11 venv) cannot build an
        # editable wheel offline; let pip fetch the build requirements the plug-in declares.
        done = _pip_install()
    assert done.returncode == 0, f"pip install -e {PLUGIN} failed:\n{done.stdout}\n{done.stderr}"
    # This process read its .pth files at start-up: put the package on its path by hand.
    monkeypatch_module.syspath_prepend(str(PLUGIN))
    importlib.invalidate_caches()
    return importlib.import_module("hgp_ppl_rwm")


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


@pytest.fixture(scope="module")
def small_model_file(train_trials, tmp_path_factory):
    from hgp_ppl.model import HGPLVM
    from hgp_ppl.training import FitConfig, fit

    trained = fit(train_trials, config=FitConfig(iterations=30), progress=False)
    path = tmp_path_factory.mktemp("rwm") / "model.npz"
    HGPLVM(trained, train_trials[0].skeleton).save(path)
    return path


def test_the_entry_point_finds_the_plugin(plugin):
    from samplers import base

    base.unregister("rwm")
    assert "rwm" in base.available()
    assert base.get("rwm") is plugin.make


def test_hgp_ppl_estimate_runs_the_plugin(plugin, small_model_file, data_dir, tmp_path):
    from hgp_ppl.model import HGPLVM

    out = tmp_path / "out.json"
    script = Path(sys.executable).with_name("hgp-ppl")
    env = {**os.environ, "HGP_PPL_DATA_DIR": str(data_dir)}
    done = subprocess.run([str(script), "estimate", "--model", str(small_model_file), "--test", "35_01:1:60:4",
                           "--sampler", "rwm", "--json", str(out)], check=False, capture_output=True, text=True,
                          env=env, timeout=900)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "rwm: 15 frames" in done.stdout
    r = json.loads(out.read_text())
    assert r["sampler"] == "rwm" and r["frames"] == list(range(1, 60, 4))
    for key in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm"):
        assert np.isfinite(r[key]) and r[key] > 0, key
    # What budget_options promised for the CLI's default budget (100 particles × 10 layers per frame).
    model = HGPLVM.load(small_model_file)
    opts = plugin.budget_options(model, particles=100, layers=10)
    per_frame = opts["num_chains"] * model.num_components * (opts["num_steps"] + 1)
    assert r["logdensity_evaluations"] == 15 * per_frame
    assert per_frame <= 100 * 10


def test_budget_options_fit_the_budget(plugin):
    from toy_models import ToyModel, TwoRootToy

    for target, particles, layers in ((ToyModel(), 100, 10), (TwoRootToy(), 100, 10), (TwoRootToy(), 30, 4),
                                      (TwoRootToy(), 7, 3), (ToyModel(), None, None)):
        opts = plugin.budget_options(target, particles=particles, layers=layers)
        spent = opts["num_chains"] * getattr(target, "num_components", 1) * (opts["num_steps"] + 1)
        assert opts["num_steps"] >= 1 and spent <= (particles or 100) * (layers or 10), (particles, layers)


def test_rwm_matches_the_gaussian_toys_posterior_mean(plugin):
    """Independent chains, each run long enough to forget its prior draw: their final states are
    draws from the posterior, whose mean is known in closed form."""
    from toy_models import ToyModel, toy_observation

    toy, point = ToyModel(), np.array([1.0, -0.5])
    chains, steps = 400, 150
    s = plugin.make(toy, num_chains=chains, num_steps=steps, step_size=0.8)
    r = s.run(jax.random.PRNGKey(0), toy_observation(point))
    mean, cov = toy.posterior_moments(point)
    x = np.asarray(r.particles)
    assert x.shape == (chains, 2) and np.asarray(r.poses).shape == (chains, 2)
    se = np.sqrt(np.diag(cov) / chains)
    assert np.all(np.abs(x.mean(0) - mean) < 4 * se), (x.mean(0), mean, se)
    assert np.allclose(x.var(0), np.diag(cov), rtol=0.3)
    assert int(r.logdensity_evaluations) == chains * (steps + 1)
    np.testing.assert_allclose(np.asarray(r.weights), 1 / chains, rtol=1e-6)
    assert np.all(np.asarray(r.components) == 0)
    assert 0.2 < float(np.mean(r.info["acceptance"])) < 0.8
    # The same key gives the same answer; run_frames with one key per frame gives run's answer.
    again = s.run(jax.random.PRNGKey(0), toy_observation(point))
    np.testing.assert_array_equal(np.asarray(again.particles), x)
    obs = jax.tree.map(lambda v: v[None], toy_observation(point))
    frames = s.run_frames(jax.random.PRNGKey(0)[None], obs)
    np.testing.assert_allclose(np.asarray(frames.particles)[0], x, rtol=1e-6)


def test_rwm_keeps_one_chain_group_per_component(plugin):
    from toy_models import TwoRootToy, toy_observation

    s = plugin.make(TwoRootToy(), num_chains=8, num_steps=5, step_size=0.3)
    r = s.run(jax.random.PRNGKey(1), toy_observation([0.0, 0.0]))
    assert np.asarray(r.components).tolist() == [0] * 8 + [1] * 8
    assert int(r.logdensity_evaluations) == 16 * 6
    state = s.init(jax.random.PRNGKey(2), toy_observation([0.0, 0.0]))
    state, acceptance = s.step(jax.random.PRNGKey(3), state)
    assert np.asarray(state[0]).shape == (2, 8, 2) and 0 <= float(acceptance) <= 1


def _fenced_blocks_by_file(text: str) -> dict[str, str]:
    """The page's ``<!-- file: PATH -->`` markers, each with the fenced code block that follows it."""
    pattern = re.compile(r"<!-- file: (\S+) -->\s*\n```[a-z]*\n(.*?)^```", re.DOTALL | re.MULTILINE)
    return {path: body for path, body in pattern.findall(text)}


def test_the_docs_page_shows_the_packages_code_verbatim():
    blocks = _fenced_blocks_by_file(DOC.read_text())
    rel = str(SOURCE.relative_to(ROOT))
    assert rel in blocks, f"{DOC.name} has no '<!-- file: {rel} -->' block"
    for path, body in blocks.items():
        assert body == (ROOT / path).read_text(), f"{DOC.name}'s block for {path} differs from the file"


def test_the_sampler_module_is_short_and_sees_only_samplers_base():
    text = SOURCE.read_text()
    assert sum(1 for line in text.splitlines() if line.strip()) <= MAX_LINES
    for node in ast.walk(ast.parse(text)):
        names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                 else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
        assert not any(n == "hgp_ppl" or n.startswith("hgp_ppl.") for n in names), names
