"""TOML files as one-line errors: the one reader of tidal's and its users' TOML files.

Every file is checked before it is read (a regular file of at most ``MAX_CONFIG_BYTES``, so a
FIFO or ``/dev/zero`` is refused, not read for ever) and read with a bounded read; its nesting is
checked against ``MAX_TOML_DEPTH`` by a cheap scan before it is parsed (Python's parser recurses
once per bracket) and again after (dotted keys and table headers nest without brackets, and the
code after the parser, copies and overrides, recurses over what it gets).
"""
from __future__ import annotations

import os
import re
import stat
import tomllib
from typing import Any

from .errors import InputError
from .limits import MAX_CONFIG_BYTES, MAX_TOML_DEPTH

_TOML_POSITION = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")
_SHOWN_LINE_CHARS = 60  # long offending lines are cut so the message stays one readable line

#: The tokens of the nesting scan: strings and comments (skipped whole, so their brackets do not
#: count) and runs of brackets. Every string alternative matches even when unterminated (to the end
#: of its line or of the text), so the scan never backtracks over the rest of the file: it is linear
#: in the text (a quarter of a second for a file of ``MAX_CONFIG_BYTES`` of brackets).
_NESTING_TOKEN = re.compile(r'''
    """(?:[^"\\]|\\(?s:.)?|""?(?!"))*+(?:"{3,5}|\Z)     # multi-line basic string
  | \'\'\'(?:[^']|''?(?!'))*+(?:'{3,5}|\Z)             # multi-line literal string
  | "(?:[^"\\\n]|\\.?)*+(?:"|(?=\n)|\Z)                # basic string
  | '[^'\n]*+(?:'|(?=\n)|\Z)                            # literal string
  | \#[^\n]*+                                           # comment
  | [\[{]+                                              # openers
  | [\]}]+                                              # closers
''', re.VERBOSE)


def load_toml(path: Any, kind: str = "config", field: str | None = None) -> dict[str, Any]:
    """Parse the TOML file at ``path`` into a dict.

    Parameters
    ----------
    path : str, Path or importlib.resources Traversable
        A file system path or a package resource.
    kind : str
        Names the file in messages (``style`` → ``style file bad.toml must ...``).
    field : str, optional
        The field the messages name instead (``joint_map``).

    Returns
    -------
    dict

    Raises
    ------
    InputError
        A missing or unreadable file, one that is not a regular file (a folder, a FIFO, a device)
        or is larger than ``MAX_CONFIG_BYTES``, a non-UTF-8 or malformed file, or one nested deeper
        than ``MAX_TOML_DEPTH``, in one line; for a syntax error the rule carries the line and column
        and the value is the offending line.
    """
    name = getattr(path, "name", None) or str(path)
    field = field or f"{kind} file {name}"
    raw = _read_bounded(path, field)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(field, f"be UTF-8 text (byte {err.start} is not)", str(path)) from None
    return parse_toml(text, field, str(path))


def parse_toml(text: str, field: str, value: Any) -> dict[str, Any]:
    """Parse TOML ``text`` with its nesting bounded by ``MAX_TOML_DEPTH``.

    Parameters
    ----------
    text : str
        The TOML document.
    field : str
        What the messages name (``style file bad.toml``).
    value : Any
        What they show as the value received (the file's path).

    Returns
    -------
    dict

    Raises
    ------
    InputError
        Malformed TOML (rule with line and column, value the offending line), or nesting deeper
        than ``MAX_TOML_DEPTH``.
    """
    _check_bracket_depth(text, field, value)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise _toml_error(field, str(err), text, str(value)) from None
    except ValueError as err:   # an integer of more digits than Python converts (4300)
        raise InputError(field, f"be valid TOML ({_one_line(str(err))[:80]})", value) from None
    except RecursionError:   # the scan above makes this unreachable; kept as the last guard
        raise InputError(field, f"nest tables and arrays at most {MAX_TOML_DEPTH} levels deep", value) from None
    depth = toml_depth(data, MAX_TOML_DEPTH)
    if depth > MAX_TOML_DEPTH:
        raise InputError(field, f"nest tables and arrays at most {MAX_TOML_DEPTH} levels deep "
                                "(dotted keys and [table.headers] count)", value)
    return data


def toml_depth(data: Any, stop: int | None = None) -> int:
    """How deep tables and arrays nest in ``data``, without recursing (``{}`` is 0, ``{"a": [1]}`` 1).

    Parameters
    ----------
    data : Any
        Parsed TOML: dicts, lists and scalars.
    stop : int, optional
        Return as soon as the depth passes this (the caller only wants to know that it does).

    Returns
    -------
    int
        The number of tables and arrays the deepest value sits in, the top-level table not counted.
    """
    deepest = 0
    stack = [(data, 0)]
    while stack:
        obj, depth = stack.pop()
        if isinstance(obj, dict):
            children = obj.values()
        elif isinstance(obj, (list, tuple)):
            children = obj
        else:
            continue
        deepest = max(deepest, depth)
        if stop is not None and deepest > stop:
            return deepest
        stack.extend((child, depth + 1) for child in children if isinstance(child, (dict, list, tuple)))
    return deepest


def _check_bracket_depth(text: str, field: str, value: Any) -> None:
    """Refuse brackets nested deeper than ``MAX_TOML_DEPTH`` before the (recursive) parser sees them."""
    depth = 0
    for token in _NESTING_TOKEN.finditer(text):
        first = token.group()[0]
        if first in "[{":
            depth += token.end() - token.start()
            if depth > MAX_TOML_DEPTH:
                line = text.count("\n", 0, token.start()) + 1
                raise InputError(field, f"nest tables and arrays at most {MAX_TOML_DEPTH} levels deep "
                                        f"(line {line} passes it)", value)
        elif first in "]}":
            depth = max(0, depth - (token.end() - token.start()))


def _read_bounded(path: Any, field: str) -> bytes:
    """The bytes of ``path``, a regular file of at most ``MAX_CONFIG_BYTES``, checked before reading."""
    if not isinstance(path, (str, os.PathLike)):   # a package resource: read no more than the limit either
        try:
            with path.open("rb") as handle:
                raw = handle.read(MAX_CONFIG_BYTES + 1)
        except FileNotFoundError:
            raise InputError(field, "exist", str(path)) from None
        except OSError as err:
            raise InputError(field, f"be a readable file ({err.strerror or err})", str(path)) from None
    else:
        try:
            _check_regular(os.stat(path), field, path)
            # O_NONBLOCK: should the path have become a FIFO since the stat, opening it does not wait
            # for a writer; fstat then sees what was opened, and refuses it
            fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
            with os.fdopen(fd, "rb") as handle:
                _check_regular(os.fstat(handle.fileno()), field, path)
                raw = handle.read(MAX_CONFIG_BYTES + 1)
        except FileNotFoundError:
            raise InputError(field, "exist", str(path)) from None
        except OSError as err:
            raise InputError(field, f"be a readable file ({err.strerror or err})", str(path)) from None
    if len(raw) > MAX_CONFIG_BYTES:   # grew since the stat, or a resource
        raise InputError(field, f"be at most {MAX_CONFIG_BYTES} bytes", f"{path} (more)")
    return raw


def _check_regular(info: os.stat_result, field: str, path: Any) -> None:
    if not stat.S_ISREG(info.st_mode):
        raise InputError(field, "be a regular file (not a folder, FIFO or device)", str(path))
    if info.st_size > MAX_CONFIG_BYTES:
        raise InputError(field, f"be at most {MAX_CONFIG_BYTES} bytes", f"{path} ({info.st_size} bytes)")


def _toml_error(field: str, detail: str, text: str, path: str) -> InputError:
    """Turn tomllib's "<problem> (at line L, column C)" into a one-line InputError."""
    match = _TOML_POSITION.search(detail)
    if not match:
        return InputError(field, f"be valid TOML ({_one_line(detail)})", path)
    problem = detail[:match.start()]
    line_no, column = int(match.group(1)), int(match.group(2))
    lines = text.splitlines()
    offending = lines[line_no - 1].strip() if 0 < line_no <= len(lines) else ""
    if len(offending) > _SHOWN_LINE_CHARS:
        offending = offending[:_SHOWN_LINE_CHARS] + "..."
    return InputError(field, f"be valid TOML (line {line_no}, column {column}: {_one_line(problem)})",
                      offending)


def _one_line(text: str) -> str:
    return " ".join(text.split())
