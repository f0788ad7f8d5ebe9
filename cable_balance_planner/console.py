"""
Console-script entry points that end quietly: a closed pipe, Ctrl-C, no traceback.

``cable-balance-plan --json | head -c 10`` closes stdout early: the planner then stops
writing and exits with code 141 (128 + SIGPIPE, what a shell reports for a process killed by
a broken pipe), without a traceback. Ctrl-C exits with code 130 (128 + SIGINT) within
`INTERRUPT_GRACE` seconds: it raises KeyboardInterrupt in the program (which shuts its
pool down) and, should the program not have ended by then (a solve in C that does not
look at signals, a pool that does not stop), ends its child processes and exits at once.
"""

import multiprocessing
import os
import signal
import sys
import threading

BROKEN_PIPE_EXIT = 141
INTERRUPT_EXIT = 130
# Seconds from Ctrl-C to the exit, at most.
INTERRUPT_GRACE = 0.5


def run(main):
    """Call ``main()`` (returns the exit code) and exit with it; see the module docstring."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_interrupt)
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:
        code = BROKEN_PIPE_EXIT
        _silence_stdout()
    except KeyboardInterrupt:
        code = INTERRUPT_EXIT
    except Exception:  # noqa: B902 - after Ctrl-C, what a C extension made of it
        if not _INTERRUPTED.is_set():   # (CasADi's call turns it into a TypeError)
            raise
        code = INTERRUPT_EXIT
    sys.exit(code)


_INTERRUPTED = threading.Event()


def _on_interrupt(signum, frame):
    """SIGINT: arm the hard exit, then interrupt the program."""
    _INTERRUPTED.set()
    timer = threading.Timer(INTERRUPT_GRACE, _exit_now)
    timer.daemon = True
    timer.start()
    raise KeyboardInterrupt


def _exit_now():
    """End the child processes and exit with `INTERRUPT_EXIT` (no clean-up left to wait for)."""
    for child in multiprocessing.active_children():
        child.terminate()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(INTERRUPT_EXIT)


def _silence_stdout():
    """Point stdout at /dev/null, so that the flush at exit does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass
