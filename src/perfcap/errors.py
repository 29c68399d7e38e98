"""The error users see: one line that names the file, camera, frame or key."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input (data, calibration or configuration).

    The message is a single line naming what is wrong and where; the command
    line prints it without a traceback and exits with status 2.
    """
