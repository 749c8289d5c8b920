"""The command line: exit codes 0 / 2 / 3 / 1, one line per user or plugin error, no traceback for them."""

import subprocess
import sys

import pytest

import novelmap
from novelmap import cli


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "novelmap.cli", *args], capture_output=True, text=True, cwd=cwd
    )


def test_version_and_help():
    out = _cli("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"novelmap {novelmap.__version__}"
    for command in (
        "run",
        "validate",
        "plugins",
        "world",
        "novelty-eval",
        "matrix",
        "summarize",
        "report",
    ):
        assert _cli(command, "--help").returncode == 0, command


def test_python_m_novelmap_is_the_cli():
    out = subprocess.run(
        [sys.executable, "-m", "novelmap", "--version"], capture_output=True, text=True
    )
    assert out.returncode == 0 and out.stdout.strip() == f"novelmap {novelmap.__version__}"


def test_debug_is_a_global_flag(capsys):
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert "--debug" in capsys.readouterr().out
    parser = cli.build_parser()
    assert parser.parse_args(["--debug", "plugins"]).debug is True
    assert parser.parse_args(["plugins"]).debug is False


def test_validate_a_good_config(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("planner:\n  name: small_lawnmower\n")
    out = _cli("validate", str(path), "--set", "missions.count=2", "--show")
    assert out.returncode == 0, out.stderr
    assert "small_lawnmower planner, 2 missions" in out.stdout
    assert "gradient_gain" not in out.stdout and "count: 2" in out.stdout


def test_a_user_error_is_one_line_and_exit_2(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("missions:\n  count: five\n")
    out = _cli("run", str(path), "--out", str(tmp_path / "run"))
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        "novelmap: error: missions.count: expected an integer >= 1 and <= 1000, got 'five'"
    ]
    assert not (tmp_path / "run").exists()  # nothing half-written


def test_missing_file_is_exit_2():
    out = _cli("validate", "does-not-exist.yaml")
    assert out.returncode == 2
    assert out.stderr.strip() == "novelmap: error: does-not-exist.yaml: no such file"


def test_plugins_lists_every_kind_with_its_distribution():
    out = _cli("plugins")
    assert out.returncode == 0
    for kind, name in [
        ("world", "synthetic"),
        ("segmenter", "fcn"),
        ("novelty", "knn"),
        ("planner", "ipp"),
    ]:
        assert any(
            line.split()[:3] == [kind, name, "[novelmap]"] for line in out.stdout.splitlines()
        )
    assert "k = 20" in out.stdout


def test_plugin_reference_in_docs_is_current(monkeypatch):
    from pathlib import Path

    from novelmap.registry import Registry, make_plugin_manager, plugins_markdown

    # Only the built-ins: an example plugin installed in the venv must not change the docs.
    registry = Registry(*make_plugin_manager(autoload=False))
    docs = Path(__file__).parents[1] / "docs" / "plugin-params.md"
    assert docs.read_text() == plugins_markdown(registry.specs()), (
        "docs/plugin-params.md is stale: run "
        "NOVELMAP_DISABLE_PLUGIN_AUTOLOAD=1 novelmap plugins --markdown > docs/plugin-params.md"
    )


def test_an_internal_error_is_exit_1_with_a_traceback(cli_with_run):
    code, err = cli_with_run(RuntimeError("a bug"))
    assert code == 1
    assert "Traceback" in err and "internal error" in err
    assert err.splitlines()[-1].startswith("novelmap: internal error (a bug)")


def test_a_plugin_error_is_one_line_and_exit_3(cli_with_run):
    from novelmap.errors import PluginError

    error = PluginError("load() raised KeyError: 'x'", plugin="world plugin 'w' (distribution 'd')")
    code, err = cli_with_run(error)
    assert code == 3
    assert err.splitlines() == [
        "novelmap: error: world plugin 'w' (distribution 'd'): load() raised KeyError: 'x'"
    ]


def test_world_renders_a_png(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("world:\n  name: synthetic\n  params: {height: 256, width: 256}\n")
    png = tmp_path / "world.png"
    out = _cli("world", str(path), "--png", str(png))
    assert out.returncode == 0, out.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "256 x 256 px" in out.stdout


def test_an_unwritable_output_path_is_one_line(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("world:\n  name: synthetic\n  params: {height: 256, width: 256}\n")
    out = _cli("world", str(path), "--png", str(tmp_path / "missing" / "w.png"))
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        f"novelmap: error: {tmp_path / 'missing' / 'w.png'}: No such file or directory"
    ]


@pytest.mark.slow
def test_novelty_eval_reports_each_estimator(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(
        "world: {name: synthetic, params: {height: 512, width: 512, seed: 2}}\n"
        "segmenter: {name: fcn, params: {width: 0.0625, epochs: 2, augment: false}}\n"
        "missions: {cell_size: 64}\n"
        "threads: 1\n"
    )
    out = _cli(
        "novelty-eval",
        str(path),
        "--estimators",
        "knn,random",
        "--pool",
        "30",
        "--out",
        str(tmp_path / "eval"),
    )
    assert out.returncode == 0, out.stderr
    assert "| knn |" in out.stdout and "| random |" in out.stdout
    assert (tmp_path / "eval" / "novelty_eval.json").is_file()
    bad = _cli("novelty-eval", str(path), "--estimators", "knn", "--held-out", "lava")
    assert bad.returncode == 2 and "unknown class 'lava'" in bad.stderr
