"""The plug between models and samplers: the target and hierarchy interfaces,
models as PyTrees, the one tree walk, and one compilation per model shape."""

import ast
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hgp_ppl.model import HGPLVM, LOG_2PI
from hgp_ppl.observation import Orthographic2D, observe
from samplers import base

ROOT = Path(__file__).resolve().parents[1]


def test_samplers_import_nothing_from_hgp_ppl():
    for path in (ROOT / "samplers").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.split(".")[0] == "hgp_ppl" for n in names), f"{path.name} imports {names}"


def test_the_model_speaks_both_interfaces(model):
    assert isinstance(model, base.Target) and isinstance(model, base.Hierarchy)
    assert base.num_components(model) == 2
    comps = base.components(model)
    assert all(isinstance(c, base.Target) and not isinstance(c, base.Hierarchy) for c in comps)


def test_log_prior_is_the_walk_of_the_conditionals(model):
    """log_prior_given equals the root density plus each node's Gaussian given
    its parent, summed here by hand from model.conditional (an independent sum)."""
    pos, a = model.training_position(17)
    pos = {k: v + 0.05 for k, v in pos.items()}
    by_hand = model.log_root_prior(pos["root"], a)
    for node in model.nodes[1:]:
        mean, var = model.conditional(node, pos[model.parent(node)], a)
        by_hand += -0.5 * jnp.sum((pos[node] - mean) ** 2 / var + jnp.log(var) + LOG_2PI)
    assert float(model.component(a).log_prior(pos)) == pytest.approx(float(by_hand), rel=1e-5)
    # The mixture marginalises the activity with equal weights.
    per = [float(model.log_prior_given(pos, b)) for b in range(2)]
    assert float(model.log_prior(pos)) == pytest.approx(float(np.logaddexp(*per) - np.log(2)), rel=1e-5)


def test_descend_takes_conditional_means_below_the_frontier(model):
    pos, a = model.training_position(2)
    out = model.descend(pos, a, frontier=("upper_body", "lower_body", "abdomen"))
    for node in ("root", "upper_body", "lower_body", "abdomen"):
        np.testing.assert_array_equal(out[node], pos[node])
    mean, _ = model.conditional("head", out["upper_body"], a)
    np.testing.assert_allclose(out["head"], mean)


def test_ancestral_samples_have_the_conditional_spread(model):
    """Given a fixed root, sampled children are N(mean, var) of the conditional."""
    pos, a = model.training_position(9)
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    draws = jax.vmap(lambda k: model.sample(k, a, from_node="root", position=pos))(keys)
    mean, var = model.conditional("abdomen", pos["root"], a)
    x = np.asarray(draws["abdomen"])
    se = np.sqrt(np.asarray(var) / 4000)
    assert np.all(np.abs(x.mean(0) - np.asarray(mean)) < 4 * se)
    np.testing.assert_allclose(x.var(0), var, rtol=0.1)


def test_the_model_is_a_pytree_passed_into_jit(model):
    leaves, treedef = jax.tree.flatten(model)
    assert all(hasattr(v, "shape") or isinstance(v, float) for v in leaves)
    back = jax.tree.unflatten(treedef, leaves)
    pos, _ = model.training_position(4)
    np.testing.assert_array_equal(back.decode(pos), model.decode(pos))
    with pytest.raises(AttributeError, match="rebuilt from its PyTree leaves"):
        back.trained  # noqa: B018 - the host-side record does not travel
    obs = observe(model.training_markers()[4])
    f = jax.jit(lambda m, p, o: m.logdensity(p, o))
    # float32: eager and jitted sums round differently (about 1e-5 relative here)
    assert float(f(model, pos, obs)) == pytest.approx(float(model.logdensity(pos, obs)), rel=1e-4, abs=1e-2)
    # Observation models are PyTrees too: their numbers are leaves.
    assert jax.tree.leaves(Orthographic2D(sigma_mm=3.0)) == [3.0, 1.0]


@pytest.fixture(scope="module")
def second_model(train_trials):
    """A second model of the same shapes: trained from another initialisation."""
    from hgp_ppl.training import FitConfig, fit

    return HGPLVM(fit(train_trials, config=FitConfig(iterations=30, seed=1), progress=False),
                  train_trials[0].skeleton)


def test_two_models_of_the_same_shapes_share_one_compiled_search(model, second_model, data_dir):
    from hgp_ppl import load_trial
    from hgp_ppl.estimate import estimate

    trial = load_trial("35_01", range(1, 120, 4), data_dir=data_dir)
    base.TRACES.clear()
    a = estimate(model, trial, particles=20, layers=4, progress=False)
    b = estimate(second_model, trial, particles=20, layers=4, progress=False)
    assert base.TRACES["apf.run_frames"] == 1
    assert not np.allclose(a.expected_pose, b.expected_pose)  # two models, two answers
