"""Malformed ASF / AMC / BVH text: the only exception a parser may raise is
ParseError, and its message names the file and, where a line is at fault, the
line.  Property tests mutate and truncate small valid texts written here and
the first ~200 lines of real files; example tests pin each documented error of
hgp_ppl.acclaim."""

from __future__ import annotations

import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hgp_ppl.acclaim import parse_amc, parse_asf
from hgp_ppl.bvh import parse_bvh
from hgp_ppl.errors import ParseError

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

ASF_MINI = """\
# a three-bone skeleton
:version 1.10
:name mini
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
   free text 1 2 3
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name a
     direction 1 0 0
     length 2.0
     axis 0 0 0 XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name b
     direction 0 1 0
     length 1.5
     axis 0 0 20 XYZ
    dof rx
    limits (-10 10)
  end
  begin
     id 3
     name c
     direction 0 0 1
     length 1
     axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root a
    a b c
  end
"""

AMC_MINI = """\
:FULLY-SPECIFIED
:DEGREES
1
root 0.5 1.5 -2 10 20 30
a 1 2 3
b 4
2
root 0.6 1.4 -2.1 11 21 31
a 1.5 2.5 3.5
b -4e-1
5
root 0.7 1.3 -2.2 12 22 32
a 2 3 4
b 0
"""

BVH_MINI = """\
HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
\tJOINT Leg
\t{
\t\tOFFSET 1 -2 0
\t\tCHANNELS 3 Zrotation Yrotation Xrotation
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -1 0.5
\t\t}
\t}
\tJOINT Arm
\t{
\t\tOFFSET 0 2 0
\t\tCHANNELS 2 Xrotation Yrotation
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
1 2 3 0 0 0 10 20 30 5 6
1.5 2 3 1 0 0 10 20 30 5 6
2 2 3 2 0 0 10 20 30 5 -6e-1
"""

#: Tokens that have broken parsers: separators, keywords, non-ASCII digits
#: (str.isdigit accepts them, int() does not), huge numbers, non-finite values.
NASTY = [
    "", " ", ":", "::", "{", "}", "{ }", "(", ")", "()", "begin", "end", "root", "name", "dof", "limits",
    "axis", "id", "length", ":root", ":bonedata", ":hierarchy", ":units", ":name", ":DEGREES",
    ":RADIANS", ":foo", "HIERARCHY", "ROOT", "JOINT", "End", "End Site", "OFFSET", "CHANNELS",
    "CHANNELS 99", "Xrotation", "Wposition", "MOTION", "Frames:", "Frame Time:", "-", "--5", "+",
    "²", "¹²", "٣", "1²", "9" * 30, "-" + "9" * 25, "1e999", "-1e999", "nan", "inf", "-inf",
    "0x1F", "1_0", "1.2.3", ".", "e5", "0", "1", "-1", "3", "2.5", "-0", "rx", "XYZ", "ZZZ",
    "\t", "\x00", "\x0c", "\x85", "\u2028", "\ufeff", "\r", "\n", "\r\n", "é", "#",
]
CHARS = st.sampled_from(list(":{}()-+.0123456789eE#\t \r\n²٣xyzXYZ") + ["\x0c", "\x85", "\u2028", "\x00"])


def _n_lines(text: str) -> int:
    """An upper bound on any line number a parser can report for ``text``."""
    return max(len(text.splitlines()), len(re.split(r"\r\n|\r|\n", text)), 1)


#: Whole-file errors that legitimately carry no line number.
WHOLE_FILE = re.compile(r"missing|not reachable|no frames|empty file|cannot read")


def check_parse_error(err: ParseError, name: str, text: str) -> None:
    assert type(err) is ParseError
    assert err.path == name
    message = str(err)
    assert err.message and message.endswith(err.message)
    if err.line is None:
        assert message.startswith(f"{name}: "), message
        assert WHOLE_FILE.search(err.message), f"no line number for a line-level error: {message}"
    else:
        assert isinstance(err.line, int) and 1 <= err.line <= _n_lines(text), message
        assert message.startswith(f"{name}:{err.line}: "), message


def run_parser(parse, name: str, text: str):
    """Parse; any exception but ParseError fails the test."""
    try:
        return parse(text)
    except ParseError as err:
        check_parse_error(err, name, text)
        return err


# ---------------------------------------------------------------- mutations


def _split_keep(text: str) -> list[str]:
    return text.splitlines(keepends=True) or [""]


@st.composite
def mutated(draw, text: str):
    """``text`` after one to three random edits (line and character level)."""
    for _ in range(draw(st.integers(1, 3))):
        lines = _split_keep(text)
        i = draw(st.integers(0, len(lines) - 1))
        kind = draw(st.sampled_from(
            ["delete", "duplicate", "swap", "replace_line", "replace_token", "insert_token",
             "insert_chars", "truncate", "delete_chars", "line_ending", "strip_ending"]
        ))
        line = lines[i]
        body = line.rstrip("\r\n")
        ending = line[len(body):]
        if kind == "delete":
            del lines[i]
        elif kind == "duplicate":
            lines.insert(i, line if ending else line + "\n")
        elif kind == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif kind == "replace_line":
            new = draw(st.one_of(st.text(CHARS, max_size=12), st.sampled_from(NASTY)))
            lines[i] = new + (ending or "\n")
        elif kind in ("replace_token", "insert_token"):
            tokens = body.split(" ")
            k = draw(st.integers(0, len(tokens) - (1 if kind == "replace_token" else 0)))
            new = draw(st.sampled_from(NASTY))
            if kind == "replace_token":
                tokens[k] = new
            else:
                tokens.insert(k, new)
            lines[i] = " ".join(tokens) + ending
        elif kind == "insert_chars":
            k = draw(st.integers(0, len(line)))
            lines[i] = line[:k] + draw(st.text(CHARS, min_size=1, max_size=4)) + line[k:]
        elif kind == "truncate":
            whole = "".join(lines)
            return whole[: draw(st.integers(0, len(whole)))]
        elif kind == "delete_chars":
            k = draw(st.integers(0, len(line)))
            lines[i] = line[:k] + line[k + draw(st.integers(1, 5)):]
        elif kind == "line_ending":
            lines[i] = body + draw(st.sampled_from(["\r", "\r\n", "\n", "\n\n", " \t\r\n"]))
        elif kind == "strip_ending":
            lines[i] = body
        text = "".join(lines)
    return text


def _pick(data, options: dict) -> tuple[str, str]:
    """Draw a (name, text) pair by name, so failure reports stay short."""
    name = data.draw(st.sampled_from(sorted(options)))
    return name, options[name]


def _head(text: str, n: int) -> str:
    return "".join(_split_keep(text)[:n])


def _amc_head(text: str, n: int = 200) -> str:
    """The first ``n`` lines, cut before the last frame number so frames are whole."""
    lines = _split_keep(text)[: n + 1]
    last = max(i for i, line in enumerate(lines) if line.strip().isdigit())
    return "".join(lines[:last])


def _bvh_head(text: str, n: int = 200) -> str:
    """The first ``n`` lines, with ``Frames:`` set to the motion lines kept."""
    lines = _split_keep(text)[:n]
    f = next(i for i, line in enumerate(lines) if line.lower().startswith("frames:"))
    kept = sum(1 for line in lines[f + 2:] if line.strip())
    lines[f] = f"Frames: {kept}" + lines[f][len(lines[f].rstrip("\r\n")):]
    return "".join(lines)


class _Quiet(dict):
    """A dict that keeps hypothesis' failure reports short."""

    def __repr__(self):
        return f"<{len(self)} real texts>"


@pytest.fixture(scope="session")
def real(data_dir, bvh_dir):
    """Small valid texts from real files, read at test time (not copied)."""
    read = lambda p: p.read_bytes().decode("latin-1")
    asf35 = read(data_dir / "35" / "35.asf")  # 338 lines, CRLF; the hierarchy is at the end
    return _Quiet({
        "asf": {"35.asf": asf35, "86.asf": read(data_dir / "86" / "86.asf")},
        "amc": {
            "35_01.amc": _amc_head(read(data_dir / "35" / "35_01.amc")),
            "49_20.amc": _amc_head(read(data_dir / "49" / "49_20.amc")),
            "91_straight_walk.amc": _amc_head(read(data_dir / "91" / "91_straight_walk.amc")),
        },
        "bvh": {
            "35_01_head.bvh": _bvh_head(read(bvh_dir / "35_01_head.bvh")),
            "08_11.bvh": _bvh_head(read(bvh_dir / "08_11_f2-374_every4.bvh")),
        },
        "skeleton35": parse_asf("35.asf", text=asf35),
    })


@pytest.fixture(scope="session")
def mini_skeleton():
    return parse_asf("mini.asf", text=ASF_MINI)


def test_base_texts_are_valid(real, mini_skeleton):
    assert [b.name for b in mini_skeleton.bones] == ["a", "b", "c"]
    assert len(parse_amc("mini.amc", mini_skeleton, text=AMC_MINI)) == 3
    assert parse_bvh("mini.bvh", text=BVH_MINI).frame_count == 3
    for name, text in real["asf"].items():
        assert len(parse_asf(name, text=text).bones) == 30
    for name, text in real["amc"].items():
        assert len(parse_amc(name, real["skeleton35"], text=text)) >= 5
        assert len(parse_amc(name, None, text=text)) >= 5
    for name, text in real["bvh"].items():
        assert parse_bvh(name, text=text).frame_count >= 5


# ---------------------------------------------------------------- properties


@FUZZ
@given(data=st.data())
def test_asf_only_raises_parse_error(real, data):
    name, base = _pick(data, {"fuzz/mini.asf": ASF_MINI, **real["asf"]})
    text = data.draw(mutated(base))
    run_parser(lambda t: parse_asf(name, text=t), name, text)


@FUZZ
@given(data=st.data())
def test_amc_only_raises_parse_error(real, mini_skeleton, data):
    name, base = _pick(data, {"fuzz/mini.amc": AMC_MINI, **real["amc"]})
    skeleton = mini_skeleton if name == "fuzz/mini.amc" else real["skeleton35"]
    text = data.draw(mutated(base))
    with_skeleton = data.draw(st.booleans())
    run_parser(lambda t: parse_amc(name, skeleton if with_skeleton else None, text=t), name, text)


@FUZZ
@given(data=st.data())
def test_bvh_only_raises_parse_error(real, data):
    name, base = _pick(data, {"fuzz/mini.bvh": BVH_MINI, **real["bvh"]})
    text = data.draw(mutated(base))
    result = run_parser(lambda t: parse_bvh(name, text=t), name, text)
    if not isinstance(result, ParseError):  # what parses is consistent
        assert result.motion.shape == (result.frame_count, sum(len(j.channels) for j in result.joints))


@FUZZ
@given(data=st.data())
def test_truncated_texts(real, mini_skeleton, data):
    kind = data.draw(st.sampled_from(["asf", "amc", "amc-", "bvh"]))
    if kind == "asf":
        name, base = _pick(data, {"mini.asf": ASF_MINI, **real["asf"]})
        parse = lambda t: parse_asf(name, text=t)
    elif kind.startswith("amc"):
        skel = None if kind == "amc-" else mini_skeleton
        name, base = "mini.amc", AMC_MINI
        parse = lambda t: parse_amc(name, skel, text=t)
    else:
        name, base = _pick(data, {"mini.bvh": BVH_MINI, **real["bvh"]})
        parse = lambda t: parse_bvh(name, text=t)
    cut = data.draw(st.integers(0, len(base)))
    result = run_parser(parse, name, base[:cut])
    if kind == "bvh" and cut < base.index("MOTION"):
        assert isinstance(result, ParseError)  # a cut hierarchy never parses


# (Not "٣" or "1_0": Python's float() reads them, and so does acclaim.py.)
GARBAGE = ["x", "abc", "1.2.3", "--1", "nan", "inf", "1e999", "0x10", "1,5", "²", "e", "-", "+.", "1e", "0..1"]


@FUZZ
@given(data=st.data())
def test_non_numeric_value_is_reported_at_its_line(real, mini_skeleton, data):
    """A value on an AMC bone line or a BVH motion line replaced by garbage:
    the error names exactly that line."""
    kind = data.draw(st.sampled_from(["amc", "amc-", "bvh"]))
    if kind.startswith("amc"):
        name, base = _pick(data, {"mini.amc": AMC_MINI, **real["amc"]})
        skel = mini_skeleton if name == "mini.amc" else real["skeleton35"]
        parse = lambda t: parse_amc(name, None if kind == "amc-" else skel, text=t)
        candidates = [i for i, line in enumerate(_split_keep(base))
                      if len(line.split()) > 1 and not line.startswith((":", "#"))]
    else:
        name, base = _pick(data, {"mini.bvh": BVH_MINI, **real["bvh"]})
        parse = lambda t: parse_bvh(name, text=t)
        lines = _split_keep(base)
        first = next(i for i, line in enumerate(lines) if line.lower().startswith("frame time")) + 1
        candidates = list(range(first, len(lines)))
    lines = _split_keep(base)
    i = data.draw(st.sampled_from(candidates))
    tokens = lines[i].split()
    k = data.draw(st.integers(1 if kind.startswith("amc") else 0, len(tokens) - 1))
    tokens[k] = data.draw(st.sampled_from(GARBAGE))
    lines[i] = " ".join(tokens) + "\n"
    text = "".join(lines)
    with pytest.raises(ParseError) as info:
        parse(text)
    check_parse_error(info.value, name, text)
    assert info.value.line == i + 1, str(info.value)


# Regressions found by fuzzing (acclaim.py crashed with ValueError / OverflowError).
@pytest.mark.parametrize(
    "parse, text, line",
    [
        (lambda t: parse_asf("r.asf", text=t), ASF_MINI.replace(":units", ":"), 4),
        (lambda t: parse_asf("r.asf", text=t), ASF_MINI.replace("id 2", "id ²"), 28),
        (lambda t: parse_asf("r.asf", text=t), ASF_MINI.replace("id 2", "id --2"), 28),
        (lambda t: parse_amc("r.amc", parse_asf("m.asf", text=ASF_MINI), text=t), AMC_MINI.replace("\n2\n", "\n²\n"), 7),
        (lambda t: parse_amc("r.amc", None, text=t), AMC_MINI.replace("\n5\n", "\n" + "9" * 30 + "\n"), 11),
    ],
    ids=["asf-bare-colon", "asf-superscript-id", "asf-double-minus-id", "amc-superscript-frame", "amc-huge-frame"],
)
def test_fuzz_regressions(parse, text, line):
    with pytest.raises(ParseError) as info:
        parse(text)
    assert info.value.line == line, str(info.value)


# ---------------------------------------------------------------- documented acclaim errors


def _asf_error(text, name="doc.asf"):
    with pytest.raises(ParseError) as info:
        parse_asf(name, text=text)
    check_parse_error(info.value, name, text)
    return info.value


def _amc_error(text, skeleton, name="doc.amc"):
    with pytest.raises(ParseError) as info:
        parse_amc(name, skeleton, text=text)
    check_parse_error(info.value, name, text)
    return info.value


def _line_of(text, needle, nth=1):
    hits = [i for i, line in enumerate(text.splitlines(), start=1) if line.strip() == needle]
    return hits[nth - 1]


def test_unknown_bone(mini_skeleton):
    text = AMC_MINI.replace("b 4\n", "zz 4\n")
    err = _amc_error(text, mini_skeleton)
    assert err.line == 6 and "unknown bone 'zz'" in err.message
    err = _amc_error(AMC_MINI.replace("b -4e-1\n", "zz -4e-1\n"), None)  # against the first frame
    assert err.line == 10 and "unknown bone 'zz'" in err.message
    err = _amc_error(AMC_MINI.replace("b 4\n", "c 4\n"), mini_skeleton)  # a bone without dofs
    assert err.line == 6 and "no dofs" in err.message
    err = _asf_error(ASF_MINI.replace("a b c", "a b zz"))
    assert err.line == _line_of(ASF_MINI, "a b c") and "unknown bone 'zz'" in err.message


def test_wrong_number_of_values(mini_skeleton):
    err = _amc_error(AMC_MINI.replace("a 1 2 3\n", "a 1 2\n"), mini_skeleton)
    assert err.line == 5 and "expected 3 values for 'a', got 2" in err.message
    err = _amc_error(AMC_MINI.replace("a 2 3 4\n", "a 2 3 4 5\n"), None)
    assert err.line == 13 and "expected 3 values" in err.message
    err = _asf_error(ASF_MINI.replace("direction 0 1 0", "direction 0 1"))
    assert err.line == _line_of(ASF_MINI, "direction 0 1 0") and "expected 3 values" in err.message


def test_non_numeric_value(mini_skeleton):
    err = _amc_error(AMC_MINI.replace("a 1.5 2.5 3.5", "a 1.5 two 3.5"), mini_skeleton)
    assert err.line == 9 and "'two'" in err.message
    err = _amc_error(AMC_MINI.replace("b 4\n", "b nan\n"), None)
    assert err.line == 6 and "finite" in err.message
    err = _asf_error(ASF_MINI.replace("length 1.5", "length long"))
    assert err.line == _line_of(ASF_MINI, "length 1.5") and "'long'" in err.message
    err = _asf_error(ASF_MINI.replace("(-70.0 70.0)", "(-70.0 x)"))
    assert err.line == _line_of(ASF_MINI, "(-70.0 70.0)") and "limits" in err.message


def test_missing_section(mini_skeleton):
    head, _ = ASF_MINI.split(":hierarchy")
    err = _asf_error(head)
    assert err.line is None and "missing section ':hierarchy'" in err.message
    err = _asf_error(ASF_MINI.replace(":root\n", ""))  # its lines become :documentation text
    assert err.line is None and "missing section ':root'" in err.message
    err = _amc_error(":FULLY-SPECIFIED\n:DEGREES\n", mini_skeleton)
    assert err.line is None and "no frames" in err.message


def test_frame_without_root(mini_skeleton):
    text = AMC_MINI.replace("root 0.6 1.4 -2.1 11 21 31\n", "")
    err = _amc_error(text, mini_skeleton)
    assert err.line == 7 and "frame 2 has no 'root' line" in err.message
    err = _amc_error(text, None)
    assert err.line == 7 and "no 'root'" in err.message


def test_duplicate_bone(mini_skeleton):
    second = ASF_MINI.index("  begin\n     id 3")
    text = ASF_MINI[:second] + ASF_MINI[second:].replace("name c", "name b", 1)
    err = _asf_error(text)
    assert err.line == _line_of(ASF_MINI, "begin", 3) and "bone 'b' defined twice" in err.message
    err = _amc_error(AMC_MINI.replace("b 4\n", "b 4\nb 4\n"), mini_skeleton)
    assert err.line == 7 and "given twice in frame 1" in err.message


def test_decreasing_frame_numbers(mini_skeleton):
    err = _amc_error(AMC_MINI.replace("\n5\n", "\n2\n"), mini_skeleton)
    assert err.line == 11 and "above 2, got 2" in err.message
    err = _amc_error(AMC_MINI.replace("\n5\n", "\n1\n"), None)
    assert err.line == 11 and "above 2, got 1" in err.message


def test_unknown_section(mini_skeleton):
    err = _asf_error(ASF_MINI.replace(":documentation", ":commentary"))
    assert err.line == _line_of(ASF_MINI, ":documentation") and "unknown section ':commentary'" in err.message
    err = _amc_error(AMC_MINI.replace(":DEGREES", ":GRADIANS"), mini_skeleton)
    assert err.line == 2 and "unknown header keyword" in err.message


def test_bone_without_end():
    # before a section keyword
    text = ASF_MINI.replace("     axis 0 0 0 XYZ\n  end\n:hierarchy", "     axis 0 0 0 XYZ\n:hierarchy")
    err = _asf_error(text)
    assert err.line == _line_of(text, ":hierarchy") and "expected 'end' closing bone 'c'" in err.message
    # at the end of the file
    head = ASF_MINI.split("  end\n:hierarchy")[0]
    err = _asf_error(head)
    assert err.line == len(head.splitlines()) and "expected 'end' closing bone 'c'" in err.message
    # before the next bone's 'begin': reported at that line, as an unexpected field
    text = ASF_MINI.replace("    limits (-10 10)\n  end\n", "    limits (-10 10)\n")
    err = _asf_error(text)
    assert err.line == _line_of(text, "begin", 3) and "'begin'" in err.message

