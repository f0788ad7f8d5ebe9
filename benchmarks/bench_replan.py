"""
Replanning in motion: latency and splices of goals sent to the planner node at a fixed rate.

Starts the installed ``cable-balance-planner`` with ``start_source:=measured``,
``compare:=false``, ``record:=false`` (and ``replan_margin`` from ``--margin``), and motor
drivers that track perfectly (`ideal_drivers.IdealDrivers`: ``/joint_states`` is the
commanded state of the published ``~/pulley_trajectory``, as joint_trajectory_controller
commands it). After a first goal from rest, it sends seeded random goals
at ``--rate`` Hz for ``--duration`` s (a moving target: each within 0.12 m of the last,
`ideal_drivers.goal_walk`), each arriving while the last trajectory executes, and prints:

- the replanning latency, goal published -> its ``~/pulley_trajectory`` received, p50 / p99
  (ms), and the node's solve time p50 (ms);
- how many goals were planned in motion (status key ``start_source`` = ``splice``), how
  many missed their splice time (ERROR ``not published``) or failed otherwise;
- the largest jump of the commanded pulley angles (rad) and rates (rad/s) at the splices
  (a goal whose predecessor missed its splice may start from the measured state, off the
  command by the tracking error: not a splice, not counted).

DDS stays on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its
own (``--domain-id``, default 144) are set before rclpy is imported.

With ``--sim`` the robot is the MuJoCo simulator node instead (``cable-balance-sim`` with
``publish_clock``; the planner with ``use_sim_time``, in mode fixed with the simulator's
counterweights `SIM_MASSES`), and the jumps are those of the published trajectories.

Goals that come faster than the node plans them wait in its queue (``--queue-size``,
default 100): each is planned from the state at the time it is served, so the latency then
holds the wait.

Usage: ``python benchmarks/bench_replan.py [--rate 10] [--duration 3] [--margin 0.1]
[--final-time 1.0] [--seed 1] [--queue-size 100] [--domain-id 144] [--executable PATH]
[--log] [--sim]``
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))

START = (0.5, -0.3, 1.1)
NODE = '/cable_balance_planner'
OK = b'\x00'           # DiagnosticStatus.OK, as rclpy gives a level
# kg: with --sim, the counterweights mounted on the simulated robot and planned with (mode
# fixed: a plan in motion cannot change them)
SIM_MASSES = [1.5, 3.0, 2.0]


def percentile(values, q):
    """Return the q % point of `values` (q from 0 to 100), interpolated linearly."""
    ordered = sorted(values)
    k = (len(ordered) - 1) * q / 100.0
    low = int(k)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (k - low)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--rate', type=float, default=10.0, help='goals per second')
    parser.add_argument('--duration', type=float, default=3.0, help='seconds of goals')
    parser.add_argument('--margin', type=float, default=0.1, help='replan_margin, s')
    parser.add_argument('--final-time', type=float, default=1.0, help='final_time, s')
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--queue-size', type=int, default=100, help='queue_size of the node')
    parser.add_argument('--domain-id', type=int, default=144)
    parser.add_argument('--executable', default=None)
    parser.add_argument('--log', action='store_true', help="print the node's log")
    parser.add_argument('--sim', action='store_true',
                        help='the MuJoCo simulator node (cable-balance-sim) as the robot')
    args = parser.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    exe = args.executable or shutil.which('cable-balance-planner') or os.path.join(
        os.path.dirname(sys.executable), 'cable-balance-planner')
    log = tempfile.TemporaryFile(mode='w+')
    options = ['-p', 'record:=false', '-p', 'compare:=false', '-p', 'start_source:=measured',
               '-p', f'replan_margin:={args.margin}', '-p', f'final_time:={args.final_time}',
               '-p', f'queue_size:={args.queue_size}']
    processes = []
    if args.sim:
        masses = f'counterweights:={SIM_MASSES}'
        options += ['-p', 'use_sim_time:=true', '-p', 'mode:=fixed', '-p', masses]
        processes.append(subprocess.Popen(
            [os.path.join(os.path.dirname(exe), 'cable-balance-sim'), '--ros-args',
             '-p', 'publish_clock:=true', '-p', masses], stdout=log, stderr=subprocess.STDOUT))
    processes.append(subprocess.Popen([exe, '--ros-args', *options], stdout=log,
                                      stderr=subprocess.STDOUT))
    try:
        rows = run(args)
    except BaseException:
        log.seek(0)
        print(log.read()[-3000:], file=sys.stderr)
        raise
    finally:
        for process in reversed(processes):
            process.send_signal(2)
            process.wait(30)
    report(args, *rows)
    if args.log:
        log.seek(0)
        print(log.read())


def run(args):
    """Send the goals; return (latencies ms, solve ms, statuses, splice jumps)."""
    from ideal_drivers import Commanded, goal_walk, IdealDrivers, splice_jumps
    from rclpy.parameter import Parameter
    from numpy_model import lengths_jacobian
    import numpy as np
    from planner_client import goal_pose, LATCHED_SUB_QOS, PlannerClient, rclpy_context
    from trajectory_msgs.msg import JointTrajectory

    from cable_balance_planner.core.model.robot import paper_robot

    robot = paper_robot()
    L, _ = lengths_jacobian(np.array(START), robot.P)
    beta0 = (robot.L0 - L) / robot.pulley_radius
    with rclpy_context() as context:
        client = PlannerClient(context)
        commanded = []          # the published trajectories, as a driver commands them
        if args.sim:            # the simulated time: the simulator's /clock
            client.node.set_parameters([Parameter('use_sim_time', value=True)])
        else:
            commanded = IdealDrivers(client.node, beta0).trajectories
        arrivals = {}           # header stamp (ns) of a pulley_trajectory -> receipt (s)

        def arrived(msg):
            arrivals.setdefault(_ns(msg.header), time.perf_counter())
            if args.sim:
                commanded.append(Commanded.of(msg, 0))

        client.node.create_subscription(JointTrajectory, f'{NODE}/pulley_trajectory',
                                        arrived, LATCHED_SUB_QOS)
        assert client.wait_ready(120.0), 'planner not connected'
        client.spin_for(3.0 if args.sim else 1.0)             # the drivers' state arrives
        goals = goal_walk(robot, START, int(round(args.rate * args.duration)) + 1, args.seed)
        first = client.send('goal_pose', goal_pose(goals[0]))
        assert first.level == 'OK', first.status.message
        client.spin_for(0.3)                                  # in motion
        count = int(round(args.rate * args.duration))
        sent = []
        before = len(client.received['plan_status'])
        t_next = time.perf_counter()
        for goal in goals[1:]:
            client.spin_until(lambda: time.perf_counter() >= t_next, 10.0)
            sent.append(time.perf_counter())
            client.sent += 1
            client.pubs['goal_pose'].publish(goal_pose(goal))
            t_next += 1.0 / args.rate
        first_id = client.sent - count + 1
        statuses = {}

        def collect():
            for array in client.received['plan_status'][before:]:
                status = array.status[0]
                values = {kv.key: kv.value for kv in status.values}
                statuses[int(values['request_id'])] = (status, values, _ns(array.header))
            return all(first_id + k in statuses for k in range(count))

        assert client.spin_until(collect, 120.0), 'statuses missing'
        client.spin_for(args.final_time + 0.5)
        latencies, solve = [], []
        for k in range(count):
            status, values, stamp = statuses[first_id + k]
            if status.level == OK and stamp in arrivals:
                latencies.append((arrivals[stamp] - sent[k]) * 1e3)
                solve.append(float(values['solve_time_ms']))
        jumps = splice_jumps(commanded, {stamp for _, values, stamp in statuses.values()
                                         if values.get('start_source') == 'splice'})
        client.destroy()
    return latencies, solve, [statuses[first_id + k] for k in range(count)], jumps


def _ns(header):
    return header.stamp.sec * 10 ** 9 + header.stamp.nanosec


def report(args, latencies, solve, statuses, jumps):
    """Print the table."""
    in_motion = sum(1 for s, v, _ in statuses if v.get('start_source') == 'splice')
    missed = sum(1 for s, _, _ in statuses if 'not published' in s.message)
    failed = sum(1 for s, _, _ in statuses if s.level != OK) - missed
    print(f'goals: {len(statuses)} at {args.rate:g} Hz for {args.duration:g} s, '
          f'replan_margin {args.margin:g} s, final_time {args.final_time:g} s')
    print(f'planned in motion: {in_motion}; missed splice: {missed}; other failures: {failed}')
    if latencies:
        print(f'latency goal -> pulley_trajectory: p50 {percentile(latencies, 50):.1f} ms, '
              f'p99 {percentile(latencies, 99):.1f} ms, max {max(latencies):.1f} ms; '
              f'node solve p50 {percentile(solve, 50):.1f} ms')
    if jumps:
        print(f'splices: {len(jumps)}; largest jump: angle {max(j[0] for j in jumps):.2e} rad, '
              f'rate {max(j[1] for j in jumps):.2e} rad/s')
    for status, values, _ in statuses:
        if status.level != OK:
            print(f'  request {values["request_id"]}: {status.message}')


if __name__ == '__main__':
    main()
