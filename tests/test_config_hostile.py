"""No config, however bad, ends in a traceback, takes long, or prints a huge value.

Every case is a YAML file written to ``tmp_path``; ``load_config`` must raise
a ``UserError`` whose only line is the expected one (``{p}`` stands for the
file's path). A few go through ``novelmap validate`` as well: exit code 2,
one line on stderr, no traceback.
"""

from __future__ import annotations

import re
import time
from typing import Literal

import pytest
from pydantic import BaseModel, ConfigDict, Field

from novelmap import cli, hookimpl
from novelmap.config import MAX_FILE_BYTES, apply_overrides, load_config
from novelmap.errors import UserError
from novelmap.registry import Registry, make_plugin_manager
from novelmap.yaml_loading import MAX_NODES, YamlProblem, load_yaml, show

# Nine lists of nine aliases, nine levels deep: 9**9 (387 million) values expanded.
BOMB = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n' + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join([f'*{chr(97 + i)}'] * 9)}]\n" for i in range(8)
)
# One 100 kB string named a thousand times: 100 MB of text once expanded.
TEXT_BOMB = "a: &a '" + "x" * 100_000 + "'\nb: [" + ", ".join(["*a"] * 1000) + "]\n"
LONG = "x" * 100_000
LONG_SHOWN = "'" + "x" * 78 + "…"  # show() of LONG: 80 characters

BIG_INT = "9" * 5000
BAD = [
    # -- duplicate keys, at every depth -------------------------------------------
    (
        "dup-section",
        "missions:\n  count: 3\nseed: 1\nmissions:\n  energy: 40\n",
        "{p}:4: duplicate key 'missions' (first at line 1)",
    ),
    (
        "dup-in-section",
        "missions:\n  count: 3\n  energy: 40\n  count: 4\n",
        "{p}:4: duplicate key 'count' (first at line 2)",
    ),
    (
        "dup-in-params",
        "planner:\n  name: ipp\n  params:\n    gradient_gain: 1.0\n    gradient_gain: 2.0\n",
        "{p}:5: duplicate key 'gradient_gain' (first at line 4)",
    ),
    (
        "dup-flow",
        "world: {name: synthetic, params: {seed: 1, seed: 2}}\n",
        "{p}:1: duplicate key 'seed' (first at line 1)",
    ),
    (
        "dup-in-list-item",
        "missions:\n  start:\n    - {row: 1}\n    - row: 1\n      col: 2\n      row: 3\n",
        "{p}:6: duplicate key 'row' (first at line 4)",
    ),
    (
        "dup-yes-and-true",
        "output: {yes: 1, true: 2}\n",
        "{p}:1: duplicate key true (first at line 1)",
    ),
    # -- what the YAML reader refuses --------------------------------------------------
    (
        "alias-bomb",
        BOMB,
        f"{{p}}:6: f.0: YAML document too large: its aliases expand to more than {MAX_NODES} values",
    ),
    (
        "text-bomb",
        TEXT_BOMB,
        "{p}:2: b.40: YAML document too large: its aliases expand to more than 4194304 characters "
        "of text",
    ),
    (
        "recursive-alias",
        "missions:\n  start: &s [*s]\n",
        "{p}:2: missions.start.0: YAML alias *s is inside the node it names (a recursive structure)",
    ),
    (
        "too-deep",
        "seed: " + "[" * 150 + "]" * 150 + "\n",
        "{p}:1: seed" + ".0" * 37 + ".…: YAML nested deeper than 100 levels",
    ),
    (
        "too-many-values",
        "missions:\n  start: [" + ", ".join(["[1, 2]"] * 40_000) + "]\n",
        f"{{p}}:2: missions.start.33331.1: YAML document too large: it holds more than {MAX_NODES} values",
    ),
    (
        "python-tag",
        "seed: !!python/object/apply:os.system ['echo hi']\n",
        "{p}:1: YAML tag !!python/object/apply:os.system is not allowed "
        "(only plain YAML values are read)",
    ),
    (
        "bad-timestamp",
        "seed: !!timestamp soon\n",
        "{p}:1: seed: invalid !!timestamp value 'soon'",
    ),
    (
        "bad-int-tag",
        "world:\n  params:\n    sizes: [1, !!int twelve]\n",
        "{p}:3: world.params.sizes.1: invalid !!int value 'twelve'",
    ),
    (
        "5000-digit-int",
        f"missions:\n  count: {BIG_INT}\n",
        "{p}:2: missions.count: an integer of 5000 digits is not read (at most 4300)",
    ),
    (
        "nul-byte",
        "seed: 1\nthreads: \x00\n",
        "{p}:2: YAML syntax error: unacceptable character #x0000: "
        "control characters are not allowed",
    ),
    (
        "two-documents",
        "seed: 1\n---\nseed: 2\n",
        "{p}:2: YAML syntax error: expected a single document in the stream, "
        "but found another document",
    ),
    ("top-level-list", "- a\n- b\n", "{p}: expected a mapping of sections, got a list"),
    ("top-level-text", "just some words\n", "{p}: expected a mapping of sections, got a str"),
    # -- booleans are not numbers ------------------------------------------------------
    (
        "count-true",
        "missions:\n  count: true\n",
        "missions.count: expected an integer >= 1 and <= 1000, got true",
    ),
    (
        "energy-false",
        "missions:\n  energy: false\n",
        "missions.energy: expected an integer >= 1 and <= 100000, got false",
    ),
    ("seed-true", "seed: true\n", "seed: expected an integer >= 0 and <= 4294967295, got true"),
    ("threads-yes", "threads: yes\n", "threads: expected an integer >= 1 and <= 256, got true"),
    (
        "cell-size-on",
        "missions: {cell_size: on}\n",
        "missions.cell_size: expected an integer >= 8 and <= 8192, got true",
    ),
    (
        "start-cell-true",
        "missions: {start: [[true, 1]]}\n",
        "missions.start.0.0: expected an integer, got true",
    ),
    (
        "quantile-true",
        "evaluation: {quantiles: [true, 0.5]}\n",
        "evaluation.quantiles.0: expected a number, got true",
    ),
    (
        "knn-k-true",
        "novelty:\n  name: knn\n  params: {k: true}\n",
        "novelty.params.k: expected an integer >= 1, got true",
    ),
    (
        "ipp-float-true",
        "planner:\n  params: {gradient_gain: true}\n",
        "planner.params.gradient_gain: expected a number >= 0.0, got true",
    ),
    (
        "fcn-optional-int-false",
        "segmenter:\n  params: {max_steps: false}\n",
        "segmenter.params.max_steps: expected an integer >= 1, got false",
    ),
    (
        "nan-float-param",
        "planner:\n  params: {initial_novelty: .nan}\n",
        "planner.params.initial_novelty: expected a number, got .nan",
    ),
    # -- bounds --------------------------------------------------------------------------
    (
        "count-fraction",
        "missions: {count: 2.5}\n",
        "missions.count: expected an integer >= 1 and <= 1000, got 2.5",
    ),
    (
        "count-too-many",
        "missions: {count: 1001}\n",
        "missions.count: expected an integer >= 1 and <= 1000, got 1001",
    ),
    (
        "energy-too-much",
        "missions: {energy: 100001}\n",
        "missions.energy: expected an integer >= 1 and <= 100000, got 100001",
    ),
    (
        "cell-size-too-big",
        "missions: {cell_size: 8193}\n",
        "missions.cell_size: expected an integer >= 8 and <= 8192, got 8193",
    ),
    (
        "margin-too-big",
        "missions: {margin: 4097}\n",
        "missions.margin: expected an integer >= 0 and <= 4096, got 4097",
    ),
    (
        "batch-size-too-big",
        "evaluation: {batch_size: 4097}\n",
        "evaluation.batch_size: expected an integer >= 1 and <= 4096, got 4097",
    ),
    (
        "overlap-negative",
        "evaluation: {overlap: -1}\n",
        "evaluation.overlap: expected an integer >= 0 and <= 4096, got -1",
    ),
    (
        "seed-2-32",
        "seed: 4294967296\n",
        "seed: expected an integer >= 0 and <= 4294967295, got 4294967296",
    ),
    ("threads-0", "threads: 0\n", "threads: expected an integer >= 1 and <= 256, got 0"),
    ("threads-257", "threads: 257\n", "threads: expected an integer >= 1 and <= 256, got 257"),
    (
        "count-infinite",
        "missions: {count: .inf}\n",
        "missions.count: expected an integer >= 1 and <= 1000, got .inf",
    ),
    # -- quantiles, fixed_start --------------------------------------------------------
    (
        "quantiles-reversed",
        "evaluation: {quantiles: [0.75, 0.25]}\n",
        "evaluation.quantiles: expected [low, high] with 0 <= low <= high <= 1, got [0.75, 0.25]",
    ),
    (
        "quantile-above-1",
        "evaluation: {quantiles: [0.25, 1.5]}\n",
        "evaluation.quantiles: expected [low, high] with 0 <= low <= high <= 1, got [0.25, 1.5]",
    ),
    (
        "quantile-below-0",
        "evaluation: {quantiles: [-0.1, 0.5]}\n",
        "evaluation.quantiles: expected [low, high] with 0 <= low <= high <= 1, got [-0.1, 0.5]",
    ),
    (
        "quantile-nan",
        "evaluation: {quantiles: [.nan, 0.5]}\n",
        "evaluation.quantiles.0: expected a number, got .nan",
    ),
    (
        "fixed-start-under-spread",
        "missions: {fixed_start: [1, 2]}\n",
        "missions.fixed_start: given, but missions.start is 'spread'; it is used with start: fixed",
    ),
    (
        "fixed-start-under-list",
        "missions: {start: [[0, 0]], fixed_start: [1, 2]}\n",
        "missions.fixed_start: given, but missions.start is a list of cells; "
        "it is used with start: fixed",
    ),
    (
        "fixed-start-negative",
        "missions: {start: fixed, fixed_start: [-1, 2]}\n",
        "missions.fixed_start: expected [row, col], two integers >= 0, got [-1, 2]",
    ),
    (
        "fixed-start-three",
        "missions: {start: fixed, fixed_start: [1, 2, 3]}\n",
        "missions.fixed_start: expected [row, col], two integers >= 0, got [1, 2, 3]",
    ),
    (
        "fixed-start-bool",
        "missions: {start: fixed, fixed_start: [true, 2]}\n",
        "missions.fixed_start.0: expected an integer, got true",
    ),
    ("output-dir-empty", "output: {dir: ''}\n", "output.dir: expected a directory path, got ''"),
    (
        "output-dir-blank",
        "output: {dir: '  '}\n",
        "output.dir: expected a directory path, got '  '",
    ),
    # -- long values are cut ------------------------------------------------------------
    (
        "long-count",
        f"missions:\n  count: '{LONG}'\n",
        f"missions.count: expected an integer >= 1 and <= 1000, got {LONG_SHOWN}",
    ),
    (
        "long-start",
        f"missions:\n  start: {LONG}\n",
        "missions.start: expected 'spread', 'fixed' or a list of [row, col] cells, "
        f"got {LONG_SHOWN}",
    ),
    (
        "long-border",
        f"missions:\n  border: {LONG}\n",
        f"missions.border: expected 'drop' or 'pad', got {LONG_SHOWN}",
    ),
    (
        "long-key",
        "output:\n  " + "k" * 1000 + ": 1\n",  # YAML keys are at most 1024 characters
        "output." + "k" * 79 + "…: unknown key (known: dir, save_maps, checkpoints)",
    ),
    (
        "long-plugin-name",
        f"planner:\n  name: {LONG}\n",
        "planner.name: unknown planner plugin '" + "x" * 79 + "…' "
        "(registered: big_lawnmower, ipp, oracle, random_walk, small_lawnmower, tour)",
    ),
    (
        "long-list",
        "missions:\n  count: [" + ", ".join(["1"] * 5000) + "]\n",
        "missions.count: expected an integer >= 1 and <= 1000, got [1, 1, 1, 1, 1, 1, 1, 1, …]",
    ),
    # -- sections of the wrong shape -----------------------------------------------------
    ("section-list", "missions: [1, 2]\n", "missions: expected a mapping, got [1, 2]"),
    ("section-number", "evaluation: 5\n", "evaluation: expected a mapping, got 5"),
    ("section-null", "world:\n", "world: expected a mapping, got null"),
    (
        "params-list",
        "planner: {name: ipp, params: [1]}\n",
        "planner.params: expected a mapping, got [1]",
    ),
]


def _write(tmp_path, text: str | bytes):
    path = tmp_path / "cfg.yaml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(("text", "line"), [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bad_yaml_config_gets_its_line(tmp_path, text, line):
    path = _write(tmp_path, text)
    start = time.perf_counter()
    with pytest.raises(UserError) as err:
        load_config(path)
    elapsed = time.perf_counter() - start
    assert err.value.lines == (line.format(p=path),)
    assert len(err.value.lines[0]) < 300 + len(str(path))
    # A generous bound on a loaded 2-core machine: it catches expansion, not jitter.
    assert elapsed < 10.0


def test_the_alias_bomb_fails_fast(tmp_path):
    path = _write(tmp_path, BOMB)
    start = time.perf_counter()
    with pytest.raises(UserError, match="aliases expand to more than"):
        load_config(path)
    assert time.perf_counter() - start < 1.0


def test_a_megabyte_list_fails_fast(tmp_path):
    path = _write(tmp_path, "seed: [" + ", ".join(["1"] * 300_000) + "]\n")  # 900 kB
    start = time.perf_counter()
    with pytest.raises(UserError, match="it holds more than 100000 values"):
        load_config(path)
    assert time.perf_counter() - start < 5.0  # refused while counting, not after building


def test_a_file_too_large_is_not_read(tmp_path):
    path = _write(tmp_path, "# " + "x" * MAX_FILE_BYTES + "\n")
    with pytest.raises(UserError) as err:
        load_config(path)
    assert err.value.lines == (f"{path}: larger than 1 MiB; not read (a config is a few kB)",)


def test_a_binary_file_is_not_a_text_file(tmp_path):
    path = _write(tmp_path, b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe")
    with pytest.raises(UserError) as err:
        load_config(path)
    assert err.value.lines == (f"{path}: not a text file (not UTF-8)",)


def test_a_directory_is_not_a_file(tmp_path):
    with pytest.raises(UserError) as err:
        load_config(tmp_path)
    assert err.value.lines == (f"{tmp_path}: not a file",)


@pytest.mark.parametrize("text", ["", "\n\n", "# only a comment\n", "---\n"])
def test_an_empty_file_is_the_default_pipeline(tmp_path, text):
    cfg = load_config(_write(tmp_path, text))
    assert cfg.planner.name == "ipp" and cfg.missions.count == 5


def test_what_stays_valid(tmp_path):
    text = (
        "base: &base {count: 2, energy: 30}\n"
        "missions:\n  <<: *base\n  count: 3\n  start: fixed\n  fixed_start: [0, 1]\n"
        "evaluation: {quantiles: [0.5, 0.5], batch_size: 4096, overlap: 4096}\n"
        "seed: 4294967295\nthreads: 256\n"
        "output: {save_maps: false}\n"
    )
    data = load_yaml(text)
    # A key next to a merge overrides the merged one: not a duplicate.
    assert data["missions"]["count"] == 3 and data["missions"]["energy"] == 30
    data.pop("base")
    cfg = load_config(data)
    assert cfg.missions.fixed_start == (0, 1)
    assert cfg.evaluation.quantiles == (0.5, 0.5)
    assert (cfg.seed, cfg.threads, cfg.output.save_maps) == (4294967295, 256, False)
    assert load_config({"missions": {"count": 1000, "energy": 100_000, "cell_size": 8192}})


# -- the YAML rules hold with the pure-Python parser too -----------------------------

PURE = [
    ("a: 1\nb: 2\na: 3\n", "3: duplicate key 'a' (first at line 1)"),
    ("a: {b: {c: 1, c: 2}}\n", "1: duplicate key 'c' (first at line 1)"),
    (BOMB, f"6: f.0: YAML document too large: its aliases expand to more than {MAX_NODES} values"),
    ("a: &s [*s]\n", "1: a.0: YAML alias *s is inside the node it names (a recursive structure)"),
    (
        "a: " + "[" * 150 + "]" * 150 + "\n",
        "1: a" + ".0" * 39 + "…: YAML nested deeper than 100 levels",
    ),
    ("a: !!timestamp soon\n", "1: a: invalid !!timestamp value 'soon'"),
]


@pytest.mark.parametrize(("text", "message"), PURE, ids=range(len(PURE)))
@pytest.mark.parametrize("pure", [False, True], ids=["libyaml", "pure"])
def test_yaml_rules_with_either_parser(text, message, pure):
    start = time.perf_counter()
    with pytest.raises(YamlProblem) as err:
        load_yaml(text, pure=pure)
    assert str(err.value) == message
    assert time.perf_counter() - start < 1.0


def test_merged_mappings_are_checked_for_duplicates_themselves():
    with pytest.raises(YamlProblem, match="duplicate key 'x'"):
        load_yaml("m:\n  <<: {x: 1, x: 2}\n  y: 1\n")
    # ... but a merged mapping used again later is no duplicate of itself.
    data = load_yaml("b: &b {x: 1}\nm: &m\n  <<: *b\n  x: 2\nt:\n  <<: *m\n  y: 1\nu: *m\n")
    assert data["t"] == {"x": 2, "y": 1} and data["u"] == {"x": 2}


def test_show_is_short_and_spelt_like_yaml():
    assert show(True) == "true" and show(None) == "null" and show(float("-inf")) == "-.inf"
    assert show("x" * 10**6) == LONG_SHOWN
    assert len(show(list(range(10**6)))) <= 80
    assert len(show(10**5000)) <= 80  # more digits than Python prints
    nested = [[[[[["deep"]]]]]]
    assert show(nested) == "[[[[…]]]]"


# -- a third-party plugin's own model ------------------------------------------------


class ZigzagParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    legs: int = Field(4, ge=1, description="legs")
    size: tuple[int, int] = Field((2, 2), description="rows and columns")
    widths: list[float] = Field(default_factory=list, description="widths")
    turns: int | None = Field(None, description="turns")
    mode: Literal[1, 2] = Field(1, description="mode")
    wrap: bool = Field(False, description="a real boolean")


class _Zigzag:
    @staticmethod
    @hookimpl
    def novelmap_register_planners(register):
        register("zigzag", dict, ZigzagParams, "a third-party planner")


@pytest.fixture(scope="module")
def third_party_registry():
    pm, provided_by = make_plugin_manager(autoload=False)
    pm.register(_Zigzag(), name="zigzag-plugin")
    return Registry(pm, {**provided_by, "zigzag-plugin": "novelmap-zigzag"})


@pytest.mark.parametrize(
    ("params", "line"),
    [
        ("{legs: true}", "planner.params.legs: expected an integer >= 1, got true"),
        ("{size: [3, false]}", "planner.params.size.1: expected an integer, got false"),
        ("{widths: [1.5, true]}", "planner.params.widths.1: expected a number, got true"),
        ("{turns: true}", "planner.params.turns: expected an integer, got true"),
        ("{mode: true}", "planner.params.mode: expected 1 or 2, got true"),
        ("{legs: 1.5}", "planner.params.legs: expected an integer >= 1, got 1.5"),
    ],
)
def test_booleans_in_a_third_party_model(tmp_path, third_party_registry, params, line):
    path = _write(tmp_path, f"planner:\n  name: zigzag\n  params: {params}\n")
    with pytest.raises(UserError) as err:
        load_config(path, registry=third_party_registry)
    assert err.value.lines == (line,)


def test_a_third_party_model_keeps_its_booleans_and_lists(tmp_path, third_party_registry):
    path = _write(tmp_path, "planner:\n  name: zigzag\n  params: {wrap: true, size: [3, 4]}\n")
    cfg = load_config(path, registry=third_party_registry)
    assert cfg.planner.params["wrap"] is True and cfg.planner.params["size"] == [3, 4]


# -- --set overrides ------------------------------------------------------------------


def test_overrides_cut_long_values_and_keep_working():
    with pytest.raises(UserError) as err:
        load_config({}, [f"missions.count={LONG}"])
    assert err.value.lines == (
        f"missions.count: expected an integer >= 1 and <= 1000, got {LONG_SHOWN}",
    )
    with pytest.raises(UserError) as err:
        apply_overrides({"seed": 1}, [f"seed.{LONG}=2"])
    assert err.value.lines == ("--set 'seed." + "x" * 73 + "…: 'seed' is not a section",)
    with pytest.raises(UserError) as err:
        apply_overrides({}, [LONG])
    assert err.value.lines == (f"--set {LONG_SHOWN}: expected path.to.key=value",)
    # As before: an empty value is the empty string, text that is not YAML stays text.
    assert apply_overrides({}, ["a.b=", "c=[1, 2", "d=true"]) == {
        "a": {"b": ""},
        "c": "[1, 2",
        "d": True,
    }


def test_overrides_refuse_what_a_file_refuses():
    with pytest.raises(UserError) as err:
        apply_overrides({}, ["planner.params={a: 1, a: 2}"])
    assert err.value.lines == (
        "--set 'planner.params={a: 1, a: 2}': duplicate key 'a' (first at line 1)",
    )
    start = time.perf_counter()
    with pytest.raises(UserError, match=r"^--set .*: YAML document too large"):
        apply_overrides({}, ["seed=" + BOMB.replace("\n", ", ").join("{}")])
    assert time.perf_counter() - start < 1.0
    with pytest.raises(UserError) as err:
        load_config({}, ["missions.count=true"])
    assert err.value.lines == ("missions.count: expected an integer >= 1 and <= 1000, got true",)


# -- through the command line ----------------------------------------------------------

CLI_CASES = ["dup-section", "alias-bomb", "count-true", "long-count", "quantiles-reversed"]


@pytest.mark.parametrize("case", CLI_CASES)
def test_validate_exits_2_with_one_line(tmp_path, capsys, case):
    text, line = next(c[1:] for c in BAD if c[0] == case)
    path = _write(tmp_path, text)
    assert cli.main(["validate", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [f"novelmap: error: {line.format(p=path)}"]
    assert "Traceback" not in captured.err and captured.out == ""


def test_validate_a_binary_file_exits_2(tmp_path, capsys):
    path = _write(tmp_path, bytes(range(256)) * 64)
    assert cli.main(["validate", str(path)]) == 2
    err = capsys.readouterr().err
    assert err == f"novelmap: error: {path}: not a text file (not UTF-8)\n"


def test_validate_a_long_set_value_exits_2_with_a_short_line(tmp_path, capsys):
    path = _write(tmp_path, "seed: 1\n")
    assert cli.main(["validate", str(path), "--set", f"planner.name={LONG}"]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert re.fullmatch(r"novelmap: error: planner\.name: unknown planner plugin 'x{79}…' .*", line)
    assert len(line) < 250
