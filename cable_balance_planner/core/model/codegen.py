"""
Compile CasADi functions to C once and reuse the shared library from a disk cache.

CasADi's virtual machine evaluates the canonical system's Jacobian about ten times slower
than the same expressions compiled to C (doc/performance.md, "Derivatives").
`compile_functions` generates C code for a set of functions, compiles it with the system C
compiler into a cache directory keyed by a hash of the code, and loads it with
``casadi.external``. When no compiler is available, compilation fails or
``CABLE_BALANCE_PLANNER_JIT=0`` is set, the functions are returned as they are (same
results, slower).

A build (`_build`):

- compiles one translation unit per function, up to `jobs()` compilers at a time, and
  links them: the largest function (a Jacobian) no longer waits for the others;
- holds a lock file next to the library (``fcntl.flock``) while it builds: a second process
  (or thread) that needs the same library waits for the first and then loads its result,
  instead of compiling it again;
- runs in a child process (`compile_job`) that owns the temporary folder and the compilers:
  an interrupted build (an exception such as KeyboardInterrupt in the caller, SIGTERM or
  SIGINT to the caller, or the caller's death, SIGKILL included) ends every compiler and
  removes the folder. A folder left by a build that could not clean up (a power cut) is
  removed by the next build in the same cache.

Environment: ``CABLE_BALANCE_PLANNER_CACHE`` (cache directory, default
``$XDG_CACHE_HOME/cable_balance_planner`` or ``~/.cache/cable_balance_planner``),
``CABLE_BALANCE_PLANNER_JIT`` (``0`` disables compilation), ``CABLE_BALANCE_PLANNER_JOBS``
(compilers run at once, default the number of CPUs), ``CC`` (compiler).
"""

import contextlib
import ctypes
import glob
import hashlib
import json
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time

import casadi as ca

try:
    import fcntl
except ImportError:         # not POSIX: no lock (concurrent builders then both build)
    fcntl = None

_LOG = logging.getLogger(__name__)
# Optimisation flags by the size of a function (`unit_flags`). gcc's cost on CasADi's
# straight-line code grows faster than its size, mostly in register allocation: the
# canonical Jacobian (18.6k instructions after `ca.cse`) takes 10.7 s of CPU at -O2 and
# 7.2 s at -O1, and runs as fast at -O1 (1.1 ms against 1.5 ms per 100 nodes; -O0: 4 s,
# 5.6 ms). Small functions and hand-written C keep -O2, which costs them little.
_CFLAGS = ('-O2',)
LARGE_CFLAGS = ('-O1',)
LARGE_FUNCTION = 5000       # instructions (`casadi.Function.n_instructions`)
_LINK_FLAGS = ('-shared', '-fPIC')
# Seconds a compiler may take (a loaded machine's worst case is a few minutes).
COMPILE_TIMEOUT = 1800.0
# The child process of a build (run by its path: it needs only the standard library).
_JOB_SCRIPT = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'compile_job.py')
# Marks a build's temporary folder: <library stem>.tmp-<pid>-<random>.
_TMP_MARK = '.tmp-'


def cache_dir():
    """Directory of the compiled libraries."""
    if os.environ.get('CABLE_BALANCE_PLANNER_CACHE'):
        return os.environ['CABLE_BALANCE_PLANNER_CACHE']
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'cable_balance_planner')


def jit_enabled():
    """Whether compilation is enabled (``CABLE_BALANCE_PLANNER_JIT`` is not ``0``)."""
    return os.environ.get('CABLE_BALANCE_PLANNER_JIT', '1') != '0'


def jobs():
    """Return how many compilers a build runs at once (``CABLE_BALANCE_PLANNER_JOBS``)."""
    try:
        return max(1, int(os.environ.get('CABLE_BALANCE_PLANNER_JOBS', '')))
    except ValueError:
        return max(1, os.cpu_count() or 1)


def c_compiler():
    """Return the C compiler of the compile cache (``CC``, else ``cc`` or ``gcc``), or None."""
    return os.environ.get('CC') or shutil.which('cc') or shutil.which('gcc')


def unit_flags(function):
    """Return the optimisation flags of `function`'s translation unit (by its size)."""
    return LARGE_CFLAGS if function.n_instructions() > LARGE_FUNCTION else _CFLAGS


def with_cse(function):
    """
    Return an SX `function` with its common subexpressions merged (``casadi.cse``).

    The same operations on the same values, so the same results, in fewer instructions
    (the canonical Jacobian: 30.5k -> 18.6k). Other functions are returned unchanged.
    """
    if not function.is_a('SXFunction'):
        return function
    inputs = function.sx_in()
    return ca.Function(function.name(), inputs, ca.cse(function.call(inputs)),
                       function.name_in(), function.name_out())


def compile_functions(functions, name, cflags=unit_flags, *, names=None, key_files=None):
    """
    Return `functions` compiled to C, or unchanged when that is not possible.

    Parameters
    ----------
    functions : list of casadi.Function, or a callable returning one
        Functions with distinct names. A callable is called only when the library must be
        built (or cannot be used): with `names` and `key_files`, a cached library is
        loaded without building the expressions at all.
    name : str
        Prefix of the generated file names.
    cflags : tuple of str, or callable
        Optimisation flags (``-shared -fPIC`` are added), or ``cflags(function)`` giving
        them per function (each function is a translation unit of its own).
    names : list of str, optional
        The functions' names (needed with a callable).
    key_files : list of str, optional
        Source files whose text, with CasADi's version, the compiler and the flags, keys
        the cache (needed with a callable); default: the generated C code.

    Returns
    -------
    dict
        Function name -> casadi.Function (compiled or the original).

    """
    build = functions if callable(functions) else (lambda: functions)
    if not jit_enabled():
        return {f.name(): f for f in build()}
    compiler = c_compiler()
    if not compiler:
        _LOG.warning('no C compiler found; evaluating the model in CasADi (slower)')
        return {f.name(): f for f in build()}
    built, units = None, None
    if key_files:
        texts = [name, *_read(key_files), _flags_key(cflags)]
    else:
        built = build()
        units = _units(built, name, cflags)
        texts = [text for unit_flags, text in units for text in (' '.join(unit_flags), text)]
    library = _library_path(name, texts, compiler, _LINK_FLAGS)
    try:
        with _built(library) as missing:
            if missing:
                built = built or build()
                _build(compiler, units or _units(built, name, cflags), library)
        return {f: ca.external(f, library) for f in (names or [f.name() for f in built])}
    except (OSError, RuntimeError, subprocess.SubprocessError) as error:
        _LOG.warning('compiling the model failed (%s); evaluating it in CasADi (slower)',
                     _last_line(error))
        return {f.name(): f for f in (built or build())}


def compile_source(paths, name, cflags=_CFLAGS, *, functions=None, key_files=()):
    """
    Return hand-written C files compiled to a shared library and loaded, or None.

    The library is cached like `compile_functions`' (keyed by the sources, the compiler and
    the flags). None when compilation is disabled (``CABLE_BALANCE_PLANNER_JIT=0``), no
    compiler is found or it fails: the caller then uses its NumPy code.

    Parameters
    ----------
    paths : list of str
        C files, compiled as one translation unit in this order.
    name : str
        Prefix of the library's file name.
    cflags : tuple of str
        Optimisation flags (``-shared -fPIC`` are added).
    functions : callable, optional
        Returns CasADi functions whose generated code precedes the files (called only
        when the library is built); the cache is then also keyed by `key_files` (the
        sources of the expressions) and CasADi's version.
    key_files : list of str
        See `functions`.

    Returns
    -------
    ctypes.CDLL or None

    """
    if not jit_enabled():
        return None
    compiler = c_compiler()
    if not compiler:
        _LOG.warning('no C compiler found; %s runs in NumPy (slower)', name)
        return None
    keys, sources = _read(key_files), _read(paths)
    library = _library_path(name, [name, *keys, *sources], compiler,
                            _with_link_flags(cflags))
    try:
        with _built(library) as missing:
            if missing:
                generated = (_source([with_cse(f) for f in functions()], name)
                             if functions is not None else '')
                _build(compiler, [(tuple(cflags), generated + '\n'.join(sources))], library)
        return ctypes.CDLL(library)
    except (OSError, RuntimeError, subprocess.SubprocessError) as error:
        _LOG.warning('compiling %s failed (%s); it runs in NumPy (slower)', name,
                     _last_line(error))
        return None


def _with_link_flags(cflags):
    """Return the optimisation flags with ``-shared -fPIC`` added."""
    return tuple(cflags) + tuple(f for f in _LINK_FLAGS if f not in cflags)


def _flags_key(cflags):
    """Return the text that keys the cache with the flags (a function: its source)."""
    if callable(cflags):
        import inspect

        return inspect.getsource(cflags)
    return ' '.join(cflags)


def _read(paths):
    """Return the texts of the files `paths`."""
    texts = []
    for path in paths:
        with open(path) as stream:
            texts.append(stream.read())
    return texts


def _library_path(name, texts, compiler, cflags):
    """Return the cached library of `name`, keyed by `texts`, CasADi, compiler and flags."""
    key = hashlib.sha256('\n'.join([*texts, ca.__version__, compiler, *cflags])
                         .encode()).hexdigest()[:16]
    return os.path.join(cache_dir(), f'{name}_{key}.so')


def _last_line(error):
    """Return the last line of an error's text (a compiler's message ends there)."""
    text = str(error).strip()
    return text.splitlines()[-1] if text else error


def _source(functions, name):
    """Return the generated C code of `functions`."""
    generator = ca.CodeGenerator(name, {'with_header': False})
    for f in functions:
        generator.add(f)
    return generator.dump()


def _units(functions, name, cflags):
    """Return [(flags, C code)]: one translation unit per function (`with_cse`), largest first."""
    units = []
    for k, f in enumerate(map(with_cse, functions)):
        units.append((f.n_instructions(), tuple(cflags(f) if callable(cflags) else cflags),
                      _source([f], f'{name}_{k}')))
    return [(flags, code) for _, flags, code in sorted(units, key=lambda u: -u[0])]


@contextlib.contextmanager
def _built(library):
    """
    Yield whether `library` must be built, holding its lock file while it is built.

    A process that finds the lock held waits until the holder is done, then finds the
    library there (and builds it only if the holder failed). Temporary folders of this
    library left in the cache by a builder that could not remove them are removed here.
    The lock file is removed after a successful build: a waiter that holds the old file
    finds the library, so no two builders ever compile it together.
    """
    if os.path.exists(library):
        yield False
        return
    os.makedirs(os.path.dirname(library), exist_ok=True)
    lock_path = library[:-len('.so')] + '.lock'
    with open(lock_path, 'a') as lock:
        if fcntl is not None:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                _LOG.info('waiting for another process compiling %s', os.path.basename(library))
                fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            missing = not os.path.exists(library)
            if missing:
                _remove_leftovers(library)
            yield missing
            if missing and os.path.exists(library):
                with contextlib.suppress(OSError):
                    os.remove(lock_path)
        finally:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_UN)


def _remove_leftovers(library):
    """Remove the temporary folders of earlier builds of `library` (the lock is held)."""
    stem = os.path.basename(library)[:-len('.so')]
    for path in glob.glob(os.path.join(os.path.dirname(library), stem + _TMP_MARK + '*')):
        shutil.rmtree(path, ignore_errors=True)


def _build(compiler, units, library):
    """
    Compile the translation units `units` [(flags, C code)] into `library`.

    The compilers run in a `compile_job` child process (up to `jobs()` at once); an
    exception here (KeyboardInterrupt, SystemExit, ...) stops it, and it ends the
    compilers and removes the temporary folder (as it does when this process dies).
    """
    cache = os.path.dirname(library)
    stem = os.path.basename(library)[:-len('.so')]
    t0 = time.perf_counter()
    _LOG.info('compiling the model to %s (%d unit%s, %d at a time; once per cache)',
              library, len(units), 's' * (len(units) > 1), jobs())
    tmp = tempfile.mkdtemp(prefix=f'{stem}{_TMP_MARK}{os.getpid()}-', dir=cache)
    try:
        objects, commands = [], []
        for k, (flags, code) in enumerate(units):
            c_file = os.path.join(tmp, f'unit{k}.c')
            with open(c_file, 'w') as stream:
                stream.write(code)
            objects.append(os.path.join(tmp, f'unit{k}.o'))
            commands.append([compiler, *flags, '-fPIC', '-c', '-o', objects[-1], c_file])
        output = os.path.join(tmp, 'library.so')
        job = {'parent': os.getpid(), 'tmp': tmp, 'units': commands,
               'link': [compiler, *_LINK_FLAGS, '-o', output, *objects], 'output': output,
               'target': library, 'jobs': jobs(), 'timeout': COMPILE_TIMEOUT}
        _run_job(job)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    _LOG.info('compiled %s in %.1f s', os.path.basename(library), time.perf_counter() - t0)


def _run_job(job):
    """Run a `compile_job` child with `job`; stop it if this call is interrupted."""
    child = subprocess.Popen([sys.executable or 'python3', '-I', _JOB_SCRIPT],
                             stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, start_new_session=True)
    try:
        _, err = child.communicate(json.dumps(job).encode())
    except BaseException:
        child.terminate()           # the child ends its compilers and removes the folder
        try:
            child.wait(10.0)
        except subprocess.TimeoutExpired:
            child.kill()
        raise
    if child.returncode != 0:
        raise RuntimeError(err.decode(errors='replace').strip()
                           or f'compiler exit code {child.returncode}')
