"""Shared command-line plumbing: one-line errors, exit status 2 on bad input, no traceback."""

from __future__ import annotations

import sys
from typing import Callable

from .core.errors import ConfigError, StabilityError

__all__ = ['EXIT_BAD_CONFIG', 'fail', 'run_main']

#: Exit status for every invalid configuration or argument.
EXIT_BAD_CONFIG = 2


def fail(message: str, prog: str) -> int:
    """Print ``prog: error: message`` as one line on stderr and return :data:`EXIT_BAD_CONFIG`."""
    print(f'{prog}: error: {message}', file=sys.stderr, flush=True)
    return EXIT_BAD_CONFIG


def run_main(body: Callable[[], int], prog: str) -> int:
    """Run ``body``; turn config errors into one line + status 2 and Ctrl-C into status 130."""
    try:
        return body()
    except (ConfigError, StabilityError) as err:
        return fail(str(err), prog)
    except KeyboardInterrupt:
        return 130
