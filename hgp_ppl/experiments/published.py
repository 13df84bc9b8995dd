"""The published results tables (README and reproduction pages), printed from the JSON the reproductions wrote.

No table is typed by hand: ``hgp-ppl reproduce EXPERIMENT --training-seeds 3
--json docs/results/reproduce_EXPERIMENT.json`` writes the numbers, and

    python -m hgp_ppl.experiments.published            # print the README's table
    python -m hgp_ppl.experiments.published --write    # put every table in its file
    python -m hgp_ppl.experiments.published --check    # exit 1 if a file's table differs

puts the README's between its ``<!-- results -->`` and ``<!-- /results -->``
lines and each reproduction page's between ``<!-- results: EXPERIMENT -->`` and
``<!-- /results -->``, with the machine the file names and the spread it
measured.  A test checks that every published table is the one the committed
JSON gives.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"
BEGIN, END = "<!-- results -->", "<!-- /results -->"
EXPERIMENTS = ("novel_pose", "combined_pose", "occlusion")
#: Each reproduction page and the experiment whose table it carries.
PAGES = {"docs/reproduce-novel-pose.md": "novel_pose", "docs/combined-pose.md": "combined_pose",
         "docs/occlusion.md": "occlusion"}
LABELS = {"hgplvm_apf": "H-GPLVM + APF with back-off", "gpdm_apf": "GPDM (one per activity) + APF",
          "hgplvm_apf_flat": "H-GPLVM, full back-off (\"flat\")"}
ERRS = ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")
#: Where a page names a method otherwise.
PAGE_LABELS = {"occlusion": {"hgplvm_apf": "hierarchical (back-off stops at upper body)",
                             "hgplvm_apf_flat": "full back-off (\"flat\")"}}


def load_results(folder: str | Path = RESULTS) -> dict:
    """``{experiment: result}`` from ``folder/reproduce_EXPERIMENT.json``."""
    out = {}
    for name in EXPERIMENTS:
        path = Path(folder) / f"reproduce_{name}.json"
        with open(path, encoding="utf-8") as fh:
            out[name] = json.load(fh)
    return out


def mean_sd(method: dict, key: str) -> str:
    return f"{method[key]:.1f} ± {method[key + '_sd']:.1f}"


def _runs(result: dict) -> int:
    first = next(iter(result["methods"].values()))
    return len(first["seeds"]) * len(first.get("training_seeds", [0]))


def results_table(results: dict) -> str:
    """The Markdown block that goes between the README's markers."""
    novel, combined, occl = (results[n] for n in EXPERIMENTS)
    nm, cm, om = novel["methods"], combined["methods"], occl["methods"]
    paper = novel.get("paper", {})
    paper_cell = (f"{paper['hgplvm_apf']['optimistic_error_mm']:.1f} / {paper['hgplvm_apf']['weighted_error_mm']:.1f} "
                  f"vs GPDM {paper['gpdm_apf']['optimistic_error_mm']:.1f} / "
                  f"{paper['gpdm_apf']['weighted_error_mm']:.1f}") if paper else "–"
    arm = "right_arm"
    rows = [
        "| experiment | command | H-GPLVM + APF | baseline | paper |",
        "|---|---|---|---|---|",
        (f"| §5.1 novel poses, 3D (optimistic / weighted, mm) | `hgp-ppl reproduce novel-pose` | "
        f"{mean_sd(nm['hgplvm_apf'], 'optimistic_error_mm')} / {mean_sd(nm['hgplvm_apf'], 'weighted_error_mm')} | "
        f"GPDM {mean_sd(nm['gpdm_apf'], 'optimistic_error_mm')} / {mean_sd(nm['gpdm_apf'], 'weighted_error_mm')} | "
        f"{paper_cell} |"),
        (f"| §5.2 walking whilst waving, 9 points in 2D (3D optimistic / expected, mm) | "
        f"`hgp-ppl reproduce combined-pose` | {mean_sd(cm['hgplvm_apf'], 'optimistic_error_mm')} / "
        f"{mean_sd(cm['hgplvm_apf'], 'expected_error_mm')} | GPDM {mean_sd(cm['gpdm_apf'], 'optimistic_error_mm')} / "
        f"{mean_sd(cm['gpdm_apf'], 'expected_error_mm')} | pictures only |"),
        (f"| §5.3 occluded right arm in 2D (right-arm 3D expected, mm) | `hgp-ppl reproduce occlusion` | "
        f"{mean_sd(om['hgplvm_apf']['parts'][arm], 'expected_error_mm')} (stop at upper body) | "
        f"{mean_sd(om['hgplvm_apf_flat']['parts'][arm], 'expected_error_mm')} (full back-off) | pictures only |"),
    ]
    machines = {json.dumps(r.get("machine"), sort_keys=True) for r in results.values()}
    where = machine_text(next(iter(results.values()))) if len(machines) == 1 else "several machines (see the JSON files)"
    first = next(iter(nm.values()))
    k = len(first.get("training_seeds", [0]))
    sd_training = max(r[f"{e}_sd_training"] for res in (novel, combined) for r in res["methods"].values()
                      for e in ("optimistic_error_mm", "weighted_error_mm", "expected_error_mm")
                      if f"{e}_sd_training" in r)
    text = "\n".join(rows) + "\n\n" + (
        f"Each figure is the mean ± sd of {_runs(novel)} runs: models trained from {k} seeds of the "
        f"initialisation, each searched with {len(first['seeds'])} APF seeds (`--training-seeds {k}`). "
        f"Measured on {where}; printed from `docs/results/reproduce_*.json` by "
        f"`python -m hgp_ppl.experiments.published`. The sd between training seeds alone is at most "
        f"{sd_training:.1f} mm. Another machine trains a slightly different model (the objective does not "
        f"converge in 300 iterations) and lands within about that spread.")
    return text


def machine_text(result: dict) -> str:
    """The machine a result file records, in words (its cores, CPU, system, Python, JAX and devices)."""
    m = result.get("machine") or {}
    if not m:
        return "an unrecorded machine"
    return (f"{m.get('cpus', '?')} cores of {m.get('cpu') or m.get('architecture', 'an unnamed CPU')}, "
            f"{m.get('system', '?')}, Python {m.get('python', '?')}, JAX {m.get('jax', '?')} on "
            f"{', '.join(m.get('devices', ['?']))}")


def page_block(name: str, result: dict) -> str:
    """A reproduction page's block: the errors of every method (mean ± sd over
    all runs, the paper's beside them where it has them), each training seed's
    mean, the error by body part, the 2D reprojection error where there is one,
    the experiment's highlights, and where it was measured."""
    methods, paper = result["methods"], result.get("paper", {})
    labels = {**LABELS, **PAGE_LABELS.get(name, {})}
    first = next(iter(methods.values()))
    k, seeds = len(first.get("training_seeds", [0])), first["seeds"]
    head = "| method | optimistic (mm) | weighted (mm) | expected pose (mm) |" + (" paper opt / wtd |" if paper else "")
    lines = [(f"`hgp-ppl reproduce {name.replace('_', '-')} --training-seeds {k} --json "
             f"docs/results/reproduce_{name}.json`: models trained from {k} seeds of the initialisation, each "
             f"searched with APF seeds {seeds[0]}–{seeds[-1]}, so each figure is the mean ± sd of "
             f"{k * len(seeds)} runs. 3D marker error (all 15 markers, zero root):"), "", head,
             "|---|---|---|---|" + ("---|" if paper else "")]
    for key, r in methods.items():
        row = f"| {labels.get(key, key)} | " + " | ".join(mean_sd(r, e) for e in ERRS) + " |"
        if paper:
            row += (f" {paper[key]['optimistic_error_mm']:.1f} / {paper[key]['weighted_error_mm']:.1f} |"
                    if key in paper else " – |")
        lines.append(row)
    if k > 1:
        lines += ["", "Each training seed's mean over the APF seeds, optimistic (mm): " + "; ".join(
            f"{labels.get(key, key)} " + ", ".join(f"{v:.1f}" for v in r["optimistic_error_mm_per_training_seed"])
            for key, r in methods.items()) + "."]
    if first.get("parts"):
        lines += ["", "3D error by body part (mm, optimistic / weighted / expected; mean over the runs):", "",
                  "| part | " + " | ".join(labels.get(key, key) for key in methods) + " |",
                  "|---|" + "---|" * len(methods)]
        for part in first["parts"]:
            lines.append(f"| {part.replace('_', ' ')} | " + " | ".join(
                " / ".join(f"{r['parts'][part][e]:.1f}" for e in ERRS) for r in methods.values()) + " |")
    if "reprojection_error_mm" in first:
        lines += ["", "2D reprojection error over the observed markers (mm, optimistic / weighted / expected): "
                  + "; ".join(f"{labels.get(key, key)} " + " / ".join(
                      f"{r['reprojection_error_mm'][e]:.1f}" for e in ERRS) for key, r in methods.items()) + "."]
    for label, value in result.get("highlights", {}).items():
        if isinstance(value, dict):
            value = "; ".join(f"{labels.get(key, key)} " + (" / ".join(f"{x:.1f}" for x in v)
                              if isinstance(v, list) else f"{v:.1f}") for key, v in value.items())
        lines += ["", f"{label[0].upper() + label[1:]}: {value}."]
    lines += ["", (f"Measured on {machine_text(result)}; printed from `docs/results/reproduce_{name}.json` by "
              f"`python -m hgp_ppl.experiments.published`.")]
    return "\n".join(lines)


def replace_block(text: str, block: str, begin: str = BEGIN) -> str:
    """``text`` with what lies between ``begin`` and the next :data:`END` replaced by ``block``."""
    try:
        head, rest = text.split(begin, 1)
        _, tail = rest.split(END, 1)
    except ValueError:
        raise ValueError(f"no {begin} ... {END} block") from None
    return f"{head}{begin}\n{block}\n{END}{tail}"


def published(root: str | Path = ROOT, results: dict | None = None) -> dict:
    """``{path: text with every table replaced}`` for the README and the reproduction pages."""
    root = Path(root)
    results = results if results is not None else load_results(root / "docs" / "results")
    out = {}
    path = root / "README.md"
    out[path] = replace_block(path.read_text(encoding="utf-8"), results_table(results))
    for page, name in PAGES.items():
        path = root / page
        out[path] = replace_block(path.read_text(encoding="utf-8"), page_block(name, results[name]),
                                  begin=f"<!-- results: {name} -->")
    return out


def main(argv=None) -> int:
    """The command line: print the results table of ``docs/results``, or with
    ``--write`` put every generated table in its file, or with ``--check`` exit 1
    if a file's table is stale.  Returns the exit status."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", default=str(ROOT), help="the repository (default: this checkout)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--write", action="store_true", help="put every table in its file")
    g.add_argument("--check", action="store_true", help="exit 1 if a file's table is not the generated one")
    args = p.parse_args(argv)
    if not (args.write or args.check):
        print(results_table(load_results(Path(args.root) / "docs" / "results")))
        return 0
    stale = []
    for path, text in published(args.root).items():
        if path.read_text(encoding="utf-8") != text:
            stale.append(path)
            if args.write:
                path.write_text(text, encoding="utf-8")
    if args.check and stale:
        print("stale results tables in " + ", ".join(map(str, stale)) + ": run "
              "python -m hgp_ppl.experiments.published --write", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
