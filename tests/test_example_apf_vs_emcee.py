"""The APF-vs-emcee tutorial example runs end to end with tiny arguments."""

import argparse
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from samplers import base

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "apf_vs_emcee.py"


def test_apf_vs_emcee_example(model, data_dir, tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("apf_vs_emcee", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    path = tmp_path / "m.npz"
    model.save(path)
    out = tmp_path / "cmp.png"
    args = argparse.Namespace(frame=101, particles=25, layers=10, iterations=10, model=str(path), seed=0,
                              out=str(out), data_dir=str(data_dir))
    results = mod.main(args)
    text = capsys.readouterr().out
    assert "apf" in text and "emcee" in text
    assert text.count("R-hat") == len(model.activities) == 2  # one line per activity's ensemble
    assert out.is_file()
    apf, emcee = results["apf"][0], results["emcee"][0]
    assert int(apf.logdensity_evaluations) == 250
    # each sampler spends the budget as its budget_options say: emcee 2·D + 4 walkers and the steps that fit
    assert base.budget_options("emcee", model, particles=25, layers=10) == {"num_walkers": 40, "num_steps": 2}
    assert int(emcee.logdensity_evaluations) == 40 * (2 + 1) * 2 <= 250  # walkers × (steps + 1) × activities
    with pytest.raises(base.BudgetError, match="smallest run"):  # 80 is below emcee's smallest run, 240
        base.budget_options("emcee", model, particles=20, layers=4)
    assert np.asarray(emcee.components).tolist() == [0] * 40 + [1] * 40
    assert set(np.unique(np.asarray(apf.components))) <= {0, 1} and apf.components.shape == (25,)
    assert np.isclose(float(apf.weights.sum()), 1.0, atol=1e-5)
