"""
Requests that no motion within the limits can satisfy, as users meet them.

The core's result, the CLI's JSON and exit code (and `--fastest`), and the search for the
fastest feasible motion time (`fastest.bisect_fastest`) that such a result carries. The
node's ERROR status is in test_node.py. The fastest time is compared with the independent
direct method's bisection (test_limits_crosscheck.py: 0.4825 s for Path 1 fixed with
T_min = 0 N at N = 200, 0.4828 s at N = 60).
"""

import json
import os
import re
import subprocess
import sys

from cable_balance_planner import plan
from cable_balance_planner.core.planning.fastest import bisect_fastest
from cable_balance_planner.core.planning.problem import HEURISTICS
import pytest

PATH1 = ((0.5, -0.3, 1.1), (-0.1, 0.45, 0.3))
DIRECT_FASTEST = 0.4825          # s, the direct method's bisection (T_min = 0, fixed)
PLAN = os.path.join(os.path.dirname(sys.executable), 'cable-balance-plan')
MESSAGE = (r'cable 2 would need -[0-9.]+ N at t = [0-9.]+ s with T_min = 0 N; the fastest '
           r'feasible motion time (found is|is about) ([0-9.]+) s \(.*\)')

FASTEST_TOL, MIN_BRACKET = HEURISTICS.fastest_tol, HEURISTICS.min_bracket


@pytest.mark.parametrize('truth', [0.0005, 0.4, 0.48377, 2.5])
@pytest.mark.parametrize('estimate', [0.3, 0.4, 0.4838, 0.55, 1.0])
def test_bisect_fastest_brackets_and_narrows_a_threshold(truth, estimate):
    trials = []

    def feasible(tf):
        trials.append(tf)
        return tf >= truth

    hi, lo = bisect_fastest(feasible, estimate, FASTEST_TOL)
    assert lo < truth <= hi and hi - lo <= FASTEST_TOL * (1 + 1e-9)
    assert hi in trials and (lo == 0.0 or lo in trials)
    assert len(trials) < 30


def test_bisect_fastest_stops_when_time_runs_out_and_keeps_what_it_found():
    def running_out(after, truth=0.5):
        calls = []

        def feasible(tf):
            calls.append(tf)
            return None if len(calls) > after else tf >= truth
        return feasible

    assert bisect_fastest(running_out(0), 0.6, FASTEST_TOL) == (None, None)
    # a feasible estimate, then no time: a plan exists at it, the lower end is unknown
    assert bisect_fastest(running_out(1), 0.6, FASTEST_TOL) == (0.6, None)
    # an infeasible estimate, then no time: nothing feasible found
    assert bisect_fastest(running_out(1), 0.4, FASTEST_TOL) == (None, 0.4)
    # bracketed, then no time: the bracket so far
    hi, lo = bisect_fastest(running_out(3), 0.505, FASTEST_TOL)
    assert lo < 0.5 <= hi and hi - lo > FASTEST_TOL
    # nothing feasible up to the largest tf
    assert bisect_fastest(lambda tf: False, 0.5, FASTEST_TOL, max_final_time=0.6) == (
        None, pytest.approx(0.5 + 2e-3 * (2 ** 5 - 1)))     # the last step below 0.6 s
    # everything feasible: the bracket ends at MIN_BRACKET, lower end 0
    hi, lo = bisect_fastest(lambda tf: True, 0.5, FASTEST_TOL)
    assert lo == 0.0 and hi <= MIN_BRACKET + 1e-12


def test_an_impossible_move_is_infeasible_with_a_verified_fastest_time():
    # 0.3 s is faster than free fall allows on Path 1 (cable 2 would push); a budget the
    # search cannot exhaust, so it ends with a bracket of 1 ms
    result = plan(*PATH1, 0.3, mode='fixed', time_budget=20.0)
    assert not result.success and result.status == 'infeasible'
    assert result.counterweights is None and result.objective != result.objective  # NaN
    match = re.fullmatch(MESSAGE, result.message)
    assert match and match[1] == 'found is', result.message
    assert result.message.endswith('(to 1 ms)')
    fastest = result.fastest_feasible_time
    assert match[2] == f'{fastest:.3f}'
    assert abs(fastest - DIRECT_FASTEST) < 5e-3
    # a plan within the limits exists at the reported time, checked on dense samples
    at = plan(*PATH1, fastest, mode='fixed', compare=False)
    assert at.success and at.limits_feasible, at.message


def test_balanced_mode_cannot_balance_an_impossible_move_either():
    result = plan(*PATH1, 0.3)
    assert result.status == 'infeasible' and result.counterweights is None
    assert re.fullmatch(MESSAGE, result.message), result.message
    assert abs(result.fastest_feasible_time - DIRECT_FASTEST) < 5e-3


def test_cli_exits_1_with_the_infeasible_status_and_the_fastest_time():
    proc = subprocess.run([PLAN, '--start', *map(str, PATH1[0]), '--goal', *map(str, PATH1[1]),
                           '--final-time', '0.3', '--mode', 'fixed', '--json'],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1 and proc.stderr == ''
    out = json.loads(proc.stdout)
    assert out['status'] == 'infeasible' and out['counterweights'] is None
    assert out['objective'] is None and 'trajectory' not in out
    assert abs(out['fastest_feasible_time'] - DIRECT_FASTEST) < 5e-3


def test_cli_fastest_prints_the_fastest_feasible_time_and_exits_0():
    proc = subprocess.run([PLAN, '--start', *map(str, PATH1[0]), '--goal', *map(str, PATH1[1]),
                           '--fastest', '--mode', 'fixed', '--json'],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0 and proc.stderr == '', proc.stderr
    out = json.loads(proc.stdout)
    assert set(out) == {'status', 'mode', 'start', 'goal', 'fastest_feasible_time', 'limits',
                        'solve_time_ms'}
    assert out['status'] == 'success' and out['mode'] == 'fixed'
    assert abs(out['fastest_feasible_time'] - DIRECT_FASTEST) < 5e-3
    assert out['limits']['min_tension'] == 0.0
