"""One-line errors and warnings for the command-line entry points.

``phrit-infer`` (argparse) and the Hydra entry points (``phrit-train``, ``phrit-evaluate``,
``phrit-world``) run their work inside :func:`reported_errors`: an input error (a
``ValueError`` or a missing path, whose messages name the file and what is wrong) becomes one
line ``<prog>: error: <message>`` on stderr and exit code 2 instead of a traceback; with
``debug`` (``--debug``, or ``HYDRA_FULL_ERROR=1`` for the Hydra entry points) the exception
propagates with its traceback. :class:`~phrit.layer.skeleton.HandInputWarning` warnings print as one
line ``<prog>: warning: <message>``.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from collections.abc import Iterator

from phrit.layer.skeleton import HandInputWarning

__all__ = ["INPUT_ERRORS", "MISSING_PATH_ERRORS", "hydra_debug", "hydra_errors", "reported_errors"]

#: Errors that mean "bad input" (exit code 2): the readers' and layers' ValueErrors, which name
#: the file or argument, and paths that are missing or of the wrong kind.
INPUT_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    FileNotFoundError,
    NotADirectoryError,
    IsADirectoryError,
)

#: What the Hydra entry points report as one line: a data path, model file or checkpoint the
#: configuration names that is not there (the readers' messages name it). Anything else keeps
#: Hydra's own error handling (its config errors are short already; others get a traceback).
MISSING_PATH_ERRORS: tuple[type[BaseException], ...] = (FileNotFoundError, NotADirectoryError)


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return text or type(err).__name__


def hydra_debug() -> bool:
    """True when Hydra is asked for full tracebacks (``HYDRA_FULL_ERROR=1``)."""
    return os.environ.get("HYDRA_FULL_ERROR", "") == "1"


@contextlib.contextmanager
def reported_errors(
    prog: str,
    debug: bool = False,
    input_errors: tuple[type[BaseException], ...] = INPUT_ERRORS,
    other_os_errors: bool = True,
    hint: str = "",
) -> Iterator[None]:
    """Run the body; report its errors as one line on stderr and exit.

    Args:
        prog: the command's name, the prefix of every line.
        debug: re-raise instead (the full traceback).
        input_errors: exception types reported with exit code 2.
        other_os_errors: also report any other ``OSError`` (a full disk, a permission),
            with exit code 1; False lets them propagate.
        hint: appended to the error line, e.g. how to get the traceback.
    """
    previous = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, HandInputWarning):
            print(f"{prog}: warning: {_one_line(message)}", file=sys.stderr)
        else:
            previous(message, category, filename, lineno, file, line)

    with warnings.catch_warnings():
        warnings.showwarning = show
        try:
            yield
        except input_errors as err:
            if debug:
                raise
            print(f"{prog}: error: {_one_line(err)}{hint}", file=sys.stderr)
            raise SystemExit(2) from None
        except OSError as err:
            if debug or not other_os_errors:
                raise
            print(f"{prog}: error: {_one_line(err)}{hint}", file=sys.stderr)
            raise SystemExit(1) from None


def hydra_errors(prog: str) -> contextlib.AbstractContextManager[None]:
    """:func:`reported_errors` for a Hydra entry point: a missing path is one line and exit code
    2; ``HYDRA_FULL_ERROR=1`` shows the traceback; every other error is left to Hydra."""
    return reported_errors(
        prog,
        debug=hydra_debug(),
        input_errors=MISSING_PATH_ERRORS,
        other_os_errors=False,
        hint=" (HYDRA_FULL_ERROR=1 for the traceback)",
    )
