"""Every figure the library and the CLI draw explains itself, checked through
matplotlib's objects: axis labels with units on every panel that shows data,
a legend on every panel with more than one labelled series, and the note on
exactly the latent-space panels whose particles sit on one point."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from hgp_ppl import plots
from hgp_ppl.plots import COLLAPSED_NOTE_GID

#: What an axis label must name: a unit, or what a unitless or categorical axis counts.
UNITS = ("(mm)", "(px)", "latent dimension", "AMC frame", "evaluations per frame", "(activities)", "activity")


def _shows_data(ax) -> bool:
    return bool(ax.lines or ax.collections or ax.images or ax.patches or ax.containers)


def _series_labels(ax) -> list[str]:
    """The labels of the Axes' series (lines, collections, containers such as
    error bars), without matplotlib's private ``_``-labels, in order."""
    out = []
    for artist in [*ax.lines, *ax.collections, *ax.containers]:
        label = artist.get_label()
        if label and not label.startswith("_") and label not in out:
            out.append(label)
    return out


def assert_explained(fig) -> None:
    """Every Axes of ``fig`` that shows data has an x and a y label (3D: a z
    label too), each naming its unit; where it has more than one labelled
    series, its legend lists every one of them."""
    shown = [ax for ax in fig.axes if _shows_data(ax)]
    assert shown, "the figure shows no data"
    for ax in shown:
        where = f"panel {ax.get_title()!r}"
        names = ["x", "y"] + (["z"] if hasattr(ax, "get_zlabel") else [])
        for axis in names:
            label = getattr(ax, f"get_{axis}label")().strip()
            assert label, f"{where}: no {axis} label"
            assert any(u in label for u in UNITS), f"{where}: {axis} label {label!r} names no unit"
        labels = _series_labels(ax)
        if len(labels) > 1:
            legend = ax.get_legend()
            assert legend is not None, f"{where}: {len(labels)} series {labels} and no legend"
            texts = [t.get_text() for t in legend.get_texts()]
            missing = [lab for lab in labels if lab not in texts]
            assert not missing, f"{where}: the legend {texts} lacks {missing}"


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plots._plt().close("all")


# ---------------------------------------------------------------- the checker can fail


def test_assert_explained_fails_on_figures_that_do_not_explain_themselves():
    plt = plots._plt()
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="a")
    ax.plot([0, 1], [1, 0], label="b")
    with pytest.raises(AssertionError, match="no x label"):
        assert_explained(fig)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("error")
    with pytest.raises(AssertionError, match="names no unit"):
        assert_explained(fig)
    ax.set_ylabel("error (mm)")
    with pytest.raises(AssertionError, match="no legend"):
        assert_explained(fig)
    ax.legend(handles=ax.lines[:1])
    with pytest.raises(AssertionError, match="lacks"):
        assert_explained(fig)
    ax.legend()
    assert_explained(fig)

    fig3 = plt.figure()
    ax3 = fig3.add_subplot(projection="3d")
    ax3.plot([0, 1], [0, 1], [0, 1])
    ax3.set_xlabel("x (mm)")
    ax3.set_ylabel("z (mm)")
    with pytest.raises(AssertionError, match="no z label"):
        assert_explained(fig3)
    with pytest.raises(AssertionError, match="no data"):
        assert_explained(plt.figure())


# ---------------------------------------------------------------- latent spaces and particles

N = 40


class FakeModel:
    """The parts of an H-GPLVM :func:`hgp_ppl.plots.latent_particles_figure`
    reads: a root with 2-D children and one 3-D node, two activities."""

    root = "root"
    node_names = ("root", "spread", "copies", "near", "straggler", "two_dots", "cube")

    def __init__(self):
        rng = np.random.default_rng(0)
        t = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        loop = np.stack([np.cos(t), np.sin(t)], 1)
        acts = [SimpleNamespace(name="walk", rows=(0, 20)), SimpleNamespace(name="wave", rows=(20, 40))]
        latents = {n: rng.normal(0, 1, (40, self.latent_dim(n))) for n in self.node_names[1:]}
        self.trained = SimpleNamespace(activities=acts, root_latents=[loop, 0.5 * loop + 2], latents=latents)

    def latent_dim(self, node):
        return 3 if node == "cube" else 2

    def children(self, node):
        return self.node_names[1:] if node == "root" else ()


def _particles():
    rng = np.random.default_rng(1)
    three = rng.normal(0, 1, (3, 2)) * 1e-3
    return {
        "root": np.tile([0.3, -0.2], (N, 1)),  # one value, copied: one survivor
        "spread": rng.normal(0, 0.5, (N, 2)),
        "copies": three[rng.integers(0, 3, N)] + [1.0, 1.0],  # three nearby values, copied
        "near": rng.normal(0, 1e-4, (N, 2)),  # distinct, but all at one dot
        "straggler": np.concatenate([np.tile([0.5, 0.5], (N - 2, 1)), [[2.0, 0.0], [-1.0, 1.0]]]),
        "two_dots": np.repeat([[0.0, 0.0], [1.0, 1.0]], N // 2, axis=0),
        "cube": rng.normal(0, 1, (N, 3)),
    }


def _notes(fig) -> dict[str, list[str]]:
    return {ax.get_title(): [t.get_text() for t in ax.texts if t.get_gid() == COLLAPSED_NOTE_GID]
            for ax in fig.axes if _shows_data(ax)}


def test_latent_particles_labels_every_panel_and_notes_exactly_the_collapsed_ones():
    weights = np.random.default_rng(2).uniform(size=N)
    fig = plots.latent_particles_figure(FakeModel(), _particles(), weights, title="frame 101")
    assert_explained(fig)
    notes = _notes(fig)
    assert set(notes) == set(FakeModel.node_names) - {"cube"}  # the 3-D node is not drawn...
    caption = " ".join(t.get_text() for t in fig.texts).replace("\n", " ")
    assert "Not drawn (latent space not 2-D): cube." in caption  # ... and the caption says so
    for ax in fig.axes:
        if _shows_data(ax):
            assert _series_labels(ax) == ["training: walk", "training: wave", "final particles"]
    assert {k for k, v in notes.items() if v} == {"root", "copies", "near", "straggler"}
    assert all(len(v) <= 1 for v in notes.values())
    root, copies, near, straggler = (" ".join(notes[k][0].split()) for k in ("root", "copies", "near", "straggler"))
    assert root.startswith(f"all {N} particles at one latent point: the APF backed off below this node")
    assert "copies of one survivor" in root
    assert copies.startswith(f"all {N} particles within ") and "of one latent point (3 distinct values):" in copies
    assert "copies of 3 survivors" in copies
    assert f"({N} distinct values)" in near and "never searched (back-off stopped above it" in near
    assert straggler.startswith(f"{N - 2} of {N} particles at one latent point (3 distinct values in all): "
                                "the APF backed off below this node")


def test_collapse_thresholds():
    """Within COLLAPSE_FRACTION of the training latents' extent of one
    particle, at least COLLAPSE_SHARE of them."""
    training = np.random.default_rng(0).normal(0, 1, (40, 2))
    extent = np.ptp(training, axis=0).max()
    dots = np.zeros((N, 2))
    dots[N // 2:, 0] = 0.9 * plots.COLLAPSE_FRACTION * extent
    assert plots.collapsed_particles(dots, training)
    dots[N // 2:, 0] = 1.1 * plots.COLLAPSE_FRACTION * extent  # two dots, half each
    assert not plots.collapsed_particles(dots, training)
    away = N - int(np.ceil(plots.COLLAPSE_SHARE * N))  # the most that may lie elsewhere
    dots[:] = 0.0
    dots[:away] = 1.0
    assert plots.collapsed_particles(dots, training)
    dots[:away + 1] = 1.0
    assert not plots.collapsed_particles(dots, training)
    assert plots.collapsed_particles(np.ones((N, 2)) + [0.005, 0], np.zeros((5, 2)))  # no extent: 1


def test_latent_particles_on_the_trained_model(model):
    """The real tree: the root's particles copied from one training latent
    (as after back-off), every other node spread over its training latents."""
    tr = model.trained
    rng = np.random.default_rng(3)
    particles = {}
    for name in model.node_names:
        X = np.asarray(tr.root_latents[0] if name == model.root else tr.latents[name])
        particles[name] = (np.tile(X[5], (N, 1)) if name == model.root
                           else X[rng.integers(0, len(X), N)] + rng.normal(0, 0.01, (N, X.shape[1])))
    fig = plots.latent_particles_figure(model, particles, np.ones(N), title="t")
    assert_explained(fig)
    notes = _notes(fig)
    assert {k for k, v in notes.items() if v} == {model.root}
    assert set(notes) == {n for n in model.node_names if model.latent_dim(n) == 2}


def test_plot_latent_particles_writes_and_closes(tmp_path):
    out = tmp_path / "latent_particles.png"
    plots.plot_latent_particles(out, FakeModel(), _particles(), np.ones(N), title="t")
    assert out.read_bytes().startswith(b"\x89PNG")
    assert plots._plt().get_fignums() == []


# ---------------------------------------------------------------- Fig. 3, Fig. 2, the 2D overlay


def test_errors_per_frame():
    frames = np.arange(1, 358, 4)[:10]
    errors = {"hgplvm_apf": np.linspace(40, 60, 10), "gpdm_apf": np.full(10, 80.0)}
    fig = plots.errors_per_frame_figure(frames, errors, title="t", ylabel="optimistic error (mm)")
    assert_explained(fig)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "AMC frame number"
    assert [t.get_text() for t in ax.get_legend().get_texts()] == [
        "H-GPLVM + APF (mean 50.0 mm)", "GPDM + APF (mean 80.0 mm)"]


def test_stick_figures(walk35):
    frames = list(walk35.frame_numbers[:2])
    poses = np.asarray(walk35.poses[:2])
    fig = plots.stick_figures_figure(walk35.skeleton, walk35.layout, frames,
                                     {"truth": poses, "hgplvm_apf": poses + 1.0}, title="t")
    assert_explained(fig)
    assert len(fig.axes) == 4
    for ax, label in zip(fig.axes, ["ground truth"] * 2 + ["H-GPLVM + APF"] * 2):
        assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x (mm)", "z (mm)", "height y (mm)")
        assert _series_labels(ax) == [label]  # one series a panel: the row's label says whose
    assert "root (pelvis) at the origin" in " ".join(t.get_text() for t in fig.texts).replace("\n", " ")


def _estimate(poses, offset):
    F = len(poses)
    rng = np.random.default_rng(4)
    mask = np.ones((F, 15))
    mask[:, 10:] = 0  # an occluded arm
    return SimpleNamespace(weights=np.ones((F, 5)) / 5, image_offset=np.full(F, offset), expected_pose=poses,
                           mask=mask, observed_points=rng.normal(0, 300, (F, 15, 2)))


def test_2d_overlay_labels_and_legends_every_panel(walk35):
    poses = np.asarray(walk35.poses[:3])
    results = {"hgplvm_apf": _estimate(poses, 0.0), "hgplvm_apf_flat": _estimate(poses + 2.0, 10.0)}
    fig = plots.overlay_2d_figure(walk35.skeleton, walk35.layout, walk35.frame_numbers[[0, 2]], results, [0, 2],
                                  title="t")
    assert_explained(fig)
    assert len(fig.axes) == 2
    for ax in fig.axes:
        assert _series_labels(ax) == ["H-GPLVM + APF", "full back-off", "observed markers (2D)"]
        assert ax.get_ylabel() == "image vertical y (mm)"


# ---------------------------------------------------------------- hgp-ppl compare, keypoint frames


@pytest.mark.parametrize("error", ["optimistic_error_mm", "expected_error_mm"])
def test_error_vs_evaluations(error):
    result = json.loads((Path(__file__).parents[1] / "docs" / "results" / "compare_novel_pose.json").read_text())
    fig = plots.error_vs_evaluations_figure(result, error=error)
    assert_explained(fig)
    (ax,) = fig.axes
    assert len(_series_labels(ax)) > 1
    assert ax.get_ylabel() == f"{error.split('_')[0]} error (mm)"


def test_compare_still_writes_its_figure(tmp_path):
    from hgp_ppl.compare import plot_error_vs_evaluations

    result = json.loads((Path(__file__).parents[1] / "docs" / "results" / "compare_novel_pose.json").read_text())
    plot_error_vs_evaluations(result, tmp_path / "c.png")
    assert (tmp_path / "c.png").read_bytes().startswith(b"\x89PNG")
    assert plots._plt().get_fignums() == []


@pytest.mark.parametrize("truth", [False, True])
def test_keypoint_frame(truth):
    from hgp_ppl.keypoint_animation import keypoint_figure

    F = 2
    rng = np.random.default_rng(5)
    positions = rng.normal(0, 300, (F, 15, 3)) + [0.0, 1000.0, 0.0]
    pixels = positions[..., :2] / 5 + 300
    kw = {"frames": [7, 8], "keypoints_px": pixels, "keypoints_mask": np.ones((F, 15), bool),
          "estimate_px": pixels + 3, "positions_mm": positions, "view_axis": (0.0, 0.0, 1.0),
          "image_size": (640, 480), "truth_mm": positions + 20 if truth else None}
    fig = keypoint_figure(1, **kw)
    assert_explained(fig)
    assert [len(_series_labels(ax)) for ax in fig.axes] == [2, 2 if truth else 1]


def test_basis_activities_figures(tmp_path, monkeypatch):
    """The basis-activities study's two figures, drawn from the committed result."""
    from hgp_ppl.experiments import basis_activities as study

    result = json.loads((Path(__file__).parents[1] / "docs" / "results" / "basis_activities.json").read_text())
    drawn = []
    real = plots.save_figure
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, **kw: (drawn.append(fig), real(fig, path, **kw)))
    paths = study.plots(tmp_path, result)
    assert len(drawn) == 2 and all(Path(p).is_file() for p in paths)
    for fig in drawn:
        assert_explained(fig)
