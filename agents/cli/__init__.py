"""The ``octscan`` command line: thin subcommands over library calls.

``table1``, ``figure``, ``perception``, ``results``, ``bench`` (:mod:`agents.cli.paper`);
``evaluate``, ``models`` (:mod:`agents.cli.policies`); ``record`` (:mod:`agents.cli.record`);
``train`` (:mod:`agents.cli.training`). Every user error is one ``octscan: error: ...`` line on
stderr: exit status 2 for usage errors (argparse), 1 for runtime errors, 130 on Ctrl-C.
Output paths are checked before any work starts and written atomically (temp file + rename).
``OCTSCAN_DEBUG=1`` shows the traceback of an unexpected error.
"""

from __future__ import annotations

import argparse
import os
import sys
import zipfile

PROG = "octscan"
# errors a user can cause (bad values, files, configs): one line, exit 1
USER_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,  # includes ConfigError, AgentError, CLIError, json/YAML value errors
    TypeError,
    KeyError,
    LookupError,
    OSError,  # missing / unreadable / unwritable files
    zipfile.BadZipFile,
    ImportError,  # an optional extra is not installed
)


def version() -> str:
    """The installed package version (the source tree's when not installed)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("octscan")
    except PackageNotFoundError:  # pragma: no cover - running from a bare source tree
        return "0+unknown"


def build_parser() -> argparse.ArgumentParser:
    """The ``octscan`` parser: one ``add_<command>(subparsers)`` per subcommand."""
    from agents.cli.common import Formatter, Parser
    from agents.cli.paper import add_bench, add_figure, add_perception, add_results, add_table1
    from agents.cli.policies import add_evaluate, add_models
    from agents.cli.record import add_record
    from agents.cli.training import add_train

    p = Parser(
        prog=PROG,
        description="octscan: STRAS + OCT path scanning simulator, QP visual servo and RL agents",
        formatter_class=Formatter,
    )
    p.add_argument("--version", action="version", version=f"{PROG} {version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands = (add_table1, add_evaluate, add_models, add_record, add_figure, add_bench)
    for add in (*commands, add_perception, add_train, add_results):
        add(sub)
    from agents.cli_data import add_parsers  # dataset, bc, benchmark

    add_parsers(sub)
    return p


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (its type name when it has none)."""
    text = " ".join(str(exc).split())
    if isinstance(exc, KeyError) and exc.args:
        text = f"missing key {exc.args[0]!r}"
    return text or type(exc).__name__


def run(argv: list[str] | None) -> int:
    """Parse (usage errors exit 2), check the output paths, run the subcommand."""
    from agents.cli.common import check_output

    args = build_parser().parse_args(argv)
    for dest, suffixes in getattr(args, "outputs", {}).items():
        check_output(getattr(args, dest), f"--{dest.replace('_', '-')}", suffixes)
    return int(args.func(args) or 0)


def end_progress_bars() -> None:
    """Close open tqdm bars so that the error starts on its own line."""
    std = sys.modules.get("tqdm.std")
    bars = list(getattr(std.tqdm, "_instances", ())) if std is not None else []
    for bar in bars:
        bar.close()
    if bars:
        print(file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point: every error is one ``octscan: error:`` line (imports included)."""
    try:
        return run(argv)
    except SystemExit:
        raise
    except BaseException:
        end_progress_bars()
        return handle_error()


def handle_error() -> int:
    """Re-raise the exception being handled as a one-line ``SystemExit``."""
    try:
        raise
    except KeyboardInterrupt as exc:
        print(f"\n{PROG}: {one_line(exc) if exc.args else 'interrupted'}", file=sys.stderr)
        raise SystemExit(130) from None
    except BrokenPipeError:  # `octscan models | head`: the reader left; no error to report
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # the exit's flush must not fail again
        raise SystemExit(141) from None  # 128 + SIGPIPE, as a shell reports it
    except USER_ERRORS as exc:
        if os.environ.get("OCTSCAN_DEBUG"):
            raise
        raise SystemExit(f"{PROG}: error: {one_line(exc)}") from None
    except Exception as exc:
        if os.environ.get("OCTSCAN_DEBUG"):
            raise
        from octscan_env.errors import OctscanError

        if isinstance(exc, OctscanError):
            raise SystemExit(f"{PROG}: error: {one_line(exc)}") from None
        raise SystemExit(
            f"{PROG}: error: unexpected {type(exc).__name__}: {one_line(exc)} "
            "(set OCTSCAN_DEBUG=1 for the traceback; please report it)"
        ) from None


__all__ = ["PROG", "build_parser", "main", "run", "version"]
