"""cable-balance-replay: playback over DDS (timing, QoS, latching), --replan, bad input."""

import os
import subprocess
import sys
import time

from bag_samples import LATCHED, NS, sample_plans, stamp_of, VOLATILE, write_recording
from cable_balance_planner.ros import recorder as rec
from cable_balance_planner.ros import replan, replay
from cable_balance_planner.ros.bag_format import qos_to_dict
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
import pytest
from std_msgs.msg import Float64MultiArray

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REPLAY = [sys.executable, '-m', 'cable_balance_planner.ros.replay']


@pytest.fixture(scope='module')
def plans():
    return sample_plans()


# --- bad input -----------------------------------------------------------------------------

def test_missing_bag_is_one_line_exit_2():
    proc = subprocess.run(REPLAY + ['/no/such/bag'], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr == 'cable-balance-replay: error: no such bag: /no/such/bag\n'
    assert proc.stdout == ''


@pytest.mark.parametrize('make, message', [
    (lambda p: p.mkdir(), 'not a bag (no .mcap file)'),
    (lambda p: p.write_text('hello'), 'not an MCAP file'),
])
def test_not_a_bag_is_one_line_exit_2(tmp_path, capsys, make, message):
    path = tmp_path / 'thing'
    make(path)
    for argv in ([str(path)], ['--replan', str(path)], ['--rebuild-metadata', str(path)]):
        assert replay.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f'cable-balance-replay: error: {message}') and \
            err.count('\n') == 1


def test_bad_option_is_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        replay.main([str(tmp_path), '--rate', '0'])
    assert exit_info.value.code == 2
    assert 'must be > 0' in capsys.readouterr().err


# --- schedule ------------------------------------------------------------------------------

class _M:
    def __init__(self, t):
        self.log_time = t


def test_schedule_rate_and_start_offset():
    messages = [_M(t) for t in (10**9, 1.5e9, 3 * 10**9)]
    assert [o for o, _ in replay.schedule(messages)] == [0.0, 0.5, 2.0]
    assert [o for o, _ in replay.schedule(messages, rate=2.0)] == [0.0, 0.25, 1.0]
    got = replay.schedule(messages, start_offset=0.4)
    assert [m.log_time for _, m in got] == [1.5e9, 3 * 10**9]
    assert [round(o, 9) for o, _ in got] == [0.1, 1.6]
    assert replay.schedule([]) == []


def test_qos_round_trip():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    for qos in (LATCHED, VOLATILE):
        again = replay.qos_from_dict(qos_to_dict(qos))
        assert again == qos
    old_style = replay.qos_from_dict({'history': 1, 'depth': 1, 'reliability': 2,
                                      'durability': 1})
    assert old_style.reliability == ReliabilityPolicy.BEST_EFFORT
    assert old_style.durability == DurabilityPolicy.TRANSIENT_LOCAL


# --- replay over DDS -----------------------------------------------------------------------

def _status(text):
    msg = DiagnosticArray()
    msg.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name='plan', message=text)]
    return msg


def test_replay_over_dds_keeps_timing_qos_and_latching(tmp_path):
    """Recorded offsets, played at rate 2, arrive on time; a late subscriber gets the latch."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    recorder = rec.BagRecorder(str(tmp_path))
    recorder.add_topic(NS + 'goal_pose', PoseStamped, VOLATILE)
    recorder.add_topic(NS + 'plan_status', DiagnosticArray, LATCHED)
    recorder.add_topic(NS + 'counterweights', Float64MultiArray, LATCHED)
    t0 = 1_700_000_000_000_000_000
    recorded = [(0.0, 'pose'), (0.2, 'status'), (0.4, 'pose'), (0.8, 'pose'),
                (1.0, 'status')]
    for k, (offset, kind) in enumerate(recorded):
        t = t0 + int(offset * 1e9)
        if kind == 'pose':
            msg = PoseStamped()
            msg.header.stamp, msg.header.frame_id = stamp_of(t), f'pose {k}'
            recorder.write(NS + 'goal_pose', msg, t)
        else:
            recorder.write(NS + 'plan_status', _status(f'status {k}'), t)
        recorder.write(NS + 'counterweights', Float64MultiArray(data=[float(k)]), t)
    recorder.close()

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('replay_listener', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    arrivals, late, weights = [], [], []
    node.create_subscription(PoseStamped, NS + 'goal_pose',
                             lambda m: arrivals.append((time.monotonic(), m.header.frame_id)),
                             VOLATILE)
    node.create_subscription(DiagnosticArray, NS + 'plan_status',
                             lambda m: arrivals.append((time.monotonic(), m.status[0].message)),
                             LATCHED)
    node.create_subscription(Float64MultiArray, NS + 'counterweights', weights.append, LATCHED)
    proc = subprocess.Popen(REPLAY + [recorder.bag_path, '--rate', '2', '--delay', '0.3',
                                      '--wait-for-subscribers', '15', '--keep-alive', '20',
                                      '--topics', NS + 'goal_pose', 'plan_status'],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 30
        while len(arrivals) < len(recorded) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.005)
        assert [text for _, text in arrivals] == [f'{kind} {k}' for k, (_, kind) in
                                                  enumerate(recorded)]
        for (t, _), (offset, _) in zip(arrivals, recorded):
            assert abs((t - arrivals[0][0]) - offset / 2) < 0.1   # s, on a loaded 2-core box
        # a subscriber that joins after the replay has published still gets the latched status
        node.create_subscription(DiagnosticArray, NS + 'plan_status',
                                 lambda m: late.append(m.status[0].message), LATCHED)
        deadline = time.monotonic() + 10
        while not late and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert late == ['status 4']
        assert weights == []        # not in --topics
        assert proc.poll() is None  # still holding the latched messages
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=20)
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert b'Traceback' not in err


# --- replan --------------------------------------------------------------------------------

def test_replan_passes_on_a_fresh_recording(tmp_path, plans, capsys):
    recorder, _ = write_recording(tmp_path, plans)
    assert replay.main(['--replan', recorder.bag_path]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].split()[:3] == ['#', 'request', 'mode']
    assert [line.split()[1] for line in lines[1:5]] == [
        'goal_pose', 'goal_pose', 'plan_request', 'goal_pose']
    assert [line.split()[2] for line in lines[1:5]] == ['balanced', 'balanced', 'fixed', '-']
    assert all(line.rstrip().endswith('ok') for line in lines[1:4])
    assert lines[4].endswith('rejected by the node: not re-planned')
    assert lines[-1] == '4 requests: 3 ok, 0 differ; not compared: rejected 1'


def test_replan_fails_on_altered_counterweights(tmp_path, plans, capsys):
    def doctor(topic, msg):
        if topic == NS + 'counterweights' and msg.data[0] == plans[1].counterweights[0]:
            msg.data = [m + 0.05 for m in msg.data]

    recorder, _ = write_recording(tmp_path, plans, doctor)
    assert replay.main(['--replan', recorder.bag_path]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[2].endswith('DIFF: counterweights') and out[1].endswith('ok')
    assert out[-1] == '4 requests: 2 ok, 1 differ; not compared: rejected 1'


def test_replan_fails_on_altered_objective(tmp_path, plans, capsys):
    def doctor(topic, msg):
        if topic == NS + 'plan_status' and msg.status[0].values[0].value == '1':
            for kv in msg.status[0].values:
                if kv.key == 'objective':
                    kv.value = repr(float(kv.value) * 1.01)

    recorder, _ = write_recording(tmp_path, plans, doctor)
    assert replay.main(['--replan', recorder.bag_path]) == 1
    assert capsys.readouterr().out.splitlines()[1].endswith('DIFF: objective')


def test_recorded_result_reads_key_variants():
    status = DiagnosticStatus(level=DiagnosticStatus.OK, message='planned', values=[
        KeyValue(key='Request_ID', value='7'), KeyValue(key='mode', value='fixed'),
        KeyValue(key='objective', value='0.1234'),
        KeyValue(key='objective-unbalanced', value='1.5e-01'),
        KeyValue(key='counterweights', value='1.10, 2.42, 2.73 kg')])
    got = replan.recorded_result(status)
    assert got.ok and got.mode == 'fixed' and got.values['request_id'] == '7'
    assert got.objective == 0.1234 and got.objective_resolution == pytest.approx(5e-5)
    assert got.objective_unbalanced == 0.15
    assert got.counterweights == [1.1, 2.42, 2.73]
    assert got.counterweights_resolution == pytest.approx(5e-3)
    error = DiagnosticStatus(level=DiagnosticStatus.ERROR, message='outside')
    assert not replan.recorded_result(error).ok


def test_rebuild_metadata_command(tmp_path, plans, capsys):
    recorder, written = write_recording(tmp_path, plans)
    path = os.path.join(recorder.bag_path, 'metadata.yaml')
    with open(path) as stream:
        original = stream.read()
    os.unlink(path)
    assert replay.main(['--rebuild-metadata', recorder.bag_path]) == 0
    assert f'{len(written)} messages on 9 topics' in capsys.readouterr().out
    with open(path) as stream:
        assert stream.read() == original


# --- discovery before playing --------------------------------------------------------------

def _status_bag(tmp_path, count=4):
    """Record `count` statuses 50 ms apart, each followed by a counterweights message."""
    recorder = rec.BagRecorder(str(tmp_path))
    recorder.add_topic(NS + 'plan_status', DiagnosticArray, LATCHED)
    recorder.add_topic(NS + 'counterweights', Float64MultiArray, LATCHED)
    t0 = 1_700_000_000_000_000_000
    for k in range(count):
        t = t0 + k * 50_000_000
        recorder.write(NS + 'plan_status', _status(f'status {k}'), t)
        recorder.write(NS + 'counterweights', Float64MultiArray(data=[float(k)]), t)
    recorder.close()
    return recorder.bag_path


class _Listener:
    """A node that has just started: volatile subscriptions (nothing latched reaches it)."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('replay_listener', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.statuses, self.weights = [], []

    def subscribe(self, topic):
        if topic == 'plan_status':
            self.node.create_subscription(DiagnosticArray, NS + 'plan_status',
                                          lambda m: self.statuses.append(m.status[0].message),
                                          VOLATILE)
        else:
            self.node.create_subscription(Float64MultiArray, NS + 'counterweights',
                                          lambda m: self.weights.append(m.data[0]), VOLATILE)

    def spin_while(self, proc, until, timeout=60.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and (proc.poll() is None or not until()):
            self.executor.spin_once(timeout_sec=0.01)
            if proc.poll() is not None and not until():
                for _ in range(20):     # what is still in flight
                    self.executor.spin_once(timeout_sec=0.01)
                break

    def close(self):
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def test_default_replay_reaches_a_listener_that_has_just_started(tmp_path):
    bag = _status_bag(tmp_path)
    listener = _Listener()
    listener.subscribe('plan_status')
    try:
        proc = subprocess.Popen(REPLAY + [bag], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        listener.spin_while(proc, lambda: len(listener.statuses) == 4)
        out, err = proc.communicate(timeout=60)
    finally:
        listener.close()
    assert listener.statuses == [f'status {k}' for k in range(4)]
    assert proc.returncode == 0 and err == ''
    assert out == 'cable-balance-replay: published 8 messages on 2 topics\n'


def test_wait_for_subscribers_waits_only_for_the_topics_asked_for(tmp_path):
    """Without --topics, one subscribed topic is enough; with it, each asked one."""
    bag = _status_bag(tmp_path)
    listener = _Listener()
    listener.subscribe('plan_status')
    try:
        started = time.monotonic()
        proc = subprocess.Popen(REPLAY + [bag, '--wait-for-subscribers', '600'], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        listener.spin_while(proc, lambda: len(listener.statuses) == 4, timeout=120)
        proc.communicate(timeout=120)       # not 600 s: counterweights has no subscriber
        assert time.monotonic() - started < 120
        assert listener.statuses == [f'status {k}' for k in range(4)]
        listener.statuses.clear()
        proc = subprocess.Popen(REPLAY + [bag, '--wait-for-subscribers', '600', '--topics',
                                          'plan_status', 'counterweights'],
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        listener.spin_while(proc, lambda: False, timeout=3.0)
        assert proc.poll() is None and listener.statuses == []     # waits for counterweights
        listener.subscribe('counterweights')
        listener.spin_while(proc, lambda: len(listener.weights) == 4, timeout=120)
        out, err = proc.communicate(timeout=120)
    finally:
        listener.close()
    assert listener.weights == [0.0, 1.0, 2.0, 3.0]
    assert listener.statuses == [f'status {k}' for k in range(4)]
    assert proc.returncode == 0 and err == ''
