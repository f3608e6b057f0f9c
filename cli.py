"""Command lines built from config dataclasses: one place for each setting's default and its help.

A config dataclass documents each field with a trailing comment, continued on comment lines below it:

    @dataclass
    class Config:
        steps: int = 2000          # optimizer steps
        out: str = "runs/act"      # run folder: checkpoints and logs,
                                   # and config.json

`add_field(parser, Config, "steps")` adds `--steps` with that default and that comment as its help, and a
field without a comment is an error when the parser is built, so no setting ships unexplained.
`save_config` writes a run's whole configuration next to its results, so a run folder says how it was made;
`provenance` adds what ran it (the git commit, the package versions, the command). `at_least` and `within` are
flag types that refuse a bad count or size when the command line is read, with argparse's one-line error.
`refuse_overwrite` is how every tool declines to replace earlier outputs unless told to.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import inspect
import io
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import textwrap
import tokenize
import types
import typing
from pathlib import Path
from typing import Any


def field_help(cls: type) -> dict[str, str]:
    """Each field's comment, read from the class source: the source is the one place a setting is explained.

    A field's text is its trailing `# ...` comment plus the comment-only lines right below it that are
    indented past the field's name (a comment at the field's own indentation starts something else), joined
    with spaces. Fields without a comment are left out; base dataclasses' fields come from their own source.
    """
    return dict(_field_help(cls))


@functools.cache
def _field_help(cls: type) -> dict[str, str]:
    found: dict[str, str] = {}
    for base in reversed(cls.__mro__):
        if dataclasses.is_dataclass(base) and "__dataclass_fields__" in vars(base):
            found.update(_own_field_help(base))
    return found


def _own_field_help(cls: type) -> dict[str, str]:
    names = set(vars(cls).get("__annotations__", {}))
    tokens = list(tokenize.generate_tokens(io.StringIO(textwrap.dedent(inspect.getsource(cls))).readline))
    comments: dict[str, list[str]] = {}
    depth, field, field_col = 0, None, 0
    in_statement, continuing = False, False
    for i, tok in enumerate(tokens):
        if tok.type == tokenize.INDENT:
            depth += 1
        elif tok.type == tokenize.DEDENT:
            depth -= 1
        elif tok.type == tokenize.COMMENT:
            text = tok.string.lstrip("#").strip()
            if in_statement and field is not None:  # a trailing comment of the field's statement
                comments.setdefault(field, []).append(text)
            elif continuing and tok.start[1] > field_col:  # a comment-only line continuing it
                comments[field].append(text)
            else:
                continuing = False
        elif tok.type == tokenize.NEWLINE:
            in_statement = False
            continuing = field is not None and field in comments
        elif tok.type == tokenize.NL:
            if not tok.line.strip():  # a blank line ends a comment
                continuing = False
        elif tok.type != tokenize.ENDMARKER and not in_statement:  # the first token of a statement
            in_statement, continuing, field = True, False, None
            is_field = (depth == 1 and tok.type == tokenize.NAME and tok.string in names
                        and tokens[i + 1].string == ":")
            if is_field:
                field, field_col = tok.string, tok.start[1]
                comments.pop(field, None)
    return {name: " ".join(t for t in parts if t) for name, parts in comments.items() if any(parts)}


class _StoreTuple(argparse.Action):
    """Store the values as a tuple: what a field annotated tuple[...] holds."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, tuple(values))


def at_least(low: float, kind: type = int) -> Any:
    """A flag type: `kind` (int or float) no smaller than `low`, else argparse's one-line usage error."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                             f"got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low:g}, got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def within(low: float, high: float, kind: type = float, low_open: bool = False) -> Any:
    """A flag type: a number in [low, high] ((low, high] with low_open), else argparse's one-line usage error."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (low < value if low_open else low <= value) or value > high:
            raise argparse.ArgumentTypeError(f"must be within {'(' if low_open else '['}{low:g}, {high:g}], "
                                             f"got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def shown(value: Any) -> str:
    """A value as a user types it on the command line: 120 160 for a pair, not (120, 160)."""
    if isinstance(value, (tuple, list)):
        return " ".join(shown(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    raise TypeError(f"field {f.name} has no default to give its flag")


def _type(t: type) -> dict[str, Any]:
    return {} if t is str else {"type": t}  # argparse keeps text as given


def _infer(cls: type, name: str, hint: Any, default: Any) -> dict[str, Any]:
    """argparse's type/nargs/action for a field of this annotation (None in a union only means 'not given')."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        rest = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(rest) != 1:
            raise TypeError(f"{cls.__name__}.{name}: cannot tell a flag's type from {hint}; pass type=")
        hint = rest[0]
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return {"action": "store_true"} if default is False else {"action": argparse.BooleanOptionalAction}
    if hint in (int, float, str):
        return _type(hint)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        return {**_type(args[0]), "nargs": "+", "action": _StoreTuple}
    if origin is tuple and args and len(set(args)) == 1:
        return {**_type(args[0]), "nargs": len(args), "action": _StoreTuple}
    if origin is list and len(args) == 1:
        return {**_type(args[0]), "nargs": "+"}
    raise TypeError(f"{cls.__name__}.{name}: cannot tell a flag's type from {hint}; pass type=")


def add_field(parser: argparse._ActionsContainer, cls: type, name: str, *flags: str,
              **overrides: Any) -> argparse.Action:
    """Add the flag for dataclass field `name`, its default and help taken from the dataclass.

    The flag is --name-with-dashes unless `flags` names others. The type, nargs or action follow the
    annotation; any argparse keyword in `overrides` (choices, metavar, type, nargs, action, required, dest,
    help) wins. Raises TypeError, naming the class and field, when the field has no comment and no help=.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise TypeError(f"{cls.__name__} has no field {name!r}")
    default = _field_default(fields[name])
    kwargs: dict[str, Any] = {"dest": name, "default": default}
    if "action" not in overrides:
        try:
            kwargs.update(_infer(cls, name, typing.get_type_hints(cls)[name], default))
        except TypeError:
            if "type" not in overrides:  # a type= of the caller's reads what the annotation cannot say
                raise
    if "help" not in overrides:
        text = field_help(cls).get(name)
        if not text:
            raise TypeError(f"{cls.__name__}.{name} has no comment to be its --help: add '# ...' after the field")
        text = text.replace("%", "%%")  # argparse formats help with %
        given = overrides.get("default", default)
        visible = given is not None and given is not False and given not in ((), [])
        if visible and not overrides.get("required"):
            text += f" (default: {shown(given)})".replace("%", "%%")
        kwargs["help"] = text
    kwargs.update(overrides)
    return parser.add_argument(*(flags or ["--" + name.replace("_", "-")]), **kwargs)


def _jsonable(value: Any) -> Any:
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    raise TypeError(f"config.json cannot hold {type(value).__name__} {value!r}")


def git_commit(where: str | os.PathLike | None = None) -> str | None:
    """The commit of the project's checkout (with "-dirty" when files differ from it), or None outside git."""
    where = Path(where or Path(__file__).parent)
    try:
        run = functools.partial(subprocess.run, cwd=where, capture_output=True, text=True, timeout=10)
        head = run(["git", "rev-parse", "HEAD"])
        if head.returncode != 0:
            return None
        dirty = run(["git", "status", "--porcelain", "--untracked-files=no"]).stdout.strip()
        return head.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


PACKAGES = ("numpy", "torch", "opencv-python-headless", "h5py", "pybullet", "pyserial", "python-can", "av")


def provenance(argv: list[str] | None = None) -> dict[str, Any]:
    """What ran a command: the git commit, Python and the package versions, and the command line as typed."""
    from importlib import metadata

    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    args = sys.argv[1:] if argv is None else list(argv)
    return {"git_commit": git_commit(), "python": platform.python_version(), "packages": versions,
            "command": shlex.join([Path(sys.argv[0]).name, *args])}


def refuse_overwrite(found: list[Path], how: str = "--overwrite") -> None:
    """Raise FileExistsError naming the earlier outputs a command would replace (nothing when there are none)."""
    if found:
        names = ", ".join(str(p) for p in found[:4]) + (f" and {len(found) - 4} more" if len(found) > 4 else "")
        raise FileExistsError(f"would replace {names}: pass {how} to replace, or choose another output folder")


def save_config(cfg: Any, out_dir: str | os.PathLike, extra: dict[str, Any] | None = None,
                name: str = "config.json") -> Path:
    """Write the dataclass `cfg` to out_dir/config.json (tuples as lists, paths as text) and return its path.

    `extra` adds keys beside the fields (the resolved values and provenance of a run). A temporary file renamed
    into place: a crash never leaves a half-written config.json.
    """
    path = Path(out_dir) / name
    record = {**dataclasses.asdict(cfg), **(extra or {})}
    text = json.dumps(record, indent=2, sort_keys=True, default=_jsonable) + "\n"
    fd, tmp_name = tempfile.mkstemp(prefix=".config.", suffix=".json.tmp", dir=path.parent)  # one per writer
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
