"""
One build of the compile cache, run as a child process that cleans up after itself.

`codegen` writes a library's C files into a temporary folder of the cache and runs this
file (by its path, standard library only) with the job as JSON on stdin::

    {"parent": PID, "tmp": FOLDER, "units": [[cc, flags..., -c, -o, X.o, X.c], ...],
     "link": [cc, -shared, -o, LIB, X.o, ...], "output": LIB, "target": CACHED.so,
     "jobs": K, "timeout": S}

It compiles the units, at most K at a time (each compiler in a process group of its own),
links them, moves the library into place (``os.replace``: atomic) and removes the folder.
It ends every compiler and removes the folder whenever it stops early: a failed or timed
out unit, SIGTERM or SIGINT (sent by `codegen` when the build is interrupted), or the death
of the parent process (Linux: ``PR_SET_PDEATHSIG`` delivers SIGTERM; elsewhere the parent
is polled). Exit code 0 on success, 1 on failure (the compiler's message on stderr).
"""

import ctypes
import ctypes.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time

# Seconds between two looks at the compilers (and at the parent, where there is no
# parent-death signal).
POLL = 0.05
PR_SET_PDEATHSIG = 1


class Stopped(Exception):
    """The build was stopped by a signal or the parent's death."""


def _on_signal(signum, frame):
    for other in (signal.SIGTERM, signal.SIGINT):     # the cleanup is not interrupted
        signal.signal(other, signal.SIG_IGN)
    raise Stopped(f'signal {signum}')


def _watch_parent(parent):
    """Ask for SIGTERM when the parent dies (Linux); return whether that is arranged."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)
        arranged = libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) == 0
    except (OSError, AttributeError):
        arranged = False
    if os.getppid() != parent:      # the parent died before prctl: stop now
        raise Stopped('the parent process ended')
    return arranged


def _kill(processes):
    """End every compiler (and its own children) at once."""
    for process in processes:
        if process.poll() is None:
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except OSError:
                pass
    for process in processes:
        process.wait()


def run(job):
    """Run `job` (the JSON object of the module docstring); raise on failure."""
    arranged = _watch_parent(job['parent'])
    deadline = time.monotonic() + job['timeout']
    pending = list(enumerate(job['units']))
    running = []
    try:
        while pending or running:
            while pending and len(running) < job['jobs']:
                k, argv = pending.pop(0)
                # the messages go to a file: a full pipe would block the compiler
                with open(os.path.join(job['tmp'], f'unit{k}.err'), 'w+b') as err:
                    running.append(subprocess.Popen(argv, stdout=subprocess.DEVNULL,
                                                    stderr=err, start_new_session=True))
                    running[-1].err_path = err.name
            time.sleep(POLL)
            if not arranged and os.getppid() != job['parent']:
                raise Stopped('the parent process ended')
            if time.monotonic() > deadline:
                raise RuntimeError(f"compiler timed out after {job['timeout']:g} s")
            for process in [p for p in running if p.poll() is not None]:
                running.remove(process)
                if process.returncode != 0:
                    with open(process.err_path, errors='replace') as err:
                        raise RuntimeError(err.read().strip()
                                           or f'compiler exit code {process.returncode}')
        subprocess.run(job['link'], check=True, capture_output=True,
                       timeout=max(1.0, deadline - time.monotonic()))
        os.replace(job['output'], job['target'])
    finally:
        _kill(running)
        shutil.rmtree(job['tmp'], ignore_errors=True)


def main():
    """Read the job from stdin and run it; return the exit code."""
    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    job = json.load(sys.stdin)
    try:
        run(job)
    except (Stopped, RuntimeError, OSError, subprocess.SubprocessError) as error:
        text = getattr(error, 'stderr', None)
        text = text.decode(errors='replace') if isinstance(text, bytes) else str(error)
        print(text.strip() or repr(error), file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
