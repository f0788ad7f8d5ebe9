"""
How long DDS discovery takes on this machine: the basis of the replay's discovery wait.

Starts a listener process (one volatile subscription), waits until it runs, then starts a
publisher process N times and prints how long after creating its publisher the publisher
matched the listener's subscription (``get_subscription_count() > 0``). The replay waits
until the ROS graph has been unchanged for ``replay.DISCOVERY_SETTLE`` seconds: this
benchmark shows whether that covers the discovery latency of the machine.

DDS stays on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID of its
own (``--domain-id``, default 147) are set for both processes.

Usage: ``python benchmarks/bench_discovery.py [--runs 10] [--domain-id 147]``
"""

import argparse
import os
import statistics
import subprocess
import sys
import time

LISTENER = """
import rclpy, sys, time
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('bench_discovery_listener')
node.create_subscription(String, '/bench_discovery', lambda m: None, 10)
print('ready', flush=True)
time.sleep(float(sys.argv[1]))
"""
PUBLISHER = """
import rclpy, time
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('bench_discovery_publisher')
pub = node.create_publisher(String, '/bench_discovery', 10)
t0 = time.monotonic()
while pub.get_subscription_count() == 0 and time.monotonic() - t0 < 20.0:
    time.sleep(0.002)
print(time.monotonic() - t0 if pub.get_subscription_count() else 'none', flush=True)
"""


def main():
    """Run the benchmark; print one line per run and a summary."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=10)
    parser.add_argument('--domain-id', type=int, default=147)
    args = parser.parse_args()
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(args.domain_id))
    env.pop('ROS_STATIC_PEERS', None)
    listener = subprocess.Popen([sys.executable, '-c', LISTENER, str(30.0 * args.runs)],
                                env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert listener.stdout.readline().strip() == 'ready'
        time.sleep(1.0)
        times = []
        for k in range(args.runs):
            out = subprocess.run([sys.executable, '-c', PUBLISHER], env=env,
                                 capture_output=True, text=True, timeout=60).stdout.strip()
            if out == 'none':
                print(f'run {k + 1}: not matched within 20 s')
            else:
                times.append(float(out))
                print(f'run {k + 1}: matched after {times[-1]:.3f} s')
    finally:
        listener.kill()     # (rclpy's SIGTERM handler would not end its sleep)
        listener.wait(10)
    if times:
        print(f'{len(times)} of {args.runs} matched: median {statistics.median(times):.3f} s, '
              f'max {max(times):.3f} s')


if __name__ == '__main__':
    main()
