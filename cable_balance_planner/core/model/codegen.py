"""
Compile CasADi functions to C once and reuse the shared library from a disk cache.

CasADi's virtual machine evaluates the canonical system's Jacobian about ten times slower
than the same expressions compiled to C (doc/performance.md, "Derivatives").
`compile_functions` generates C code for a set of functions, compiles it with the system C
compiler into a cache directory keyed by a hash of the code, and loads it with
``casadi.external``. When no compiler is available, compilation fails or
``CABLE_BALANCE_PLANNER_JIT=0`` is set, the functions are returned as they are (same
results, slower).

Environment: ``CABLE_BALANCE_PLANNER_CACHE`` (cache directory, default
``$XDG_CACHE_HOME/cable_balance_planner`` or ``~/.cache/cable_balance_planner``),
``CABLE_BALANCE_PLANNER_JIT`` (``0`` disables compilation), ``CC`` (compiler).
"""

import ctypes
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile

import casadi as ca

_LOG = logging.getLogger(__name__)
# -O2 costs ~5 s of compilation once per cache entry and runs ~25 % faster than -O1.
_CFLAGS = ('-O2',)
_LINK_FLAGS = ('-shared', '-fPIC')


def cache_dir():
    """Directory of the compiled libraries."""
    if os.environ.get('CABLE_BALANCE_PLANNER_CACHE'):
        return os.environ['CABLE_BALANCE_PLANNER_CACHE']
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return os.path.join(base, 'cable_balance_planner')


def jit_enabled():
    """Whether compilation is enabled (``CABLE_BALANCE_PLANNER_JIT`` is not ``0``)."""
    return os.environ.get('CABLE_BALANCE_PLANNER_JIT', '1') != '0'


def c_compiler():
    """Return the C compiler of the compile cache (``CC``, else ``cc`` or ``gcc``), or None."""
    return os.environ.get('CC') or shutil.which('cc') or shutil.which('gcc')


def compile_functions(functions, name, cflags=_CFLAGS, *, names=None, key_files=None):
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
    cflags : tuple of str
        Optimisation flags (``-shared -fPIC`` are added).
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
    cflags = _with_link_flags(cflags)
    built, source = None, None
    if key_files:
        texts = [name, *_read(key_files)]
    else:
        built = build()
        source = _source(built, name)
        texts = [source]
    library = _library_path(name, texts, compiler, cflags)
    try:
        if not os.path.exists(library):
            built = built or build()
            _build(compiler, source or _source(built, name), library, cflags)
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
    cflags = _with_link_flags(cflags)
    keys, sources = _read(key_files), _read(paths)
    library = _library_path(name, [name, *keys, *sources], compiler, cflags)
    try:
        if not os.path.exists(library):
            generated = _source(functions(), name) if functions is not None else ''
            _build(compiler, generated + '\n'.join(sources), library, cflags)
        return ctypes.CDLL(library)
    except (OSError, RuntimeError, subprocess.SubprocessError) as error:
        _LOG.warning('compiling %s failed (%s); it runs in NumPy (slower)', name,
                     _last_line(error))
        return None


def _with_link_flags(cflags):
    """Return the optimisation flags with ``-shared -fPIC`` added."""
    return tuple(cflags) + tuple(f for f in _LINK_FLAGS if f not in cflags)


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


def _build(compiler, source, library, cflags):
    """Compile `source` into `library` atomically (safe against concurrent builders)."""
    os.makedirs(os.path.dirname(library), exist_ok=True)
    _LOG.info('compiling the model to %s (once per number of cables; this takes 5-40 s)',
              library)
    with tempfile.TemporaryDirectory(dir=os.path.dirname(library)) as tmp:
        c_file = os.path.join(tmp, 'model.c')
        with open(c_file, 'w') as stream:
            stream.write(source)
        tmp_library = os.path.join(tmp, 'model.so')
        subprocess.run([compiler, *cflags, '-o', tmp_library, c_file], check=True,
                       capture_output=True, timeout=600)
        os.replace(tmp_library, library)
