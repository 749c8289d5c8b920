"""No input, however bad, loses a user's file, crashes after training or ends in a traceback.

Every case below GENERATES its hostile input in its own temporary folder (a
config, a raster, a damaged copy of a real finished run, a plugin that breaks
its contract) and runs the real command line in-process, ``novelmap.cli.main``.
Each then checks the same four things:

1. the documented exit code: 2 for user errors (damaged run directories
   included), 3 for plugin faults, never 1 (an internal error is a bug);
2. exactly one line on stderr, starting with ``novelmap: error: `` (commands
   that go on with a warning print ``novelmap: warning: `` lines instead);
3. no ``Traceback`` anywhere in stdout or stderr;
4. no file changed: the whole folder is snapshotted (paths and bytes) before
   and after. Only the run directory a command legitimately writes is left
   out, and where the input is known bad before anything needs writing the
   run directory must not even have been created.

The tiny world everywhere: synthetic 256 x 256 px, cells of 64 px (4 x 4
cells), fcn of width 0.0625 trained one epoch, 6 moves per mission, one
thread. Most cases fail in pre-flight, before any training.
"""

from __future__ import annotations

import argparse
import json
import pickle
import re
import shutil
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import support_hostile as sh
import yaml

from novelmap import cli

PREFIX = "novelmap: error: "
WARNING = "novelmap: warning: "
#: A case that hangs is a failure, not a stuck test run.
HANG_SECONDS = 60


class Hang(BaseException):
    """Raised by the alarm; a BaseException so no ``except Exception`` swallows it."""


# -- cases ------------------------------------------------------------------------------


@dataclass
class Ctx:
    """What a case's ``make`` may use: its folder and the module's finished tiny run."""

    tmp: Path
    request: pytest.FixtureRequest
    monkeypatch: pytest.MonkeyPatch
    cleanups: list[Callable[[], None]] = field(default_factory=list)

    def write(self, name: str, content: str | bytes) -> Path:
        path = self.tmp / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")
        return path

    def config(self, data=None, name: str = "cfg.yaml", **changes) -> str:
        """Write a tiny config with dotted ``changes`` (``data`` replaces it whole)."""
        data = sh.tiny(changes) if data is None else data
        self.write(name, sh.dump(data))
        return name

    def finished_run(self, dest: str = "run") -> Path:
        """A copy of the module's finished 2-mission run at ``dest``."""
        source = self.request.getfixturevalue("finished_run")
        target = self.tmp / dest
        shutil.copytree(source, target, symlinks=True)
        # The resolved config names the directory it was written for; the copy's is
        # what a run of the tiny config with output.dir ``dest`` writes, byte for byte.
        config = yaml.safe_load((target / "config.yaml").read_text())
        config["output"]["dir"] = dest
        (target / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
        return target

    def interrupted_run(self, dest: str = "run") -> Path:
        """The finished run made interrupted: no ``COMPLETE``, ``run.json`` says running."""
        target = self.finished_run(dest)
        (target / "COMPLETE").unlink()
        info = json.loads((target / "run.json").read_text())
        info["status"] = "running"
        (target / "run.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
        return target

    def faults(self) -> None:
        """Make every ``get_registry`` of novelmap's modules return the fault registry."""
        # Imported so that their get_registry is patched.
        import novelmap.config
        import novelmap.experiments.cli
        import novelmap.experiments.matrix
        import novelmap.experiments.report
        import novelmap.experiments.summary
        import novelmap.mission.run
        import novelmap.preflight  # noqa: F401
        import novelmap.registry as registry_module

        original = registry_module.get_registry
        fake = sh.fault_registry

        for name, module in list(sys.modules.items()):
            if (name == "novelmap" or name.startswith("novelmap.")) and getattr(
                module, "get_registry", None
            ) is original:
                self.monkeypatch.setattr(module, "get_registry", fake)


@dataclass(frozen=True)
class Case:
    id: str
    make: Callable[[Ctx], list[str]]
    code: int = 2
    #: Paths (relative) the command may legitimately write: left out of the snapshot.
    writes: tuple[str, ...] = ()
    #: Paths that must not exist afterwards (nothing written before the input is known good).
    absent: tuple[str, ...] = ("run", "runs")
    #: Regex the error line must match (after the prefix).
    expect: str | None = None
    #: Regex a warning line must match (commands that warn and go on).
    warn: str | None = None
    #: Warning lines (``novelmap: warning: ``) expected before the one error line.
    warnings: int = 0
    #: Product bug: xfail(strict) with this reason until it is fixed.
    bug: str | None = None
    #: Longest allowed error line.
    max_len: int = 1000
    #: Seconds the command may take (the anchor bombs).
    max_seconds: float | None = None
    #: Extra check on the folder afterwards.
    post: Callable[[Path], None] | None = None


CASES: list[Case] = []

#: A command that legitimately writes its run directory ``run``, and nothing else.
WRITES_RUN = {"writes": ("run",), "absent": ("runs",)}


def case(id: str, make: Callable[[Ctx], list[str]], **kw) -> None:
    assert all(c.id != id for c in CASES), f"duplicate case id {id}"
    CASES.append(Case(id, make, **kw))


def run_cmd(*extra: str, config: str = "cfg.yaml") -> list[str]:
    return ["run", config, "-q", *extra]


# == 1. config YAML ======================================================================
# Every one of these is known bad before anything is written: `run` must not
# create its run directory.


def cfg_text(id: str, text: str | bytes, expect: str | None = None, cmd: str = "run", **kw):
    def make(ctx: Ctx) -> list[str]:
        ctx.write("cfg.yaml", text)
        return run_cmd() if cmd == "run" else ["validate", "cfg.yaml"]

    case(f"config-{id}", make, expect=expect, **kw)


def cfg_change(id: str, changes: dict, expect: str | None = None, cmd: str = "run", **kw):
    def make(ctx: Ctx) -> list[str]:
        name = ctx.config(**changes)
        return run_cmd(config=name) if cmd == "run" else ["validate", name]

    case(f"config-{id}", make, expect=expect, **kw)


def cfg_set(id: str, sets: list[str], expect: str | None = None, **kw):
    def make(ctx: Ctx) -> list[str]:
        ctx.config()
        argv = run_cmd()
        for s in sets:
            argv += ["--set", s]
        return argv

    case(f"set-{id}", make, expect=expect, **kw)


TINY_TEXT = sh.dump(sh.TINY)


def edit(old: str, new: str) -> str:
    """The tiny config's text with ``old`` replaced (which must be there)."""
    assert old in TINY_TEXT, old
    return TINY_TEXT.replace(old, new)


# duplicate keys
cfg_text("duplicate-key-top-level", TINY_TEXT + "seed: 1\n", r"duplicate key 'seed'")
cfg_text(
    "duplicate-key-nested",
    edit("  count: 2\n", "  count: 2\n  count: 3\n"),
    r"duplicate key 'count'",
)
cfg_text(
    "duplicate-key-in-params",
    edit("    height: 256\n", "    height: 256\n    height: 512\n"),
    r"duplicate key 'height'",
)
cfg_text(
    "duplicate-section",
    TINY_TEXT + "missions: {count: 9}\n",
    r"duplicate key 'missions'",
)
cfg_text(
    "duplicate-key-flow-mapping",
    edit(
        "planner:\n  name: small_lawnmower\n  params: {}\n",
        "planner: {name: small_lawnmower, name: ipp}\n",
    ),
    r"duplicate key 'name'",
)


def billion_laughs(levels: int = 9, width: int = 9) -> str:
    lines = ['lol0: &l0 "lol"']
    for i in range(1, levels + 1):
        lines.append(f"lol{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


# anchor bombs: refused fast (10**9 strings once expanded)
cfg_text(
    "anchor-bomb",
    billion_laughs() + "world:\n  name: synthetic\n  params: {seed: *l9}\n",
    r"cfg\.yaml",
    max_seconds=1.0,
)
cfg_text(
    "anchor-bomb-in-params",
    "planner:\n  name: small_lawnmower\n  params:\n"
    + "".join("    " + line + "\n" for line in billion_laughs(8, 10).splitlines()),
    r"cfg\.yaml",
    max_seconds=1.0,
)
cfg_set(
    "anchor-bomb",
    [
        "world.params={a: &a [x, x, x, x, x, x, x, x, x, x], "
        + ", ".join(
            f"{chr(98 + i)}: &{chr(98 + i)} [" + ", ".join([f"*{chr(97 + i)}"] * 10) + "]"
            for i in range(8)
        )
        + "}"
    ],
    r"--set",
    max_seconds=1.0,
)
cfg_text("deep-nesting", "seed: " + "[" * 5000 + "]" * 5000 + "\n", r"cfg\.yaml", max_seconds=2.0)
cfg_text("alias-recursion", "a: &a [*a]\n", r"cfg\.yaml")

# booleans where integers belong
cfg_change("bool-count", {"missions.count": True}, r"missions\.count")
cfg_change("bool-energy", {"missions.energy": False}, r"missions\.energy")
cfg_change("bool-cell-size", {"missions.cell_size": True}, r"missions\.cell_size")
cfg_change("bool-seed", {"seed": True}, r"seed")
cfg_change("bool-threads", {"threads": True}, r"threads")
cfg_change("bool-plugin-param", {"segmenter.params.epochs": True}, r"segmenter\.params\.epochs")
cfg_change("bool-world-param", {"world.params.height": True}, r"world\.params\.height")
cfg_change("bool-in-start-cell", {"missions.start": [[True, 0]]}, r"missions\.start")

# negative and huge counts, threads, seeds
cfg_change("negative-count", {"missions.count": -1}, r"missions\.count")
cfg_change("zero-energy", {"missions.energy": 0}, r"missions\.energy")
cfg_change("huge-count", {"missions.count": 10**12}, r"missions\.count")
cfg_change("huge-energy", {"missions.energy": 10**30}, r"missions\.energy")
cfg_change("huge-batch-size", {"evaluation.batch_size": 10**15}, r"evaluation\.batch_size")
cfg_change("threads-million", {"threads": 10**6}, r"threads")
cfg_change("threads-zero", {"threads": 0}, r"threads")
cfg_change("seed-negative", {"seed": -1}, r"seed")
cfg_change("seed-2-pow-40", {"seed": 2**40}, r"seed")
cfg_text(
    "seed-5000-digits",
    edit("seed: 0\n", "seed: " + "7" * 5000 + "\n"),
    r"cfg\.yaml:\d+",
    max_len=400,
)
cfg_change("world-height-huge", {"world.params.height": 10**9}, r"world\.params\.height")
cfg_change("fcn-width-zero", {"segmenter.params.width": 0}, r"segmenter\.params\.width")

# unknown sections, plugins, parameters
cfg_change("unknown-section", {"mission": {"count": 2}}, r"mission\b")
cfg_change("unknown-key", {"missions.cont": 2}, r"missions\.cont")
cfg_change("unknown-world", {"world.name": "synthetc"}, r"world\.name")
cfg_change("unknown-planner", {"planner.name": "ipq"}, r"planner\.name")
cfg_change("unknown-novelty", {"novelty.name": "mahalanobis"}, r"novelty\.name")
cfg_change("unknown-bootstrap", {"missions.bootstrap_planner": "lawn"}, r"bootstrap_planner")
cfg_change("unknown-world-param", {"world.params.heigth": 256}, r"world\.params\.heigth")
cfg_change("unknown-fcn-param", {"segmenter.params.epoch": 1}, r"segmenter\.params\.epoch")
cfg_change("unknown-planner-param", {"planner.params.axs": "rows"}, r"planner\.params\.axs")

# wrong types
cfg_change("count-is-text", {"missions.count": "five"}, r"missions\.count")
cfg_change("start-is-number", {"missions.start": 12}, r"missions\.start")
cfg_change("section-is-text", {"world": "synthetic"}, r"world")
cfg_change("params-is-list", {"world.params": [1, 2]}, r"world\.params")
cfg_change("plugin-name-is-list", {"planner.name": ["ipp"]}, r"planner\.name")
cfg_change("quantiles-is-text", {"evaluation.quantiles": "low"}, r"evaluation\.quantiles")
cfg_change("height-is-text", {"world.params.height": "tall"}, r"world\.params\.height")
cfg_change("output-dir-is-list", {"output.dir": ["a", "b"]}, r"output\.dir")
cfg_change(
    "fixed-start-floats",
    {"missions.start": "fixed", "missions.fixed_start": [1.5, 2]},
    r"missions\.fixed_start",
)

# quantiles
cfg_change("quantiles-reversed", {"evaluation.quantiles": [0.75, 0.25]}, r"evaluation\.quantiles")
cfg_change("quantiles-below-0", {"evaluation.quantiles": [-0.1, 0.5]}, r"evaluation\.quantiles")
cfg_change("quantiles-above-1", {"evaluation.quantiles": [0.5, 1.5]}, r"evaluation\.quantiles")
cfg_text(
    "quantiles-nan", TINY_TEXT + "evaluation: {quantiles: [.nan, 0.5]}\n", r"evaluation\.quantiles"
)
cfg_change("quantiles-three", {"evaluation.quantiles": [0.1, 0.5, 0.9]}, r"evaluation\.quantiles")

# starts and the grid (4 x 4 cells)
cfg_change(
    "fixed-start-with-spread",
    {"missions.start": "spread", "missions.fixed_start": [1, 1]},
    r"missions\.fixed_start",
)
cfg_change("start-list-outside-grid", {"missions.start": [[0, 0], [9, 9]]}, r"missions\.start")
cfg_change("start-list-negative", {"missions.start": [[-1, 0]]}, r"missions\.start")
cfg_change("start-list-empty", {"missions.start": []}, r"missions\.start")
cfg_change("start-cell-three-values", {"missions.start": [[1, 2, 3]]}, r"missions\.start")
cfg_change(
    "fixed-start-outside-grid",
    {"missions.start": "fixed", "missions.fixed_start": [4, 0]},
    r"missions\.fixed_start",
)
cfg_change(
    "start-outside-grid-validate", {"missions.start": [[0, 7]]}, r"missions\.start", cmd="validate"
)
cfg_change("cell-larger-than-world", {"missions.cell_size": 512}, r"missions\.cell_size")
cfg_change(
    "cell-larger-than-world-validate",
    {"missions.cell_size": 512},
    r"missions\.cell_size",
    cmd="validate",
)
cfg_change(
    "cell-larger-than-world-without-calibration",
    {"missions.cell_size": 512, "world.params.calibration": False},
    r"missions\.cell_size",
)
cfg_change("margin-wider-than-cell", {"missions.margin": 100}, r"missions\.margin")
cfg_change("overlap-wider-than-cell", {"evaluation.overlap": 100}, r"evaluation\.overlap")
cfg_change("evaluation-on-missing-test-map", {"evaluation.map": "test"}, r"evaluation\.map")
cfg_change("evaluation-map-unknown", {"evaluation.map": "holdout"}, r"evaluation\.map")
cfg_change(
    "bootstrap-needs-novelty", {"missions.bootstrap_planner": "ipp"}, r"missions\.bootstrap_planner"
)
cfg_change(
    "bootstrap-needs-novelty-validate",
    {"missions.bootstrap_planner": "ipp"},
    r"missions\.bootstrap_planner",
    cmd="validate",
)

# output.dir
cfg_change("empty-output-dir", {"output.dir": ""}, r"output\.dir")
cfg_change("blank-output-dir", {"output.dir": "   "}, r"output\.dir")

# huge values: the message stays short
cfg_change(
    "long-string-value",
    {"world.params.height": "x" * 900_000},
    r"world\.params\.height",
    max_len=400,
)
cfg_change("long-plugin-name", {"planner.name": "p" * 900_000}, r"planner\.name", max_len=400)
cfg_text(
    "file-over-1-mib", TINY_TEXT + "description: " + "y" * 2**20 + "\n", r"cfg\.yaml", max_len=400
)
cfg_set("1-mib-value", ["planner.name=" + "q" * 2**20], r"planner\.name", max_len=400)
cfg_set("1-mib-key", ["planner." + "k" * 2**20 + "=1"], None, max_len=400)
cfg_text(
    "long-list-value",
    TINY_TEXT + "evaluation: {quantiles: [" + ", ".join(["0.5"] * 60_000) + "]}\n",
    r"cfg\.yaml|evaluation\.quantiles",
    max_len=400,
)
cfg_text(
    "long-start-list",
    edit(
        "  cell_size: 64\n",
        "  cell_size: 64\n  start: [[0, 0], [0, 99], " + ", ".join(["[0, 0]"] * 2_000) + "]\n",
    ),
    r"missions\.start",
    max_len=400,
)

# the file itself
cfg_text("not-utf-8", b"seed: 0\nplanner: {name: \xff\xfe\xfa}\n", r"cfg\.yaml")
cfg_text("utf-16-bom", "seed: 0\n".encode("utf-16"), r"cfg\.yaml")
cfg_text("is-a-list", "- world\n- planner\n", r"cfg\.yaml")
cfg_text("is-a-number", "42\n", r"cfg\.yaml")
cfg_text("syntax-error", "world:\n  name: synthetic\n params: {}\n", r"cfg\.yaml")
cfg_text("tab-indentation", "world:\n\tname: synthetic\n", r"cfg\.yaml")
cfg_text("control-character", "seed: 0\x07\n", r"cfg\.yaml")
cfg_text(
    "python-tag",
    "seed: !!python/object/apply:os.system ['touch pwned']\n",
    r"cfg\.yaml",
    post=lambda tmp: (tmp / "pwned").exists() and pytest.fail("a YAML tag ran a command"),
)
cfg_text("bad-int-tag", edit("seed: 0", "seed: !!int zero"), r"cfg\.yaml")
cfg_text(
    "binary-garbage", bytes(np.random.default_rng(3).integers(0, 256, 4096, np.uint8)), r"cfg\.yaml"
)
case("config-missing-file", lambda ctx: run_cmd(config="missing.yaml"), expect=r"missing\.yaml")
case(
    "config-is-a-directory",
    lambda ctx: mkdir(ctx.tmp / "confdir.yaml") or run_cmd(config="confdir.yaml"),
    expect=r"confdir\.yaml",
)
case(
    "config-dangling-symlink",
    lambda ctx: dangling(ctx.tmp / "link.yaml") or run_cmd(config="link.yaml"),
    expect=r"link\.yaml",
)
case(
    "validate-missing-file",
    lambda ctx: ["validate", "missing.yaml"],
    expect=r"missing\.yaml",
)

# --set
cfg_set("no-equals", ["missions.count"], r"--set")
cfg_set("empty-key", ["=3"], r"--set")
cfg_set("empty-path-part", ["missions..count=3"], r"--set")
cfg_set("into-a-scalar", ["seed.value=1"], r"--set")
cfg_set("duplicate-key-in-value", ["missions={count: 2, count: 3}"], r"--set|missions")
cfg_set("bool-count", ["missions.count=yes"], r"missions\.count")
cfg_set("unknown-key", ["missions.energyy=5"], r"missions\.energyy")


# == 2. rasters of the orthomosaic world ===================================================
# Problems the rasters' headers decide are found in pre-flight: no run directory.
# Problems only the pixels show (truncated data, label values, NaN) are found
# when the world loads, after the run directory is claimed but before any
# training: the run directory may exist then, nothing else may change.


def ortho(
    id: str, prepare: Callable[[Ctx], dict], expect: str | None = None, pixels: bool = False, **kw
):
    """``prepare(ctx)`` writes the rasters and returns the world's params."""

    def make(ctx: Ctx) -> list[str]:
        params = prepare(ctx)
        ctx.config(**{"world": {"name": "orthomosaic", "params": params}})
        return run_cmd()

    case(f"raster-{id}", make, expect=expect, **(WRITES_RUN if pixels else {}), **kw)


def good(ctx: Ctx, **changes) -> dict:
    return sh.orthomosaic_params(ctx.tmp, **changes)


def swap(name: str, content: bytes | Callable[[Ctx], bytes], key: str = "image"):
    """Good rasters, with ``key``'s file replaced by ``name`` holding ``content``."""

    def prepare(ctx: Ctx) -> dict:
        params = good(ctx)
        data = content(ctx) if callable(content) else content
        ctx.write(name, data)
        return {**params, key: name}

    return prepare


def png_bytes(array: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", array)
    assert ok
    return buf.tobytes()


def plus(files: dict[str, Callable[[Path], object]], **params) -> Callable[[Ctx], dict]:
    """Good rasters plus ``files`` (name -> writer of that path), with ``params`` changed."""

    def prepare(ctx: Ctx) -> dict:
        for name, writer in files.items():
            writer(ctx.tmp / name)
        return good(ctx, **params)

    return prepare


def other_map(
    which: str, array: np.ndarray, image: str = "img.png", labels: str = "lab.png"
) -> Callable[[Ctx], dict]:
    """Good rasters plus a ``which`` map (``calibration`` or ``test``) of ``image`` and
    ``labels``: the survey's own files (``img.png``, ``lab.png``) but for one, written
    holding ``array``."""
    written = image if image != "img.png" else labels
    return plus(
        {written: lambda p: sh.write_png(p, array)},
        **{f"{which}_image": image, f"{which}_labels": labels},
    )


def mkdir(path: Path) -> None:
    path.mkdir()


def dangling(path: Path) -> None:
    path.symlink_to(path.with_name("gone-" + path.name))


def with_file(key: str, writer: Callable[[Path], Path], name: str, **more):
    def prepare(ctx: Ctx) -> dict:
        params = good(ctx)
        writer(ctx.tmp / name)
        return {**params, key: name, **more}

    return prepare


ortho("missing-image", lambda ctx: good(ctx, image="nowhere.png"), r"nowhere\.png")
ortho("missing-labels", lambda ctx: good(ctx, labels="nolabels.png"), r"nolabels\.png")
ortho("no-image-param", lambda ctx: good(ctx, image=sh.DELETE), r"image")
ortho("image-is-directory", plus({"imgdir.png": mkdir}, image="imgdir.png"), r"imgdir")
ortho("wrong-suffix", swap("img.bmp", lambda ctx: (ctx.tmp / "img.png").read_bytes()), r"img\.bmp")
ortho("no-suffix", swap("image", lambda ctx: (ctx.tmp / "img.png").read_bytes()), r"image")
ortho("text-named-png", swap("notes.png", b"hello, this is not an image\n"), r"notes\.png")
ortho("zero-byte-image", swap("empty.png", b""), r"empty\.png")
ortho("zero-byte-labels", swap("empty.png", b"", key="labels"), r"empty\.png")
ortho("zero-byte-tiff", swap("empty.tif", b""), r"empty\.tif")
ortho(
    "truncated-png-header",
    swap("cut.png", lambda ctx: (ctx.tmp / "img.png").read_bytes()[:20]),
    r"cut\.png",
)
ortho(
    "truncated-png-data",
    swap("cut.png", lambda ctx: (ctx.tmp / "img.png").read_bytes()[:5000]),
    r"cut\.png",
    pixels=True,
)
ortho("garbage-jpeg", swap("noise.jpg", b"\xff\xd8\xff" + bytes(range(256)) * 8), r"noise\.jpg")
ortho("garbage-tiff", swap("noise.tif", b"II*\x00" + bytes(range(256)) * 8), r"noise\.tif")
ortho(
    "labels-other-size",
    swap("small.png", lambda ctx: png_bytes(sh.label_array(128)), key="labels"),
    r"small\.png",
)
ortho(
    "calibration-labels-other-size",
    other_map("calibration", sh.label_array(128), labels="small.png"),
    r"small\.png",
)
ortho(
    "label-ids-outside-classes",
    swap("ids.png", lambda ctx: png_bytes(sh.label_array() + 4), key="labels"),
    r"ids\.png",
    pixels=True,
)
ortho(
    "labels-all-ignore",
    swap("ignore.png", lambda ctx: png_bytes(np.full((256, 256), 255, np.uint8)), key="labels"),
    r"ignore\.png",
    pixels=True,
)
ortho(
    "labels-rgb-without-colours",
    swap("rgb.png", lambda ctx: png_bytes(sh.image_array(3)), key="labels"),
    r"rgb\.png",
)
ortho(
    "labels-float-fractions",
    with_file(
        "labels", lambda p: sh.write_tiff(p, sh.label_array().astype(np.float32) + 0.5), "frac.tif"
    ),
    r"frac\.tif",
    pixels=True,
)


def colour_mask(unknown: bool) -> Callable[[Ctx], dict]:
    def prepare(ctx: Ctx) -> dict:
        params = good(ctx)
        ids = sh.label_array()
        palette = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
        rgb = palette[ids]
        if unknown:
            rgb[100, 37] = (1, 2, 3)
        import cv2

        sh.write_png(ctx.tmp / "mask.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        colours = {"ground": "#ff0000", "grass": "#00ff00", "water": "#0000ff"}
        if not unknown:
            colours = {"ground": "#ff0000", "grass": "#00ff00", "lava": "#0000ff"}
        return {**params, "labels": "mask.png", "colours": colours}

    return prepare


ortho("colour-mask-unknown-colour", colour_mask(True), r"mask\.png", pixels=True)
ortho("colour-table-unknown-class", colour_mask(False), r"lava")
ortho(
    "calibration-other-band-count",
    other_map("calibration", sh.image_array(4), image="c4.png"),
    r"c4\.png",
)
ortho("test-other-band-count", other_map("test", sh.image_array(1), image="t1.png"), r"t1\.png")
ortho("bands-out-of-range", lambda ctx: good(ctx, bands=[4]), r"bands")
ortho("bands-zero", lambda ctx: good(ctx, bands=[0, 1]), r"bands")
ortho("band-names-count", lambda ctx: good(ctx, band_names=["r", "g"]), r"band_names")
ortho(
    "enormous-tiff-header",
    plus(
        {"huge.tif": sh.enormous_tiff, "hugelab.tif": sh.enormous_tiff},
        image="huge.tif",
        labels="hugelab.tif",
    ),
    r"world: .* need about .* GiB of memory",
)
ortho(
    "nan-float-tiff",
    with_file(
        "image", lambda p: sh.write_tiff(p, np.full((256, 256, 3), np.nan, np.float32)), "nan.tif"
    ),
    r"nan\.tif",
    pixels=True,
)
ortho(
    "float-tiff-above-1",
    with_file(
        "image",
        lambda p: sh.write_tiff(
            p, np.random.default_rng(0).random((256, 256, 3)).astype(np.float32) * 300
        ),
        "hot.tif",
    ),
    r"hot\.tif",
    pixels=True,
)
ortho(
    "constant-band",
    swap("flat.png", lambda ctx: png_bytes(np.zeros((256, 256, 3), np.uint8))),
    r"flat\.png",
    pixels=True,
)
ortho(
    "calibration-image-without-labels",
    lambda ctx: good(ctx, calibration_image="img.png"),
    r"calibration",
)
ortho("test-image-without-labels", lambda ctx: good(ctx, test_image="img.png"), r"test")
ortho("no-class-names", lambda ctx: good(ctx, class_names=[]), r"class_names")
ortho("repeated-class-names", lambda ctx: good(ctx, class_names=["a", "a", "b"]), r"class_names")
ortho("fixed-without-max-value", lambda ctx: good(ctx, normalise="fixed"), r"max_value|fixed")
ortho("image-dangling-symlink", plus({"ln.png": dangling}, image="ln.png"), r"ln\.png")


def ortho_eval_test(ctx: Ctx) -> list[str]:
    ctx.config(**{"world": {"name": "orthomosaic", "params": good(ctx)}, "evaluation.map": "test"})
    return run_cmd()


case("raster-evaluation-on-missing-test-map", ortho_eval_test, expect=r"evaluation\.map")


# == 3. run directories =======================================================================


def user_folder(ctx: Ctx, name: str = "mydata") -> Path:
    folder = ctx.tmp / name
    (folder / "photos").mkdir(parents=True)
    (folder / "notes.txt").write_text("my field notes\n")
    (folder / "photos" / "a.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    (folder / "metrics.jsonl").write_text('{"mine": true}\n')  # a name novelmap also uses
    return folder


def fresh_on_user_folder(ctx: Ctx) -> list[str]:
    user_folder(ctx)
    ctx.config()
    return run_cmd("--out", "mydata", "--fresh")


def into_user_folder(ctx: Ctx) -> list[str]:
    user_folder(ctx)
    ctx.config()
    return run_cmd("--out", "mydata")


def fresh_on_user_folder_via_config(ctx: Ctx) -> list[str]:
    user_folder(ctx)
    ctx.config(**{"output.dir": "mydata"})
    return run_cmd("--fresh")


def fresh_on_folder_with_fake_run_json(ctx: Ctx) -> list[str]:
    folder = user_folder(ctx)
    (folder / "run.json").write_text('{"config_hash": "0000000000"}\n')
    (folder / "COMPLETE").write_text("")
    ctx.config()
    return run_cmd("--out", "mydata", "--fresh")


def out_is_file(ctx: Ctx) -> list[str]:
    ctx.write("results.txt", "keep me\n")
    ctx.config()
    return run_cmd("--out", "results.txt")


def out_under_file(ctx: Ctx) -> list[str]:
    ctx.write("results.txt", "keep me\n")
    ctx.config()
    return run_cmd("--out", "results.txt/run")


def output_dir_is_file(ctx: Ctx) -> list[str]:
    ctx.write("results.txt", "keep me\n")
    ctx.config(**{"output.dir": "results.txt"})
    return run_cmd()


def held_lock(ctx: Ctx) -> list[str]:
    from novelmap.rundir.results import RunStore

    RunStore(ctx.tmp / "run").claim()
    holder = RunStore(ctx.tmp / "run")
    holder.lock()
    ctx.cleanups.append(holder.unlock)
    ctx.config()
    return run_cmd()


def fresh_keeps_users_file(ctx: Ctx) -> list[str]:
    run = ctx.finished_run()
    (run / "my-notes.txt").write_text("the user's own file in the run directory\n")
    ctx.config()
    return run_cmd("--fresh")


def _kept_notes(tmp: Path) -> None:
    assert (tmp / "run" / "my-notes.txt").read_text() == (
        "the user's own file in the run directory\n"
    ), "--fresh deleted or changed a file novelmap did not write"
    assert (tmp / "run" / "COMPLETE").is_file()


case("rundir-fresh-on-user-folder", fresh_on_user_folder, expect=r"mydata", absent=("run",))
case(
    "rundir-fresh-on-user-folder-via-config",
    fresh_on_user_folder_via_config,
    expect=r"mydata",
    absent=("run",),
)
case(
    "rundir-fresh-on-folder-with-fake-run-json",
    fresh_on_folder_with_fake_run_json,
    expect=r"mydata",
    absent=("run",),
)
case("rundir-into-user-folder", into_user_folder, expect=r"mydata", absent=("run",))
case("rundir-out-is-a-file", out_is_file, expect=r"results\.txt")
case("rundir-out-under-a-file", out_under_file, expect=r"results\.txt")
case("rundir-output-dir-is-a-file", output_dir_is_file, expect=r"results\.txt")
case("rundir-lock-held", held_lock, expect=r"in use", absent=("runs",))
case(
    "rundir-fresh-keeps-users-file", fresh_keeps_users_file, code=0, post=_kept_notes, **WRITES_RUN
)


def damaged(
    id: str,
    damage: Callable[[Path], None],
    expect: str | None = None,
    interrupted: bool = False,
    **kw,
):
    """A copy of the finished run, damaged; ``run`` of the same config must refuse it in
    one line and leave every file of it as it was (``.lock`` aside)."""

    def make(ctx: Ctx) -> list[str]:
        run = ctx.interrupted_run() if interrupted else ctx.finished_run()
        damage(run)
        ctx.config()
        return run_cmd()

    kw.setdefault("absent", ("runs",))
    kw.setdefault("writes", ("run/.lock",))
    case(f"damaged-{id}", make, expect=expect, **kw)


def put(rel: str, content: bytes | str | None) -> Callable[[Path], None]:
    def damage(run: Path) -> None:
        path = run / rel
        if content is None:
            path.unlink()
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)

    return damage


def metrics_garbage_in_middle(run: Path) -> None:
    lines = (run / "metrics.jsonl").read_text().splitlines(keepends=True)
    (run / "metrics.jsonl").write_text(lines[0] + "{not json at all\n" + "".join(lines[1:]))


def metrics_swapped(run: Path) -> None:
    lines = (run / "metrics.jsonl").read_text().splitlines(keepends=True)
    (run / "metrics.jsonl").write_text(lines[1] + lines[0])


def torch_save(obj) -> Callable[[Path], None]:
    def damage(run: Path) -> None:
        import torch

        torch.save(obj, run / "missions/002/state/segmenter.pt")

    return damage


SEG = "missions/002/state/segmenter.pt"
PLANNERS = "missions/002/state/planners.json"
RANDOM_BYTES = bytes(np.random.default_rng(7).integers(0, 256, 4096, np.uint8))

damaged("run-json-not-json", put("run.json", "{config_hash: oops"), r"run\.json")
damaged("run-json-a-list", put("run.json", "[1, 2, 3]\n"), r"run\.json")
damaged("run-json-no-hash", put("run.json", "{}\n"), r"run\.json")
damaged("run-json-not-utf-8", put("run.json", b"\xff\xfe{}"), r"run\.json")
damaged("metrics-garbage-in-middle", metrics_garbage_in_middle, r"metrics\.jsonl")
damaged(
    "metrics-not-utf-8", put("metrics.jsonl", b'{"mission": 1}\n\xff\xfe\xfd\n'), r"metrics\.jsonl"
)
damaged("metrics-missions-swapped", metrics_swapped, r"metrics\.jsonl")
damaged("metrics-a-list-record", put("metrics.jsonl", "[1]\n[2]\n"), r"metrics\.jsonl")
damaged("path-json-missing", put("missions/001/path.json", None), r"path\.json", interrupted=True)
damaged("path-json-not-json", put("missions/002/path.json", "{{{"), r"path\.json", interrupted=True)
damaged("path-json-a-list", put("missions/002/path.json", "[]"), r"path\.json", interrupted=True)
damaged("segmenter-missing", put(SEG, None), r"segmenter\.pt", interrupted=True)
damaged("segmenter-random-bytes", put(SEG, RANDOM_BYTES), r"segmenter\.pt", interrupted=True)
damaged("segmenter-empty", put(SEG, b""), r"segmenter\.pt", interrupted=True)
damaged(
    "segmenter-pickle-of-another-object",
    put(SEG, pickle.dumps(argparse.Namespace(weights=[1, 2, 3]))),
    r"segmenter\.pt",
    interrupted=True,
)
damaged(
    "segmenter-torch-save-of-another-object",
    torch_save(argparse.Namespace(weights=[1, 2, 3])),
    r"segmenter\.pt",
    interrupted=True,
)
damaged(
    "segmenter-torch-dict-of-another-layout",
    torch_save({"weights": [1, 2, 3]}),
    r"segmenter\.pt",
    interrupted=True,
)
damaged(
    "segmenter-truncated",
    lambda run: (run / SEG).write_bytes((run / SEG).read_bytes()[:300]),
    r"segmenter\.pt",
    interrupted=True,
)
damaged("planners-json-invalid", put(PLANNERS, "{planner: "), r"planners\.json", interrupted=True)
damaged("planners-json-a-list", put(PLANNERS, "[]\n"), r"planners\.json", interrupted=True)
damaged(
    "planners-json-wrong-layout",
    put(PLANNERS, '{"planner": 5, "bootstrap": []}'),
    r"planners\.json",
    interrupted=True,
)
damaged(
    "planners-json-foreign-state",
    put(PLANNERS, '{"planner": {"row": "x"}, "bootstrap": {}}'),
    r"planners\.json",
    interrupted=True,
)
damaged(
    "missions-is-a-file",
    lambda run: shutil.rmtree(run / "missions") or (run / "missions").write_text("oops"),
    r"missions",
    interrupted=True,
)


# -- summarize and report on damaged runs -------------------------------------------------


def matrix(ctx: Ctx, damage: Callable[[Path], None] | None, both: bool = False) -> Path:
    """A matrix directory ``m`` of two seeds of the finished run, ``s1`` damaged
    (``both``: ``s0`` too)."""
    m = ctx.tmp / "m"
    m.mkdir()
    runs = []
    for seed in (0, 1):
        name = f"seed={seed}__run"
        run = ctx.finished_run(f"m/{name}")
        info = json.loads((run / "run.json").read_text())
        runs.append(
            {
                "name": name,
                "assignment": {"seed": seed},
                "config_hash": info["config_hash"],
                "status": "complete",
            }
        )
        if damage is not None and (seed == 1 or both):
            damage(run)
    (m / "matrix.json").write_text(
        json.dumps(
            {"description": "hostile", "source": None, "axes": {"seed": [0, 1]}, "runs": runs},
            indent=2,
        )
    )
    return m


MATRIX_DAMAGE = {
    "metrics-garbage": metrics_garbage_in_middle,
    "maps-corrupt": put("missions/001/maps.npz", b"PK\x03\x04 not a zip"),
    "config-yaml-garbage": put("config.yaml", "world: [unclosed\n"),
    "path-json-missing": put("missions/002/path.json", None),
    "run-json-a-list": put("run.json", "[]"),
}

for what, damage in MATRIX_DAMAGE.items():

    def make(ctx: Ctx, damage=damage) -> list[str]:
        matrix(ctx, damage)
        return ["summarize", "m"]

    case(
        f"summarize-one-run-damaged-{what}",
        make,
        code=0,
        writes=("m/summary.csv", "m/summary.md"),
        warn=r"seed=1__run",
    )


def summarize_all_damaged(ctx: Ctx) -> list[str]:
    matrix(ctx, metrics_garbage_in_middle, both=True)
    return ["summarize", "m"]


def summarize_matrix_json(content: str) -> Callable[[Ctx], list[str]]:
    def make(ctx: Ctx) -> list[str]:
        matrix(ctx, None)
        (ctx.tmp / "m" / "matrix.json").write_text(content)
        return ["summarize", "m"]

    return make


case("summarize-all-runs-damaged", summarize_all_damaged, expect=r"m\b", warnings=2)
case("summarize-matrix-json-not-json", summarize_matrix_json("{runs: "), expect=r"matrix\.json")
case("summarize-matrix-json-a-list", summarize_matrix_json("[]"), expect=r"matrix\.json")
case(
    "summarize-matrix-json-bad-run-name",
    summarize_matrix_json('{"runs": [{"name": "../../etc"}]}'),
    expect=r"m\b|etc",
)


def summarize_a_run(ctx: Ctx) -> list[str]:
    ctx.finished_run()
    return ["summarize", "run"]


case("summarize-not-a-matrix", summarize_a_run, expect=r"run", absent=("runs",))
case("summarize-missing-dir", lambda ctx: ["summarize", "nowhere"], expect=r"nowhere")


def report_damaged_run(id: str, damage: Callable[[Path], None], expect: str) -> None:
    """``report`` of the finished run, damaged: refused before the report is written."""

    def make(ctx: Ctx) -> list[str]:
        damage(ctx.finished_run())
        return ["report", "run", "--mission", "2"]

    case(f"report-damaged-run-{id}", make, expect=expect, absent=("runs", "run/report"))


report_damaged_run("metrics", metrics_garbage_in_middle, r"metrics\.jsonl")
report_damaged_run("maps", MATRIX_DAMAGE["maps-corrupt"], r"maps\.npz")
report_damaged_run("json", put("run.json", "nope"), r"run\.json")
case("report-missing-dir", lambda ctx: ["report", "nowhere"], expect=r"nowhere")


def report_matrix_one_damaged(ctx: Ctx) -> list[str]:
    matrix(ctx, metrics_garbage_in_middle)
    return ["report", "m", "--mission", "2"]


case(
    "report-matrix-one-run-damaged",
    report_matrix_one_damaged,
    code=0,
    writes=("m/report",),
    warn=r"seed=1__run",
)


# == 4. plugin faults ============================================================================
# A registered plugin breaks its contract: exit 3, one line naming it and its
# distribution. Faults found in flight come before any training.


def fault(
    id: str,
    section: str,
    name: str,
    kind: str,
    expect: str,
    count: int = 1,
    writes: bool = True,
    **kw,
):
    def make(ctx: Ctx) -> list[str]:
        ctx.faults()
        changes = {f"{section}.name": name, f"{section}.params": {}, "missions.count": count}
        ctx.config(**changes)
        return run_cmd()

    full = re.escape(sh.label(kind, name)) + ": .*" + expect
    case(f"plugin-{id}", make, code=3, expect=full, **(WRITES_RUN if writes else {}), **kw)


fault("planner-leaves-grid", "planner", "leaves_grid", "planner", r"left the grid")
fault("planner-returns-string", "planner", "returns_string", "planner", r"step\(\) returned")
fault(
    "planner-raises-in-step",
    "planner",
    "raises_in_step",
    "planner",
    r"step\(\) raised RuntimeError",
)
fault(
    "planner-raises-in-reset", "planner", "raises_in_reset", "planner", r"reset\(\) raised KeyError"
)
fault(
    "planner-state-not-json",
    "planner",
    "unsavable_state",
    "planner",
    r"state",
)
fault("estimator-wrong-shape", "novelty", "wrong_shape", "novelty", r"shape")
fault("estimator-returns-inf", "novelty", "returns_inf", "novelty", r"infinite")
fault("estimator-all-nan", "novelty", "all_nan", "novelty", r"NaN")
fault("estimator-fit-raises", "novelty", "fit_raises", "novelty", r"fit\(\) raised ZeroDivision")
fault("world-load-raises", "world", "load_raises", "world", r"raised ValueError", writes=False)
fault("world-describe-disagrees", "world", "describe_lies", "world", r"describe\(\)")
fault(
    "world-describe-returns-dict",
    "world",
    "describe_returns_dict",
    "world",
    r"describe\(\) returned",
    writes=False,
)
fault("world-load-returns-none", "world", "load_returns_none", "world", r"load\(\) returned")


# -- symlinks planted in run directories: never followed out of it ------------------------


def out_is_link_to_user_folder(ctx: Ctx) -> list[str]:
    user_folder(ctx)
    (ctx.tmp / "run").symlink_to(ctx.tmp / "mydata", target_is_directory=True)
    ctx.config()
    return run_cmd("--fresh")


def fresh_with_linked_entries(ctx: Ctx) -> list[str]:
    folder = user_folder(ctx)
    run = ctx.finished_run()
    shutil.rmtree(run / "missions")
    (run / "missions").symlink_to(folder / "photos", target_is_directory=True)
    (run / "metrics.jsonl").unlink()
    (run / "metrics.jsonl").symlink_to(folder / "metrics.jsonl")
    (run / "log.txt").symlink_to(folder / "notes.txt")
    ctx.config()
    return run_cmd("--fresh")


def log_link_on_plugin_fault(ctx: Ctx) -> list[str]:
    from novelmap.rundir.results import RunStore

    folder = user_folder(ctx)
    RunStore(ctx.tmp / "run").claim()
    (ctx.tmp / "run" / "log.txt").symlink_to(folder / "notes.txt")
    ctx.faults()
    ctx.config(**{"planner.name": "raises_in_step", "missions.count": 1})
    return run_cmd()


case(
    "rundir-out-is-link-to-user-folder", out_is_link_to_user_folder, expect=r"run", absent=("runs",)
)
case("rundir-fresh-with-links-to-user-files", fresh_with_linked_entries, code=0, **WRITES_RUN)
case(
    "rundir-log-link-on-plugin-fault",
    log_link_on_plugin_fault,
    code=3,
    expect=r"raises_in_step",
    **WRITES_RUN,
)


def fresh_remedies_damage(ctx: Ctx) -> list[str]:
    metrics_garbage_in_middle(ctx.finished_run())
    ctx.config()
    return run_cmd("--fresh")


case(
    "control-fresh-remedies-damaged-run",
    fresh_remedies_damage,
    code=0,
    post=lambda tmp: (
        (tmp / "run" / "COMPLETE").is_file() or pytest.fail("--fresh did not finish the run")
    ),
    **WRITES_RUN,
)


# -- the other commands: world, matrix, novelty-eval ------------------------------------------


def world_case(id: str, prepare: Callable[[Ctx], dict], expect: str, **changes) -> None:
    """``world`` of the orthomosaic whose params ``prepare`` writes, with dotted config
    ``changes``: refused before anything is written, the PNG included."""

    def make(ctx: Ctx) -> list[str]:
        ctx.config(**{"world": {"name": "orthomosaic", "params": prepare(ctx)}, **changes})
        return ["world", "cfg.yaml", "--png", "w.png"]

    case(f"world-{id}", make, expect=expect, absent=("run", "runs", "w.png"))


world_case(
    "nan-float-tiff",
    with_file(
        "image", lambda p: sh.write_tiff(p, np.full((256, 256, 3), np.nan, np.float32)), "nan.tif"
    ),
    r"nan\.tif",
)
world_case(
    "label-ids-outside-classes",
    swap("ids.png", lambda ctx: png_bytes(sh.label_array() + 4), key="labels"),
    r"ids\.png",
)
world_case("cell-larger-than-world", good, r"missions\.cell_size", **{"missions.cell_size": 512})


def matrix_case(id: str, text: str, expect: str, absent=("run", "runs", "mxout"), **kw) -> None:
    """``matrix`` of the matrix file ``text`` over the tiny config ``pipe.yaml``."""

    def make(ctx: Ctx) -> list[str]:
        ctx.config(name="pipe.yaml")
        ctx.write("results.txt", "keep me\n")
        ctx.write("mx.yaml", text)
        return ["matrix", "mx.yaml", "-q", "--workers", "1"]

    case(f"matrix-{id}", make, expect=expect, absent=absent, **kw)


MX = "base: pipe.yaml\noutput: mxout\n"
matrix_case(
    "duplicate-key", MX + "axes: {seed: [0, 1]}\naxes: {seed: [2]}\n", r"duplicate key 'axes'"
)
matrix_case(
    "anchor-bomb", MX + billion_laughs() + "axes: {seed: *l9}\n", r"mx\.yaml", max_seconds=1.0
)
matrix_case("bool-in-axis", MX + "axes: {missions.count: [1, true]}\n", r"missions\.count")
matrix_case(
    "unknown-planner-in-axis",
    MX + "axes: {planner.name: [small_lawnmower, ipq]}\n",
    r"planner\.name",
)
matrix_case(
    "start-outside-grid", MX + "axes: {missions.start: [spread, [[9, 9]]]}\n", r"missions\.start"
)
matrix_case(
    "base-missing", "base: nowhere.yaml\noutput: mxout\naxes: {seed: [0]}\n", r"nowhere\.yaml"
)
matrix_case(
    "output-is-a-file",
    "base: pipe.yaml\noutput: results.txt\naxes: {seed: [0]}\n",
    r"results\.txt",
    absent=("run", "runs"),
)
matrix_case("is-a-list", "- base\n- axes\n", r"mx\.yaml")


def novelty_eval_case(
    id: str, expect: str, args: tuple[str, ...] = ("--estimators", "random"), **changes
) -> None:
    """``novelty-eval`` of the tiny config with dotted ``changes``, with ``args``."""

    def make(ctx: Ctx) -> list[str]:
        return ["novelty-eval", ctx.config(**changes), *args, "--pool", "8"]

    case(f"novelty-eval-{id}", make, expect=expect, absent=("run", "runs", "run-novelty-eval"))


novelty_eval_case(
    "quantiles-reversed", r"evaluation\.quantiles", **{"evaluation.quantiles": [0.9, 0.1]}
)
novelty_eval_case(
    "cell-larger-than-world",
    r"cell",
    **{"missions.cell_size": 512, "world.params.calibration": False},
)
novelty_eval_case("unknown-estimator", r"knnn", args=("--estimators", "knnn", "--held-out", "tree"))


# == 5. positive controls: the harness passes what is good ==========================================


def valid_tiny(ctx: Ctx) -> list[str]:
    ctx.config()
    return ["validate", "cfg.yaml"]


def valid_orthomosaic_run(ctx: Ctx) -> list[str]:
    ctx.config(**{"world": {"name": "orthomosaic", "params": good(ctx)}, "missions.count": 1})
    return run_cmd()


case("control-validate-tiny", valid_tiny, code=0)
case("control-run-orthomosaic", valid_orthomosaic_run, code=0, **WRITES_RUN)


# -- parameters: a case naming a `bug` is xfail(strict) until the bug is fixed ----------------

PARAMS = [
    pytest.param(c, id=c.id, marks=[pytest.mark.xfail(strict=True, reason=c.bug)] if c.bug else [])
    for c in CASES
]


# -- the finished tiny run -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A real finished 2-mission run of the tiny config (made once per module)."""
    from novelmap.mission.run import run_pipeline

    out = tmp_path_factory.mktemp("finished") / "run"
    result = run_pipeline(sh.tiny(), out=out)
    assert len(result.records) == 2 and (out / "COMPLETE").is_file()
    return out


# -- the harness -----------------------------------------------------------------------------------


def _alarm(signum, frame):
    raise Hang(f"the command ran for more than {HANG_SECONDS} s")


@pytest.mark.parametrize("case", PARAMS)
def test_hostile_input(case: Case, tmp_path, monkeypatch, capsys, request):
    monkeypatch.chdir(tmp_path)
    ctx = Ctx(tmp_path, request, monkeypatch)
    try:
        argv = case.make(ctx)
        before = sh.snapshot(tmp_path, case.writes)
        capsys.readouterr()
        previous = signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(HANG_SECONDS)
        t0 = time.perf_counter()
        try:
            rc = cli.main(argv)
        except SystemExit as exc:  # argparse
            rc = exc.code
        finally:
            seconds = time.perf_counter() - t0
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
        out, err = capsys.readouterr()
        after = sh.snapshot(tmp_path, case.writes)
    finally:
        for cleanup in ctx.cleanups:
            cleanup()

    shown = f"exit {rc}\nstdout: {out[-2000:]!r}\nstderr: {err[-3000:]!r}"
    # 3. no traceback, anywhere
    assert "Traceback" not in out + err, shown
    assert "weights_only" not in out + err, shown  # torch's advice is not novelmap's words
    # 1. the documented exit code
    assert rc == case.code, shown
    lines = err.splitlines()
    errors = [line for line in lines if line.startswith(PREFIX)]
    warnings = [line for line in lines if line.startswith(WARNING)]
    assert len(errors) + len(warnings) == len(lines), shown  # nothing but novelmap's lines
    if case.code == 0:
        assert not errors, shown
        assert len(warnings) == (1 if case.warn else 0), shown
        if case.warn:
            assert re.search(case.warn, warnings[0]), shown
    else:
        # 2. exactly one error line, novelmap's, last
        assert len(errors) == 1 and lines[-1] == errors[0], shown
        assert len(warnings) == case.warnings, shown
        line = errors[0]
        assert len(line) < case.max_len, f"{len(line)} characters: {line[:300]}..."
        if case.expect:
            assert re.search(case.expect, line[len(PREFIX) :]), shown
    if case.max_seconds is not None:
        assert seconds < case.max_seconds, f"took {seconds:.2f} s; {shown}"
    # 4. nothing outside the run directory changed, nothing written too early
    changes = sh.diff(before, after)
    assert not changes, f"{changes[:10]}; {shown}"
    for rel in case.absent:
        assert not (tmp_path / rel).exists(), f"{rel} was created; {shown}"
    if case.post is not None:
        case.post(tmp_path)
    print(f"{case.id}: exit {rc} in {seconds:.2f} s: {err.strip()[:300]}")


def test_at_least_80_generated_cases():
    assert len(CASES) >= 80, len(CASES)
    assert len({c.id for c in CASES}) == len(CASES)
