"""
A task on ~/plan_request across DDS: the installed node as a process, a test node here.

A request of four waypoints is a task of three moves: one trajectory per output topic with
the moves back to back, passing through every waypoint at its time at rest, efforts equal
to the inverse dynamics (the independent NumPy model) of the published motion, one
counterweights message and one status with the totals and the per-move J.
"""

import json

from cable_balance_planner import plan_task
from cable_balance_planner.core.model.robot import paper_robot
import numpy as np
from numpy.testing import assert_allclose
import numpy_model as ref
from planner_client import check_installed_copy, NodeProcess, PlannerClient, rclpy_context
import pytest
from test_task_messages import STAMPS, task_request, WAYPOINTS


@pytest.fixture(scope='module')
def client():
    check_installed_copy()
    # a generous time budget per solve: a loaded machine must not turn a slow solve into a
    # failure
    process = NodeProcess('-p', 'record:=false', '-p', 'solver.time_budget:=20.0')
    with rclpy_context() as context:
        c = PlannerClient(context)
        assert c.wait_ready(), 'planner node not connected:\n' + process.output()
        yield c
        c.destroy()
    process.stop()


def seconds(point):
    return point.time_from_start.sec + point.time_from_start.nanosec * 1e-9


def test_four_waypoint_request_is_one_task(client):
    before = {name: len(messages) for name, messages in client.received.items()}
    reply = client.send('plan_request', task_request())
    assert reply.level == 'OK', reply.status.message
    client.spin_for(1.0)
    # one message per output topic and one status for the request
    for name, messages in client.received.items():
        assert len(messages) == before[name] + 1, name
    values = reply.values
    assert values['moves'] == '3' and values['mode'] == 'balanced'
    reference = plan_task(WAYPOINTS, np.diff(STAMPS), time_budget=20.0)
    assert float(values['objective']) == pytest.approx(reference.objective, rel=1e-9)
    per_move = [float(v) for v in json.loads(values['move_objective'])]
    assert per_move == pytest.approx([m.objective for m in reference.moves], rel=1e-9)
    assert float(values['objective_per_move_optimal']) <= float(values['objective']) \
        <= float(values['objective_unbalanced'])
    mc = np.array(reply.outputs['counterweights'].data)
    assert_allclose(mc, reference.counterweights, rtol=1e-9)
    assert_allclose([float(v) for v in json.loads(values['counterweights'])], mc, rtol=1e-15)

    ee = reply.outputs['end_effector_trajectory'].points
    pulley = reply.outputs['pulley_trajectory'].points
    t = np.array([seconds(p) for p in ee])
    assert len(pulley) == len(ee) == 301 and np.all(np.diff(t) > 0)
    assert t[0] == 0.0 and t[-1] == pytest.approx(STAMPS[-1], abs=1e-9)
    X = np.array([[p.transforms[0].translation.x, p.transforms[0].translation.y,
                   p.transforms[0].translation.z] for p in ee])
    V = np.array([[p.velocities[0].linear.x, p.velocities[0].linear.y,
                   p.velocities[0].linear.z] for p in ee])
    A = np.array([[p.accelerations[0].linear.x, p.accelerations[0].linear.y,
                   p.accelerations[0].linear.z] for p in ee])
    for stamp, waypoint in zip(STAMPS, WAYPOINTS):
        i = int(np.argmin(np.abs(t - stamp)))
        assert t[i] == pytest.approx(stamp, abs=1e-9)
        assert_allclose(X[i], waypoint, atol=1e-9)
        assert np.all(V[i] == 0.0) and list(pulley[i].velocities) == [0.0, 0.0, 0.0]
    # efforts: the inverse dynamics of the published motion, M_t A + N_t + G_t = -J^T tau
    robot = paper_robot()
    tau = np.array([p.effort for p in pulley])
    for k in range(len(t)):
        M_t, N_t, G_t, J = ref.matrices(X[k], V[k], mc, robot)
        expected = np.linalg.solve(J.T, -(M_t @ A[k] + N_t + G_t))
        assert_allclose(tau[k], expected, rtol=1e-6, atol=1e-6)
    # the end effector moves between the waypoints (not a trajectory at rest)
    assert np.max(np.linalg.norm(V, axis=1)) > 0.5
    cable = reply.outputs['cable_trajectory'].points
    assert len(cable) == 301


def test_bad_task_request_gets_error_and_node_keeps_serving(client):
    msg = task_request()
    msg.points[2].time_from_start = msg.points[1].time_from_start
    reply = client.send('plan_request', msg)
    assert reply.level == 'ERROR'
    assert 'points[2].time_from_start' in reply.status.message
    outside = task_request(points=WAYPOINTS[:2] + [(3.0, 0.0, 1.0)] + WAYPOINTS[3:])
    reply = client.send('plan_request', outside)
    assert reply.level == 'ERROR' and 'waypoints[2]' in reply.status.message
    assert client.send('plan_request', task_request()).level == 'OK'
