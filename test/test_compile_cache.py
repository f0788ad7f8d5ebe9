"""
The compile cache under interruption and concurrency (`core.model.codegen`).

Each test runs real builds of the model's libraries in subprocesses, into an empty cache
of its own (``CABLE_BALANCE_PLANNER_CACHE``): a build killed in the middle leaves no
temporary folder and no compiler running; two processes that need the same library at
the same time build it once (the second waits for the first and loads its result).
"""

import os
import signal
import subprocess
import sys
import time

import pytest

# A process that builds the canonical system's library of 3 cables (the one with the
# largest Jacobian after the limits': tens of seconds of compiling on a loaded machine) and
# prints one of its values.
BUILD = """
import logging, sys
logging.basicConfig(level=logging.INFO, stream=sys.stderr, format='%(message)s')
import numpy as np
from cable_balance_planner.core.indirect.pmp import _canonical_functions
f = _canonical_functions(3)['f']
print(f.class_name(), float(np.sum(np.array(f(np.full(15, 0.3), np.ones(3), np.ones(14))))))
"""
TIMEOUT = 1800.0        # s: a build on a loaded machine (the waits end when it is done)


def _default_sigint():
    """Give the build the default SIGINT (a suite started in the background ignores it)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start_build(cache):
    """Start a process that builds into `cache`; its output goes to pipes."""
    env = dict(os.environ, CABLE_BALANCE_PLANNER_CACHE=str(cache))
    env.pop('CABLE_BALANCE_PLANNER_JIT', None)
    return subprocess.Popen([sys.executable, '-c', BUILD], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)


def temporary_folders(cache):
    """Return the names of the build folders in `cache`."""
    return sorted(name for name in os.listdir(cache) if '.tmp-' in name) \
        if os.path.isdir(cache) else []


def processes_using(path):
    """Return the PIDs of the processes whose command line names `path`."""
    pids = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/cmdline', 'rb') as stream:
                if str(path).encode() in stream.read():
                    pids.append(int(entry))
        except OSError:
            continue
    return pids


def wait_until(predicate, timeout):
    """Poll `predicate` every 0.1 s; return whether it became true within `timeout` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def compiling(cache):
    """Whether a compiler runs on a unit of a build folder in `cache`."""
    return any(processes_using(os.path.join(cache, name, 'unit0.c'))
               for name in temporary_folders(cache))


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGKILL, signal.SIGTERM, signal.SIGINT])
def test_a_build_killed_in_the_middle_leaves_no_files_and_no_compiler(tmp_path, sig):
    cache = tmp_path / 'cache'
    build = start_build(cache)
    try:
        assert wait_until(lambda: compiling(cache), TIMEOUT), build.communicate()
        build.send_signal(sig)
        build.wait(60)
    finally:
        if build.poll() is None:
            build.kill()
    # the build's child (compile_job) ends the compilers and removes the folder
    assert wait_until(lambda: not processes_using(cache), 60.0), processes_using(cache)
    assert wait_until(lambda: not temporary_folders(cache), 30.0), temporary_folders(cache)
    assert [name for name in os.listdir(cache) if not name.endswith('.lock')] == []
    # and the next build in the same cache works
    again = start_build(cache)
    out, err = again.communicate(timeout=TIMEOUT)
    assert again.returncode == 0, err
    assert out.startswith('External '), out
    assert temporary_folders(cache) == []


@pytest.mark.slow
def test_two_processes_needing_one_library_build_it_once(tmp_path):
    cache = tmp_path / 'cache'
    first, second = start_build(cache), None
    try:
        assert wait_until(lambda: compiling(cache), TIMEOUT), first.communicate()
        second = start_build(cache)     # while the first compiles
        out_2, err_2 = second.communicate(timeout=TIMEOUT)
        out_1, err_1 = first.communicate(timeout=TIMEOUT)
    finally:
        for process in (first, second):
            if process is not None and process.poll() is None:
                process.kill()
    assert (first.returncode, second.returncode) == (0, 0), (err_1, err_2)
    assert err_1.count('compiling the model to ') == 1, err_1
    assert 'compiling the model to ' not in err_2, err_2
    assert 'waiting for another process compiling cbp_canonical_3_' in err_2, err_2
    # both evaluate the one compiled library, with the same result
    assert out_1.startswith('External ') and out_1 == out_2
    libraries = [name for name in os.listdir(cache) if name.endswith('.so')]
    assert len(libraries) == 1 and libraries[0].startswith('cbp_canonical_3_'), libraries
    assert temporary_folders(cache) == [] and not processes_using(cache)
