"""
The indirect method: Pontryagin's minimum principle as a two-point boundary value problem.

Holds `pmp` (the canonical system, eqs. 19-30), `bvp` (solver options and the
`scipy.integrate.solve_bvp` calls, the counterweights as unknown parameters), `guess`
(minimum-jerk and static-balancing guesses), `margins` (the limits' margins and the
augmented Hamiltonian), `limit_library` (their compiled functions), `barrier`, `limits`,
`law` and `pdas` (the control laws with tension, torque, floor and speed limits, with their
compiled C), `exact` (the exact constrained
law on a switching mesh) and `continuation` (barrier and homotopy continuations).

May import: ``core.model`` and the core's leaf modules. Never ``core.direct`` or
``core.planning``.
"""
