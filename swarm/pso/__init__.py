"""Particle Swarm Optimisation planner (Belkadi et al. 2017, eq. 6-9): numba kernels and their Python face.

``kernels`` holds the pure @njit functions (arrays and scalars only) and the layout of the packed
parameter vector; ``planner`` holds the validated public calls ``plan``/``cost``, the agent's stateful
``PsoPlanner`` and the trigger rule ``should_plan``. This package imports neither eagerly:
``swarm.pso.params`` needs ``kernels`` for the layout while ``planner`` needs ``swarm.pso.params``, so importing
``planner`` here would make the import circular. Import ``swarm.pso.planner`` (or ``swarm``) instead.
"""
