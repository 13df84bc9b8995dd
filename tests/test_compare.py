"""``hgp-ppl compare``: every combination on the same frames, its JSON, table
and plots, and the orderings that hold at tiny budgets whatever the seed."""

import json

import numpy as np
import pytest

from hgp_ppl import cli
from hgp_ppl.compare import RUN_FIELDS, format_table, summary_rows

pytestmark = pytest.mark.slow

BUDGET = 400
TEST = "35_01:1:358:90"  # 4 frames


@pytest.fixture(scope="module")
def compared(model, data_dir, tmp_path_factory):
    folder = tmp_path_factory.mktemp("compare")
    path = folder / "model.npz"
    model.save(path)
    out = folder / "compare.json"
    code = cli.main(["compare", "--model", str(path), "--test", TEST, "--samplers", "apf,smc",
                     "--budgets", str(BUDGET), "--seeds", "2", "--backed-off", "0,2", "--json", str(out),
                     "--plots", str(folder / "plots"), "--quiet", "--data-dir", str(data_dir)])
    assert code == 0
    return json.loads(out.read_text()), folder


def test_every_combination_runs_on_the_same_frames(compared):
    result, folder = compared
    assert result["test"] == TEST and len(result["frames"]) == 4
    runs = result["runs"]
    combos = {(r["sampler"], r["backed_off"], r["refine"], r["budget"], r["seed"]) for r in runs}
    assert len(runs) == len(combos) == 2 * 2 * 1 * 2
    for r in runs:
        assert set(RUN_FIELDS) <= set(r)
        assert 0 < r["logdensity_evaluations"] <= BUDGET * 4  # the budget is per frame
        assert r["optimistic_error_mm"] <= r["weighted_error_mm"] + 1e-9  # the best particle is best
    assert {p.split("/")[-1] for p in result["plots"]} == {"compare_optimistic.png", "compare_expected.png"}
    for p in result["plots"]:
        assert (folder / "plots" / p.split("/")[-1]).stat().st_size > 10_000
    table = format_table(result)
    assert table.count("\n") == 4  # a header and one row per sampler and depth


def test_the_orderings_that_hold_at_a_tiny_budget(compared):
    """On the model's own posterior the APF, which backs off, beats SMC, which
    cannot recombine parts; the seeds' spread is far smaller than the gap."""
    rows = {(r["sampler"], r["backed_off"]): r for r in summary_rows(compared[0])}
    apf, smc = rows[("apf", 0)], rows[("smc", 0)]
    assert apf["optimistic_error_mm"] + 2 * apf["optimistic_error_sd"] < smc["optimistic_error_mm"]
    assert np.isfinite(rows[("smc", 2)]["expected_error_mm"])


def test_a_bad_grid_fails_before_anything_runs(model, tmp_path, capsys):
    path = tmp_path / "model.npz"
    model.save(path)
    for args, text in (
        (["--samplers", "apf,nope"], "unknown sampler 'nope'"),
        (["--backed-off", "0,7"], "integer from 0"),
        (["--budgets", "5"], "at least 20"),
        (["--refine", "none,sideways"], "'sideways' is not one of"),
    ):
        code = cli.main(["compare", "--model", str(path), "--test", TEST, *args, "--quiet"])
        err = capsys.readouterr().err
        assert code == 2 and text in err and "Traceback" not in err, (args, err)
