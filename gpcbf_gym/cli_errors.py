"""How the command-line tools read a JSON option and report a user's error: one line on stderr,
exit status 2."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

USER_ERRORS: tuple[type[Exception], ...] = (ValueError, OSError)
"""Bad values, unreadable or missing files (``FileNotFoundError``, ``PermissionError``, ...)."""

EXIT_USER_ERROR = 2
"""The exit status for a user's error, as argparse uses for a bad command line."""


def report_user_error(prog: str, error: Exception) -> int:
    """Print ``prog: error: <message>`` as one line on stderr; return :data:`EXIT_USER_ERROR`."""
    message = " ".join(str(error).split()) or type(error).__name__
    print(f"{prog}: error: {message}", file=sys.stderr)
    return EXIT_USER_ERROR


def json_object(text: str) -> dict[str, Any]:
    """An option's JSON object (argparse ``type=``), or ``argparse.ArgumentTypeError``."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as error:
        raise argparse.ArgumentTypeError(f"not JSON: {error}") from error
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value
