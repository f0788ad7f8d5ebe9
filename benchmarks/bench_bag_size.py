"""
Size of the planner node's recording of N plans, and what it is made of.

Starts the installed ``cable-balance-planner`` (or ``--executable``) with ``record:=true``
into a temporary directory, sends N requests one at a time (the paper's Path 1, there and
back, balanced, 1 s at 100 Hz), stops the node with SIGINT and prints the size of the MCAP
file, split by record kind (messages, chunk overhead, metadata records: ``rosbag2`` and the
parameters), read back with ``mcap``'s stream reader.

DDS stays on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its
own (``--domain-id``, default 145) are set before rclpy is imported.

Usage: ``python benchmarks/bench_bag_size.py [--plans 300] [--domain-id 145]
[--executable PATH]``
"""

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
NODE = '/cable_balance_planner'


def record_plans(exe, plans, record_dir):
    """Run the node, send `plans` requests one at a time; return the MCAP file path."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Transform, Vector3
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

    log = tempfile.TemporaryFile(mode='w+')
    process = subprocess.Popen([exe, '--ros-args', '-p', 'record:=true', '-p',
                                f'record_dir:={record_dir}'],
                               stdout=log, stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('cbp_bag_size_bench', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    statuses = []
    node.create_subscription(DiagnosticArray, f'{NODE}/plan_status', statuses.append,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    pub = node.create_publisher(MultiDOFJointTrajectory, f'{NODE}/plan_request', 10)

    def spin_until(predicate, timeout=120.0):
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline or process.poll() is not None:
                log.seek(0)
                raise RuntimeError('planner node not answering:\n' + log.read())
            executor.spin_once(timeout_sec=0.01)

    def request(start, goal):
        msg = MultiDOFJointTrajectory(joint_names=['end_effector'])
        msg.header.frame_id = 'world'
        for xyz, t in ((start, 0), (goal, TF)):
            point = MultiDOFJointTrajectoryPoint()
            point.time_from_start.sec = int(t)
            point.transforms = [Transform(translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]))]
            msg.points.append(point)
        return msg

    try:
        spin_until(lambda: pub.get_subscription_count() > 0)
        for k in range(plans):
            pub.publish(request(*((START, GOAL) if k % 2 == 0 else (GOAL, START))))
            spin_until(lambda: len(statuses) > k)
            assert statuses[-1].status[0].level == b'\x00', statuses[-1].status[0].message
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        process.send_signal(signal.SIGINT)
        process.wait(60)
    (bag,) = os.listdir(record_dir)
    (name,) = [f for f in os.listdir(os.path.join(record_dir, bag)) if f.endswith('.mcap')]
    return os.path.join(record_dir, bag, name)


def breakdown(path):
    """Return bytes per record kind of an MCAP file (messages counted inside chunks)."""
    from mcap.records import Chunk, Message, Metadata
    from mcap.stream_reader import StreamReader

    sizes = {}
    with open(path, 'rb') as stream:
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Metadata):
                key = f'metadata {record.name}'
                size = len(record.name) + sum(len(k) + len(v) + 8
                                              for k, v in record.metadata.items())
            elif isinstance(record, Chunk):
                key, size = 'chunks', len(record.data)
            else:
                key, size = type(record).__name__, None
            if size is not None:
                sizes[key] = sizes.get(key, 0) + size
    with open(path, 'rb') as stream:
        sizes['message data'] = sum(len(r.data) for r in StreamReader(stream).records
                                    if isinstance(r, Message))
    return sizes


def main():
    """Record the plans and print the sizes."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0].strip())
    parser.add_argument('--plans', type=int, default=300)
    parser.add_argument('--domain-id', type=int, default=145)
    parser.add_argument('--executable', help='the node executable (default: the installed '
                        'cable-balance-planner)')
    args = parser.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    os.environ.pop('ROS_STATIC_PEERS', None)
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='cbp_bench_log_'))
    exe = args.executable or os.path.join(os.path.dirname(sys.executable),
                                          'cable-balance-planner')
    record_dir = tempfile.mkdtemp(prefix='cbp_bench_bag_')
    try:
        path = record_plans(exe, args.plans, record_dir)
        total = os.path.getsize(path)
        print(f'{args.plans} plans (Path 1 there and back, 1 s at 100 Hz): MCAP file '
              f'{total / 1e6:.2f} MB ({total} bytes)')
        for key, size in sorted(breakdown(path).items()):
            print(f'  {key:45s} {size / 1e6:8.3f} MB  {100 * size / total:5.1f} %')
    finally:
        shutil.rmtree(record_dir, ignore_errors=True)


if __name__ == '__main__':
    main()
