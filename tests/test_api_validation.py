"""The public entry points check what a user passes them (issue 10): one
frame per ``observe``, 0/1 masks, the samplers' options, seeds, and the
memory a request needs; a sampler's bad option reaches the command line as one
line with exit status 2."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hgp_ppl import cli
from hgp_ppl.errors import DataError
from hgp_ppl.observation import observe
from samplers import apf, base, resampling

# ---------------------------------------------------------------- observe


@pytest.fixture(scope="module")
def truth(model):
    return np.asarray(model.training_markers()[5])  # (15, 3) mm


@pytest.mark.parametrize("shape, match", [
    ((3,), r"one frame's \(markers, dims\) array, e\.g\. \(15, 3\), got shape \(3,\)"),
    ((2, 15, 3), r"got shape \(2, 15, 3\) \(for a batch of frames use jax\.vmap\(observe\)\)"),
    ((0, 3), r"got shape \(0, 3\)"),
    ((), r"got shape \(\)"),
])
def test_observe_takes_one_frame(truth, shape, match):
    with pytest.raises(ValueError, match=match):
        observe(np.resize(truth, shape))


@pytest.mark.parametrize("mask, match", [
    (-np.ones(15), r"mask values must be 0 \(missing\) or 1 \(observed\), got -1\.0 at marker 0"),
    (np.full(15, 0.5), r"got 0\.5 at marker 0"),
    (np.r_[np.ones(14), 2.0], r"got 2\.0 at marker 14"),
    (np.r_[np.nan, np.ones(14)], r"got nan at marker 0"),
    (np.ones(14), r"mask must have shape \(15,\), one entry per marker, got \(14,\)"),
    (np.ones((1, 15)), r"got \(1, 15\)"),
])
def test_observe_takes_a_0_1_mask(truth, mask, match):
    with pytest.raises(ValueError, match=match):
        observe(truth, mask)


def test_observe_accepts_booleans_integers_and_batches_under_vmap(truth):
    m = np.ones(15, bool)
    m[2] = False
    obs = observe(truth, m)
    assert obs.mask.dtype == obs.points.dtype and float(obs.mask[2]) == 0.0 and float(obs.mask.sum()) == 14
    assert jnp.issubdtype(observe(truth.astype(np.int64)).points.dtype, jnp.floating)
    batch = jax.vmap(observe)(np.stack([truth, truth]), np.ones((2, 15)))
    assert batch.points.shape == (2, 15, 3) and batch.mask.shape == (2, 15)


def test_synthesise_refuses_odd_masks(model, walk35):
    from hgp_ppl.observation import Markers3D
    from hgp_ppl.synthesis import synthesise

    masks = np.ones((len(walk35), 15))
    masks[1, 4] = 0.5
    with pytest.raises(DataError, match=r"masks: values must be 0 \(missing\) or 1 \(observed\), got 0\.5 "
                                        r"at frame index 1, marker"):
        synthesise(model, walk35, observation_model=Markers3D(), masks=masks, key=jax.random.PRNGKey(0))


# ---------------------------------------------------------------- sampler options


@pytest.mark.parametrize("options, match", [
    ({"num_particles": 0}, r"num_particles must be an integer >= 1, got 0"),
    ({"num_particles": -3}, r"num_particles must be an integer >= 1, got -3"),
    ({"num_particles": 8.5}, r"num_particles must be an integer >= 1, got 8\.5"),
    ({"num_particles": True}, r"num_particles must be an integer >= 1, got True"),
    ({"num_layers": 0}, r"num_layers must be an integer >= 1, got 0"),
    ({"survival_rate": 0.0}, r"survival_rate must be a finite number in \(0, 1\], got 0\.0"),
    ({"survival_rate": 1.5}, r"survival_rate must be a finite number in \(0, 1\], got 1\.5"),
    ({"survival_rate": (0.5, float("nan"))}, r"survival_rate\[1\] must be a finite number in \(0, 1\], got nan"),
    ({"survival_rate": (0.5, 0.5), "num_layers": 3}, r"survival_rate has 2 entries for 3 layers"),
    ({"sigma": 0.0}, r"sigma must be a finite number > 0, got 0\.0"),
    ({"sigma": -1.0}, r"sigma must be a finite number > 0, got -1\.0"),
    ({"sigma": float("inf")}, r"sigma must be a finite number > 0, got inf"),
    ({"resampling": "foo"}, r"resampling 'foo': expected one of systematic, multinomial, stratified, residual"),
    ({"noise": "foo"}, r"noise 'foo': expected one of cumulative, layer"),
    ({"schedule": (0, 1), "num_layers": 3}, r"schedule has 2 entries for 3 layers"),
    ({"schedule": (0, -1), "num_layers": 2}, r"schedule\[1\] must be an integer >= 0, got -1"),
    ({"bisection_steps": 0}, r"bisection_steps must be an integer >= 1, got 0"),
])
def test_apf_config_checks_its_options(options, match):
    with pytest.raises(ValueError, match=match):
        apf.APFConfig(**options)


def test_apf_config_normalises_numbers(model):
    cfg = apf.APFConfig(num_particles=np.int64(7), num_layers=jnp.asarray(3), survival_rate=[0.5, 0.4, 0.3],
                        sigma=np.float32(0.25))
    assert type(cfg.num_particles) is int and type(cfg.num_layers) is int
    assert cfg.survival_rate == (0.5, 0.4, 0.3) and type(cfg.sigma) is float
    hash(cfg)  # a static jit argument
    with pytest.raises(ValueError, match="num_particles must be an integer >= 1, got 0"):
        base.make("apf", model, num_particles=0)  # the factory's options are the config's


def test_resampling_scheme_by_name():
    assert resampling.scheme("residual") is resampling.residual
    with pytest.raises(ValueError, match=r"resampling 'foo': expected one of systematic"):
        resampling.scheme("foo")


@pytest.mark.parametrize("options, match", [
    ({"num_particles": 0}, r"num_particles must be an integer >= 1, got 0"),
    ({"num_particles": 8.5}, r"num_particles must be an integer >= 1, got 8\.5"),
    ({"num_mcmc_steps": 0}, r"num_mcmc_steps must be an integer >= 1, got 0"),
    ({"target_ess": 1.0}, r"target_ess must be a finite number in \(0, 1\), got 1\.0"),
    ({"step_scale": -1.0}, r"step_scale must be a finite number > 0, got -1\.0"),
    ({"max_stages": 0}, r"max_stages must be an integer >= 1, got 0"),
    ({"budget": 0}, r"budget must be an integer >= 1, got 0"),
    ({"budget": 2.5}, r"budget must be an integer >= 1, got 2\.5"),
    ({"activity": -1}, r"activity must be an integer >= 0, got -1"),
    ({"resampling": "foo"}, r"resampling 'foo': expected one of systematic"),
    ({"num_particles": 100, "budget": 500}, (r"budget 500 is less than one stage: 100 particles × "
                                             r"\(5 MCMC steps \+ 3\) = 800 log-likelihood evaluations")),
])
def test_smc_config_checks_its_options(options, match):
    from samplers import smc

    with pytest.raises(ValueError, match=match):
        smc.SMCConfig(**options)


def test_smc_budget_smaller_than_a_stage_is_a_budget_error():
    from samplers import smc

    with pytest.raises(base.BudgetError):
        smc.SMCConfig(num_particles=100, budget=500)


@pytest.mark.parametrize("options, match", [
    ({"num_walkers": 40.5}, r"num_walkers must be an integer >= 1, got 40\.5"),
    ({"num_walkers": 0}, r"num_walkers must be an integer >= 1, got 0"),
    ({"num_steps": 0}, r"num_steps must be an integer >= 1, got 0"),
    ({"num_steps": 2.5}, r"num_steps must be an integer >= 1, got 2\.5"),
    ({"seed": -1}, r"seed must be an integer in \[0, 4294967295\], got -1"),
    ({"seed": 2**32}, r"seed must be an integer in \[0, 4294967295\], got 4294967296"),
    ({"activity": 1.5}, r"activity must be an integer >= 0, got 1\.5"),
])
def test_emcee_checks_its_options(model, options, match):
    with pytest.raises(ValueError, match=match):
        base.make("emcee", model, **options)


# ---------------------------------------------------------------- prepare, estimate, fit


def test_prepare_turns_a_samplers_bad_option_into_a_data_error(model):
    from hgp_ppl.estimate import prepare

    with pytest.raises(DataError, match=r"^sampler 'smc': budget 500 is less than one stage"):
        prepare(model, "smc", particles=100, layers=5)
    with pytest.raises(DataError, match=r"^sampler 'apf': sigma must be a finite number > 0, got -1"):
        prepare(model, "apf", options={"sigma": -1})
    with pytest.raises(DataError, match=r"^sampler 'emcee': num_walkers must be an integer"):
        prepare(model, "emcee", options={"num_walkers": 40.5})
    with pytest.raises(DataError, match=r"unknown sampler 'nope'"):
        prepare(model, "nope")


def test_prepare_refuses_a_request_that_cannot_fit_in_memory(model):
    from hgp_ppl.estimate import available_memory, memory_needed, prepare

    free, _ = available_memory()
    assert free > 0
    small, _ = memory_needed(model, {"num_particles": 100})
    assert small < 100e6  # the default budget: tens of MB at most
    with pytest.raises(DataError, match=r"^sampler 'apf' with 1000000000 particles would need about [\d.]+ TB "
                                        r"for a chunk of 16 frames, more than the .* of .*memory"):
        prepare(model, "apf", particles=10**9, layers=10)
    with pytest.raises(DataError, match=r"^sampler 'emcee' with \d+ walkers × \d+ steps would need about"):
        prepare(model, "emcee", particles=10**9, layers=10)


@pytest.mark.parametrize("seed", [-1, 2**32, 2**70, 1.5, True])
def test_estimate_and_fit_check_the_seed(model, walk35, train_trials, seed):
    from hgp_ppl.estimate import estimate
    from hgp_ppl.training import FitConfig, fit

    with pytest.raises(DataError, match=r"seed must be an integer in \[0, 4294967295\]"):
        estimate(model, walk35, seed=seed, progress=False)
    with pytest.raises(DataError, match=r"fit: seed must be an integer in \[0, 4294967295\]"):
        fit(train_trials, config=FitConfig(iterations=1, seed=seed), progress=False)


# ---------------------------------------------------------------- the command line


@pytest.fixture(scope="module")
def model_file(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("m") / "model.npz"
    model.save(path)
    return path


def _one_line_error(capsys, argv, match):
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, (argv, err)
    assert err[0].startswith(f"hgp-ppl {argv[0]}: error: "), err
    assert match in err[0], err
    return err[0]


@pytest.mark.parametrize("extra, match", [
    (["--sampler", "smc", "--particles", "100", "--layers", "5"],
     "sampler 'smc': budget 500 is less than one stage"),
    (["--particles", "1000000000"], "sampler 'apf' with 1000000000 particles would need about"),
    (["--seed", "-1"], "argument --seed: seed -1 out of range: expected an integer in [0, 4294967295]"),
    (["--seed", "1180591620717411303424"], "seed 1180591620717411303424 out of range"),
    (["--seed", "1.5"], "argument --seed: '1.5' is not an integer seed"),
])
def test_estimate_command_bad_input_is_one_line(model_file, capsys, extra, match):
    _one_line_error(capsys, ["estimate", "--model", str(model_file), "--test", "35_01:1:30:12", "--quiet", *extra],
                    match)


@pytest.mark.parametrize("seed", ["-1", "1180591620717411303424"])
def test_train_command_checks_the_seed(tmp_path, capsys, seed):
    out = tmp_path / "m.npz"
    _one_line_error(capsys, ["train", "--train", "86_07:2052:2212:4", "--out", str(out), "--iterations", "1",
                             "--seed", seed, "--quiet"], f"argument --seed: seed {seed} out of range")
    assert not out.exists()
