"""Every bad config gets one clear line, naming where in the file the problem is."""

import pytest

from novelmap.config import apply_overrides, load_config
from novelmap.errors import UserError

BAD = [
    (
        {"planner": {"name": "ipp", "params": {"visted_penalty": 2}}},
        "planner.params.visted_penalty: unknown parameter; did you mean 'visited_penalty'?",
    ),
    (
        {"missions": {"count": "five"}},
        "missions.count: expected an integer >= 1 and <= 1000, got 'five'",
    ),
    ({"missions": {"count": 0}}, "missions.count: expected an integer >= 1 and <= 1000, got 0"),
    ({"missions": {"cont": 3}}, "missions.cont: unknown key; did you mean 'count'?"),
    ({"plannr": {"name": "ipp"}}, "plannr: unknown key; did you mean 'planner'?"),
    (
        {"novelty": {"name": "knnn"}},
        "novelty.name: unknown novelty plugin 'knnn'; did you mean 'knn'? "
        "(registered: flow, knn, mc_dropout, random, softmax)",
    ),
    (
        {"novelty": {"name": "knn", "params": {"k": 0}}},
        "novelty.params.k: expected an integer >= 1, got 0",
    ),
    ({"missions": {"border": "wrap"}}, "missions.border: expected 'drop' or 'pad', got 'wrap'"),
    (
        {"missions": {"start": "everywhere"}},
        "missions.start: expected 'spread', 'fixed' or a list of [row, col] cells, got 'everywhere'",
    ),
    ({"output": {"save_maps": "maybe"}}, "output.save_maps: expected true or false, got 'maybe'"),
    ({"seed": -1}, "seed: expected an integer >= 0 and <= 4294967295, got -1"),
    ({"planner": {"name": 3}}, "planner.name: expected a string, got 3"),
    ({"planner": "ipp"}, "planner: expected a mapping, got 'ipp'"),
    (
        {"missions": {"bootstrap_planner": "lawnmower"}},
        "missions.bootstrap_planner: unknown planner plugin 'lawnmower'; did you mean "
        "'big_lawnmower'? (registered: big_lawnmower, ipp, oracle, random_walk, small_lawnmower, tour)",
    ),
]


@pytest.mark.parametrize(("config", "line"), BAD, ids=[line.split(":")[0] for _, line in BAD])
def test_bad_config_gets_its_line(config, line):
    with pytest.raises(UserError) as err:
        load_config(config)
    assert err.value.lines == (line,)


def test_several_problems_give_several_lines():
    with pytest.raises(UserError) as err:
        load_config({"missions": {"count": 0, "energy": "lots"}, "planner": {"name": "ipq"}})
    assert len(err.value.lines) == 2  # pydantic errors come first, plugin names after
    with pytest.raises(UserError) as err:
        load_config({"planner": {"name": "ipq"}, "novelty": {"name": "knm"}})
    assert [line.split(":")[0] for line in err.value.lines] == ["novelty.name", "planner.name"]


def test_an_empty_config_is_the_default_pipeline():
    cfg = load_config({})
    assert (cfg.world.name, cfg.segmenter.name, cfg.novelty.name, cfg.planner.name) == (
        "synthetic",
        "fcn",
        "knn",
        "ipp",
    )
    assert cfg.novelty.params["k"] == 20  # plugin defaults are filled in
    assert cfg.missions.count == 5


def test_a_section_without_a_name_keeps_the_default_plugin():
    cfg = load_config({"novelty": {"params": {"k": 5}}})
    assert cfg.novelty.name == "knn" and cfg.novelty.params["k"] == 5


def test_only_a_planner_is_a_complete_pipeline(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("planner:\n  name: small_lawnmower\n")
    cfg = load_config(path)
    assert cfg.planner.name == "small_lawnmower" and cfg.world.name == "synthetic"


def test_yaml_syntax_error_names_file_and_line(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("missions:\n  count: 3\n  energy: [1, 2\n")
    with pytest.raises(UserError) as err:
        load_config(path)
    (line,) = err.value.lines
    assert line.startswith(f"{path}:4: YAML syntax error: ")


def test_missing_file_and_non_mapping(tmp_path):
    with pytest.raises(UserError, match=r"nope.yaml: no such file"):
        load_config(tmp_path / "nope.yaml")
    path = tmp_path / "list.yaml"
    path.write_text("- a\n- b\n")
    with pytest.raises(UserError, match="expected a mapping of sections, got a list"):
        load_config(path)


def test_overrides_reach_any_key_and_parse_yaml_values():
    data = apply_overrides(
        {"missions": {"count": 5}},
        [
            "missions.count=3",
            "planner.params.gradient_gain=2.5",
            "missions.start=[[1, 2]]",
            "seed=7",
        ],
    )
    assert data == {
        "missions": {"count": 3, "start": [[1, 2]]},
        "planner": {"params": {"gradient_gain": 2.5}},
        "seed": 7,
    }
    cfg = load_config({}, ["planner.params.gradient_gain=2.5"])
    assert cfg.planner.params["gradient_gain"] == 2.5


@pytest.mark.parametrize("item", ["missions.count", "=3", "missions..count=3"])
def test_malformed_override(item):
    with pytest.raises(UserError, match="expected path.to.key=value"):
        apply_overrides({}, [item])


def test_override_through_a_value_is_refused():
    with pytest.raises(UserError, match="'seed' is not a section"):
        apply_overrides({"seed": 1}, ["seed.x=2"])
    with pytest.raises(UserError) as err:
        apply_overrides({"planner": {"params": 3}}, ["planner.params.x.y=1"])
    assert err.value.lines == ("--set 'planner.params.x.y=1': 'planner.params' is not a section",)


def test_overrides_from_a_mapping_take_their_values_as_they_are():
    # A matrix's set and run assignments: values are YAML already, never parsed again.
    base = {"planner": {"params": {"gain": 1}}, "seed": 1}
    params = {"memory_prior": False}
    data = apply_overrides(base, {"planner.params": params, "missions.count": "3", "seed": 2})
    assert data == {
        "planner": {"params": {"memory_prior": False}},
        "missions": {"count": "3"},
        "seed": 2,
    }
    assert base["seed"] == 1 and data["planner"]["params"] is not params  # copies
    with pytest.raises(UserError) as err:
        apply_overrides({"seed": 0}, {"seed.value": 1})
    assert err.value.lines == ("seed.value: 'seed' is not a section",)
    with pytest.raises(UserError, match=r"^a\.\.b: expected a dotted path such as planner.name$"):
        apply_overrides({}, {"a..b": 1})


def test_config_hash_ignores_the_output_section():
    a = load_config({"output": {"dir": "a"}})
    b = load_config({"output": {"dir": "b"}})
    c = load_config({"seed": 1})
    assert a.config_hash() == b.config_hash() != c.config_hash()


def test_config_hash_covers_only_values_that_differ_from_their_defaults():
    default = load_config({}).config_hash()
    epochs = load_config({}).segmenter.params["epochs"]
    assert load_config({"segmenter": {"params": {"epochs": epochs}}}).config_hash() == default
    assert load_config({"missions": {"count": 5}}).config_hash() == default
    assert load_config({"segmenter": {"params": {"epochs": epochs + 1}}}).config_hash() != default


def test_a_new_parameter_with_a_default_keeps_the_config_hash():
    from pydantic import BaseModel, ConfigDict

    from novelmap import hookimpl
    from novelmap.registry import Registry, make_plugin_manager

    class Old(BaseModel):
        model_config = ConfigDict(extra="forbid")
        gain: float = 1.0

    class New(Old):
        bonus: int = 0  # added in a later release; 0 keeps the old behaviour

    def registry(params):
        class Plugin:
            @hookimpl
            def novelmap_register_planners(self, register):
                register("mine", object, params, "test planner")

        pm, provided = make_plugin_manager(autoload=False)
        pm.register(Plugin(), name="mine")
        return Registry(pm, provided)

    config = {"planner": {"name": "mine", "params": {"gain": 2.0}}}
    old = load_config(config, registry=registry(Old)).config_hash()
    assert load_config(config, registry=registry(New)).config_hash() == old
    config["planner"]["params"]["bonus"] = 1
    assert load_config(config, registry=registry(New)).config_hash() != old
