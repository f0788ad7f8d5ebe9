# A workload for cable-balance-design (doc/tasks.md): one listed task and five seeded
# random moves in the paper robot's workspace.
tasks:
  - name: pick and place
    waypoints: [[0.5, -0.3, 1.1], [-0.1, 0.45, 0.3], [0.35, 0.05, 1.2]]   # m
    times: [1.0, 1.0, 1.0]      # s, one per move
    cycle: true                 # and back to the first waypoint
workload:
  region: hull
  margin: 0.15                  # m
  z: [0.3, 1.2]                 # m
  moves: 5
  final_time: [0.8, 1.5]        # s
  seed: 1
