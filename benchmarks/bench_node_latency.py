"""
End-to-end latency of the planner node, recording off and on: request -> trajectory, status.

Starts the installed ``cable-balance-planner`` twice, side by side in namespaces of their own,
with ``record:=false`` and with ``record:=true`` (into a temporary directory), both with the
default ``compare:=true`` (the unbalanced comparison is solved after the trajectories are
published, before plan_status), sends the paper's Path 1 (balanced, (0.5, -0.3, 1.1) ->
(-0.1, 0.45, 0.3) m in 1 s) one request at a time to each by turns (so that the load of a
shared machine hits both alike), and prints the median and 90th percentile of the latency to
``~/pulley_trajectory`` and to ``~/plan_status``, the node's own per-plan breakdown (solve,
comparison) and the bare in-process ``plan()`` time of the same request. Targets: median
status latency with recording on within 10 ms of recording off; trajectory latency
unchanged.

DDS stays on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its
own (``--domain-id``, default 142) are set before rclpy is imported.

Usage: ``python benchmarks/bench_node_latency.py [--requests 30] [--domain-id 142]
[--executable PATH]``
"""

import argparse
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
WARM_UP = 3
NODE = '/cable_balance_planner'


def percentile(values, q):
    """Return the q % point of `values` (q from 0 to 100), interpolated linearly."""
    ordered = sorted(values)
    k = (len(ordered) - 1) * q / 100.0
    low = int(k)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (k - low)


def bare_solve_ms(requests):
    """Return median wall times (ms) of plan() without and with the comparison."""
    from cable_balance_planner.core.planning.pipeline import plan

    out = {}
    for compare in (False, True):
        plan(START, GOAL, TF, compare=compare)
        times = []
        for _ in range(requests):
            t0 = time.perf_counter()
            result = plan(START, GOAL, TF, compare=compare)
            times.append((time.perf_counter() - t0) * 1e3)
            assert result.success, result.message
        out[compare] = (statistics.median(times), result.solve_time_ms)
    return out


class _Target:
    """One planner process (namespace of its own) and the bench's endpoints for it."""

    def __init__(self, node, exe, record, record_dir):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

        namespace = f'/bench_record_{"on" if record else "off"}'
        self.log = tempfile.TemporaryFile(mode='w+')
        self.process = subprocess.Popen(
            [exe, '--ros-args', '-p', f'record:={"true" if record else "false"}',
             '-p', f'record_dir:={record_dir}', '-r', f'__ns:={namespace}'],
            stdout=self.log, stderr=subprocess.STDOUT)
        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.arrivals = {'pulley': [], 'status': []}
        prefix = f'{namespace}{NODE}'
        node.create_subscription(
            JointTrajectory, f'{prefix}/pulley_trajectory',
            lambda m: self.arrivals['pulley'].append(time.perf_counter()), latched)
        node.create_subscription(
            DiagnosticArray, f'{prefix}/plan_status',
            lambda m: self.arrivals['status'].append((time.perf_counter(), m)), latched)
        self.pub = node.create_publisher(MultiDOFJointTrajectory, f'{prefix}/plan_request',
                                         10)

    def output(self):
        self.log.seek(0)
        return self.log.read()


def run_nodes(requests, exe=None):
    """
    Start a node with recording off and one with it on; send them requests by turns.

    Request k goes to one node, then (once answered) to the other, the order alternating,
    so that a change of the machine's load hits both alike. Return record -> list of rows
    (latencies and status values).
    """
    from geometry_msgs.msg import Transform, Vector3
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from trajectory_msgs.msg import MultiDOFJointTrajectory
    from trajectory_msgs.msg import MultiDOFJointTrajectoryPoint

    if exe is None:
        exe = os.path.join(os.path.dirname(sys.executable), 'cable-balance-planner')
        exe = exe if os.path.exists(exe) else shutil.which('cable-balance-planner')
    record_dir = tempfile.mkdtemp(prefix='cbp_bench_rec_')
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('cbp_latency_bench', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    targets = {record: _Target(node, exe, record, record_dir) for record in (False, True)}

    def spin_until(predicate, timeout=60.0):
        deadline = time.monotonic() + timeout
        while not predicate():
            for target in targets.values():
                if time.monotonic() > deadline or target.process.poll() is not None:
                    raise RuntimeError('planner node not answering:\n' + target.output())
            executor.spin_once(timeout_sec=0.005)

    msg = MultiDOFJointTrajectory(joint_names=['end_effector'])
    msg.header.frame_id = 'world'
    for xyz, t in ((START, 0), (GOAL, TF)):
        point = MultiDOFJointTrajectoryPoint()
        point.time_from_start.sec = int(t)
        point.transforms = [Transform(translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]))]
        msg.points.append(point)
    rows = {False: [], True: []}
    try:
        spin_until(lambda: all(t.pub.get_subscription_count() > 0
                               for t in targets.values()))
        for i in range(WARM_UP + requests):
            for record in ((False, True) if i % 2 == 0 else (True, False)):
                target = targets[record]
                arrivals = target.arrivals
                before = len(arrivals['status'])
                t0 = time.perf_counter()
                target.pub.publish(msg)
                spin_until(lambda: len(arrivals['status']) > before and
                           len(arrivals['pulley']) > before)
                t_status, status = arrivals['status'][-1]
                values = {kv.key: kv.value for kv in status.status[0].values}
                assert status.status[0].level == b'\x00', status.status[0].message
                if i >= WARM_UP:
                    rows[record].append({'pulley_ms': (arrivals['pulley'][-1] - t0) * 1e3,
                                         'status_ms': (t_status - t0) * 1e3,
                                         'solve_ms': float(values['solve_time_ms']),
                                         'compare_ms': float(values['compare_time_ms'])})
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for target in targets.values():
            target.process.send_signal(signal.SIGINT)
            target.process.wait(30)
        shutil.rmtree(record_dir, ignore_errors=True)
    return rows


def main():
    """Run the benchmark and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--requests', type=int, default=30, help='per node')
    parser.add_argument('--domain-id', type=int, default=142)
    parser.add_argument('--executable', help='the node executable to measure (default: the '
                        'installed cable-balance-planner)')
    args = parser.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    os.environ.pop('ROS_STATIC_PEERS', None)
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='cbp_bench_log_'))

    bare = bare_solve_ms(args.requests)
    print(f'Path 1 balanced, {args.requests} requests per node, by turns (after '
          f'{WARM_UP} warm-up each), '
          f'ROS_DOMAIN_ID={args.domain_id}, loopback only')
    print(f'bare plan() in-process, compare=False: median {bare[False][0]:6.1f} ms '
          f'(solver {bare[False][1]:.1f} ms)')
    print(f'bare plan() in-process, compare=True:  median {bare[True][0]:6.1f} ms')
    print()
    print(f'{"node":16s} {"pulley median":>14s} {"p90":>7s} {"status median":>14s} '
          f'{"p90":>7s} {"solve":>7s} {"compare":>8s}  (ms)')
    pooled = run_nodes(args.requests, args.executable)
    medians = {}
    for record, rows in pooled.items():
        col = {k: [r[k] for r in rows] for k in rows[0]}
        medians[record] = {k: statistics.median(v) for k, v in col.items()}
        print(f'{"record:=" + str(record).lower():16s} '
              f'{statistics.median(col["pulley_ms"]):14.1f} '
              f'{percentile(col["pulley_ms"], 90):7.1f} '
              f'{statistics.median(col["status_ms"]):14.1f} '
              f'{percentile(col["status_ms"], 90):7.1f} '
              f'{statistics.median(col["solve_ms"]):7.1f} '
              f'{statistics.median(col["compare_ms"]):8.1f}')
    print(f'\nrecording on - off, medians: status '
          f'{medians[True]["status_ms"] - medians[False]["status_ms"]:+.1f} ms (target <= 10), '
          f'pulley {medians[True]["pulley_ms"] - medians[False]["pulley_ms"]:+.1f} ms')
    print('\npulley: publish -> ~/pulley_trajectory received; status: -> ~/plan_status '
          "received;\nsolve: the node's balanced solve (solve_time_ms); compare: its "
          'unbalanced comparison (compare_time_ms)')


if __name__ == '__main__':
    main()
