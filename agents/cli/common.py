"""Shared pieces of the subcommands: argparse types, ``--env-kwarg``, output paths written atomically."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import numbers
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from octscan_env.errors import OctscanError

PROG = "octscan"
SOLVERS = ("proxqp", "daqp", "quadprog")
FIGURE_SUFFIXES = (".png", ".pdf", ".svg", ".jpg", ".jpeg")


class CLIError(OctscanError, ValueError):
    """A user error found by the command line itself (printed as one ``octscan: error:`` line)."""


class Formatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows every option's default; keeps the description's line breaks."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return "".join(indent + line for line in text.splitlines(keepends=True))

    def _get_help_string(self, action: argparse.Action) -> str | None:
        # a None default means "not given", and the help text says what happens then; a help
        # that states its default itself gets no second one
        if action.default is None or "default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    """argparse with usage errors as ONE ``octscan: error: ...`` line (exit status 2)."""

    def error(self, message: str) -> NoReturn:
        where = self.prog.removeprefix(PROG).strip()
        hint = f"see '{self.prog} --help'"
        self.exit(2, f"{PROG}: error: {where + ': ' if where else ''}{message} ({hint})\n")


def warn(message: str) -> None:
    """One ``octscan: warning:`` line on stderr."""
    import sys

    print(f"{PROG}: warning: {message}", file=sys.stderr)


# ----------------------------------------------------------------------------- argparse types
def positive_int(value: str) -> int:
    """An integer >= 1."""
    v = _int(value)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value!r}")
    return v


def non_negative_int(value: str) -> int:
    """An integer >= 0."""
    v = _int(value)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value!r}")
    return v


def positive_float(value: str) -> float:
    """A finite real number > 0."""
    v = finite_float(value)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value!r}")
    return v


def seed_int(value: str) -> int:
    """A seed: an integer in [0, 2**32)."""
    v = _int(value)
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"a seed must be an integer in [0, 2**32), got {value!r}")
    return v


def finite_float(value: str) -> float:
    """A finite real number."""
    try:
        v = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {value!r}")
    return v


def psi_deg(value: str) -> float:
    """A normal-disturbance cone aperture psi [deg], in [0, 360) as ``PerceptionConfig`` takes it."""
    v = finite_float(value)
    if not 0.0 <= v < 360.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 360) deg, got {value!r}")
    return v


def _int(value: str) -> int:
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {value!r}") from None


def env_id(value: str) -> str:
    """A registered octscan environment id."""
    import octscan_env

    if value not in octscan_env.ENV_IDS:
        raise argparse.ArgumentTypeError(
            f"unknown env {value!r}; registered ids: {', '.join(octscan_env.ENV_IDS)}"
        )
    return value


def env_kwargs(pairs: Sequence[str] | None) -> dict[str, Any]:
    """``--env-kwarg key=value`` pairs -> dict (value parsed as JSON when it parses, else a string)."""
    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, raw = pair.partition("=")
        if not sep or not key.strip():
            raise CLIError(f"--env-kwarg expects KEY=VALUE, got {pair!r}")
        if key.strip() == "render_mode":
            raise CLIError("--env-kwarg render_mode: the command sets the render mode itself")
        if key.strip() in out:  # the last would win without a word
            raise CLIError(f"--env-kwarg {key.strip()} given twice; give each keyword once")
        try:
            out[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            out[key.strip()] = raw
    return out


def add_env_kwarg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--env-kwarg",
        action="append",
        metavar="KEY=VALUE",
        default=None,
        help='extra gym.make keyword, VALUE parsed as JSON (e.g. config=\'{"path": {"kind": '
        '"line"}}\' or psi_deg=33); repeatable',
    )


def add_json(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--json", metavar="PATH", default=None, help=f"also write {what} as JSON")


# ----------------------------------------------------------------------------- output paths
def check_run(
    ap: argparse.ArgumentParser,
    seed: int,
    count: int,
    out: str | None = None,
    what: str = "episodes",
) -> None:
    """A script's run, checked before any of it (argparse's one-line error): ``count`` seeds from
    ``seed`` fit numpy's 32-bit seeds, and ``out`` (``--out``) can be written."""
    if seed + count > 2**32:
        ap.error(f"--seed {seed}: the {what}' seeds would pass 2**32 - 1")
    if out is not None:
        try:
            check_output(out, "--out")
        except CLIError as e:
            ap.error(str(e))


def check_output(path: str | None, option: str, suffixes: Sequence[str] = ()) -> None:
    """Refuse an output path that cannot be written, before any work starts (creates nothing)."""
    if path is None:
        return
    if not path.strip():
        raise CLIError(f"{option}: empty path")
    if path.endswith(tuple(sep for sep in (os.sep, os.altsep) if sep)):
        raise CLIError(f"{option} {path}: ends with a path separator; give a file name")
    p = Path(path).expanduser()
    if suffixes and p.suffix.lower() not in suffixes:
        raise CLIError(f"{option} {path}: the file name must end in {' or '.join(suffixes)}")
    if p.is_dir():
        raise CLIError(f"{option} {path}: is a directory")
    if p.exists() and not os.access(p, os.W_OK):
        raise CLIError(f"{option} {path}: file is not writable")
    check_directory(p.parent, option, path)


def check_directory(d: Path, option: str, path: str) -> None:
    """``d`` is a writable directory or can be created (its nearest existing ancestor is one)."""
    anc = d if str(d) else Path(".")
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise CLIError(f"{option} {path}: {anc} is not a directory")
    try:  # a real probe: os.access says yes to root everywhere, /proc included
        fd, probe = tempfile.mkstemp(prefix=".octscan-probe-", dir=anc)
    except OSError as exc:
        raise CLIError(
            f"{option} {path}: directory {anc} is not writable ({exc.strerror})"
        ) from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def atomic_output(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); renamed onto ``path`` on success only.

    Directories created for it are removed again when the block fails, so a failed run leaves
    nothing behind.
    """
    target = Path(path).expanduser()
    created = _missing_parents(target.parent)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=target.suffix, dir=target.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        for d in created:  # deepest first
            with contextlib.suppress(OSError):
                d.rmdir()
        raise


def _missing_parents(d: Path) -> list[Path]:
    out = []
    while not d.exists():
        out.append(d)
        d = d.parent
    return out


def json_safe(data: Any) -> Any:
    """``data`` with every non-finite float (NaN, inf; numpy's too) as ``None``: strict JSON."""
    if isinstance(data, dict):
        return {k: json_safe(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [json_safe(v) for v in data]
    if isinstance(data, numbers.Real) and not isinstance(data, numbers.Integral):
        v = float(data)
        return v if math.isfinite(v) else None
    return data


def write_json(data: Any, path: str | None) -> None:
    """Write ``data`` as JSON to ``path`` atomically (nothing when ``path`` is None); NaN and
    inf, which JSON does not have, are written as ``null``."""
    if not path:
        return
    text = json.dumps(json_safe(data), indent=2, default=float, allow_nan=False)
    with atomic_output(path) as tmp:
        tmp.write_text(text)
    print(f"wrote {path}")
