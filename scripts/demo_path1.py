"""
Plan the paper's Path 1 through the running planner node, print the result, keep the bag.

The README's main job::

    .venv/bin/python scripts/demo_path1.py [--record-dir recordings] [--final-time 1.0]

Starts ``cable-balance-planner`` (the node) with ``config/robot.yaml``, waits until the
node says on ``~/ready`` that its model is loaded (on a first run it compiles the model:
one to a few minutes, as long as it takes while the node runs, at most
``--ready-timeout``), sends Path 1 of the paper (Table 2) as a ``~/plan_request``, waits
for its ``~/plan_status`` (at most ``--timeout`` s) and prints the result table
(objectives unbalanced and balanced, reduction, counterweights, minimum tension) next to
the paper's Tables 3-4.

Then, unless ``--no-sim``, it executes the plan in the simulator
(``scripts/demo_execution.py``; the planner runs with ``stamp_policy:=zero`` for it):
``cable-balance-sim`` with the plan's counterweights and start runs the planner's
``~/pulley_trajectory``; the script prints the executed tracking error (max over [0, tf],
at tf, and held at tf + 0.5 s, mm) and the measured against planned tensions (max abs N
and relative %, per cable) next to their bounds (1 mm; 1 % or 0.1 N), and writes
``<record-dir>/execution.png`` (with matplotlib; without it one line says the figure is
skipped).

Finally it stops the node with SIGINT (which finalizes the recording) and prints where the
bag is. Exit code 0 if the plan succeeded, the execution (if any) ran to its end and the
nodes exited cleanly, else 1. DDS stays on loopback: the script sets
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and keeps a ``ROS_DOMAIN_ID`` that is set
(else draws a random one) before anything starts ROS 2.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from cable_balance_planner.ros.environment import loopback_environment

loopback_environment()

from builtin_interfaces.msg import Duration  # noqa: E402, I100 (after the environment)
from demo_execution import execute_plan  # noqa: E402 (scripts/, next to this script)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import Transform  # noqa: E402
import rclpy  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectoryPoint  # noqa: E402

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
NODE = '/cable_balance_planner'
START, GOAL = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3)
PAPER = {'objective_unbalanced': 0.6186, 'objective': 0.1600,
         'counterweights': [0.9420, 0.0908, 2.0961]}


def plan_request(start, goal, final_time):
    """Return the MultiDOFJointTrajectory plan request start -> goal in final_time s."""
    msg = MultiDOFJointTrajectory(joint_names=['end_effector'])
    for point, t in ((start, 0.0), (goal, final_time)):
        transform = Transform()
        transform.translation.x, transform.translation.y, transform.translation.z = point
        transform.rotation.w = 1.0
        sec = int(t)
        msg.points.append(MultiDOFJointTrajectoryPoint(
            transforms=[transform],
            time_from_start=Duration(sec=sec, nanosec=int(round((t - sec) * 1e9)))))
    return msg


LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def wait_until_ready(node, node_process, timeout):
    """
    Spin until the planner publishes ``~/ready`` true; False if it ended or `timeout` passed.

    The node loads its model before it takes requests; on a first run (an empty compile
    cache) that is the compilation, which takes as long as it takes on this machine.
    """
    ready, said = [], False
    node.create_subscription(Bool, f'{NODE}/ready', lambda msg: ready.append(msg.data),
                             LATCHED)
    t0 = time.monotonic()
    while not (ready and ready[-1]):
        if node_process.poll() is not None or time.monotonic() - t0 > timeout:
            return False
        rclpy.spin_once(node, timeout_sec=0.1)
        if not said and time.monotonic() - t0 > 5.0:
            print('waiting for the node to load its model (a first run compiles it, '
                  'once: about a minute or more) ...', flush=True)
            said = True
    print(f'node ready after {time.monotonic() - t0:.1f} s', flush=True)
    return True


def wait_for_status(node, publisher, request, timeout):
    """Publish `request` once the node listens; return the key/values of its status."""
    statuses = []
    node.create_subscription(DiagnosticArray, f'{NODE}/plan_status', statuses.append, LATCHED)
    deadline = time.monotonic() + timeout
    while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    publisher.publish(request)
    while not statuses and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    if not statuses:
        raise TimeoutError(f'no plan_status within {timeout:g} s')
    status = statuses[-1].status[0]
    return status, {kv.key: kv.value for kv in status.values}


def print_table(status, values):
    """Print the result next to the paper's Tables 3-4."""
    print(f'plan_status: {status.message}')
    if status.level != b'\x00':
        return
    mc = json.loads(values['counterweights'])
    print(f'\n{"":24s} {"this planner":>14s} {"paper":>10s}')
    print(f'{"J unbalanced (N m)^2 s":24s} {float(values["objective_unbalanced"]):14.4f} '
          f'{PAPER["objective_unbalanced"]:10.4f}')
    print(f'{"J balanced (N m)^2 s":24s} {float(values["objective"]):14.4f} '
          f'{PAPER["objective"]:10.4f}')
    print(f'{"reduction %":24s} {float(values["reduction_percent"]):14.1f} '
          f'{100 * (1 - PAPER["objective"] / PAPER["objective_unbalanced"]):10.1f}')
    for i, (m, p) in enumerate(zip(mc, PAPER['counterweights'])):
        print(f'{f"mc{i + 1} kg":24s} {m:14.4f} {p:10.4f}')
    print(f'{"min tension N":24s} {float(values["min_tension"]):14.2f}  '
          f'({values["min_tension_cable"]} at {float(values["min_tension_time"]):.3f} s)')
    print(f'{"solve time ms":24s} {float(values["solve_time_ms"]):14.1f}')


def planner_arguments(args):
    """Return the planner node's extra arguments: stamp 0 (start on receipt) to execute."""
    return [] if args.no_sim else ['-p', 'stamp_policy:=zero']


def execute(client, status, values, args):
    """Execute a successful plan in the simulator (`demo_execution`); {} if not run."""
    if args.no_sim or status.level != b'\x00':
        return {}
    return execute_plan(client, values, ROOT, os.path.abspath(args.record_dir),
                        real_time_factor=args.real_time_factor)


def execution_ok(execution):
    """Whether the execution (if any) ran to its end and the simulator exited cleanly."""
    return 'failed' not in execution and execution.get('sim_exit_code', 0) == 0


def main():
    """Run the demo; return the exit code."""
    parser = argparse.ArgumentParser(description='Plan the paper Path 1 through the node.')
    parser.add_argument('--record-dir', default='recordings', help='where the bag goes')
    parser.add_argument('--final-time', type=float, default=1.0, help='motion time tf, s')
    parser.add_argument('--no-sim', action='store_true',
                        help='plan only: do not execute the plan in the simulator')
    parser.add_argument('--real-time-factor', type=float, default=1.0,
                        help='simulated seconds per wall-clock second (below 1: more samples '
                             'on a loaded machine)')
    parser.add_argument('--timeout', type=float, default=120.0,
                        help='seconds to wait for the plan once the node is ready')
    parser.add_argument('--ready-timeout', type=float, default=1800.0,
                        help='seconds to wait for the node to load (or compile) its model')
    args = parser.parse_args()
    if not 0.0 < args.real_time_factor < float('inf'):
        parser.error(f'--real-time-factor must be finite and > 0, got {args.real_time_factor:g}')
    executable = os.path.join(os.path.dirname(sys.executable), 'cable-balance-planner')
    node_process = subprocess.Popen(
        [executable, '--ros-args', '--params-file', os.path.join(ROOT, 'config', 'robot.yaml'),
         '-p', f'record_dir:={os.path.abspath(args.record_dir)}'] + planner_arguments(args))
    rclpy.init()
    client = rclpy.create_node('cable_balance_planner_demo')
    status, values, execution = None, {}, {}
    try:
        publisher = client.create_publisher(MultiDOFJointTrajectory, f'{NODE}/plan_request',
                                            10)
        if not wait_until_ready(client, node_process, args.ready_timeout):
            raise RuntimeError('the planner node ended or did not get ready within '
                               f'{args.ready_timeout:g} s (its log is above)')
        status, values = wait_for_status(client, publisher,
                                         plan_request(START, GOAL, args.final_time),
                                         args.timeout)
        print_table(status, values)
        execution = execute(client, status, values, args)
    except (RuntimeError, TimeoutError) as error:
        print(f'demo_path1.py: error: {error}', file=sys.stderr)
    finally:
        client.destroy_node()
        rclpy.try_shutdown()
        node_process.send_signal(signal.SIGINT)
        code = node_process.wait(timeout=30)
    print(f'\nrecording: {values.get("recording", "none")} (node exit code {code})')
    if 'recording' in values:
        print(f'replay it:  cable-balance-replay --replan {values["recording"]}')
    ok = status is not None and status.level == b'\x00' and code == 0
    return 0 if ok and execution_ok(execution) else 1


if __name__ == '__main__':
    sys.exit(main())
