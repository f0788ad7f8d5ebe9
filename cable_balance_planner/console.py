"""
Console-script entry points that end quietly: a closed pipe, Ctrl-C, no traceback.

``cable-balance-plan --json | head -c 10`` closes stdout early: the planner then stops
writing and exits with code 141 (128 + SIGPIPE, what a shell reports for a process killed by
a broken pipe), without a traceback. Ctrl-C exits with code 130 (128 + SIGINT).
"""

import os
import sys

BROKEN_PIPE_EXIT = 141
INTERRUPT_EXIT = 130


def run(main):
    """Call ``main()`` (returns the exit code) and exit with it; see the module docstring."""
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:
        code = BROKEN_PIPE_EXIT
        _silence_stdout()
    except KeyboardInterrupt:
        code = INTERRUPT_EXIT
    sys.exit(code)


def _silence_stdout():
    """Point stdout at /dev/null, so that the flush at exit does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
