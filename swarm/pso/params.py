"""Planner parameters: Table 1 of Belkadi et al. (2017) plus the PSO's own settings.

A frozen, validated pydantic model, because the values come from scenario files and the command line
(docs/contract.md, "Scenarios" and "Command line") and a bad one must fail loudly where it is read,
not deep in a kernel. The kernels never see the model: ``as_array()`` packs the scalars, once, into
the float64 vector whose layout ``swarm.pso.kernels`` defines (``P_*`` constants).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, PositiveInt, PrivateAttr, model_validator

from swarm.pso import kernels as _k


def default_radius_m(n_agents: int) -> float:
    """The dd_ip (m) of a target command that gives none.

    0 for an agent alone (fly onto the point), else 1 m (the fleet forms around it, as in the paper's
    section 4.4). ``n_agents`` counts the agent itself.
    """
    return 0.0 if n_agents <= 1 else 1.0


class PlannerParams(BaseModel):
    """Settings of one agent's planner; fields named as the Table 1 keys (docs/contract.md, "PlannerParams").

    PSO settings: Clerc-Kennedy constriction (chi = 0.7298 with phi = 4.1, i.e. w = 0.7298 and
    c1 = c2 = chi * 2.05 = 1.49618), global-best topology, positions clipped to the box.

    Budget: ``n_particles`` x ``n_iters`` = 12 x 12 of PSO (156 evaluations) then ``n_polish`` = 100
    Nelder-Mead evaluations from the global best (about 260 evaluations in all, vs 2,040 for 40 x 50).
    Chosen with ``benchmarks/bench_planner.py --sweep --scenes 100`` (2-vCPU VM, warm kernel, dd_ip = 1):
    without polish, 20 x 20 missed pyswarms' quality in hover (median gap 1.3e-3 at q = 10, m = 0 vs
    1.4e-4 for pyswarms 40 x 50); with polish, 12 x 12 + 100 reached median gaps <= 3e-8 and p95 <= 4e-5
    in every cell (hover q = 2, m = 0: 98 % within 1 % of f*, pyswarms 65 %), at 8-44 us per kernel
    call; 10 x 10 + 80 was 20-80x worse in median gap for 10 % less time, and 16 x 16 + 100 barely better
    for 20-30 % more. Interleaved with the other solvers (cold caches), ``swarm.plan`` at q = 10, m = 5 ran
    in a median of 90-100 us, 100-124x faster than pyswarms 40 x 50 in the same run (before the cost was
    summed in vector lanes: since, about half that, docs/results.md).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    rho: float = Field(5.0, gt=0.0, allow_inf_nan=False, description="weight of the target term (eq. 6)")
    sigma: float = Field(0.4, gt=0.0, allow_inf_nan=False, description="barrier softness (eq. 3, 6)")
    c_m: float = Field(0.8, gt=0.0, allow_inf_nan=False, description="safety distance c [m]")
    d_obs_m: float = Field(3.0, gt=0.0, allow_inf_nan=False, description="obstacle detection range [m]")
    h_max_m: float = Field(0.4, gt=0.0, allow_inf_nan=False, description="bound of each component of h [m]")
    tau_s: float = Field(0.1, gt=0.0, allow_inf_nan=False, description="planning period tau [s]")
    dd_ij_m: float = Field(1.732, ge=0.0, allow_inf_nan=False, description="desired inter-agent distance [m]")
    dd_ip_m: float = Field(0.0, ge=0.0, allow_inf_nan=False, description="desired distance to target [m]")
    range_m: float = Field(3.0, gt=0.0, allow_inf_nan=False, description="neighbourhood range l [m] (eq. 2)")

    n_particles: PositiveInt = Field(12, le=10_000, description="PSO swarm size")
    n_iters: int = Field(12, ge=0, le=100_000, description="PSO iterations after the initial evaluation")
    n_polish: int = Field(100, ge=0, le=100_000, description="Nelder-Mead evaluations refining the PSO's best")
    inertia: FiniteFloat = Field(0.7298, gt=0.0, lt=1.0, description="inertia w (constriction chi)")
    c1: FiniteFloat = Field(1.49618, gt=0.0, description="cognitive coefficient")
    c2: FiniteFloat = Field(1.49618, gt=0.0, description="social coefficient")
    v_max_frac: FiniteFloat = Field(0.5, gt=0.0, le=1.0,
                                    description="velocity clamp per axis, as a fraction of the box width")
    warm_start: bool = Field(True, description="seed one particle with the previous h* (PsoPlanner)")
    guard: bool = Field(True, description="add the separation and obstacle guards to the paper's cost")
    guard_margin_m: float = Field(0.25, ge=0.0, allow_inf_nan=False,
                                  description="neighbour guard at c_m + this from a neighbour's position [m]")
    keep_apart: bool = Field(True, description="with the guard: the planned step never ends within c_m + "
                             "guard_margin_m of where a neighbour will be, nor closer once within (agents)")
    obstacle_guard_m: float = Field(0.45, ge=0.0, allow_inf_nan=False,
                                    description="obstacle guard: distance to an obstacle's surface point [m]")
    clear_m: float = Field(1.2, ge=0.0, allow_inf_nan=False,
                           description="towards a neighbour with another goal: the one-sided term acts below this [m]")
    pass_gain: float = Field(3.0, ge=0.0, allow_inf_nan=False,
                             description="passing-side preference per neighbour ahead with another goal; 0 = off")
    pass_range_m: float = Field(2.5, gt=0.0, allow_inf_nan=False,
                                description="neighbours ahead closer than this add the passing preference [m]")

    _array: np.ndarray = PrivateAttr()

    @model_validator(mode="after")
    def _check_constriction(self) -> PlannerParams:
        """Refuse coefficients for which the PSO diverges (Clerc and Kennedy 2002: c1 + c2 < 2 (1 + w))."""
        if self.c1 + self.c2 >= 2.0 * (1.0 + self.inertia):
            raise ValueError(
                f"c1 + c2 = {self.c1 + self.c2:g} must be below 2 (1 + inertia) = {2 * (1 + self.inertia):g}"
                " or the swarm diverges"
            )
        return self

    def model_post_init(self, context: object, /) -> None:
        """Pack the kernel vector once: the model is frozen, and ``plan`` reads it on every call."""
        self._array = self._pack()

    def model_copy(self, *, update: dict[str, object] | None = None, deep: bool = False) -> PlannerParams:
        """A copy; with `update` the result is validated and repacked (pydantic's copy would keep the old vector)."""
        if update:
            return type(self).model_validate({**self.model_dump(), **update})
        return super().model_copy(deep=deep)

    def as_array(self) -> np.ndarray:
        """The scalars packed for the kernels, layout ``swarm.pso.kernels.P_*``; shape (N_PARAMS,), read-only.

        Read from the private store directly: ``self._array`` goes through pydantic's ``__getattr__``, which
        cost more than the rest of a ``plan`` call's checks.
        """
        return self.__pydantic_private__["_array"]

    def _pack(self) -> np.ndarray:
        p = np.empty(_k.N_PARAMS)  # (N_PARAMS,) float64
        p[_k.P_RHO] = self.rho
        p[_k.P_SIGMA] = self.sigma
        p[_k.P_C] = self.c_m
        p[_k.P_D_OBS] = self.d_obs_m
        p[_k.P_H_MAX] = self.h_max_m
        p[_k.P_RANGE] = self.range_m
        p[_k.P_DD_IP] = self.dd_ip_m
        p[_k.P_INERTIA] = self.inertia
        p[_k.P_C1] = self.c1
        p[_k.P_C2] = self.c2
        p[_k.P_VMAX] = self.v_max_frac
        p[_k.P_GUARD] = self.c_m + self.guard_margin_m if self.guard else 0.0
        p[_k.P_GUARD_OBS] = self.obstacle_guard_m if self.guard else 0.0
        p[_k.P_PASS_GAIN] = self.pass_gain
        p[_k.P_PASS_RANGE] = self.pass_range_m
        p.flags.writeable = False
        return p
