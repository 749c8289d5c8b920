"""The experiment commands of ``novelmap``: ``matrix``, ``summarize`` and ``report``.

``novelmap.cli`` adds them with :func:`add_commands`. Each command function
takes the parsed arguments and returns the exit code; user errors are raised
as ``UserError`` for the CLI to print. ``matrix`` exits with 0 when every run
is complete and with 3 when any run failed (the others still ran; each
failure's traceback is in its run directory's ``FAILED`` file); Ctrl-C and
SIGTERM stop its workers and exit with 130 and one line saying to resume
with ``--resume``.

``summarize`` and ``report`` read run directories and never write into a
run's files. A complete run of a matrix that does not read back (a damaged
``metrics.jsonl``, ``run.json`` or ``config.yaml``, a committed mission's
``path.json`` or ``maps.npz`` missing or corrupt) is named in one line on
stderr, ``novelmap: warning: <what and where, and the remedy>; left out``, and
the command goes on with the other runs: exit 0 when at least one complete run
was summarised. Exit 2 with one error line when none was (every complete run
damaged, or none complete yet), and for ``report`` on a single run directory
that is damaged; in those cases nothing is written.
"""

from __future__ import annotations

import argparse
import sys

EXIT_RUNS_FAILED = 3
#: ``matrix`` interrupted by Ctrl-C or SIGTERM (its workers stopped; resume with --resume).
EXIT_INTERRUPTED = 130


def cmd_matrix(args: argparse.Namespace) -> int:
    from novelmap.experiments.executor_registry import make_executor
    from novelmap.experiments.executors import Terminated
    from novelmap.experiments.matrix import dry_run_lines, load_matrix, resolve_runs, run_matrix

    matrix = load_matrix(args.config, output=args.out)
    # Every run's config is validated before anything runs: a typo fails in seconds.
    runs = resolve_runs(
        matrix, warn=lambda line: print(f"novelmap: warning: {line}", file=sys.stderr, flush=True)
    )
    if args.dry_run:
        for line in dry_run_lines(runs):
            print(line)
        print(f"{len(runs)} runs in {matrix.output}; all configs valid")
        return 0
    executor = make_executor(args.executor, args.workers, args.ray_address)
    try:
        outcome = run_matrix(
            matrix,
            runs,
            executor,
            resume=args.resume,
            progress=not args.quiet,
            echo=None if args.quiet else print,
        )
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (Terminated): the workers are stopped
        how = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        print(
            f"novelmap: {how}; the complete runs in {matrix.output} are kept, "
            "run the same command with --resume to continue the others",
            file=sys.stderr,
            flush=True,
        )
        return EXIT_INTERRUPTED
    return 0 if not outcome.failed else EXIT_RUNS_FAILED


def warn_left_out(line: str) -> None:
    """One damaged run, on stderr: it is left out and the command goes on."""
    print(f"novelmap: warning: {line}; left out", file=sys.stderr, flush=True)


def cmd_summarize(args: argparse.Namespace) -> int:
    from novelmap.experiments.summary import summarize, write_summary

    summary = summarize(args.matrix_dir, target=args.target, warn=warn_left_out)
    csv_path, md_path = write_summary(summary)
    print(f"wrote {csv_path} and {md_path}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from novelmap.experiments.report import write_report

    report = write_report(
        args.dir,
        mission=args.mission,
        out=args.out,
        target=args.target,
        warn=warn_left_out,
        html=args.html,
    )
    print(f"wrote {report}")
    if args.html:
        print(f"wrote {report.with_name('report.html')}")
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _miou(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an mIoU between 0 and 1, got {text!r}"
        ) from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected an mIoU between 0 and 1, got {value}")
    return value


class _ListExecutors(argparse.Action):
    """``--list-executors``: print every registered executor and exit, like ``--help``."""

    def __init__(
        self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None
    ):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        from novelmap.errors import UserError
        from novelmap.experiments.executor_registry import executor_specs

        try:
            specs = executor_specs()
        except UserError as exc:  # a plugin that does not load: one line, as the CLI does
            parser.exit(
                UserError.exit_code, "".join(f"novelmap: error: {line}\n" for line in exc.lines)
            )
        for spec in specs.values():
            print(f"{spec.name:<10} [{spec.distribution}]  {spec.description}")
        parser.exit()


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    """Add ``matrix``, ``summarize`` and ``report`` to the ``novelmap`` command."""
    p = subparsers.add_parser(
        "matrix",
        help="run an ablation matrix (every combination of its axes)",
        description="Expand a matrix YAML into runs, validate them all, then run those not complete. "
        "Exit code 3 if any run failed (the others still ran).",
    )
    p.add_argument("config", help="matrix YAML")
    # Any registered executor (novelmap_register_executors): checked when the matrix
    # runs, so that building the parser never loads the plugins.
    p.add_argument(
        "--executor",
        default="local",
        metavar="NAME",
        help="where runs execute: a registered executor, built in: local, ray "
        "(default: local; --list-executors lists them)",
    )
    p.add_argument(
        "--list-executors",
        action=_ListExecutors,
        help="list the registered executors and exit",
    )
    p.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="runs at once (default: one per core); 1 runs them in this process",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue a matrix directory: skip complete runs, redo the others",
    )
    p.add_argument(
        "--dry-run", action="store_true", help="list and validate the runs without running anything"
    )
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="join this Ray cluster (default: start a local one)",
    )
    p.add_argument(
        "--out", default=None, metavar="DIR", help="matrix directory (default: the file's output)"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no closing summary")
    p.set_defaults(func=cmd_matrix)

    p = subparsers.add_parser("summarize", help="statistics over seeds: summary.csv and summary.md")
    p.add_argument("matrix_dir", help="a matrix directory written by `novelmap matrix`")
    _add_target(p)
    p.set_defaults(func=cmd_summarize)

    p = subparsers.add_parser(
        "report", help="figures and report.md for a matrix or a run directory"
    )
    p.add_argument("dir", help="a matrix directory or a run directory")
    p.add_argument(
        "--mission",
        type=_positive_int,
        default=None,
        help="mission the map figures show (default: 3, or a run's last if it has fewer)",
    )
    p.add_argument(
        "--out", default=None, metavar="DIR", help="where to write (default: DIR/report)"
    )
    p.add_argument(
        "--html",
        action="store_true",
        help="also write report.html: the page as one self-contained file, figures embedded",
    )
    _add_target(p)
    p.set_defaults(func=cmd_report)


def _add_target(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--target",
        type=_miou,
        default=0.5,
        help="mIoU for the images-to-target column (default: 0.5)",
    )


__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_RUNS_FAILED",
    "add_commands",
    "cmd_matrix",
    "cmd_report",
    "cmd_summarize",
    "warn_left_out",
]
