"""Logging of the stages: one logger per stage, a run's log file, the terminal.

Every stage logs through ``logging.getLogger("tidal.stage.<name>")``. :func:`run_log` appends the
records of the code running *in its own context* (its thread, or its task) to a file, so two plans
run at once in two threads each get only their own lines in their own ``run.log``; the record's
context is looked up when it is emitted, through a ``contextvars`` variable, not by redirecting
the process-wide ``sys.stdout``. :func:`console` shows the records on a stream (the terminal).
"""
from __future__ import annotations

import contextlib
import contextvars
import logging
import os
import sys
from pathlib import Path
from typing import IO, Iterator

ROOT_LOGGER = "tidal"
FORMAT = "%(message)s"

#: the run.log handlers' owner in this context (None outside any run_log)
_current_run: contextvars.ContextVar[object | None] = contextvars.ContextVar("tidal_run_log", default=None)


def stage_logger(stage: str) -> logging.Logger:
    """The logger of one stage: ``tidal.stage.<stage>``."""
    return logging.getLogger(f"{ROOT_LOGGER}.stage.{stage}")


def _root() -> logging.Logger:
    logger = logging.getLogger(ROOT_LOGGER)
    logger.setLevel(logging.INFO)
    return logger


@contextlib.contextmanager
def run_log(path: str | Path) -> Iterator[None]:
    """Append the tidal log records emitted in this context to the UTF-8 text file ``path``.

    Records emitted by other threads (or tasks with their own context) while this is open are not
    written here. The file's old content is noted in the command's journal (a failed command leaves
    the log as it found it), and a link in its place is refused rather than appended through.

    Raises
    ------
    core.errors.InputError
        Field ``out``: ``path`` is a symbolic link or a folder.
    """
    from .outputs import check_inside, current_journal

    path = Path(path)
    check_inside(path.parent, path)
    entry = current_journal()
    if entry is not None:
        entry.keep(path, copy=True)   # appended to in place: a copy, not a link, keeps the old text
    owner = object()
    handler = logging.FileHandler(path, mode="a", encoding="utf-8")
    handler.setFormatter(logging.Formatter(FORMAT))
    handler.addFilter(lambda record: _current_run.get() is owner)
    root = _root()
    token = _current_run.set(owner)
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        handler.close()
        _current_run.reset(token)


class _ConsoleHandler(logging.StreamHandler):
    """The terminal's handler: when the reader has gone (``tidal run | head``), it stops printing
    instead of reporting a logging error (a traceback) for every later line."""

    def handleError(self, record: logging.LogRecord) -> None:
        if isinstance(sys.exc_info()[1], BrokenPipeError):
            self.stream = open(os.devnull, "w", encoding="utf-8")   # noqa: SIM115 - lives with the handler
            return
        super().handleError(record)


@contextlib.contextmanager
def console(stream: IO[str], quiet: bool = False) -> Iterator[None]:
    """Show tidal's log records on ``stream`` (nothing when ``quiet``) while the block runs."""
    root = _root()
    root.propagate = False   # tidal's lines go to its own handlers only, once
    if quiet:
        yield
        return
    handler = _ConsoleHandler(stream)
    handler.setFormatter(logging.Formatter(FORMAT))
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        handler.flush()
