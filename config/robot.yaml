# cable_balance_planner configuration: a ROS 2 parameters file, read by the node
# (ros2 run cable_balance_planner planner_node --ros-args --params-file config/robot.yaml)
# and by the offline planner (cable-balance-plan --config config/robot.yaml).
# Defaults are the paper's Table 1 (Vezvari & Nikoobin 2017).
cable_balance_planner:
  ros__parameters:
    robot:
      side_length: 2.0        # a, m: side of the pulleys' equilateral triangle, eq. (1)
      anchor_height: 1.5      # h, m: height of the pulleys
      # anchors: [x1, y1, z1, x2, y2, z2, x3, y3, z3, ...]  # m, any n >= 3; replaces a, h
      mass: 3.0               # m, kg: end-effector mass
      pulley_radius: 0.03     # r, m
      pulley_inertia: 0.001   # j', kg m^2
      damping: 0.01           # c, N m s
      gravity: 9.81           # g, m/s^2
      counterweight_max: .inf # mc_max, kg: upper bound of each counterweight (0 <= mc <= mc_max)
      # Physical limits, kept along the whole motion (-.inf / .inf switch one off):
      min_tension: 0.0        # T_min, N: cables only pull
      max_tension: .inf       # T_max, N: the cables' rated load
      max_torque: .inf        # tau_max, N m: motor saturation, one value or one per pulley
      min_height: 0.0         # z_min, m: the floor
      max_speed: .inf         # v_max, m/s of cable: |L_dot_i| <= v_max, one value or one per cable
    solver:
      tol: 1.0e-4             # solve_bvp relative collocation residual
      bc_tol: 1.0e-8          # solve_bvp boundary residual
      max_nodes: 3000         # largest mesh
      initial_nodes: 31       # uniform initial mesh
      time_budget: 2.0        # s: a solve that has not converged by then gives up
      kkt_tol: 1.0e-6         # (N m)^2 s / kg: counterweight KKT check
      max_active_set_iterations: 8
    mode: balanced            # balanced: optimise the counterweights; fixed: use `counterweights`
    # counterweights: [0.0, 0.0, 0.0]  # kg, fixed mode; absent or empty: zeros (unbalanced)
    final_time: 1.0           # s: motion time of a goal_pose request
    start_position: [0.5, -0.3, 1.1]   # m: start of the first goal_pose plan (paper Path 1)
    frame_id: world
    sample_rate: 100.0        # Hz: sampling of the published trajectories
    record: true
    record_dir: recordings
    # Node only (the offline planner ignores these):
    reject_slack_plans: true  # a plan with a tension below robot.min_tension: ERROR, not published
    # ~/pulley_trajectory point fields; drop effort for a position/velocity-commanded
    # ros2_control joint_trajectory_controller (it rejects a message with effort filled)
    pulley_trajectory_fields: [positions, velocities, accelerations, effort]
    stamp_policy: plan_time   # plan_time: stamp = publication time; zero: stamp 0 = start on receipt
    compare: true             # also plan unbalanced for objective_unbalanced / reduction_percent
    queue_size: 10            # requests waiting while a plan is solved; more get an ERROR status
    max_final_time: 60.0      # s: a request with a longer tf gets an ERROR status at once
    max_samples: 100000       # points of one plan (tf x sample_rate + 1); more: ERROR at once
    max_moves: 100            # moves of one task request (points - 1); more: ERROR at once
    # Closed loop (node only): plan a goal_pose from the measured state, replan in motion.
    start_source: auto        # auto: measured once a joint state has arrived; measured; last_goal
    joint_states_topic: /joint_states  # sensor_msgs/JointState, joints pulley_1..n (start-up)
    state_timeout: 0.5        # s: an older measured state is refused (ERROR, nothing published)
    replan_margin: 0.1        # s: a goal during a motion starts from the plan's state this far ahead
