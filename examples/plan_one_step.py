"""One plan: the paper's h* for one agent among two neighbours and an obstacle, with `swarm.plan`.

`swarm.plan` is what every agent calls once per planning period tau: from its own position, its target,
the positions of its neighbours with their desired distances dd_ij, and the nearest points of the
obstacles it senses, it returns the step h* (shape (2,), metres, each component within +-h_max_m) that
minimises the paper's cost L_i(h). `swarm.cost` evaluates L_i at any h. No network, no agent process.

Run it:

    python examples/plan_one_step.py            # --seed N for another PSO stream
"""

from __future__ import annotations

import argparse
import sys

import swarm


def main(argv: list[str] | None = None) -> int:
    """Plan one step and print h*, where it leads, and the cost before and after."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1, help="PSO seed: the same seed gives the same h* bit for bit")
    args = ap.parse_args(argv)

    params = swarm.PlannerParams()  # Table 1 defaults: c = 0.8 m, h_max = 0.4 m, dd_ip = 0 (fly onto the target)
    scene = {
        "position_m": [0.0, 0.0],  # x_i, world frame (2-D: the planner works in the horizontal plane)
        "target_m": [2.0, 0.0],  # Pd
        "neighbours_m": [[1.0, 1.0], [-0.5, 1.2]],  # x_j of the agents heard within range_m
        "desired_m": [1.732, 1.732],  # dd_ij, one per neighbour
        "obstacles_m": [[0.8, -0.4]],  # x_obs_k: the nearest point of each sensed obstacle's surface
        "params": params,
    }
    h = swarm.plan(**scene, seed=args.seed)  # np.ndarray, shape (2,)
    before = swarm.cost([0.0, 0.0], **scene)  # L_i(0): staying where it is
    after = swarm.cost(h, **scene)  # L_i(h*): never more than L_i(0)

    x, y = scene["position_m"]
    print(f"h* = ({h[0]:+.4f}, {h[1]:+.4f}) m  (each component within +-{params.h_max_m:g} m)")
    print(f"next reference x_i + h* = ({x + h[0]:.4f}, {y + h[1]:.4f}) m")
    print(f"cost L_i(0)  = {before:.4f}")
    print(f"cost L_i(h*) = {after:.4f}  ({before - after:.4f} lower)")
    return 0 if after <= before else 1


if __name__ == "__main__":
    sys.exit(main())
