<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cable_balance_planner</name>
  <version>0.1.0</version>
  <description>
    Optimal point-to-point trajectory planning and optimal counterweight balancing of spatial
    suspended cable robots by the indirect method (Pontryagin minimum principle, two-point
    boundary value problem solved with scipy.integrate.solve_bvp), after Vezvari and Nikoobin
    (2017). Publishes pulley torque and cable tension trajectories and counterweights, and
    records requests and results as MCAP.
  </description>
  <maintainer email="cable-balance-planner@example.com">cable_balance_planner developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <!-- no RMW pinned: the ROS installation's default (or RMW_IMPLEMENTATION) serves -->
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>casadi-pip</exec_depend>
  <!-- mcap (MCAP recording, parameter record) has no rosdep key: install it from PyPI
       (pip install mcap); with record:=false the node runs without it -->
  <!-- mujoco (the simulator, cable_balance_planner.sim and sim_node; extra 'sim', also in
       'test') has no confirmed rosdep key: it is installed from PyPI by setup.py -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <!-- the figures (extra 'plot'); test_plots.py skips its drawing tests without it -->
  <test_depend>python3-matplotlib</test_depend>
  <!-- pymcap-cli (the `doctor` check of a recorded bag) has no rosdep key: it comes from
       PyPI with setup.py's extra 'test'; the test skips without it -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
