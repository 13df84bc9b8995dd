"""The APF skips back-off work (conditional means, crossover) on the levels
where it cannot be used (samplers.apf.level_work): the search must be the one
that computes every level, bit for bit, whatever the schedule and the markers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hgp_ppl.observation import observe
from samplers import apf


@pytest.fixture(scope="module")
def observations(model, walk35):
    gt = jax.vmap(model.markers)(jnp.asarray(walk35.poses[::10][:4]))
    mask = np.ones((4, 15), np.float32)
    mask[1, [model.marker_names.index(m) for m in ("rshoulder", "relbow", "rwrist")]] = 0  # one frame blocked
    return jax.vmap(observe)(gt), jax.vmap(observe)(gt, jnp.asarray(mask))


def everything(config, num_levels, layer, blocked):
    return jnp.ones(num_levels, bool), jnp.ones(num_levels, bool)


@pytest.mark.parametrize("schedule", [None, (0, 2, 1, 3, 3)])
def test_skipping_levels_changes_nothing(model, observations, schedule, monkeypatch):
    kernel = apf.build_kernel(apf.APFConfig(num_particles=30, num_layers=5, schedule=schedule))
    keys = jax.random.split(jax.random.PRNGKey(3), 4)

    def search(o):
        blocked = apf.blocked_anywhere(model, o, kernel.config, batched=True)
        return jax.vmap(lambda k, x: apf.run(kernel, model, k, x, blocked))(keys, o)

    for obs, blocked in zip(observations, (False, True)):
        assert bool(apf.blocked_anywhere(model, obs, kernel.config, batched=True)) == blocked
        skipped = jax.jit(search)(obs)
        with monkeypatch.context() as m:
            m.setattr(apf, "level_work", everything)
            full = jax.jit(search)(obs)
        for a, b in zip(jax.tree.leaves(skipped), jax.tree.leaves(full)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_level_work_of_the_default_schedule():
    """Four levels, one level down per layer: back-off from layer r newly
    searches level r + 1 (crossover there) and descends below it (means there
    and deeper); from layer 3 on the frontier stays at the leaves: nothing."""
    cfg = apf.APFConfig(num_layers=6)
    F, T = False, True
    expected = {0: ([F, T, T, T], [F, T, F, F]), 1: ([F, F, T, T], [F, F, T, F]),
                2: ([F, F, F, T], [F, F, F, T]), 3: ([F] * 4, [F] * 4), 4: ([F] * 4, [F] * 4)}
    for layer, (means, cross) in expected.items():
        got = apf.level_work(cfg, 4, layer, False)
        assert [bool(v) for v in got[0]] == means and [bool(v) for v in got[1]] == cross, layer
    means, cross = apf.level_work(cfg, 4, 4, True)
    assert bool(np.all(np.asarray(means)))  # a blocked frame: a frontier may stop anywhere
    assert not bool(np.any(np.asarray(cross)))
