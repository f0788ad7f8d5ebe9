"""
Sample recordings for the recorder and replay tests: messages of the node's types (doc/node.md).

The messages are built here from `plan` results, independently of the node, the way
doc/node.md describes the node's interface (one status per request with key/values,
latched outputs with the same header stamp).
"""

from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped, Transform, Twist, Vector3
from nav_msgs.msg import Path
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, Header, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

NS = '/cable_balance_planner/'
START = [0.5, -0.3, 1.1]
GOALS = [[0.2, 0.3, 0.9], [0.6, 0.1, 1.0]]
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
VOLATILE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
INPUTS = {NS + 'goal_pose': PoseStamped, NS + 'plan_request': MultiDOFJointTrajectory}
OUTPUTS = {
    NS + 'pulley_trajectory': JointTrajectory,
    NS + 'cable_trajectory': JointTrajectory,
    NS + 'end_effector_trajectory': MultiDOFJointTrajectory,
    NS + 'end_effector_path': Path,
    NS + 'counterweights': Float64MultiArray,
    NS + 'plan_status': DiagnosticArray,
    NS + 'markers': MarkerArray,
}


def declare_topics(recorder):
    """Declare the node's topics on `recorder` with the node's QoS."""
    for topic, msg_type in INPUTS.items():
        recorder.add_topic(topic, msg_type, VOLATILE)
    for topic, msg_type in OUTPUTS.items():
        recorder.add_topic(topic, msg_type, LATCHED)


def stamp_of(time_ns):
    """Return the builtin_interfaces/Time of `time_ns`."""
    header = Header()
    header.stamp.sec, header.stamp.nanosec = divmod(int(time_ns), 1_000_000_000)
    return header.stamp


def _duration(seconds):
    sec = int(seconds // 1)
    return Duration(sec=sec, nanosec=int(round((seconds - sec) * 1e9)) % 1_000_000_000)


def goal_pose(goal, time_ns, frame='world'):
    """Return a ~/goal_pose request."""
    msg = PoseStamped()
    msg.header.stamp, msg.header.frame_id = stamp_of(time_ns), frame
    msg.pose.position = Point(x=float(goal[0]), y=float(goal[1]), z=float(goal[2]))
    msg.pose.orientation.w = 1.0
    return msg


def plan_request(start, goal, final_time, time_ns, frame='world'):
    """Return a ~/plan_request: points[0] start at 0 s, points[1] goal at tf."""
    msg = MultiDOFJointTrajectory()
    msg.header.stamp, msg.header.frame_id = stamp_of(time_ns), frame
    msg.joint_names = ['end_effector']
    for p, t in ((start, 0.0), (goal, final_time)):
        point = MultiDOFJointTrajectoryPoint()
        point.transforms = [Transform(translation=Vector3(x=float(p[0]), y=float(p[1]),
                                                          z=float(p[2])))]
        point.transforms[0].rotation.w = 1.0
        point.time_from_start = _duration(t)
        msg.points.append(point)
    return msg


def _joint_trajectory(prefix, t, q, q_dot, q_ddot, effort, header):
    msg = JointTrajectory(header=header)
    msg.joint_names = [f'{prefix}_{i + 1}' for i in range(q.shape[0])]
    for k in range(t.size):
        msg.points.append(JointTrajectoryPoint(
            positions=q[:, k].tolist(), velocities=q_dot[:, k].tolist(),
            accelerations=q_ddot[:, k].tolist(), effort=effort[:, k].tolist(),
            time_from_start=_duration(float(t[k]))))
    return msg


def status_message(result, request_id, time_ns, error=None):
    """Return the ~/plan_status DiagnosticArray of one request."""
    msg = DiagnosticArray()
    msg.header.stamp, msg.header.frame_id = stamp_of(time_ns), 'world'
    status = DiagnosticStatus(name='cable_balance_planner: plan', hardware_id='cdpr')
    values = {'request id': str(request_id)}
    if error is not None or result is None or not result.success:
        status.level = DiagnosticStatus.ERROR
        status.message = error if error is not None else result.message
        if result is not None:
            values['mode'] = result.mode
    else:
        status.level = DiagnosticStatus.OK
        status.message = 'planned'
        values.update({
            'mode': result.mode,
            'objective': repr(float(result.objective)),
            'objective_unbalanced': repr(float(result.objective_unbalanced)),
            'counterweights': '[' + ', '.join(repr(float(m))
                                              for m in result.counterweights) + ']',
            'min_tension': ', '.join(f'{v:.3f}' for v in result.min_tension),
            'solve_time_ms': f'{result.solve_time_ms:.1f}',
            'iterations': str(result.iterations),
            'max_residual': f'{result.max_residual:.3g}'})
    status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
    msg.status = [status]
    return msg


def plan_messages(result, time_ns, samples=11, frame='world'):
    """Return {topic: message} of every output of one successful plan (same stamp)."""
    tr = result.sample(samples)
    header = Header(stamp=stamp_of(time_ns), frame_id=frame)
    ee = MultiDOFJointTrajectory(header=header, joint_names=['end_effector'])
    path = Path(header=header)
    for k in range(tr.t.size):
        x, v, a = tr.X[:, k], tr.X_dot[:, k], tr.X_ddot[:, k]
        point = MultiDOFJointTrajectoryPoint(time_from_start=_duration(float(tr.t[k])))
        point.transforms = [Transform(translation=Vector3(x=x[0], y=x[1], z=x[2]))]
        point.transforms[0].rotation.w = 1.0
        point.velocities = [Twist(linear=Vector3(x=v[0], y=v[1], z=v[2]))]
        point.accelerations = [Twist(linear=Vector3(x=a[0], y=a[1], z=a[2]))]
        ee.points.append(point)
        pose = PoseStamped(header=header)
        pose.pose.position = Point(x=x[0], y=x[1], z=x[2])
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    mc = Float64MultiArray(data=[float(m) for m in result.counterweights])
    mc.layout.dim = [MultiArrayDimension(label='cable', size=len(mc.data), stride=1)]
    markers = MarkerArray()
    for i, m in enumerate(result.counterweights):
        marker = Marker(header=header, ns='counterweights', id=i, type=Marker.CUBE,
                        action=Marker.ADD, text=f'{m:.3f} kg')
        marker.scale.x = marker.scale.y = marker.scale.z = 0.05 + 0.02 * float(m)
        marker.color.a, marker.color.r = 1.0, 0.8
        markers.markers.append(marker)
    return {
        NS + 'pulley_trajectory': _joint_trajectory('pulley', tr.t, tr.beta, tr.beta_dot,
                                                    tr.beta_ddot, tr.tau, header),
        NS + 'cable_trajectory': _joint_trajectory('cable', tr.t, tr.L, tr.L_dot, tr.L_ddot,
                                                   tr.T, header),
        NS + 'end_effector_trajectory': ee,
        NS + 'end_effector_path': path,
        NS + 'counterweights': mc,
        NS + 'markers': markers,
    }


def record_plan(recorder, request_topic, request, result, request_id, time_ns, flush=True,
                error=None):
    """
    Record one request and the node's answer; return [(topic, message, time_ns)].

    Parameters
    ----------
    recorder : BagRecorder
        Where to write.
    request_topic : str
        ~/goal_pose or ~/plan_request (full name).
    request : object
        The request message.
    result : PlanResult or None
        The plan; None or a failure gives an ERROR status only.
    request_id : int
        The 'request id' of the status.
    time_ns : int
        Receive time of the request; the outputs follow 1 ms later.
    flush : bool
        Flush after the plan, as the node does.
    error : str, optional
        The ERROR status message of a rejected request.

    """
    written = [(request_topic, request, time_ns)]
    out_ns = time_ns + 1_000_000
    if result is not None and result.success:
        written += [(t, m, out_ns) for t, m in plan_messages(result, out_ns).items()]
    written.append((NS + 'plan_status', status_message(result, request_id, out_ns, error), out_ns))
    for topic, msg, t in written:
        recorder.write(topic, msg, t)
    if flush:
        recorder.flush()
    return written


def sample_plans():
    """Return two chained goal_pose plans and one fixed-mode plan_request plan."""
    from cable_balance_planner.core.planning.pipeline import plan

    first = plan(START, GOALS[0], 1.0)
    second = plan(GOALS[0], GOALS[1], 1.0)
    third = plan(GOALS[1], START, 1.5, mode='fixed', counterweights=[0.5, 0.5, 0.5])
    assert first.success and second.success and third.success
    return first, second, third


def write_recording(record_dir, plans, doctor=None):
    """
    Record three plans and one bad request as the node would; return (recorder, written).

    Parameters
    ----------
    record_dir : str
        Where the bag directory goes.
    plans : tuple of PlanResult
        From `sample_plans`.
    doctor : callable, optional
        Called with (topic, message) of every output before it is written, to alter it.

    """
    from cable_balance_planner.ros.recorder import BagRecorder

    recorder = BagRecorder(str(record_dir))
    declare_topics(recorder)
    if doctor is not None:
        write = recorder.write

        def doctored_write(topic, msg, time_ns):
            doctor(topic, msg)
            write(topic, msg, time_ns)
        recorder.write = doctored_write
    t = 1_700_000_000_000_000_000
    written = []
    written += record_plan(recorder, NS + 'goal_pose', goal_pose(GOALS[0], t), plans[0], 1, t)
    t += 300_000_000
    written += record_plan(recorder, NS + 'goal_pose', goal_pose(GOALS[1], t), plans[1], 2, t)
    t += 300_000_000
    written += record_plan(recorder, NS + 'plan_request',
                           plan_request(GOALS[1], START, 1.5, t), plans[2], 3, t)
    t += 300_000_000
    written += record_plan(recorder, NS + 'goal_pose', goal_pose([9.0, 9.0, 9.0], t), None,
                           4, t, error='goal is outside the workspace')
    recorder.close()
    return recorder, written


def write_mcap(path, entries):
    """
    Write an MCAP file in the recorder's conventions from a list of entries, in order.

    Each entry is ``('message', topic, msg, time_ns)`` (topics and QoS as the node's) or
    ``('metadata', name, {key: value})``: a Metadata record at that place in the file,
    after every message before it (the chunk is closed first).
    """
    from cable_balance_planner.ros.bag_format import LIBRARY, message_definition, PROFILE
    from cable_balance_planner.ros.bag_format import qos_profiles_yaml, qos_to_dict
    from cable_balance_planner.ros.bag_format import type_name
    from mcap.writer import Writer
    from rclpy.serialization import serialize_message

    with open(path, 'wb') as stream:
        writer = Writer(stream)
        writer.start(profile=PROFILE, library=LIBRARY)
        schemas, channels = {}, {}
        for topic, msg_type in {**INPUTS, **OUTPUTS}.items():
            name = type_name(msg_type)
            if name not in schemas:
                encoding, text = message_definition(name)
                schemas[name] = writer.register_schema(name, encoding, text.encode())
            qos = VOLATILE if topic in INPUTS else LATCHED
            channels[topic] = writer.register_channel(
                topic, 'cdr', schemas[name],
                {'offered_qos_profiles': qos_profiles_yaml([qos_to_dict(qos)])})
        for kind, *rest in entries:
            if kind == 'metadata':
                writer.flush()
                writer.add_metadata(rest[0], rest[1])
            else:
                topic, msg, time_ns = rest
                writer.add_message(channels[topic], time_ns, serialize_message(msg), time_ns)
        writer.finish()
    return str(path)
