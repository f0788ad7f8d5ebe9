"""
Planning: the pipeline from a request to a verified plan, tasks of several moves, design.

Holds `config` (the parameters file), `planner` (`plan`, `fastest_time` and the stages they
run), `task` (`plan_task`: several moves with one set of counterweights) and `design`
(`design_counterweights` over a workload).

May import everything below it in the core (``core.model``, ``core.indirect``,
``core.direct``, the leaf modules). Never rclpy.
"""
