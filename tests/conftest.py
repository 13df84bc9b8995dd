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
SUITE_CACHE = enable_compilation_cache()


@pytest.fixture(autouse=True)
def _suite_compilation_cache():
    """Every test starts on the suite's persistent compilation cache: an in-process
    ``cli.main([... "--compilation-cache", DIR|off ...])`` leaves JAX on that folder (or
    on none) for the rest of the worker process, and every test after it would then
    compile its programs afresh instead of loading what other workers compiled."""
    from hgp_ppl.compilation_cache import active_folder

    if active_folder() != SUITE_CACHE:
        enable_compilation_cache(SUITE_CACHE if SUITE_CACHE is not None else "off")
    yield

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


# ---------------------------------------------------------------- the documentation site, built once

ROOT = Path(__file__).resolve().parents[1]


def _shared_tmp(tmp_path_factory) -> Path:
    """A folder every pytest-xdist worker of this run sees (the run's base temp folder)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


def mkdocs_env() -> dict[str, str]:
    """The environment of an ``mkdocs build``: the data folder for pages whose code runs at build
    time, a headless matplotlib, and JAX's persistent compilation cache (the suite's folder), so
    the pages' programs that the suite compiles too (or a previous run did) are compiled once."""
    from hgp_ppl.compilation_cache import active_folder

    env = dict(os.environ, NO_MKDOCS_2_WARNING="1", MPLBACKEND="Agg")
    if "HGP_PPL_DATA_DIR" not in env and DEFAULT_DATA.is_dir():
        env["HGP_PPL_DATA_DIR"] = str(DEFAULT_DATA)
    folder = active_folder()
    if folder is not None:  # JAX reads these at start-up: pages that never enable the cache use it too
        env.setdefault("JAX_COMPILATION_CACHE_DIR", str(folder))
        env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
        env.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
    return env


def mkdocs_build(config: Path, site: Path, timeout: float = 1200):
    """``mkdocs build --strict`` of ``config`` into ``site`` (a subprocess.CompletedProcess)."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config),
                           "--site-dir", str(site)], cwd=config.parent, env=mkdocs_env(),
                          capture_output=True, text=True, timeout=timeout, check=False)


@pytest.fixture(scope="session")
def site_build(tmp_path_factory):
    """The repository's site (mkdocs.yml), built once per test run with ``--strict``, running
    its tutorials: ``(returncode, stdout, stderr, site folder)``.

    tests/test_docs_site.py checks the build and its API pages, tests/test_site_browser.py opens
    pages in a browser; the build takes minutes, so the first worker to ask builds it under a
    lock and the others read its record."""
    import fcntl
    import json

    pytest.importorskip("mkdocs")
    shared = _shared_tmp(tmp_path_factory)
    site, record = shared / "site", shared / "site-build.json"
    with open(shared / "site-build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not record.is_file():
                done = mkdocs_build(ROOT / "mkdocs.yml", site)
                record.write_text(json.dumps([done.returncode, done.stdout, done.stderr]), encoding="utf-8")
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    code, out, err = json.loads(record.read_text(encoding="utf-8"))
    return code, out, err, site
