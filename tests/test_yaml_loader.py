"""The libyaml loader (fast path of read_yaml) gives the pure-Python loader's value, or its
error message, on every kind of input, hostile ones included."""

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from polyplan import config
from polyplan.errors import ConfigError

LAUGHS = "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n" for p, c in zip("abcdef", "bcdefg", strict=True))

CASES = {
    "map": "name: m\nenvironment: {boundary: [[0, 0], [1, 0], [1, 1]]}\n",
    "floats 1.2": "a: [1e308, -2E-5, 1.5, .5, 7]\n",
    "depth 40": "[" * 39 + "1" + "]" * 39,
    "depth 41 scalar": "[" * 40 + "1" + "]" * 40,
    "depth 41 lists": "[" * 41 + "]" * 41,
    "deep mappings": "a:\n" + "".join("  " * i + f"k{i}:\n" for i in range(1, 45)) + "  " * 45 + "v\n",
    "deep on line 3": "x: 1\ny: 2\nz: " + "[" * 45 + "]" * 45 + "\n",
    "alias in depth": "a: &a [" + "[" * 38 + "]" * 38 + "]\nb: [*a]\n",
    "billion laughs": LAUGHS,
    "recursive alias": "a: &a [*a]\n",
    "repeated key": "a: 1\nb: 2\na: 3\n",
    "merge key": "base: &b {x: 1}\nm:\n  <<: *b\n",
    "list key": "? [1, 2]\n: 3\n",
    "long int": "a: " + "9" * 31 + "\n",
    "long string": "a: " + "x" * 10_001 + "\n",
    "syntax error": "a: b: c\n",
    "unclosed": "a: [1, 2\n",
    "tab indent": "a:\n\t- 1\n",
    "bad escape": 'a: "\\q"\n',
    "two documents": "a: 1\n---\nb: 2\n",
    "empty": "",
    # libyaml accepts tabs as separators where PyYAML refuses them (found by review)
    "tab after colon": "a:\t1\n",
    "tab before comment": "a: 1\t# c\n",
    "tab in flow list": "a: [1,\t2]\n",
    "tab in flow map": "a: {b:\t1}\n",
    # the one-pass depth count (aliases are not composed): an alias at depth 41, at 40
    "alias at depth 41": "a: &a 1\nb: " + "[" * 39 + "*a" + "]" * 39 + "\n",
    "alias at depth 40": "a: &a 1\nb: " + "[" * 38 + "*a" + "]" * 38 + "\n",
    "deep alias target": "a: &a " + "[" * 38 + "]" * 38 + "\nb: [*a]\n",
    "deep then syntax error": "a: " + "[" * 45 + "]" * 45 + "\nb: c: d\n",
    "syntax error then deep": "b: c: d\na: " + "[" * 45 + "]" * 45 + "\n",
    "deep then long int": "a: " + "[" * 45 + "]" * 45 + "\nb: " + "9" * 31 + "\n",
    "long int then deep": "b: " + "9" * 31 + "\na: " + "[" * 45 + "]" * 45 + "\n",
    "deep key": "? " + "[" * 45 + "]" * 45 + "\n: 1\n",
    "unknown tag": "a: !!python/object:os.system x\n",
    # plain decimals take a short way through the resolver and the float constructor
    "decimals": "a: [-0.0, 0.0, 00.5, -12.5, 1_000.5, +1.5, 1., .5, -.5, 1.5e3, 3.14159265358979323]\n",
    "decimal keys": "1.5: a\n-2.25: b\n",
    "tagged decimals": "a: [!!float 1.5, !!str 2.5, !!float '3.5', '4.5']\n",
}


def _outcome(load, text):
    try:
        return "ok", load(text)
    except ConfigError as err:
        return "ConfigError", str(err)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        return "YAMLError", (getattr(err, "problem", None), mark and (mark.line, mark.column))


@pytest.mark.parametrize("name", list(CASES))
def test_fast_loader_agrees_with_the_python_loader(name):
    text = CASES[name]
    fast = _outcome(config._load_text, text)
    slow = _outcome(lambda t: yaml.load(t, Loader=config._UniqueKeyLoader), text)  # noqa: S506
    assert fast == slow


def test_the_fast_path_is_taken():
    assert config._FastLoader is not None  # PyYAML wheels ship libyaml
    with pytest.raises(ConfigError, match="line 1: nesting deeper than 40 levels"):
        config._check_depth("[" * 41 + "]" * 41)
    config._check_depth("[" * 39 + "1" + "]" * 39)


@given(st.from_regex(r"-?[0-9]{1,25}\.[0-9]{1,25}", fullmatch=True)
       | st.from_regex(r"[-+]?[0-9_.]{1,8}([eE][-+]?[0-9]{1,3})?", fullmatch=True)
       | st.floats(allow_nan=False).map(repr))
def test_numbers_read_as_pyyaml_reads_them(word):
    # the short way for plain decimals (resolver and float constructor) gives PyYAML's own
    # value, type and sign bit (repr tells -0.0 from 0.0); other words go the long way
    text = f"a: [{word}, {word}]\nb: {word}\n{word}: c\n"
    try:
        plain = yaml.load(text, Loader=yaml.SafeLoader)  # noqa: S506 - PyYAML's own
    except yaml.YAMLError:
        return
    if not isinstance(plain.get("b"), str):  # YAML 1.2 floats aside (1e3), PyYAML's values
        assert repr(config._load_text(text)) == repr(plain)
    assert repr(config._load_text(text)["a"]) == repr([config._load_text(text)["b"]] * 2)


@pytest.mark.parametrize("text", [
    "a: [[0.5, -1.25], [2.0, 3.0]]\n",  # points: the short way for lists of decimals
    "a: [0.5, 1, 2.0]\n",  # an integer among them: the long way
    "a: [0.5, '1.5', !!float 2.5, .5, 1e3]\n",  # quoted, tagged, YAML 1.1 forms
    "a: []\nb: [[]]\n",
    "p: &p [1.5, 2.5]\nq: [*p, *p]\n",  # an aliased point is one list, as PyYAML gives it
    "p: [&x 1.5, *x]\n",
])
def test_lists_of_decimals_read_as_pyyaml_reads_them(text):
    ours = config._load_text(text)
    plain = yaml.load(text, Loader=yaml.SafeLoader)  # noqa: S506 - PyYAML's own
    if "1e3" in text:  # YAML 1.2: polyplan reads 1e3 as a number, PyYAML as a string
        plain["a"][-1] = 1e3
    assert repr(ours) == repr(plain)
    if "q" in plain:
        assert (ours["q"][0] is ours["q"][1] is ours["p"]) == (
            plain["q"][0] is plain["q"][1] is plain["p"])


@pytest.mark.parametrize("text, line", [
    ("name: x\n\tgains: 1\n", 2),
    ("name: x\ngains:\n\tK_V: 1\n", 3),
    ("a:\n\t- 1\n", 2),
    ("name: x\ngains:\n  K_V: [1\n  \tK_h: 2\n", 4),
])
def test_a_tab_in_the_indentation_says_indent_with_spaces_and_its_line(text, line):
    with pytest.raises(ConfigError) as e:
        config.read_yaml_text(text, "m.yaml")
    msg = str(e.value)
    assert msg.startswith("m.yaml: line ") and "\n" not in msg
    assert f"line {line} is indented with a tab: indent with spaces" in msg, msg


def test_a_yaml_error_without_tabs_has_no_tab_hint():
    with pytest.raises(ConfigError) as e:
        config.read_yaml_text("a: b: c\n", "m.yaml")
    assert "tab" not in str(e.value)
