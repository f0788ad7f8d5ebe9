"""
Plan the paper's Path 1 through the running planner node, print the result, keep the bag.

The README's main job::

    .venv/bin/python scripts/demo_path1.py [--record-dir recordings] [--final-time 1.0]

Starts ``cable-balance-planner`` (the node) with ``config/robot.yaml``, waits until the
node says on ``~/ready`` that its model is loaded (on a first run it compiles the model:
one to a few minutes, as long as it takes while the node runs, at most
``--ready-timeout``), sends Path 1 of the paper (Table 2) as a ``~/plan_request``, waits
for its ``~/plan_status`` (at most ``--timeout`` s), prints the result table (objectives
unbalanced and balanced, reduction, counterweights, minimum tension) next to the paper's
Tables 3-4, stops the node with SIGINT (which finalizes the recording) and prints where the
bag is. DDS stays on loopback: the script sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``
and keeps a ``ROS_DOMAIN_ID`` that is set (else draws a random one) before anything starts
ROS 2.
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


def main():
    """Run the demo; return the exit code."""
    parser = argparse.ArgumentParser(description='Plan the paper Path 1 through the node.')
    parser.add_argument('--record-dir', default='recordings', help='where the bag goes')
    parser.add_argument('--final-time', type=float, default=1.0, help='motion time tf, s')
    parser.add_argument('--timeout', type=float, default=120.0,
                        help='seconds to wait for the plan once the node is ready')
    parser.add_argument('--ready-timeout', type=float, default=1800.0,
                        help='seconds to wait for the node to load (or compile) its model')
    args = parser.parse_args()
    executable = os.path.join(os.path.dirname(sys.executable), 'cable-balance-planner')
    node_process = subprocess.Popen(
        [executable, '--ros-args', '--params-file', os.path.join(ROOT, 'config', 'robot.yaml'),
         '-p', f'record_dir:={os.path.abspath(args.record_dir)}'])
    rclpy.init()
    client = rclpy.create_node('cable_balance_planner_demo')
    status, values = None, {}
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
    return 0 if status is not None and status.level == b'\x00' and code == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
