"""Flying a scenario from the operator's side.

`swarm launch` (one agent process per agent, or per K), its processes and their process groups,
the outputs of a run, and the what-if re-flight of one agent of a recording.

Operator side: it starts agents (`python -m agents`) and drives them through `swarm.Fleet`, as
any operator would; the library under it never does.
"""
