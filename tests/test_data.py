"""The data layer: finding, downloading, caching and rendering CMU trials."""

from __future__ import annotations

import http.server
import socket
import threading
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np
import pytest

from hgp_ppl import DataError, load_skeleton, load_trial, parse_trial_spec
from hgp_ppl.data import find_file, parse_frames
from hgp_ppl.kinematics import MARKER_NAMES, build_markers, markers

_markers_batch = jax.jit(jax.vmap(markers, in_axes=(None, 0, 0)))


def trial_markers(trial) -> np.ndarray:
    """(frames, 15, 3) markers in mm of a loaded trial, root included."""
    return np.asarray(_markers_batch(build_markers(trial.skeleton), trial.channels, trial.root))


# ---------------------------------------------------------------- synthetic CMU-like files

# (bone, parent, direction, dofs) of the CMU hierarchy, parents first.
_BONES = [
    ("lhipjoint", "root", (0.7, -0.7, 0), ""), ("lfemur", "lhipjoint", (0, -1, 0), "rx ry rz"),
    ("ltibia", "lfemur", (0, -1, 0), "rx"), ("lfoot", "ltibia", (0, 0, 1), "rx rz"),
    ("ltoes", "lfoot", (0, 0, 1), "rx"),
    ("rhipjoint", "root", (-0.7, -0.7, 0), ""), ("rfemur", "rhipjoint", (0, -1, 0), "rx ry rz"),
    ("rtibia", "rfemur", (0, -1, 0), "rx"), ("rfoot", "rtibia", (0, 0, 1), "rx rz"),
    ("rtoes", "rfoot", (0, 0, 1), "rx"),
    ("lowerback", "root", (0, 1, 0), "rx ry rz"), ("upperback", "lowerback", (0, 1, 0), "rx ry rz"),
    ("thorax", "upperback", (0, 1, 0), "rx ry rz"), ("lowerneck", "thorax", (0, 1, 0), "rx ry rz"),
    ("upperneck", "lowerneck", (0, 1, 0), "rx ry rz"), ("head", "upperneck", (0, 1, 0), "rx ry rz"),
    ("lclavicle", "thorax", (1, 0, 0), "ry rz"), ("lhumerus", "lclavicle", (1, 0, 0), "rx ry rz"),
    ("lradius", "lhumerus", (1, 0, 0), "rx"), ("lwrist", "lradius", (1, 0, 0), "ry"),
    ("lhand", "lwrist", (1, 0, 0), "rx rz"), ("lfingers", "lhand", (1, 0, 0), "rx"),
    ("lthumb", "lwrist", (1, 0, 0), "rx rz"),
    ("rclavicle", "thorax", (-1, 0, 0), "ry rz"), ("rhumerus", "rclavicle", (-1, 0, 0), "rx ry rz"),
    ("rradius", "rhumerus", (-1, 0, 0), "rx"), ("rwrist", "rradius", (-1, 0, 0), "ry"),
    ("rhand", "rwrist", (-1, 0, 0), "rx rz"), ("rfingers", "rhand", (-1, 0, 0), "rx"),
    ("rthumb", "rwrist", (-1, 0, 0), "rx rz"),
]


def synthetic_asf() -> str:
    """A small CMU-shaped skeleton (every CMU bone, unit lengths)."""
    out = [":version 1.10", ":name synthetic", ":units", "  mass 1.0", "  length 0.45", "  angle deg",
           ":root", "  order TX TY TZ RX RY RZ", "  axis XYZ", "  position 0 0 0", "  orientation 0 0 0",
           ":bonedata"]
    for i, (name, _, direction, dofs) in enumerate(_BONES, start=1):
        out += ["  begin", f"    id {i}", f"    name {name}", "    direction " + " ".join(map(str, direction)),
                "    length 2", "    axis 0 0 0 XYZ"]
        if dofs:
            out += [f"    dof {dofs}", "    limits " + " ".join("(-180 180)" for _ in dofs.split())]
        out.append("  end")
    out += [":hierarchy", "  begin"]
    children: dict[str, list[str]] = {}
    for name, parent, _, _ in _BONES:
        children.setdefault(parent, []).append(name)
    out += [f"    {p} {' '.join(kids)}" for p, kids in children.items()]
    out += ["  end", ""]
    return "\n".join(out)


def synthetic_amc(frames=(1, 2, 3)) -> str:
    out = [":FULLY-SPECIFIED", ":DEGREES"]
    for n in frames:
        out += [str(n), f"root 0 {17 + n} 0 0 {5 * n} 0"]
        out += [f"{name} " + " ".join(f"{n}" for _ in dofs.split()) for name, _, _, dofs in _BONES if dofs]
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- lookup in the data directory


@pytest.fixture
def no_network(tmp_path, monkeypatch):
    """An empty cache and a CMU URL nobody listens on: nothing can download."""
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("HGP_PPL_CMU_URL", f"http://127.0.0.1:{_closed_port()}/subjects")
    empty = tmp_path / "empty"
    empty.mkdir()
    return empty


def test_data_dir_per_call_beats_env(data_dir, no_network, monkeypatch):
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(no_network))
    t = load_trial("35_01", [1, 5], data_dir=data_dir)
    assert list(t.frame_numbers) == [1, 5]
    assert Path(t.skeleton.path) == data_dir / "35" / "35.asf"
    assert find_file("35", "35_01.amc", data_dir_override=data_dir) == data_dir / "35" / "35_01.amc"
    # Without the per-call override the (empty) env data dir is used, and the
    # download that follows fails.
    with pytest.raises(DataError, match="offline"):
        load_trial("35_01", [1])


def test_data_dir_from_env(data_dir, no_network, monkeypatch):
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(data_dir))
    t = load_trial("35_01", [1, 5])
    ref = load_trial("35_01", [1, 5], data_dir=data_dir)
    np.testing.assert_array_equal(t.channels, ref.channels)
    assert load_skeleton("35").path == str(data_dir / "35" / "35.asf")


def test_found_in_cache_without_data_dir(tmp_path, no_network, monkeypatch):
    monkeypatch.delenv("HGP_PPL_DATA_DIR", raising=False)
    cached = tmp_path / "cache" / "99"
    cached.mkdir(parents=True)
    (cached / "99.asf").write_text(synthetic_asf())
    (cached / "99_walk.amc").write_text(synthetic_amc())
    t = load_trial("99_walk")
    assert list(t.frame_numbers) == [1, 2, 3]


@pytest.mark.parametrize("trial, frames", [("91_straight_walk", 887), ("07_walk_1", 316)])
def test_non_cmu_trial_names(data_dir, no_network, monkeypatch, trial, frames):
    t = load_trial(trial, data_dir=data_dir)
    assert t.name == trial
    assert len(t) == frames
    assert t.frame_numbers[0] == 1 and t.frame_numbers[-1] == frames
    assert t.poses.shape == (frames, 50)
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(data_dir))
    np.testing.assert_array_equal(load_trial(trial, [1, 2]).channels, t.channels[:2])
    assert parse_trial_spec(f"{trial}:1:3") == (trial, range(1, 3))


def test_bad_trial_ids():
    for bad in ("35", "walk_01", "35-01", "", "35_"):
        with pytest.raises(DataError, match="trial id"):
            load_trial(bad)


# ---------------------------------------------------------------- frames by AMC number


def test_missing_frame_names_file_and_frame(data_dir):
    with pytest.raises(DataError) as err:
        load_trial("86_07", [2052, 2053], data_dir=data_dir)
    assert "86_07.amc" in str(err.value) and "2053" in str(err.value)
    assert "2052" not in str(err.value).split("not in the file")[0]
    with pytest.raises(DataError, match=r"35_01\.amc.*\b400\b"):
        load_trial("35_01", [1, 400], data_dir=data_dir)


def test_excerpt_frames_by_amc_number(data_dir):
    full = load_trial("86_07", data_dir=data_dir)
    assert full.frame_numbers[0] == 2020 and full.frame_numbers[-1] == 2296
    assert set(np.diff(full.frame_numbers)) == {4}
    trial, frames = parse_trial_spec("86_07:2052:2212:4")
    t = load_trial(trial, frames, data_dir=data_dir)
    assert list(t.frame_numbers) == list(range(2052, 2212, 4)) and len(t) == 40
    first = (2052 - 2020) // 4
    np.testing.assert_array_equal(t.channels, full.channels[first:first + 40])
    np.testing.assert_array_equal(t.root, full.root[first:first + 40])
    # Frames come back in the order asked for.
    assert list(load_trial("86_07", [2100, 2020], data_dir=data_dir).frame_numbers) == [2100, 2020]


def test_parse_frames():
    assert parse_frames("1:20:4") == range(1, 20, 4)
    assert parse_frames("5:7") == range(5, 7)
    for bad in ("1", "1:x", "5:1", "1:5:0", "1:5:-1", "a:b:c", "1:2:3:4"):
        with pytest.raises(DataError, match="START"):
            parse_frames(bad)


# ---------------------------------------------------------------- rendering on subject 35


@pytest.mark.parametrize("spec", ["86_07:2052:2212:4", "91_26:1288:1448:4"])
def test_render_on_subject_35(data_dir, skel35, spec):
    trial, frames = parse_trial_spec(spec)
    t = load_trial(trial, frames, skeleton="35", data_dir=data_dir)
    own = load_trial(trial, frames, data_dir=data_dir)
    assert t.skeleton == skel35 and t.source_skeleton == own.skeleton
    assert t.poses.shape == (40, 50)
    np.testing.assert_array_equal(t.poses, own.poses)  # same angles, other bones
    m = trial_markers(t)
    assert m.shape == (40, len(MARKER_NAMES), 3) and np.isfinite(m).all()
    # Bone lengths are subject 35's: hip to knee is its femur, knee to ankle its tibia.
    names = list(MARKER_NAMES)
    for a, b, bone in [("lhip", "lknee", "lfemur"), ("rknee", "rfoot", "rtibia")]:
        d = np.linalg.norm(m[:, names.index(a)] - m[:, names.index(b)], axis=-1)
        np.testing.assert_allclose(d, skel35.bone(bone).length * skel35.mm_per_unit, rtol=1e-5)
    # Upright: head well above the pelvis, feet near the floor.
    y = m[..., 1]
    assert (y[:, names.index("head")] - y[:, names.index("pelvis")] > 400).all()
    assert (y[:, [names.index("lfoot"), names.index("rfoot")]] < 250).all()
    own_m = trial_markers(own)
    assert np.abs(own_m - m).max() > 1.0  # a different skeleton really was used


def test_skeleton_as_path(data_dir, skel35):
    t = load_trial("86_07", [2052], skeleton=str(data_dir / "35" / "35.asf"), data_dir=data_dir)
    assert t.skeleton == skel35


# ---------------------------------------------------------------- downloads


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cmu_server(tmp_path, monkeypatch):
    """A CMU look-alike on 127.0.0.1 serving subject 99 (trial 99_01) and 97,
    whose 97_01.amc is cut off mid-transfer; data dir empty, cache in tmp."""
    served = tmp_path / "served"
    for subject in ("99", "97"):
        (served / "subjects" / subject).mkdir(parents=True)
        (served / "subjects" / subject / f"{subject}.asf").write_text(synthetic_asf())
    (served / "subjects" / "99" / "99_01.amc").write_text(synthetic_amc())
    (served / "subjects" / "99" / "99_straight_walk.amc").write_text(synthetic_amc())
    requests: list[str] = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(served), **kwargs)

        def do_GET(self):
            requests.append(self.path)
            if self.path.endswith("/97_01.amc"):
                self.send_response(200)
                self.send_header("Content-Length", "100000")
                self.end_headers()
                self.wfile.write(b"1\nroot 0 0 0 0 0 0\n")
                self.close_connection = True
                return
            super().do_GET()

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    for var in ("http_proxy", "HTTP_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")
    cache = tmp_path / "cache"
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("HGP_PPL_CMU_URL", f"http://127.0.0.1:{server.server_address[1]}/subjects/")
    monkeypatch.setenv("HGP_PPL_CACHE_DIR", str(cache))
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(empty))
    monkeypatch.setenv("HGP_PPL_TIMEOUT_S", "10")
    yield SimpleNamespace(served=served, requests=requests, cache=cache, empty=empty)
    server.shutdown()
    server.server_close()
    thread.join(5)


def _parts(cache: Path) -> list[Path]:
    return list(cache.rglob("*.part")) if cache.exists() else []


def test_download_lands_in_cache_once(cmu_server):
    t = load_trial("99_01", [2, 3], data_dir=cmu_server.empty)
    assert list(t.frame_numbers) == [2, 3]
    assert sorted(cmu_server.requests) == ["/subjects/99/99.asf", "/subjects/99/99_01.amc"]
    for name in ("99.asf", "99_01.amc"):
        got = cmu_server.cache / "99" / name
        assert got.read_bytes() == (cmu_server.served / "subjects" / "99" / name).read_bytes()
    assert np.isfinite(trial_markers(t)).all()
    # Second time round everything comes from the cache.
    again = load_trial("99_01", data_dir=cmu_server.empty)
    assert len(again) == 3
    assert load_skeleton("99").path == str(cmu_server.cache / "99" / "99.asf")
    assert len(cmu_server.requests) == 2
    assert _parts(cmu_server.cache) == []


def test_download_404(cmu_server):
    with pytest.raises(DataError, match="404") as err:
        load_trial("98_01")
    assert "/98/98.asf" in str(err.value)
    assert cmu_server.requests == ["/subjects/98/98.asf"]
    assert not (cmu_server.cache / "98" / "98.asf").exists()
    # The skeleton exists but the trial does not.
    with pytest.raises(DataError, match="404"):
        load_trial("99_02")
    assert _parts(cmu_server.cache) == []


def test_download_cut_off(cmu_server):
    with pytest.raises(DataError, match="97_01.amc"):
        load_trial("97_01")
    assert (cmu_server.cache / "97" / "97.asf").is_file()
    assert not (cmu_server.cache / "97" / "97_01.amc").exists()
    assert _parts(cmu_server.cache) == []


def test_download_offline(cmu_server, monkeypatch):
    monkeypatch.setenv("HGP_PPL_CMU_URL", f"http://127.0.0.1:{_closed_port()}/subjects")
    with pytest.raises(DataError, match="offline"):
        load_trial("99_01")
    with pytest.raises(DataError, match="offline"):
        load_skeleton("99")
    assert _parts(cmu_server.cache) == []
    assert not (cmu_server.cache / "99" / "99.asf").exists()


def test_non_cmu_ids_never_download(cmu_server):
    with pytest.raises(DataError, match="only CMU ids"):
        load_trial("99_straight_walk")
    assert cmu_server.requests == []
    assert _parts(cmu_server.cache) == []


# ---------------------------------------------------------------- bad input: one-line DataErrors


@pytest.mark.parametrize("kind", ["missing", "file"])
def test_bad_data_dir_env_is_an_error_naming_it(tmp_path, no_network, monkeypatch, kind):
    bad = tmp_path / "nowhere"
    if kind == "file":
        bad.write_text("")
    monkeypatch.setenv("HGP_PPL_DATA_DIR", str(bad))
    want = f"^HGP_PPL_DATA_DIR={bad}: " + ("no such directory$" if kind == "missing" else "not a directory$")
    for call in (lambda: load_trial("35_01", [1]), lambda: load_skeleton("35"),
                 lambda: find_file("35", "35_01.amc")):
        with pytest.raises(DataError, match=want):
            call()
    assert not (tmp_path / "cache").exists()
    # A per-call data_dir= is checked the same way, and the CLI's --data-dir too.
    with pytest.raises(DataError, match=f"^data_dir={bad}: "):
        load_trial("35_01", [1], data_dir=bad)
    from hgp_ppl.cli_util import existing_dir

    with pytest.raises(Exception, match=f"^{bad}: (no such|not a) directory$"):
        existing_dir(str(bad))


def test_empty_data_dir_env_means_none(tmp_path, no_network, monkeypatch):
    monkeypatch.setenv("HGP_PPL_DATA_DIR", "")
    cached = tmp_path / "cache" / "99"
    cached.mkdir(parents=True)
    (cached / "99.asf").write_text(synthetic_asf())
    assert load_skeleton("99").path == str(cached / "99.asf")


@pytest.mark.parametrize("frames, match", [
    ("1:5", r"not a string; for START:STOP:STEP text use parse_frames\('1:5'\)"),
    (b"1:5", "not a string"),
    (5, "not a single int"),
    ([2.9], r"2\.9 \(float\) is not a frame number"),
    ([2.0], r"2\.0 \(float\) is not a frame number"),
    ([float("nan")], r"nan \(float\) is not a frame number"),
    ([True], r"True \(bool\) is not a frame number"),
    ([np.True_], "is not a frame number"),
    ([1, -1], "-1 is not a frame number; AMC frame numbers are integers from 0 up"),
    ([[1, 2]], "is not a frame number"),
    (["1"], "is not a frame number"),
])
def test_frames_must_be_integers(data_dir, frames, match):
    with pytest.raises(DataError, match=match) as err:
        load_trial("35_01", frames, data_dir=data_dir)
    assert "expected" in str(err.value) or "from 0 up" in str(err.value)


def test_frames_accepts_integer_iterables(data_dir):
    for frames in ([3, 1], (3, 1), np.array([3, 1]), [np.int32(3), np.uint8(1)], (n for n in (3, 1)),
                   range(3, 0, -2)):
        assert list(load_trial("35_01", frames, data_dir=data_dir).frame_numbers) == [3, 1]
    # A huge range fails fast on the frames the file lacks (no list of 10**12 numbers).
    with pytest.raises(DataError, match=r"35_01\.amc: frame number\(s\) 359, 360, .* \.\.\. not in the file"):
        load_trial("35_01", range(1, 10**12), data_dir=data_dir)


@pytest.mark.parametrize("bad", ["35_01\n", "35_01/../../x", "../35_01", "35_..", "35_01\x00", "35_a\\b",
                                 "\u0663\u0665_01", "35_\u0660\u0661", " 35_01", 3501])
def test_trial_ids_stay_inside_data_dir_and_cache(tmp_path, no_network, bad):
    with pytest.raises(DataError, match="^trial id "):
        load_trial(bad)
    assert not (tmp_path / "cache").exists()


def test_find_file_stays_inside_data_dir_and_cache(tmp_path, no_network):
    inside = tmp_path / "data" / "35"
    inside.mkdir(parents=True)
    (tmp_path / "secret.asf").write_text(synthetic_asf())
    for subject, name in [("..", "secret.asf"), ("35", "../../secret.asf"), ("35/..", "x.asf"),
                          ("35", ".hidden"), ("35", ""), ("", "35.asf"), ("\u00b2", "x.asf")]:
        with pytest.raises(DataError, match="expected a"):
            find_file(subject, name, data_dir_override=tmp_path / "data")
    with pytest.raises(DataError, match="^subject '\u00b2': expected a CMU subject number"):
        load_skeleton("\u00b2")
    assert not (tmp_path / "cache").exists()


def test_data_dir_entries_that_are_not_files(tmp_path, no_network, monkeypatch):
    (tmp_path / "d" / "35" / "35.asf").mkdir(parents=True)  # a folder where the ASF should be
    with pytest.raises(DataError, match=r"35/35\.asf \(in the data directory\): not a regular file$"):
        load_trial("35_01", [1], data_dir=tmp_path / "d")
    with pytest.raises(DataError, match=r"35\.asf: not a regular file$"):
        load_skeleton(str(tmp_path / "d" / "35" / "35.asf"))
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "35").write_text("")  # a file where the subject's folder should be
    with pytest.raises(DataError, match="a folder on its way is a file"):
        load_skeleton("35", data_dir=tmp_path / "e")
    assert not (tmp_path / "cache").exists()


def test_unreadable_subject_folder(tmp_path, no_network, monkeypatch):
    locked = tmp_path / "d" / "35"
    locked.mkdir(parents=True)
    real_stat = Path.stat

    def stat(self, *args, **kwargs):  # as if `chmod 000 d/35` (root ignores modes, so fake it)
        if self.parent == locked:
            raise PermissionError(13, "Permission denied", str(self))
        return real_stat(self, *args, **kwargs)

    monkeypatch.setattr(Path, "stat", stat)
    with pytest.raises(DataError, match=r"35\.asf \(in the data directory\): cannot access it \(Permission denied\)"):
        load_skeleton("35", data_dir=tmp_path / "d")


@pytest.mark.parametrize("text", ["--1:5", "\u00b2:5", "1:\u0665", "1:5:", None, 15])
def test_parse_frames_hostile_text(text):
    with pytest.raises(DataError, match="START:STOP"):
        parse_frames(text)


def test_parse_trial_spec_needs_text():
    with pytest.raises(DataError, match="trial spec"):
        parse_trial_spec(None)
