"""
Benchmark counterweight designs of K = 5, 10, 20, 40 seeded random moves, serial and pooled.

Run from the repository root (after ``pip install '.[ros,test]'``)::

    .venv/bin/python benchmarks/bench_design.py [--sizes 5 10 20 40] [--workers 2]
                                                [--repeat 1]

Each design is `design_counterweights(random_moves=RandomMoves(K, ...))` on the paper's
robot (moves in the anchors' hull shrunk by 0.15 m, tf from 0.8 to 1.5 s, seed 1): the
per-move optima, the Newton iteration over the common masses and the unbalanced
comparison. It is timed (wall clock, median of ``--repeat``) once serially (``workers=1``,
in this process) and once with the default process pool of ``--workers`` processes, the
pool's start-up included. Printed per K: wall times, single-move solves, time per solve,
the pool's speed-up, and the growth against the smallest K (time ratio / K ratio: 1 is
linear growth). Both runs must recommend the same masses. On a machine shared with other
jobs the wall times include waiting for a core, so the CPU seconds are printed too: of
this process for the serial run, of this process and the pool's workers for the pooled
run (``resource.getrusage``); ``load`` is the 1-minute load average before the row.
"""

import argparse
import os
import resource
import statistics
import sys
import time

from cable_balance_planner.core.planning.design import design_counterweights
from cable_balance_planner.core.planning.workload import RandomMoves
import numpy as np


def timed(K, workers, repeat):
    """Return (median seconds, last DesignResult) of `repeat` designs of K moves."""
    spec = RandomMoves(moves=K, final_time=(0.8, 1.5), seed=1, margin=0.15)
    times, cpu, out = [], [], None
    for _ in range(repeat):
        before = _cpu()
        t0 = time.perf_counter()
        out = design_counterweights(random_moves=spec, workers=workers)
        times.append(time.perf_counter() - t0)
        cpu.append(_cpu() - before)
        if not out.success:
            sys.exit(f'K = {K}, workers = {workers}: the design failed ({out.status}): '
                     f'{out.message}')
    return statistics.median(times), statistics.median(cpu), out


def _cpu():
    """CPU seconds of this process and its finished children (the pool's workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main(argv=None):
    """Run the benchmark; print one row per K."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--sizes', type=int, nargs='+', default=[5, 10, 20, 40])
    p.add_argument('--workers', type=int, default=os.cpu_count() or 1)
    p.add_argument('--repeat', type=int, default=1)
    args = p.parse_args(argv)
    timed(3, 1, 1)      # load the compiled model once, outside the timings
    print(f'{os.cpu_count()} cores; pool of {args.workers} processes; median of '
          f'{args.repeat}')
    print(f'{"K":>4}  {"load":>4}  {"solves":>6}  {"serial s":>8}  {"cpu s":>5}  '
          f'{"ms/solve":>8}  {"pool s":>6}  {"cpu s":>5}  {"speed-up":>8}  '
          f'{"growth serial":>13}  {"growth pool":>11}  mc (kg)')
    first = None
    for K in args.sizes:
        load = os.getloadavg()[0]
        t_serial, cpu_serial, serial = timed(K, 1, args.repeat)
        t_pool, cpu_pool, pooled = timed(K, args.workers, args.repeat)
        if not np.allclose(serial.counterweights, pooled.counterweights, rtol=0, atol=1e-9):
            sys.exit(f'K = {K}: serial and pooled designs differ: {serial.counterweights} '
                     f'{pooled.counterweights}')
        first = first or (K, t_serial, t_pool)
        growth_serial = (t_serial / first[1]) / (K / first[0])
        growth_pool = (t_pool / first[2]) / (K / first[0])
        masses = ' '.join(f'{m:.4f}' for m in serial.counterweights)
        print(f'{K:4d}  {load:4.1f}  {serial.solves:6d}  {t_serial:8.2f}  {cpu_serial:5.2f}  '
              f'{1e3 * t_serial / serial.solves:8.1f}  {t_pool:6.2f}  {cpu_pool:5.2f}  '
              f'{t_serial / t_pool:8.2f}  {growth_serial:13.2f}  {growth_pool:11.2f}  '
              f'{masses}', flush=True)


if __name__ == '__main__':
    main()
