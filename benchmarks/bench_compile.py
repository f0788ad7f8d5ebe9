"""
Benchmark the compile cache: the time of each compiled library on an empty cache, and its run time.

Run from the repository root (after ``pip install '.[ros,test]'``)::

    .venv/bin/python benchmarks/bench_compile.py [--cables 3] [--load 2] [--repeat 200]

Every library a first plan of the paper's robot needs (``cbp_model_n``,
``cbp_canonical_n``, ``cbp_limits_n``, ``cbp_law_n``, ``cbp_pdas``) is built one after
the other into an empty cache of its own (``CABLE_BALANCE_PLANNER_CACHE`` set to a fresh
temporary folder, removed afterwards), each in a fresh Python process, and its wall time
printed (building the CasADi expressions, generating and compiling the C code), with the
CPU seconds of the compilers (``os.times`` of the children: what the build costs, much
less dependent on the machine's load than the wall time). Then
``load_models`` (what the node's warm-up and a first plan call) is timed the same way: the
libraries of one robot together, with whatever parallelism the code uses.

The run-time part times the evaluations a BVP solve makes most (``fun_jac`` and ``fun``
of the canonical system and of the constrained system, exact law, on ``--nodes`` mesh
nodes), median over ``--repeat`` calls, so that a change of compiler flags shows what it
costs at run time (CPU time of the calling process, so that the machine's load counts
less; ``--run-time-only`` uses the libraries of the usual cache).

``--load K`` starts K busy processes (``python -c 'while 1: pass'``) for the whole run and
ends them by their PID afterwards: a loaded machine, as on a shared 2-core computer.
Compile times depend on the machine and its load: compare the numbers of one run (or of
runs at the same load), for example the code before and after a change.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

# What each library's step runs in a fresh interpreter (the cache folder comes from the
# environment); it prints one JSON object: the seconds and the library files it left.
LIBRARIES = {
    'cbp_model_{n}': 'from cable_balance_planner.core.model.robot_model import _model_functions'
                     ' as f; f({n})',
    'cbp_canonical_{n}': 'from cable_balance_planner.core.indirect.pmp import '
                         '_canonical_functions as f; f({n})',
    'cbp_limits_{n}': 'from cable_balance_planner.core.indirect.limits import '
                      '_limit_functions as f; f({n})',
    'cbp_law_{n}': 'from cable_balance_planner.core.indirect.limits import load_law as f; '
                   'f({n})',
    'cbp_pdas': 'from cable_balance_planner.core.indirect.pdas import compiled as f; f()',
    # (planning.problem since the planner's split; planning.planner before it)
    'load_models (all)': 'try:\n'
                         ' from cable_balance_planner.core.planning.problem import load_models\n'
                         'except ImportError:\n'
                         ' from cable_balance_planner.core.planning.planner import load_models\n'
                         'from cable_balance_planner import paper_robot\n'
                         'load_models(paper_robot())',
}
STEP = """
import json, os, time
t0 = time.perf_counter()
{code}
seconds = time.perf_counter() - t0
times = os.times()
files = sorted(os.listdir(os.environ['CABLE_BALANCE_PLANNER_CACHE']))
print(json.dumps({{'seconds': seconds, 'cpu': times.children_user + times.children_system,
                  'files': files}}))
"""
RUN_TIME = """
import json, statistics, time
import numpy as np
from cable_balance_planner import paper_robot
from cable_balance_planner.core.indirect.limits import ConstrainedSystem
from cable_balance_planner.core.indirect.pmp import CanonicalSystem
robot = paper_robot()
rng = np.random.default_rng(0)
m = {nodes}
y = np.zeros((15, m))
y[:3] = np.array([[0.2], [0.1], [0.8]]) + 0.1 * rng.standard_normal((3, m))
y[3:] = 0.1 * rng.standard_normal((12, m))
mc = np.array([0.9, 0.1, 2.0])
out = {{}}
for name, system in (('canonical', CanonicalSystem(robot)),
                     ('limits (exact law)', ConstrainedSystem(robot, 1.0, 0.1, exact=True))):
    for what in ('fun', 'fun_jac'):
        fn = getattr(system, what)
        fn(y, mc)
        times = []
        for _ in range({repeat}):
            t0 = time.process_time()        # CPU time: less dependent on the load
            fn(y + 1e-9 * len(times), mc)
            times.append(time.process_time() - t0)
        out[f'{{name}} {{what}}'] = statistics.median(times) * 1e6
print(json.dumps(out))
"""


def busy_processes(k):
    """Start `k` busy Python processes; return their Popen objects."""
    return [subprocess.Popen([sys.executable, '-c', 'while 1: pass']) for _ in range(k)]


def run_step(code, cache, env):
    """Run `code` in a fresh interpreter with `cache` as the compile cache; return its JSON."""
    env = dict(env, CABLE_BALANCE_PLANNER_CACHE=cache)
    done = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                          text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(done.stderr.strip().splitlines()[-1])
    return json.loads(done.stdout.strip().splitlines()[-1])


def compile_times(n, env, keep):
    """
    Return library name -> (wall s, compilers' CPU s, files) of each library, empty caches.

    The cache of the last step (all libraries of the paper's robot) is left in `keep`.
    """
    out = {}
    for name, code in LIBRARIES.items():
        cache = tempfile.mkdtemp(prefix='cbp_bench_cache_')
        try:
            step = run_step(STEP.format(code=code.format(n=n)), cache, env)
            out[name.format(n=n)] = (step['seconds'], step['cpu'], step['files'])
        finally:
            if name == list(LIBRARIES)[-1]:
                shutil.rmtree(keep, ignore_errors=True)
                shutil.move(cache, keep)
            shutil.rmtree(cache, ignore_errors=True)
    return out


def run_times(nodes, repeat, env, cache=None):
    """Return evaluation name -> median CPU microseconds per call (libraries built)."""
    code = RUN_TIME.format(nodes=nodes, repeat=repeat)
    if cache is None:           # the usual cache of the environment
        done = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                              text=True, check=True)
        return json.loads(done.stdout.strip().splitlines()[-1])
    return run_step(code, cache, env)


def main():
    """Run the benchmark; print a table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--cables', type=int, default=3, help='n of the model libraries')
    parser.add_argument('--load', type=int, default=0, help='busy processes during the run')
    parser.add_argument('--nodes', type=int, default=100, help='mesh nodes per evaluation')
    parser.add_argument('--repeat', type=int, default=200, help='evaluations per timing')
    parser.add_argument('--no-run-time', action='store_true', help='compile times only')
    parser.add_argument('--run-time-only', action='store_true',
                        help='run times only, with the libraries of the usual cache')
    args = parser.parse_args()
    env = dict(os.environ)
    env.pop('CABLE_BALANCE_PLANNER_JIT', None)
    busy = busy_processes(args.load)
    cache = tempfile.mkdtemp(prefix='cbp_bench_cache_')
    try:
        print(f'load average at start {os.getloadavg()[0]:.1f}, {args.load} busy processes '
              f'of this benchmark, {os.cpu_count()} CPUs')
        if args.run_time_only:
            cache = None
        else:
            print(f'\n{"library (empty cache)":28s} {"wall s":>8s} {"cpu s":>8s}  files left')
            for name, (seconds, cpu, files) in compile_times(args.cables, env, cache).items():
                print(f'{name:28s} {seconds:8.1f} {cpu:8.1f}  {", ".join(files)}', flush=True)
        if not args.no_run_time:
            print(f'\n{"evaluation, " + str(args.nodes) + " nodes":28s} {"us/call":>8s}')
            for name, us in run_times(args.nodes, args.repeat, env, cache).items():
                print(f'{name:28s} {us:8.0f}')
        print(f'\nload average at end {os.getloadavg()[0]:.1f}')
    finally:
        if cache is not None:
            shutil.rmtree(cache, ignore_errors=True)
        for process in busy:
            process.kill()
            process.wait()
    return 0


if __name__ == '__main__':
    sys.exit(main())
