"""Frames over devices (samplers/sharding.py): the APF on 2 host devices gives
the answers of 1 device, its outputs sharded over both, odd frame counts padded.

XLA reads ``--xla_force_host_platform_device_count`` when JAX starts, so each
device count runs in a subprocess of its own (:data:`SCRIPT`)."""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

SCRIPT = textwrap.dedent("""
    import sys
    import jax
    import numpy as np
    from hgp_ppl import estimate as est
    from hgp_ppl import load_trial
    from hgp_ppl.model import HGPLVM
    from hgp_ppl.synthesis import synthesise

    out, model_path, data_dir = sys.argv[1:]
    devices = jax.device_count()
    trial = load_trial("35_01", range(1, 1 + 4 * 11, 4), data_dir=data_dir)  # 11 frames: odd
    model = HGPLVM.load(model_path)
    m, s = est.prepare(model, "apf", particles=20, layers=4)
    _, once = est.prepare(model, "apf", particles=20, layers=1)  # one layer: nothing resampled
    syn = synthesise(m, trial, observation_model=m.observation_model, masks=np.ones((11, 15)),
                     key=jax.random.PRNGKey(1))
    keys = jax.random.split(jax.random.PRNGKey(0), 11)
    first = lambda n: jax.tree.map(lambda x: x[:n], syn.observations)
    runs = {"one": once.run_frames(keys[:6], first(6))}
    if devices == 2:
        runs["even"] = s.run_frames(keys[:6], first(6))
        runs["odd"] = s.run_frames(keys[:5], first(5))  # padded to 6, the copy dropped
    # Chunks of 6 frames whatever the device count (3 per device on 2): one
    # compiled shape, that of the runs above.
    est.CHUNK = 6 // devices
    e = est.estimate(m, trial, seed=0, progress=False, prepared=(m, s))
    saved = {f"{k}{i}": np.asarray(x) for k, r in runs.items() for i, x in enumerate(jax.tree.leaves(r))}
    saved.update({f"{k}_devices": len(r.weights.sharding.device_set) for k, r in runs.items()})
    saved["one_by_frame"] = getattr(runs["one"].weights.sharding, "spec", None) == jax.sharding.PartitionSpec("frames")
    np.savez(out, **saved, optimistic=e.optimistic_error_mm, weighted=e.weighted_error_mm,
             expected=e.expected_error_mm, evaluations=e.logdensity_evaluations, devices=devices)
""")


#: The APF and SMC on a toy target (not a PyTree: carried as static data), 5 frames.
TOY = textwrap.dedent("""
    import sys
    import jax
    import numpy as np
    from toy_models import ToyModel, toy_observation
    from samplers import apf, smc

    out = sys.argv[1]
    toy = ToyModel()
    obs = jax.tree.map(lambda *x: np.stack(x), *[toy_observation([0.3 * i, -0.2 * i]) for i in range(5)])
    saved = {"devices": jax.device_count()}
    for name, s in (("apf", apf.make(toy, num_particles=64, num_layers=5)),
                    ("smc", smc.make(toy, num_particles=64, num_mcmc_steps=2))):
        r = s.run_frames(jax.random.PRNGKey(0), obs)
        saved[name + "_devices"] = len(r.weights.sharding.device_set)
        saved.update({f"{name}{i}": np.asarray(x) for i, x in enumerate(jax.tree.leaves(r))})
    np.savez(out, **saved)
""")


def _run(devices, script, out, *args):
    tests = os.path.dirname(os.path.abspath(__file__))
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")]),
               XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}")
    done = subprocess.run([sys.executable, "-c", script, str(out), *map(str, args)], env=env,
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return np.load(out)


def test_toy_searches_on_two_devices(tmp_path):
    """The APF and SMC over 5 frames (padded to 6) on 2 devices: outputs on
    both, the answers of 1 device (to rounding: see the last test)."""
    pytest.importorskip("blackjax")
    one, two = (_run(d, TOY, tmp_path / f"{d}.npz") for d in (1, 2))
    assert int(two["devices"]) == 2
    for name in ("apf", "smc"):
        assert int(one[f"{name}_devices"]) == 1 and int(two[f"{name}_devices"]) == 2
        keys = [k for k in one.files if k.startswith(name) and k[len(name):].isdigit()]
        for k in keys:
            assert two[k].shape == one[k].shape and two[k].shape[0] == 5
            np.testing.assert_allclose(two[k], one[k], rtol=1e-4, atol=1e-5)


def _leaves(run, name):
    """The saved Result leaves of run ``name``."""
    return [k for k in run.files if k.startswith(name) and k[len(name):].isdigit()]


@pytest.fixture(scope="module")
def runs(model, data_dir, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sharding")
    model.save(tmp / "model.npz")
    return {d: _run(d, SCRIPT, tmp / f"{d}.npz", tmp / "model.npz", data_dir) for d in (1, 2)}


@pytest.mark.slow
def test_two_devices_shard_the_frames(runs):
    one, two = runs[1], runs[2]
    assert int(one["devices"]) == 1 and int(two["devices"]) == 2
    assert int(one["one_devices"]) == 1
    assert int(two["one_devices"]) == 2 and bool(two["one_by_frame"])
    assert int(two["odd_devices"]) == 2  # sliced back to 5 frames: still on both devices


@pytest.mark.slow
def test_padding_leaves_the_other_frames_as_they_are(runs):
    """5 frames on 2 devices run as 6 (the last one twice): the 5 answers are
    bit for bit those of the first 5 of 6 frames, the copy is dropped."""
    two = runs[2]
    for key in _leaves(two, "even"):
        odd = two["odd" + key[4:]]
        assert odd.shape[0] == 5
        np.testing.assert_array_equal(odd, two[key][:5])


@pytest.mark.slow
def test_two_devices_give_the_answers_of_one(runs):
    """The same particles, weights and errors on 1 and 2 devices, and the same
    evaluation count (padded frames are not counted).

    Not bit for bit: with 2 devices XLA compiles one program partitioned over
    both (samplers/sharding.py), whose fusions differ from the 1-device
    program's, and XLA's vectorised CPU code rounds differently at another
    batch size (3 frames per device, not 6); even 1 device's answers change in
    the last bits with the chunk size.  The GP means (float32 products with
    the training points) carry that to about 1e-4 in the lower nodes' latents
    and 0.02 degrees in the poses; the roots, drawn, are the same bit for bit.
    Hence a tolerance of 1e-3 of each field's scale, on a search of one
    layer: over several layers a last-bit difference in a weight can
    move a resampling choice, and that particle differs entirely (the
    annealing amplifies the rounding: w ∝ exp(β · log-likelihood)).  Over the
    4-layer estimate the errors, averages over the particles, still agree
    (to about 0.02 mm when nothing moved)."""
    one, two = runs[1], runs[2]
    assert int(one["evaluations"]) == int(two["evaluations"]) == 11 * 20 * 4
    for name in ("optimistic", "weighted", "expected"):
        np.testing.assert_allclose(two[name], one[name], rtol=0, atol=0.5)  # mm
    for key in _leaves(one, "one"):
        a, b = one[key], two[key]
        if a.dtype.kind in "biu":  # components, searched nodes, evaluation counts, flags
            np.testing.assert_array_equal(b, a)
        else:  # latents, weights, poses (degrees), β, ESS
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-3 * max(1.0, float(np.abs(a).max())))
