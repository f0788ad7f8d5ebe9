r"""
Memory of the node under requests with huge frame_ids (issue 23: bounded echo).

Run from the repository root (the installed node; DDS on loopback)::

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=154 \\
        .venv/bin/python benchmarks/bench_echo_memory.py [--requests 100] [--frame-size 1000000]
        [--record]

Starts the planner node, sends one valid request (so that everything is loaded), notes
its resident set size (VmRSS), sends `--requests` ``~/plan_request`` messages whose
``frame_id`` is `--frame-size` characters long (each answered ``bad request: ... frame_id
is N characters long``), waits for every status, and prints the RSS growth, the size of
the longest status message and the node's log growth. It fails (exit 1) if the RSS grew by
more than 50 MB (before the fix: 141 -> 570 MB for 100 requests of 1 MB, each status 4 MB).
"""

import argparse
import os
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), '..', 'test'))
from planner_client import NodeProcess, plan_request, PlannerClient  # noqa: E402, I100
from planner_client import rclpy_context  # noqa: E402

START, GOAL, TF = (0.5, -0.3, 1.1), (-0.1, 0.45, 0.3), 1.0
LIMIT_KB = 50 * 1024


def main():
    """Run the benchmark; return 1 if the RSS grew beyond LIMIT_KB."""
    parser = argparse.ArgumentParser(description='Node memory under huge frame_ids.')
    parser.add_argument('--requests', type=int, default=100)
    parser.add_argument('--frame-size', type=int, default=1_000_000)
    parser.add_argument('--record', action='store_true', help='with recording on')
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with tempfile.TemporaryDirectory() as folder:
        node = NodeProcess('-p', f'record:={str(args.record).lower()}', '-p',
                           f'record_dir:={folder}', '-p', 'compare:=false',
                           '-r', '__ns:=/echo_memory')
        try:
            with rclpy_context() as context:
                client = PlannerClient(context, node='/echo_memory/cable_balance_planner',
                                       name='cbp_echo_memory')
                try:
                    assert client.wait_ready() and node.wait_for_output('ready'), \
                        node.output()
                    assert client.send('plan_request',
                                       plan_request(START, GOAL, TF)).level == 'OK'
                    rss0, log0 = node.rss_kb(), len(node.output())
                    frame = 'x' * args.frame_size
                    longest = 0
                    for _ in range(args.requests):
                        reply = client.send('plan_request',
                                            plan_request(START, GOAL, TF, frame_id=frame))
                        assert reply.level == 'ERROR', reply.status.message
                        longest = max(longest, len(reply.status.message))
                    assert client.send('plan_request',
                                       plan_request(START, GOAL, TF)).level == 'OK'
                    rss1, log1 = node.rss_kb(), len(node.output())
                finally:
                    client.destroy()
        finally:
            node.stop()
    grown = rss1 - rss0
    print(f'{args.requests} requests with a {args.frame_size}-character frame_id: RSS '
          f'{rss0 / 1024:.1f} -> {rss1 / 1024:.1f} MB (+{grown / 1024:.1f} MB, limit '
          f'{LIMIT_KB / 1024:.0f} MB); longest status message {longest} characters; log '
          f'+{(log1 - log0) / 1024:.1f} kB; the node served a valid request after them')
    return 1 if grown > LIMIT_KB else 0


if __name__ == '__main__':
    sys.exit(main())
