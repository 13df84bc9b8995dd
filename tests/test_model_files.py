"""Model files (H-GPLVM and GPDM) are untrusted input: a NaN, a wrong shape,
an out-of-range index, an inconsistent description or a huge entry is a
one-line ParseError naming the file, never a traceback, a silent NaN or an
exhausted memory; a model that cannot be loaded back is not saved."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import struct
import subprocess
import sys
import zipfile
import zlib
from pathlib import Path

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from hgp_ppl.cli import main
from hgp_ppl.errors import DataError, ParseError
from hgp_ppl.io import load_model, save_model
from hgp_ppl.kernels import RBFBiasParams
from hgp_ppl.model import HGPLVM
from hgp_ppl.observation import observe
from hgp_ppl.state import TrainedGPDM
from hgp_ppl.training import FitConfig, fit
from samplers.base import logdensity


class Base:
    """The tiny model of this module, its file, and that file's entries."""

    def __init__(self, model: HGPLVM, path: Path):
        self.model, self.path = model, path
        with np.load(path, allow_pickle=False) as z:
            self.arrays = {k: z[k] for k in z.files}
        self.meta = json.loads(self.arrays["meta.json"].tobytes())
        self.observation = observe(np.asarray(model.training_markers()[0]))

    def write(self, path: Path, arrays: dict | None = None, meta: dict | None = None) -> Path:
        out = dict(self.arrays if arrays is None else arrays)
        if meta is not None:
            out["meta.json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
        np.savez(path, **out)
        return path

    def mutated(self, path: Path, key: str, fn) -> Path:
        arrays = dict(self.arrays)
        arrays[key] = fn(arrays[key].copy())
        return self.write(path, arrays)


@pytest.fixture(scope="module")
def base(train_trials, tmp_path_factory) -> Base:
    model = HGPLVM(fit(train_trials, config=FitConfig(iterations=5), progress=False), train_trials[0].skeleton)
    path = tmp_path_factory.mktemp("model") / "tiny.npz"
    model.save(path, extra={"train": ["86_07:2052:2212:4", "91_26:1288:1448:4"]})
    return Base(model, path)


def _set(value, index=None):
    def fn(x):
        x = x.astype(np.float64)
        if index is None:
            x[...] = value
        else:
            x[index] = value
        return x

    return fn


def _refused(path, match) -> ParseError:
    with pytest.raises(ParseError, match=match) as info:
        HGPLVM.load(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)
    return info.value


# ---------------------------------------------------------------- finite values


@pytest.mark.parametrize("key, index, value", [
    ("kernels/head", None, np.nan),
    ("kernels/lower_body", 1, np.inf),
    ("root_kernels/1", 0, -np.inf),
    ("latents/left_leg", (3, 1), np.nan),
    ("root_latents/0", (0, 0), np.inf),
    ("poses", (10, 7), np.nan),
    ("leaf_mean/abdomen", 0, np.nan),
    ("leaf_scale/head", 2, np.nan),
    ("objective", -1, np.nan),
])
def test_non_finite_values_are_refused(base, tmp_path, key, index, value):
    path = base.mutated(tmp_path / "bad.npz", key, _set(value, index))
    err = _refused(path, f"{key} holds {value}")
    assert "expected finite numbers" in str(err)


@pytest.mark.parametrize("key, fn, match", [
    ("leaf_scale/head", _set(0.0, 1), r"leaf_scale/head holds 0, expected values in \[1e-06, 1e\+06\]"),
    ("leaf_scale/left_arm", _set(-2.0, 0), r"leaf_scale/left_arm holds -2"),
    ("kernels/head", _set(800.0, 0), r"kernels/head holds 800, expected values in \[-30, 15\]"),
    ("poses", _set(1e300, (0, 0)), r"poses holds 1e\+300, expected values in \[-1e\+06, 1e\+06\]"),
])
def test_implausible_values_are_refused(base, tmp_path, key, fn, match):
    _refused(base.mutated(tmp_path / "bad.npz", key, fn), match)


def test_a_nan_model_is_one_line_exit_2_not_a_nan_result(base, tmp_path, capsys, data_dir):
    """The issue's case: NaN kernel parameters gave exit 0, "mean optimistic nan mm"
    and a --json file holding a bare NaN."""
    path = base.mutated(tmp_path / "nan.npz", "kernels/head", _set(np.nan))
    out = tmp_path / "result.json"
    code = main(["estimate", "--model", str(path), "--test", "35_01:1:10:4", "--particles", "4", "--layers", "1",
                 "--quiet", "--json", str(out), "--data-dir", str(data_dir)])
    stdout, stderr = capsys.readouterr()
    assert code == 2, (stdout, stderr)
    assert stderr.splitlines() == [(f"hgp-ppl estimate: error: {path}: kernels/head holds nan (4 non-finite "
                                    "value(s)), expected finite numbers")]
    assert "nan" not in stdout
    assert not out.exists()


# ---------------------------------------------------------------- indices and shapes


def _channels(base, leaf):
    return base.arrays[f"leaf_channels/{leaf}"]


@pytest.mark.parametrize("leaf, fn, match", [
    ("head", lambda x: x + 100, r"leaf_channels/head holds \[\d+, .*\], expected pose channels in \[0, 50\)"),
    ("abdomen", lambda x: x - 50, r"leaf_channels/abdomen holds \[-\d+.*expected pose channels in \[0, 50\)"),
    ("head", lambda x: np.r_[x[:-1], x[0]], r"leaf_channels/head repeats a channel"),
    ("head", lambda x: x.astype(np.float64), r"leaf_channels/head has dtype float64, expected an integer array"),
    ("head", lambda x: x.reshape(1, -1), r"leaf_channels/head has shape \(1, \d+\), expected \(any,\)"),
])
def test_bad_leaf_channels_are_refused(base, tmp_path, leaf, fn, match):
    """Out-of-range channels gave an IndexError traceback."""
    _refused(base.mutated(tmp_path / "bad.npz", f"leaf_channels/{leaf}", fn), match)


def test_overlapping_or_foreign_leaf_channels_are_refused(base, tmp_path):
    arrays = dict(base.arrays)
    arrays["leaf_channels/head"] = _channels(base, "abdomen")[:len(_channels(base, "head"))]
    _refused(base.write(tmp_path / "overlap.npz", arrays), r"leaf_channels/(head|abdomen) repeats a channel or "
                                                           r"shares one with another leaf")
    arrays = dict(base.arrays)  # in range, no overlap, but another leaf's bones
    assert len(_channels(base, "head")) == len(_channels(base, "abdomen"))
    arrays["leaf_channels/head"], arrays["leaf_channels/abdomen"] = _channels(base, "abdomen"), _channels(base, "head")
    _refused(base.write(tmp_path / "swapped.npz", arrays),
             r"leaf_channels/abdomen are \[\d+, .*\], expected \[\d+, .*\], the pose channels of its bones "
             r"lowerback, upperback, thorax")


@pytest.mark.parametrize("key, shape, match", [
    ("latents/head", (80, 3), r"latents/head has shape \(80, 3\), expected \(80, 2\)"),
    ("root_latents/0", (39, 2), r"root_latents/0 has shape \(39, 2\), expected \(40, 2\)"),
    ("kernels/head", (3,), r"kernels/head has shape \(3,\), expected \(4,\)"),
    ("poses", (80, 49), r"poses has shape \(80, 49\), expected \(80, 50\)"),
    ("poses", (4000,), r"poses has shape \(4000,\), expected \(80, 50\)"),
    ("frame_numbers/1", (39,), r"frame_numbers/1 has shape \(39,\), expected \(40,\)"),
])
def test_inconsistent_shapes_are_refused(base, tmp_path, key, shape, match):
    def fn(x):
        return np.resize(x, shape)

    _refused(base.mutated(tmp_path / "bad.npz", key, fn), match)


def test_leaf_means_and_scales_match_the_leaf_channels(base, tmp_path):
    _refused(base.mutated(tmp_path / "bad.npz", "leaf_mean/head", lambda x: x[:-1]),
             r"leaf_mean/head has shape \(\d+,\), expected \(\d+,\)")
    _refused(base.mutated(tmp_path / "bad2.npz", "leaf_scale/right_arm", lambda x: np.r_[x, 1.0]),
             r"leaf_scale/right_arm has shape")


def _meta(base, edit):
    meta = json.loads(json.dumps(base.meta))
    edit(meta)
    return meta


@pytest.mark.parametrize("edit, match", [
    (lambda m: m["activities"][1].update(rows=[41, 80]), r"activities\[1\]\.rows is \[41, 80\], expected \[40, STOP\]"),
    (lambda m: m["activities"][0].update(rows=[1, 40]), r"activities\[0\]\.rows is \[1, 40\], expected \[0, STOP\]"),
    (lambda m: m["activities"][1].update(rows=[40, 79]), r"poses has shape \(80, 50\), expected \(79, 50\)"),
    (lambda m: m["activities"][1].update(rows=[40, 40]), r"with STOP > 40"),
    (lambda m: m["activities"].append({"name": "x", "rows": [80, 90]}), r"expected \(90, 50\)"),
    (lambda m: m["tree"].append(dict(m["tree"][1])), r"bad tree in meta.json \(tree spec: duplicate node names"),
    (lambda m: m["tree"][1].update(parent=None), r"tree spec: expected exactly one root node"),
    (lambda m: m["tree"][2].update(parent="nowhere"), r"tree spec: node '\w+' has unknown parent 'nowhere'"),
    (lambda m: m["tree"][4].update(latent_dim=3), r"latents/\w+ has shape \(80, 2\), expected \(80, 3\)"),
    (lambda m: m["tree"][4].update(latent_dim="2"), r"tree\[4\]\.latent_dim is '2', expected an integer"),
    (lambda m: m["skeleton"]["bones"][15].update(dofs=[], limits=[]), r"expected \(80, 47\)"),
    (lambda m: m["skeleton"]["bones"][4].update(name="ltoe"), r"skeleton cannot carry the pose vector .*'ltoes'"),
    (lambda m: m["skeleton"]["bones"][18].update(name="lulna"), r"parent 'lradius', expected 'root' or a bone"),
    (lambda m: m["tree"][4].update(bones=m["tree"][4]["bones"] + ["tail"]), r"lists bone\(s\) tail, which have"),
    (lambda m: m["skeleton"].update(length_unit=0), r"skeleton\.length_unit is 0\.0, expected a positive number"),
    (lambda m: m["skeleton"]["bones"][3].update(length=1e300), r"bone 'lfoot' is [0-9.e+]+ mm long, expected at most"),
    (lambda m: m["skeleton"]["bones"][0].update(parent="lhand"), r"expected 'root' or a bone listed before it"),
    (lambda m: m.update(converged="yes"), r"meta\.json\.converged is 'yes', expected true or false"),
    (lambda m: m["config"].update(surprise=1), r"config has unknown field 'surprise'"),
    (lambda m: m["config"].update(iterations=2.5), r"config\.iterations is 2\.5, expected an integer"),
    (lambda m: m.pop("activities"), r"activities is None, expected a list"),
    (lambda m: m.update(extra=[1]), r"extra is \[1\], expected an object"),
    (lambda m: m.update(format="x"), r"expected format 'hgp-ppl-model' in meta.json, got 'x'"),
])
def test_inconsistent_descriptions_are_refused(base, tmp_path, edit, match):
    _refused(base.write(tmp_path / "bad.npz", meta=_meta(base, edit)), match)


def test_oversized_meta_json_is_refused_unread(base, tmp_path):
    arrays = dict(base.arrays)
    arrays["meta.json"] = np.zeros(5 * 2**20, np.uint8)
    _refused(base.write(tmp_path / "bad.npz", arrays), r"entry meta.json is \d+ bytes uncompressed, more than the")


# ---------------------------------------------------------------- saving


def _with(trained, **changes):
    return dataclasses.replace(trained, **changes)


def test_a_model_that_could_not_be_loaded_is_not_saved(base, tmp_path):
    tr = base.model.trained
    kernels = dict(tr.kernels)
    kernels["head"] = RBFBiasParams(*(np.full(4, np.nan)))
    path = tmp_path / "m.npz"
    with pytest.raises(DataError, match=rf"^{path}: model not written: kernels/head holds nan"):
        save_model(path, _with(tr, kernels=kernels), base.model.skeleton)
    with pytest.raises(DataError, match=r"not written: the model's meta.json holds a non-finite number at extra.x "
                                        r"\(nan\)"):
        base.model.save(path, extra={"x": float("nan")})
    assert os.listdir(tmp_path) == []


def test_meta_json_is_strict_json_even_with_infinite_joint_limits(base, tmp_path):
    skel = base.model.skeleton
    bones = tuple(dataclasses.replace(b, limits=((-np.inf, np.inf),) * len(b.dofs)) if b.name == "lfemur" else b
                  for b in skel.bones)
    skeleton = dataclasses.replace(skel, bones=bones, _index={})
    path = tmp_path / "m.npz"
    HGPLVM(base.model.trained, skeleton).save(path)
    with np.load(path, allow_pickle=False) as z:
        text = z["meta.json"].tobytes().decode()

    def refuse(name):
        raise AssertionError(f"meta.json holds {name}")

    json.loads(text, parse_constant=refuse)
    _, back, _ = load_model(path)
    assert back.bone("lfemur").limits == ((-np.inf, np.inf),) * 3
    assert back.bones == skeleton.bones


def test_an_interrupted_save_keeps_the_old_file_and_leaves_no_temporary(base, tmp_path, monkeypatch):
    path = tmp_path / "m.npz"
    path.write_bytes(b"the previous model")

    def interrupted(fh, **arrays):
        fh.write(b"PK half an archive")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", interrupted)
    with pytest.raises(KeyboardInterrupt):
        base.model.save(path)
    assert os.listdir(tmp_path) == ["m.npz"]
    assert path.read_bytes() == b"the previous model"


# ---------------------------------------------------------------- entry sizes


def _zip_with_zero_entry(src: Path, dest: Path, name: str, nbytes: int) -> None:
    """``src`` plus (or with, replacing) entry ``name``: a float64 .npy of ``nbytes``
    zero bytes, deflated, crafted in about a second and 2 MB of memory: the
    deflate stream is one fully flushed 16 MiB block of zeros repeated."""
    assert nbytes % 2**24 == 0
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (nbytes // 8,)})
    header = header.getvalue()
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    head = comp.compress(header) + comp.flush(zlib.Z_FULL_FLUSH)
    block = zlib.compressobj(9, zlib.DEFLATED, -15)
    zeros = block.compress(bytes(2**24)) + block.flush(zlib.Z_FULL_FLUSH)
    stream = head + zeros * (nbytes // 2**24) + b"\x03\x00"  # ... and an empty final block
    crc, chunk = zlib.crc32(header), bytes(2**24)
    for _ in range(nbytes // 2**24):
        crc = zlib.crc32(chunk, crc)
    entry = f"{name}.npy"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if info.filename != entry:
                zout.writestr(info.filename, zin.read(info))
        zout.writestr(zipfile.ZipInfo(entry), stream, compress_type=zipfile.ZIP_STORED)
    # Turn the stored entry into the deflated one it holds: method, CRC, size.
    raw = bytearray(dest.read_bytes())
    with zipfile.ZipFile(dest) as z:
        offset = z.getinfo(entry).header_offset
    struct.pack_into("<H", raw, offset + 8, 8)
    struct.pack_into("<I", raw, offset + 14, crc)
    struct.pack_into("<I", raw, offset + 22, len(header) + nbytes)
    cd = raw.rfind(b"PK\x01\x02" + raw[offset + 4:offset + 6])
    while raw[cd + 46:cd + 46 + len(entry)] != entry.encode():
        cd = raw.rfind(b"PK\x01\x02", 0, cd)
    struct.pack_into("<H", raw, cd + 10, 8)
    struct.pack_into("<I", raw, cd + 16, crc)
    struct.pack_into("<I", raw, cd + 24, len(header) + nbytes)
    dest.write_bytes(bytes(raw))


LOAD_AND_MEASURE = """
import json, resource, sys, time
from hgp_ppl.errors import ParseError
from hgp_ppl.io import load_model
for path in sys.argv[1:]:
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.perf_counter()
    try:
        load_model(path)
        outcome = "loaded"
    except ParseError as err:
        outcome = "ParseError: " + str(err)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    print(json.dumps({"outcome": outcome, "seconds": time.perf_counter() - start, "peak_mb": peak / 1024}))
"""


def test_a_huge_entry_costs_neither_time_nor_memory(base, tmp_path):
    """The issue's case: a 2 MB file with an extra 2 GiB zero entry loaded in
    11 s using 2.3 GB.  Entries the description does not name are not read; a
    named entry over the size cap is refused before it is read."""
    extra, big = tmp_path / "extra.npz", tmp_path / "big.npz"
    _zip_with_zero_entry(base.path, extra, "junk", 2**31)
    assert extra.stat().st_size < 4 * 2**20
    with zipfile.ZipFile(extra) as z:
        assert z.getinfo("junk.npy").file_size > 2**31
    _zip_with_zero_entry(base.path, big, "objective", 2**31)
    run = subprocess.run([sys.executable, "-c", LOAD_AND_MEASURE, str(extra), str(big)], capture_output=True,
                         check=False, text=True, timeout=120, cwd=Path(__file__).resolve().parents[1])
    assert run.returncode == 0, run.stderr
    (ignored, refused) = [json.loads(line) for line in run.stdout.splitlines()]
    assert ignored["outcome"] == "loaded"
    assert refused["outcome"].startswith(f"ParseError: {big}: entry objective is {2**31 + 128} bytes "
                                         "uncompressed, more than the 268435456")
    for r in (ignored, refused):
        assert r["seconds"] < 3.0 and r["peak_mb"] < 100, r


# ---------------------------------------------------------------- GPDM files


@pytest.fixture(scope="module")
def gpdms():
    rng = np.random.default_rng(0)

    def one(name, n):
        poses = rng.normal(size=(n, 50))
        return TrainedGPDM(name, np.arange(1, 2 * n, 2), poses, poses.mean(0), poses.std(0),
                           rng.normal(size=(n, 2)), RBFBiasParams(*np.log([1.0, 1.0, 0.1, 0.01])),
                           np.log([1.0, 1.0, 0.1, 0.01]), np.linspace(10.0, 1.0, 4))

    return [one("a", 6), one("b", 8)]


def test_gpdm_files_are_checked_like_model_files(gpdms, skel35, tmp_path):
    from hgp_ppl.gpdm import GPDMModel, load_gpdms, save_gpdms

    path = tmp_path / "g.npz"
    save_gpdms(path, gpdms, skel35)
    back, skeleton = load_gpdms(path)
    assert [g.name for g in back] == ["a", "b"] and skeleton.bones == skel35.bones
    np.testing.assert_array_equal(back[1].latents, gpdms[1].latents)
    GPDMModel(back, skeleton)  # it makes a model
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    cases = [("1/latents", lambda x: np.where(x > 0, np.nan, x), r"1/latents holds nan"),
             ("0/scale", lambda x: -x, r"0/scale holds -\d"),
             ("0/poses", lambda x: x[:, :49], r"0/poses has shape \(6, 49\), expected \(any, 50\)"),
             ("1/frame_numbers", lambda x: x[:-1], r"1/frame_numbers has shape \(7,\), expected \(8,\)"),
             ("0/dynamics_kernel", lambda x: x + 1000, r"0/dynamics_kernel holds 1000")]
    for key, fn, match in cases:
        bad = dict(arrays)
        bad[key] = fn(bad[key])
        np.savez(tmp_path / "bad.npz", **bad)
        with pytest.raises(ParseError, match=match):
            load_gpdms(tmp_path / "bad.npz")
    nan = [dataclasses.replace(gpdms[0], mean=np.full(50, np.nan)), gpdms[1]]
    with pytest.raises(DataError, match=r"GPDMs not written: 0/mean holds nan"):
        save_gpdms(tmp_path / "nan.npz", nan, skel35)
    assert not (tmp_path / "nan.npz").exists()


def test_an_interrupted_gpdm_save_leaves_no_temporary(gpdms, skel35, tmp_path, monkeypatch):
    from hgp_ppl.gpdm import save_gpdms

    def interrupted(fh, **arrays):
        fh.write(b"PK")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", interrupted)
    with pytest.raises(KeyboardInterrupt):
        save_gpdms(tmp_path / "g.npz", gpdms, skel35)
    assert os.listdir(tmp_path) == []


# ---------------------------------------------------------------- fuzzing


def _meta_paths(obj, prefix=()):
    """Every (path) into a JSON value, containers included."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _meta_paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _meta_paths(v, prefix + (i,))
    return out


ODD_VALUES = [None, True, False, 0, -1, 1, 2, 3, 2.5, -1e300, 1e300, 10**30, -(10**30), "", "x", "root", "XYZ",
              [], [0], [0, 0], [[0, 1]], {}, {"a": 1}, float("nan"), float("inf")]
DTYPES = [np.float32, np.float16, np.int64, np.int32, np.int8, np.uint8, np.bool_, np.complex64, "U3", "S2"]
FUZZ = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                          HealthCheck.function_scoped_fixture])

_jitted_logdensity = jax.jit(lambda model, position, observation: logdensity(model, position, observation))


def _loads_to_a_finite_model_or_parse_error(base, path):
    try:
        model = HGPLVM.load(path)
    except ParseError as err:
        assert str(err).startswith(f"{path}: ") and "\n" not in str(err)
        event("ParseError")
        return
    event("loaded")
    for i in (0, model.trained.poses.shape[0] - 1):
        position, _ = model.training_position(i)
        value = float(_jitted_logdensity(model, position, base.observation))
        assert np.isfinite(value), (path, i, value)


@pytest.mark.filterwarnings("ignore::RuntimeWarning", "ignore::numpy.exceptions.ComplexWarning")  # the casts
@FUZZ
@given(data=st.data())
def test_fuzzed_archives_load_finitely_or_raise_parse_error(base, tmp_path, data):
    keys = sorted(k for k in base.arrays if k != "meta.json")
    arrays = dict(base.arrays)
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        key = data.draw(st.sampled_from(sorted(k for k in arrays if k != "meta.json")), label="key")
        x = arrays[key]
        how = data.draw(st.sampled_from(["delete", "rename", "dtype", "shape", "value", "object"]), label="how")
        if how == "delete":
            arrays.pop(key)
        elif how == "rename":
            arrays[data.draw(st.sampled_from(keys + ["latents/nowhere", "junk"]), label="to")] = arrays.pop(key)
        elif how == "dtype" and x.dtype != object:  # an earlier "object" mutation holds None: no cast of it exists
            arrays[key] = x.astype(data.draw(st.sampled_from(DTYPES), label="dtype"))
        elif how == "shape":
            shape = data.draw(st.lists(st.integers(0, 90), min_size=0, max_size=3), label="shape")
            arrays[key] = np.resize(x, tuple(shape))
        elif how == "value" and x.size and x.dtype != object:
            y = x.astype(np.float64)
            y.flat[data.draw(st.integers(0, x.size - 1), label="at")] = data.draw(
                st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, 0.0, -1.0, 60.0]), label="value")
            arrays[key] = y.astype(x.dtype) if x.dtype.kind == "f" else y
        elif how == "object":
            arrays[key] = np.array([1, None], dtype=object)
    path = tmp_path / "fuzz.npz"
    np.savez(path, **arrays)
    raw = path.read_bytes()
    cut = data.draw(st.one_of(st.none(), st.integers(0, len(raw) - 1)), label="truncate")
    if cut is not None:
        path.write_bytes(raw[:cut])
    flip = data.draw(st.one_of(st.none(), st.integers(0, len(raw) - 1)), label="flip")
    if flip is not None and cut is None:
        path.write_bytes(raw[:flip] + bytes([raw[flip] ^ 0xFF]) + raw[flip + 1:])
    _loads_to_a_finite_model_or_parse_error(base, path)


@FUZZ
@given(data=st.data())
def test_fuzzed_descriptions_load_finitely_or_raise_parse_error(base, tmp_path, data):
    meta = json.loads(json.dumps(base.meta))
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        paths = [p for p in _meta_paths(meta) if p]
        where = data.draw(st.sampled_from(paths), label="path")
        parent = meta
        for k in where[:-1]:
            parent = parent[k]
        how = data.draw(st.sampled_from(["delete", "replace", "scale"]), label="how")
        if how == "delete":
            del parent[where[-1]]
        elif how == "replace":
            parent[where[-1]] = data.draw(st.sampled_from(ODD_VALUES), label="value")
        elif isinstance(parent[where[-1]], (int, float)) and not isinstance(parent[where[-1]], bool):
            parent[where[-1]] = parent[where[-1]] * data.draw(st.sampled_from([-1, 0, 2, 1e6, 1e300]), label="by")
    arrays = dict(base.arrays)
    arrays["meta.json"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)  # NaN/Infinity tokens included
    path = tmp_path / "fuzz.npz"
    np.savez(path, **arrays)
    _loads_to_a_finite_model_or_parse_error(base, path)
