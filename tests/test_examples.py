"""Examples and documentation snippets run, with tiny arguments."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("argv", [
    ["--trial", "35_01", "--frame", "1"],
    ["--trial", "86_07", "--frame", "2052", "--skeleton", "35"],
])
def test_render_stick_figure(tmp_path, data_dir, argv, capsys):
    example = load_example("render_stick_figure")
    out = tmp_path / "figure.png"
    args = example.build_parser().parse_args([*argv, "--out", str(out), "--dpi", "30",
                                              "--data-dir", str(data_dir)])
    example.main(args)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 1000
    assert "30 bones" in capsys.readouterr().out


def test_stick_figure_draws_every_bone(data_dir):
    example = load_example("render_stick_figure")
    trial = example.get_data("35_01", 1, data_dir=data_dir)
    points, bones, markers_mm = example.render(trial)
    assert len(bones) == len(trial.skeleton.bones) == 30
    assert points.shape == (31, 3) and markers_mm.shape == (15, 3)
    # Each drawn segment is as long as its bone.
    lengths = [np.linalg.norm(points[b] - points[a]) for a, b in bones]
    want = [bone.length * trial.skeleton.mm_per_unit for bone in trial.skeleton.bones]
    np.testing.assert_allclose(lengths, want, rtol=1e-4, atol=1e-3)


def test_docs_snippets_run(data_dir, monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(data_dir))
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    text = (ROOT / "docs" / "skeletons.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.DOTALL)
    assert len(blocks) >= 5
    namespace: dict = {}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/skeletons.md[python block {i}]", "exec"), namespace)  # noqa: S102 - our own docs
    out = capsys.readouterr().out
    assert "56.444" in out and "(31, 3)" in out


def test_model_docs_snippets_run(data_dir, monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(data_dir))
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    text = (ROOT / "docs" / "model.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.DOTALL)
    assert len(blocks) >= 12
    namespace: dict = {}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/model.md[python block {i}]", "exec"), namespace)  # noqa: S102 - our own docs
    out = capsys.readouterr().out
    assert "tree spec: leaf 'legs' owns no bones" in out
    assert "(80, 2) [(40, 2), (40, 2)]" in out
    assert "(80, 2) [0 0 0] 1" in out  # every training root latent and its activity
    assert "1 ['abdomen', 'head', 'left_arm'" in out  # frame 45 is activity 1; no "activity" entry
    # The walk visits parents first, and summing its Gaussians gives the component's log-prior.
    assert "['lower_body', 'abdomen', 'upper_body', 'left_leg', 'right_leg', 'left_arm', 'head', 'right_arm']" in out
    assert np.isclose(float(namespace["by_walk"]), float(namespace["lp"]), rtol=1e-5, atol=1e-4)
    assert "['left_arm', 'head', 'right_arm']" in out
    assert "(1000, 2) True" in out
    assert "['left_leg', 'right_leg', 'left_arm', 'head', 'right_arm']" in out
    assert "(50,) (15, 3) True" in out
    # The mixture's log-prior: this frame is all activity 1's, so component 1 halved.
    assert np.isclose(float(namespace["model"].log_prior(namespace["position"])),
                      float(namespace["lp"]) - np.log(2), atol=1e-3)
    assert "['upper_body']" in out  # no back-off below upper_body with the head marker missing
    assert "HGPLVM True" in out and "no training record inside jit" in out
    assert len(namespace["compiled"]) == 1  # the model is a jit argument: one compilation for both
    assert "{} {'pelvis_offset': 50.0}" in out  # free parameters: none in 3D, the pelvis offset in 2D
    assert "-4.956" in out  # the offset's prior, N(0, 50²), at 25 mm
    assert "('86_07', '91_26') True" in out and "hgp-ppl-model 1" in out
    assert float(namespace["err"].mean()) < 20.0


def test_plot_latent_spaces_trains_and_draws(tmp_path, data_dir, capsys):
    example = load_example("plot_latent_spaces")
    out = tmp_path / "latent.png"
    args = example.build_parser().parse_args(["--iterations", "20", "--out", str(out), "--grid", "8",
                                              "--dpi", "30", "--data-dir", str(data_dir)])
    assert args.train is None  # the two §5.1 cycles by default
    example.main(args)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "10 latent spaces (2 roots) of 80 training frames; 20 L-BFGS iterations" in printed


def test_plot_latent_spaces_layout_and_saved_model(tmp_path, model, capsys):
    example = load_example("plot_latent_spaces")
    rows = example.panels(model)
    assert rows == [[("root", 0), ("root", 1)],
                    [("lower_body", 0), ("abdomen", 0), ("upper_body", 0)],
                    [("left_leg", 0), ("right_leg", 0), ("left_arm", 0), ("head", 0), ("right_arm", 0)]]
    trajs = example.latent_trajectories(model)
    assert trajs["root", 0].shape == trajs["left_arm", 1].shape == (40, 2)
    np.testing.assert_array_equal(trajs["head", 1], model.trained.latents["head"][40:])
    # The shading is finite wherever it is drawn, for leaves, inner nodes and roots.
    import jax
    import jax.numpy as jnp

    xs = jnp.asarray(np.random.default_rng(0).normal(size=(16, 2)), jnp.float32)
    for node, a in (("root", 1), ("upper_body", 0), ("head", 0)):
        v = np.asarray(jax.vmap(example.log_variance_fn(model, node, a))(xs))
        assert np.all(np.isfinite(v))
    path = tmp_path / "m.npz"
    model.save(path)
    out = tmp_path / "from_file.png"
    example.main(example.build_parser().parse_args(["--model", str(path), "--out", str(out), "--dpi", "30",
                                                    "--no-variance"]))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"loaded from {path}" in capsys.readouterr().out


def test_keypoints_to_bvh_example(model, data_dir, tmp_path, capsys):
    """The keypoints-to-BVH tutorial's script, on 8 frames at a tiny budget."""
    from PIL import Image

    example = load_example("keypoints_to_bvh")
    model.save(tmp_path / "model.npz")
    args = example.build_parser().parse_args(["--model", str(tmp_path / "model.npz"), "--frames", "1:30:4",
                                              "--particles", "30", "--layers", "3", "--out", str(tmp_path / "kp"),
                                              "--data-dir", str(data_dir)])
    r = example.main(args)
    assert r["bvh_root_gap_mm"] < 1.0
    assert len(r["estimate"]["frames"]) == 8 and r["estimate"]["mpjpe_mm"] > 0
    with Image.open(r["gif"]) as gif:
        assert gif.n_frames == 8
    with Image.open(r["png"]) as png:
        assert png.size[0] > 100
    for name in ("camera.json", "keypoints.json", "estimate.json", "estimate.bvh"):
        assert (tmp_path / "kp" / name).is_file(), name
    assert "MPJPE" in capsys.readouterr().out
