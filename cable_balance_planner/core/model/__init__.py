"""
The robot and its model: parameters (Table 1, eq. 1), kinematics and dynamics (eqs. 2-18).

Holds `robot` (RobotParameters, anchors, workspace), `dynamics` (the model written once in
CasADi symbols), `codegen` (C generation and the compile cache), `robot_model` (the compiled
model functions) and `batch` (vectorised calls over mesh nodes).

May import: numpy, scipy, CasADi and the core's leaf modules (``core.result``,
``core.limit_check``, ``core.report``). Never the solvers or the planning above it.
"""
