"""The ``novelmap`` command: argument parsing and exit codes, calling the library.

Exit codes:

* 0: success.
* 2: user error (config, files, names, a damaged run directory): one line per
  problem on stderr, no traceback.
* 3: a plugin broke its interface's contract (``PluginError``): one line naming
  the plugin and its distribution, plus where the traceback was logged if it
  was; or a matrix finished but some of its runs failed (listed at the end).
* 1: internal error, a bug in novelmap: the traceback is shown.
* 130: interrupted.

``novelmap --debug COMMAND ...`` also prints the traceback of user and plugin
errors. ``python -m novelmap`` is the same command.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
import traceback
from collections.abc import Sequence

import novelmap
from novelmap.errors import PluginError, UserError
from novelmap.interfaces import KINDS


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="pipeline YAML")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="override a config key, e.g. --set planner.params.gain=2 (repeatable)",
    )


def cmd_run(args: argparse.Namespace) -> int:
    from novelmap.progress import terminal_reporter
    from novelmap.registry import get_registry

    # The progress line is a plugin (as pytest's terminal reporter), registered for
    # this run on the plugin manager the run reports to, and unregistered after it.
    with terminal_reporter(get_registry().pm, enabled=not args.quiet):
        result = novelmap.run(args.config, out=args.out, overrides=args.overrides, fresh=args.fresh)
    if not args.quiet:
        for r in result.records:
            print(
                f"mission {r['mission']}: {r['planner']:<16} labelled {r['labelled_images']:>4}  "
                f"mIoU {r['miou']:.3f}"
            )
        print(f"results in {result.run_dir}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from novelmap.config import load_config
    from novelmap.preflight import preflight
    from novelmap.registry import get_registry
    from novelmap.rundir.results import RunStore

    registry = get_registry()
    cfg = load_config(args.config, args.overrides, registry)
    if not cfg.output.dir.strip():
        raise UserError("output.dir: empty; expected the path of a run directory")
    plan = preflight(cfg, registry)
    RunStore(cfg.output.dir).check_claimable()
    print(
        f"{args.config}: valid ({cfg.world.name} world of {plan.grid.cols} x {plan.grid.rows} "
        f"cells, {cfg.segmenter.name} segmenter, {cfg.novelty.name} novelty, "
        f"{cfg.planner.name} planner, {cfg.missions.count} missions)"
    )
    if args.show:
        import yaml

        print(yaml.safe_dump(cfg.to_dict(), sort_keys=False), end="")
    return 0


def cmd_plugins(args: argparse.Namespace) -> int:
    from novelmap.registry import get_registry, plugins_markdown

    specs = get_registry().specs(args.kind)
    if args.markdown:
        print(plugins_markdown(specs), end="")
        return 0
    for spec in specs:
        print(f"{spec.kind:<10} {spec.name:<18} [{spec.distribution}]  {spec.description}")
        for fname, field in spec.params.model_fields.items():
            default = field.get_default(call_default_factory=True)
            print(f"{'':<12}{fname} = {default!r}  -- {field.description or ''}")
    return 0


def _size(m) -> str:
    return f"{m.width} x {m.height} px"


def cmd_world(args: argparse.Namespace) -> int:
    from novelmap.config import load_config
    from novelmap.preflight import preflight
    from novelmap.registry import get_registry

    registry = get_registry()
    cfg = load_config(args.config, args.overrides, registry)
    plan = preflight(cfg, registry)  # metadata only: nothing is painted or read whole
    if args.cells:
        from novelmap.serve.camera import check_target

        check_target(args.cells)  # before the PNG is written
    info = plan.info
    maps = f"survey {_size(info.survey)} ({plan.grid.cols} x {plan.grid.rows} cells)"
    for kind, grid in (("calibration", plan.calibration_grid), ("test", plan.test_grid)):
        m = getattr(info, kind)
        maps += f"; {kind} map: " + (
            "none" if m is None else f"{_size(m)} ({grid.cols} x {grid.rows} cells)"
        )
    print(
        f"{cfg.world.name}: {maps}; {info.survey.bands} bands; classes "
        f"{', '.join(info.class_names)}"
    )
    if args.png:
        from novelmap.geo.world_render import render_world_png

        world = plan.source.load()
        render_world_png(world, args.png, cell_size=cfg.missions.cell_size)
        print(f"wrote {args.png}")
    if args.cells:
        from novelmap.serve import Camera

        n = Camera(args.config, args.overrides, registry).write(args.cells)
        print(f"wrote the image and labels of {n} cells in {args.cells} (docs/serve.md)")
    return 0


def _seed_list(text: str) -> list[int]:
    try:
        return [int(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def cmd_novelty_eval(args: argparse.Namespace) -> int:
    from novelmap.config import load_config
    from novelmap.experiments.novelty_eval import (
        evaluate_novelty,
        evaluate_novelty_seeds,
        report_markdown,
        save_report,
        seeds_markdown,
    )

    cfg = load_config(args.config, args.overrides)
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    if args.seeds is None:
        report = evaluate_novelty(cfg, names, held_out=args.held_out, pool_size=args.pool)
        markdown = report_markdown(report)
    else:
        report = evaluate_novelty_seeds(cfg, names, args.seeds, args.held_out, args.pool)
        markdown = seeds_markdown(report)
    out = save_report(report, args.out or f"{cfg.output.dir}-novelty-eval")
    print(markdown, end="")
    print(f"saved in {out}")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from novelmap.serve import run_service

    try:
        run_service(
            args.config,
            overrides=args.overrides,
            host=args.host,
            port=args.port,
            state=args.state,
            log_level=args.log_level,
        )
    except KeyboardInterrupt:
        print(
            "novelmap: service stopped; its sessions stay in the state directory", file=sys.stderr
        )
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="novelmap", description="Novelty-driven data collection with drones."
    )
    parser.add_argument("--version", action="version", version=f"novelmap {novelmap.__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="print the traceback of user and plugin errors too (give it before the command)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("run", help="run a pipeline (resumes an interrupted run of the same config)")
    _add_config_args(p)
    p.add_argument("--out", help="run directory (default: output.dir of the config)")
    p.add_argument("--fresh", action="store_true", help="discard what the run directory holds")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress, no summary")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("validate", help="check a pipeline config without running it")
    _add_config_args(p)
    p.add_argument("--show", action="store_true", help="print the resolved config")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("plugins", help="list registered plugins and their parameters")
    p.add_argument("--kind", choices=list(KINDS))
    p.add_argument("--markdown", action="store_true", help="print docs/plugin-params.md")
    p.set_defaults(func=cmd_plugins)

    p = sub.add_parser("world", help="describe a pipeline's world and render it to PNG")
    _add_config_args(p)
    p.add_argument("--png", help="write image, labels with legend and grid to this PNG")
    p.add_argument(
        "--cells",
        metavar="DIR",
        help="write each cell's image and labels as novelmap serve takes them "
        "(DIR/images/R_C.npy, DIR/labels/R_C.npy) into this new or empty directory",
    )
    p.set_defaults(func=cmd_world)

    p = sub.add_parser(
        "novelty-eval", help="AUROC/AUPR/FPR95 of novelty estimators on a held-out class"
    )
    _add_config_args(p)
    p.add_argument(
        "--estimators",
        default="knn,flow,softmax,random",
        help="comma-separated novelty plugins, each optionally NAME@LAYER to embed "
        "another segmenter layer, e.g. knn@conv5_1 (default: %(default)s)",
    )
    p.add_argument(
        "--seeds",
        type=_seed_list,
        help="comma-separated seeds: repeat for each and summarise (default: the config's seed)",
    )
    p.add_argument("--held-out", help="class left out of the pool (default: the rarest)")
    p.add_argument(
        "--pool", type=int, default=200, help="pool size in cells (default: %(default)s)"
    )
    p.add_argument("--out", help="directory for novelty_eval.json/.md")
    p.set_defaults(func=cmd_novelty_eval)

    p = sub.add_parser(
        "serve",
        help="serve a pipeline's planner over HTTP: images in, next waypoints out (docs/serve.md)",
    )
    _add_config_args(p)
    p.add_argument(
        "--host", default="127.0.0.1", help="address to listen on (default: %(default)s, loopback)"
    )
    p.add_argument(
        "--port", type=int, default=8000, help="TCP port, 0 for a free one (default: %(default)s)"
    )
    p.add_argument(
        "--state", help="directory of the sessions (default: output.dir of the config + '-serve')"
    )
    p.add_argument(
        "--log-level",
        choices=("debug", "info", "warning", "error"),  # novelmap.serve.server.LOG_LEVELS
        default="info",
        help="info: a line at start, one per request (method, path, status, ms) and one at "
        "shutdown, on stderr; warning, error: problems only; debug: uvicorn's too "
        "(default: %(default)s)",
    )
    p.set_defaults(func=cmd_serve)

    from novelmap.experiments.cli import add_commands

    add_commands(sub)  # matrix, summarize, report
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    # Before torch loads: OpenMP threads that spin while waiting starve each other
    # on a busy machine (one FCN forward took 60x longer, see BENCHMARKS.md).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = getattr(args, "debug", False)
    try:
        return args.func(args)
    except UserError as exc:
        if debug:
            traceback.print_exc()
        for line in exc.lines:
            print(f"novelmap: error: {line}", file=sys.stderr)
        return UserError.exit_code
    except PluginError as exc:
        # A plugin's fault, not novelmap's: one line naming the plugin, never "a bug".
        if debug:
            traceback.print_exc()
        line = " ".join(str(exc).split())  # one line, whatever the plugin wrote
        if exc.log_path:
            line += f" (traceback in {exc.log_path})"
        print(f"novelmap: error: {line}", file=sys.stderr)
        return PluginError.exit_code
    except OSError as exc:
        if exc.errno in _NO_SPACE:
            # Every write is atomic: what is committed stays, the rest is redone on resume.
            if debug:
                traceback.print_exc()
            where = f"writing {exc.filename}" if exc.filename else "writing its files"
            print(
                f"novelmap: error: no space left on the device ({where}); free some space and "
                "run the same command again: finished missions and runs are kept",
                file=sys.stderr,
            )
            return UserError.exit_code
        if exc.filename is None:
            return _internal_error()
        # A path the user gave that cannot be written or read: one line, like any CLI.
        if debug:
            traceback.print_exc()
        print(f"novelmap: error: {exc.filename}: {exc.strerror}", file=sys.stderr)
        return UserError.exit_code
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        print("novelmap: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    except Exception:
        return _internal_error()


#: A full disk or an exhausted quota: the machine's state, not novelmap's bug.
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def _internal_error() -> int:
    traceback.print_exc()
    print(
        "novelmap: internal error (a bug); please report it with the traceback above",
        file=sys.stderr,
    )
    return 1


if __name__ == "__main__":
    sys.exit(main())
