"""The shared `--config FILE.toml` / `--set SECTION.KEY=VALUE` machinery (pipeline.base.config_overrides)."""

from __future__ import annotations

import dataclasses

import pytest

from pipeline.base.config_overrides import build_section, check_sections, coerce, parse_overrides, read_sections
from pipeline.base.errors import ConfigFileError


@dataclasses.dataclass(frozen=True)
class Section:
    rate: float = 1.0
    count: int = 2
    name: str = "x"
    flag: bool = False
    size: tuple[int, int] | None = None
    cap: float | None = None
    items: tuple[float, ...] = ()


def test_parse_overrides_values():
    got = parse_overrides(["a.b=1", "a.c=true", "d.e=some/path", "d.f=\"quoted\""])
    assert got == {"a": {"b": 1, "c": True}, "d": {"e": "some/path", "f": "quoted"}}


@pytest.mark.parametrize("item", ["justtext", "a=1", ".b=1", "a.=1"])
def test_parse_overrides_refuses_what_is_not_section_key_value(item):
    with pytest.raises(ConfigFileError, match="expected SECTION.KEY=VALUE"):
        parse_overrides([item])


def test_file_then_overrides(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[s]\nrate = 2\ncount = 3\n[t]\nname = "y"\n')
    assert read_sections(path, ["s.count=5", "u.flag=true"]) == {
        "s": {"rate": 2, "count": 5}, "t": {"name": "y"}, "u": {"flag": True}}


@pytest.mark.parametrize("text, match", [(None, "none.toml: config file not found"),
                                         ("[s\n", "bad.toml: not valid TOML"),
                                         ("s = 1\n", r"\[s\] in .*bad.toml is not a table")])
def test_bad_files(tmp_path, text, match):
    path = tmp_path / ("none.toml" if text is None else "bad.toml")
    if text is not None:
        path.write_text(text)
    with pytest.raises(ConfigFileError, match=match):
        read_sections(path, ["s.count=1"])


def test_build_section_types_every_field():
    raw = parse_overrides(["s.rate=3", "s.count=4", "s.name=path/x", "s.flag=true", "s.size=64,32", "s.cap=none",
                           "s.items=[1, 2.5]"])["s"]
    assert build_section("s", Section, raw) == Section(rate=3.0, count=4, name="path/x", flag=True, size=(64, 32),
                                                       cap=None, items=(1.0, 2.5))
    assert isinstance(build_section("s", Section, {"rate": 3}).rate, float)
    assert build_section("s", Section, {"cap": 0.5}).cap == 0.5


@pytest.mark.parametrize("raw, match", [
    ({"nope": 1}, r"unknown key\(s\) \['s.nope'\]"),
    ({"count": 1.5}, "s.count=1.5: expected an integer"),
    ({"rate": "fast"}, "s.rate='fast': expected a number"),
    ({"rate": float("inf")}, "s.rate=inf: must be a finite number"),
    ({"flag": 3}, "s.flag=3: expected true or false"),
    ({"name": 3}, "s.name=3: expected a string"),
    ({"size": "64,x"}, "s.size='x': expected a number"),
    ({"cap": "big"}, "s.cap='big': expected a number")],
    ids=["unknown-key", "float-for-int", "text-for-float", "inf", "int-for-bool", "int-for-str", "bad-tuple-item",
         "bad-optional"])
def test_build_section_names_the_key(raw, match):
    with pytest.raises(ConfigFileError, match=match):
        build_section("s", Section, raw)


def test_unknown_sections_are_named():
    check_sections({"a": {}}, ["a", "b"])
    with pytest.raises(ConfigFileError, match=r"unknown config section\(s\) \['c'\]; known: \['a', 'b'\]"):
        check_sections({"a": {}, "c": {}}, ["a", "b"])


def test_coerce_keeps_none_only_for_optional_fields():
    assert coerce("k", "none", float | None) is None
    with pytest.raises(ConfigFileError, match="expected a number"):
        coerce("k", "none", float)


def test_a_key_given_twice_is_refused():
    # Issue 21 item 21: main silently took the last value.
    with pytest.raises(ConfigFileError, match=r"--set optim.lr given twice \(optim.lr=0.1 and 'optim.lr=0.2'\)"):
        parse_overrides(["optim.lr=0.1", "optim.lr=0.2"])
    with pytest.raises(ConfigFileError, match="given twice"):
        read_sections(None, ["labels.close_max=5", "labels. close_max =6"])
    assert parse_overrides(["a.x=1", "b.x=2"]) == {"a": {"x": 1}, "b": {"x": 2}}
