"""
The coarse direct method: a trapezoidal transcription of the same problem, solved by IPOPT.

It gives the planner a globalising guess, proves a request infeasible when the limits
cannot be kept, and brackets the fastest feasible final time.

May import: ``core.model``, ``core.indirect.guess`` and the core's leaf modules. Never
``core.planning``.
"""
