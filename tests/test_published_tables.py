"""The README's and the reproduction pages' results tables are the ones the committed reproduction JSON gives."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from hgp_ppl.experiments import published

ROOT = Path(__file__).resolve().parents[1]


def test_every_published_table_is_generated_from_the_committed_json():
    for path, text in published.published(ROOT).items():
        assert path.read_text(encoding="utf-8") == text, \
            f"{path.name}'s results table drifted: run python -m hgp_ppl.experiments.published --write"
    assert published.main(["--check"]) == 0


def test_the_cells_are_the_runs_mean_and_sd():
    results = published.load_results(ROOT / "docs" / "results")
    m = results["novel_pose"]["methods"]["hgplvm_apf"]
    runs = np.asarray(m["optimistic_error_mm_per_seed"])
    assert len(runs) == len(m["seeds"]) * len(m["training_seeds"])
    cell = f"{runs.mean():.1f} ± {runs.std(ddof=1):.1f}"
    row = next(line for line in published.results_table(results).splitlines() if line.startswith("| §5.1"))
    assert re.search(r"\| " + re.escape(cell) + " / ", row), (cell, row)
    page = published.page_block("novel_pose", results["novel_pose"])
    assert f"| H-GPLVM + APF with back-off | {cell} |" in page


def test_a_stale_table_is_found(tmp_path):
    for rel in ("README.md", *published.PAGES):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text((ROOT / rel).read_text(encoding="utf-8"), encoding="utf-8")
    (tmp_path / "docs" / "results").mkdir()
    for name in published.EXPERIMENTS:
        (tmp_path / "docs" / "results" / f"reproduce_{name}.json").write_text(
            (ROOT / "docs" / "results" / f"reproduce_{name}.json").read_text())
    assert published.main(["--root", str(tmp_path), "--check"]) == 0
    readme = tmp_path / "README.md"
    readme.write_text(readme.read_text().replace("± 0.9 / ", "± 0.8 / ", 1))
    assert published.main(["--root", str(tmp_path), "--check"]) == 1
    assert published.main(["--root", str(tmp_path), "--write"]) == 0
    assert published.main(["--root", str(tmp_path), "--check"]) == 0


def test_replace_block_needs_both_markers():
    assert published.replace_block("a\n<!-- results -->\nold\n<!-- /results -->\nb", "new") == \
        "a\n<!-- results -->\nnew\n<!-- /results -->\nb"
    with pytest.raises(ValueError, match="no <!-- results -->"):
        published.replace_block("no markers here", "new")
