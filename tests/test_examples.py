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
