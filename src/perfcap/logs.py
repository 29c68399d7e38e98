"""Logging for stage scripts and the command line.

Snakemake's ``log:`` directive only names a file; a script has to write to it.
:func:`run_stage` sends log records there and turns a user error into one line
and exit status 2, so a failed job's log says what was wrong without a traceback.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from perfcap.errors import InputError

LOGGER_NAME = "perfcap"


def configure(log_path: str | Path | None = None, level: int = logging.INFO) -> logging.Logger:
    """Send ``perfcap`` log records to stderr and, if given, to a file.

    Parameters
    ----------
    log_path : path-like, optional
        Log file (truncated).
    level : int
        Logging level.

    Returns
    -------
    logging.Logger
    """
    logger = logging.getLogger(LOGGER_NAME)
    logger.setLevel(level)
    for handler in list(logger.handlers):
        logger.removeHandler(handler)
        handler.close()
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%H:%M:%S")
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if log_path is not None:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        handlers.append(logging.FileHandler(log_path, mode="w"))
    for handler in handlers:
        handler.setFormatter(fmt)
        logger.addHandler(handler)
    logger.propagate = False
    return logger


def run_stage(main: Callable[[], None], log_path: str | Path | None) -> None:
    """Run a stage script's body with logging; a user error exits with status 2.

    Parameters
    ----------
    main : callable
        The script body.
    log_path : path-like, optional
        The job's log file (``snakemake.log[0]``).
    """
    logger = configure(log_path)
    try:
        main()
    except InputError as exc:
        logger.error("%s", exc)
        sys.exit(2)
