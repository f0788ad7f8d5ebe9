"""
The coarse direct method: a trapezoidal transcription of the same problem, solved by IPOPT.

It gives the planner a globalising guess, proves a request infeasible when the limits
cannot be kept, and brackets the fastest feasible final time. `transcription` states the
NLPs and caches their solvers, `request` holds one request's numbers, bounds and guesses,
`solution` the results, and `direct` the solves (`solve_coarse`, its multi-start in the
masses, `fastest_coarse_time`).

May import: ``core.model``, ``core.indirect.guess`` and the core's leaf modules. Never
``core.planning``.
"""
