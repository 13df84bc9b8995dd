"""Startup and the compilation cache: what ``hgp-ppl`` imports before it needs
to, and where JAX's compiled programs go (issue 11, "seconds, not minutes").

Behaviour is asserted, not time: ``--help`` and argument errors import no JAX,
NumPy or plotting; a CLI run writes compiled programs to the folder it is
given, none when the cache is off, and a folder it cannot use is one warning
line, the command still succeeding.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import hgp_ppl
from hgp_ppl import cli
from hgp_ppl.compilation_cache import ENV_VAR, default_folder, resolve

HEAVY = ("jax", "jaxlib", "numpy", "scipy", "matplotlib", "arviz", "emcee", "optax", "blackjax")


def _python(code: str, *, env: dict | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, **(env or {})}, check=False)


# ---------------------------------------------------------------- lazy imports


def test_help_and_argument_errors_import_nothing_heavy():
    done = _python(f"""
        import contextlib, io, sys
        from hgp_ppl.cli import main
        codes = []
        for argv in (["--help"], ["--version"], ["train", "--help"], ["estimate", "--help"],
                     ["reproduce", "--help"], ["markers", "--help"], [], ["bogus"], ["estimate"],
                     ["reproduce", "nope"], ["train", "--out", "m.npz"]):
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                codes.append(main(argv))
        print(codes)
        print(sorted(m for m in {HEAVY!r} if m in sys.modules))
    """)
    assert done.returncode == 0, done.stderr
    codes, loaded = done.stdout.splitlines()
    assert codes == str([0, 0, 0, 0, 0, 0, 2, 2, 2, 2, 2])
    assert loaded == "[]"


def test_importing_the_package_imports_nothing_heavy_and_names_load_on_use():
    done = _python(f"""
        import sys
        import hgp_ppl, hgp_ppl.cli, hgp_ppl.cli_util, hgp_ppl.compilation_cache, samplers
        print(sorted(m for m in {HEAVY!r} if m in sys.modules))
        from hgp_ppl import load_trial, MARKER_NAMES
        print(callable(load_trial), len(MARKER_NAMES))
    """)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["[]", "True 15"]


def test_every_public_name_resolves():
    for name in hgp_ppl.__all__:
        assert getattr(hgp_ppl, name) is not None
    assert set(hgp_ppl.__all__) <= set(dir(hgp_ppl))
    with pytest.raises(AttributeError, match="no_such_name"):
        hgp_ppl.no_such_name  # noqa: B018
    from hgp_ppl import kinematics

    assert hgp_ppl.markers is kinematics.markers


def test_defaults_written_out_for_help_agree_with_their_sources():
    from hgp_ppl.experiments import EXPERIMENTS
    from hgp_ppl.training import FitConfig

    assert cli.DEFAULT_ITERATIONS == FitConfig.iterations
    assert cli.REPRODUCE_EXPERIMENTS == tuple(EXPERIMENTS)


# ---------------------------------------------------------------- where the cache is


def test_cache_folder_precedence(monkeypatch, tmp_path):
    for var in (ENV_VAR, "JAX_COMPILATION_CACHE_DIR"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "data-cache"))  # does not move it
    assert resolve() == default_folder() == tmp_path / "xdg" / "hgp-ppl" / "jax"
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax-own"))
    assert resolve() == tmp_path / "jax-own"
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "ours"))
    assert resolve() == tmp_path / "ours"
    assert resolve(tmp_path / "given") == tmp_path / "given"
    for off in ("off", "OFF", "none", "0", "false", "no"):
        assert resolve(off) is None
        monkeypatch.setenv(ENV_VAR, off)
        assert resolve() is None
    assert resolve(tmp_path / "given") == tmp_path / "given"  # the option beats the variable


# ---------------------------------------------------------------- the cache, as the CLI uses it


def _markers(data_dir, *extra, env=None) -> subprocess.CompletedProcess:
    argv = [sys.executable, "-m", "hgp_ppl", *extra, "markers", "--asf", str(data_dir / "35" / "35.asf"),
            "--amc", str(data_dir / "35" / "35_01.amc"), "--frames", "1:3", "--format", "csv"]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", **(env or {})}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env, check=False)


def _entries(folder: Path) -> set[str]:
    return {p.name for p in folder.rglob("*-cache")} if folder.exists() else set()


def test_a_run_writes_compiled_programs_and_the_next_run_reuses_them(data_dir, tmp_path):
    folder = tmp_path / "jax-cache"
    first = _markers(data_dir, "--compilation-cache", str(folder), env={ENV_VAR: "off"})
    assert first.returncode == 0, first.stderr
    written = _entries(folder)
    assert written, "no compiled program was written"
    again = _markers(data_dir, env={ENV_VAR: str(folder)})  # the variable, this time
    assert again.returncode == 0 and again.stdout == first.stdout
    assert _entries(folder) == written  # every program came from the cache: none new


def test_off_writes_nothing(data_dir, tmp_path):
    xdg = tmp_path / "xdg"
    for extra, env in ((("--compilation-cache", "off"), {}), ((), {ENV_VAR: "off"})):
        done = _markers(data_dir, *extra, env={"XDG_CACHE_HOME": str(xdg), **env})
        assert done.returncode == 0, done.stderr
        assert done.stderr == ""
    assert not (xdg / "hgp-ppl" / "jax").exists()


def test_a_folder_that_cannot_be_made_is_one_warning_line(data_dir, tmp_path):
    (tmp_path / "afile").write_text("")
    bad = tmp_path / "afile" / "jax"  # under a file: not even root can make it
    done = _markers(data_dir, "--compilation-cache", str(bad))
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.splitlines()) == 1 + 2 * 15
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hgp-ppl: warning: compilation cache {bad}: "), done.stderr
    assert (tmp_path / "afile").read_text() == ""


def test_the_option_also_follows_the_subcommand(capsys, tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(cli, "use_compilation_cache", lambda args: seen.append(args.compilation_cache))
    monkeypatch.setitem(cli.COMMANDS, "noop", cli.Command("nothing", lambda p: None, lambda args: 0))
    assert cli.main(["noop"]) == 0
    assert cli.main(["--compilation-cache", "off", "noop"]) == 0
    assert cli.main(["noop", "--compilation-cache", str(tmp_path)]) == 0
    assert seen == [None, "off", str(tmp_path)]


def test_fast_compilation_flags_are_added_before_the_backend_starts_and_never_override():
    code = """
        import os, json
        from hgp_ppl.compilation_cache import prefer_fast_compilation
        before = prefer_fast_compilation(("--xla_backend_optimization_level=1",))
        flags = os.environ.get("XLA_FLAGS", "")
        import jax
        jax.numpy.ones(2).block_until_ready()  # the backend starts, reading the flags
        after = prefer_fast_compilation(("--xla_cpu_use_fusion_emitters=false",))
        print(json.dumps([before, flags, after, os.environ.get("XLA_FLAGS", "")]))
    """
    import json

    base = {"XLA_FLAGS": "", "HGP_PPL_FAST_COMPILE": "on"}  # _python starts from this process's environment

    out = json.loads(_python(code, env=base).stdout.strip().splitlines()[-1])
    # Added before the backend starts; too late (False, nothing changed) after it.
    assert out == [True, "--xla_backend_optimization_level=1", False, "--xla_backend_optimization_level=1"]
    # A value the user set is kept, not overridden or doubled.
    mine = _python(code, env={**base, "XLA_FLAGS": "--xla_backend_optimization_level=3"}).stdout.splitlines()[-1]
    assert json.loads(mine)[1] == "--xla_backend_optimization_level=3"
    # HGP_PPL_FAST_COMPILE=off: XLA's defaults.
    off = json.loads(_python(code, env={**base, "HGP_PPL_FAST_COMPILE": "off"}).stdout.splitlines()[-1])
    assert off[0] is False and off[1] == ""
