"""Shared fixtures: the real CMU data directory and session-wide parsed data."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hgp_ppl.compilation_cache import enable_compilation_cache, prefer_fast_compilation

# The suite compiles hundreds of programs and runs each briefly, so it asks XLA
# for the cheapest code generation (LLVM -O0, the older fusion emitters): a
# fresh clone's suite took 10 min with the CLI's -O1 and 6 min with these, same
# tests, same results.  The trainers pin their own options, so models train as
# in the CLI.  Set before JAX starts its backend; CLI subprocesses inherit it.
# The persistent compilation cache is shared with those subprocesses and with
# the next run of the suite.
prefer_fast_compilation(("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false"))
enable_compilation_cache()

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"


def _data_dir() -> Path:
    return Path(os.environ.get("HGP_PPL_DATA_DIR") or DEFAULT_DATA)


@pytest.fixture(scope="session")
def data_dir() -> Path:
    d = _data_dir()
    if not (d / "35" / "35.asf").is_file():
        pytest.fail(f"CMU data not found in {d}; set HGP_PPL_DATA_DIR")
    return d


@pytest.fixture(scope="session")
def bvh_dir(data_dir) -> Path:
    return data_dir.parent / "cmu-bvh-excerpts"


@pytest.fixture(scope="session")
def skel35(data_dir):
    from hgp_ppl import load_skeleton

    return load_skeleton("35", data_dir=data_dir)


@pytest.fixture(scope="session")
def walk35(data_dir):
    from hgp_ppl import load_trial

    return load_trial("35_01", range(1, 358, 4), data_dir=data_dir)


#: The two §5.1 training cycles (docs/reproduce-novel-pose.md), 40 frames each.
TRAIN_SPECS = ("86_07:2052:2212:4", "91_26:1288:1448:4")


@pytest.fixture(scope="session")
def train_trials(data_dir):
    from hgp_ppl.training import load_training_trials

    return load_training_trials(TRAIN_SPECS, skeleton="35", data_dir=data_dir)


@pytest.fixture(scope="session")
def trained(train_trials):
    """One small H-GPLVM for the whole session (fewer iterations than the default)."""
    from hgp_ppl.training import FitConfig, fit

    return fit(train_trials, config=FitConfig(iterations=200), progress=False)


@pytest.fixture(scope="session")
def model(trained, train_trials):
    from hgp_ppl.model import HGPLVM

    return HGPLVM(trained, train_trials[0].skeleton)
