"""Every option type of the solver (`Options`, `ALOptions`, `BoxQPOptions`), each checked once,
when it is made."""

from __future__ import annotations

import dataclasses

import numpy as np

_TASSA_ALPHAS = tuple(float(a) for a in 10.0 ** np.linspace(0.0, -3.0, 11))


@dataclasses.dataclass(frozen=True)
class BoxQPOptions:
    """Numbers of the projected-Newton QP (iLQG.m's boxQP defaults, a lower iteration cap).

    Used by the backward pass with input bounds and m > 1 (`Options(qp=...)`).

    Attributes:
        max_iterations: Cap on Newton iterations per QP (a warm-started QP in a backward
            pass needs 1-3; iLQG.m allows 100).
        min_grad: Stop when the norm of the free gradient is below this.
        min_relative_improvement: Stop when an iteration improves the objective by less
            than this, relative to its magnitude.
        step_decrease: Armijo step sizes are ``step_decrease**j`` for
            ``j < line_search_steps``.
        line_search_steps: Number of Armijo step sizes tried.
        armijo: Minimum ratio of actual to predicted improvement.

    Raises:
        ValueError: `max_iterations` or `line_search_steps` below 1, or `step_decrease`
            outside (0, 1).
    """

    max_iterations: int = 20
    min_grad: float = 1e-8
    min_relative_improvement: float = 1e-8
    step_decrease: float = 0.6
    line_search_steps: int = 25
    armijo: float = 0.1

    def __post_init__(self):
        if self.max_iterations < 1 or self.line_search_steps < 1:
            raise ValueError("BoxQPOptions: max_iterations and line_search_steps must be >= 1")
        if not 0 < self.step_decrease < 1:
            raise ValueError(f"BoxQPOptions: step_decrease must be in (0, 1), got {self.step_decrease}")


@dataclasses.dataclass(frozen=True)
class ALOptions:
    """Options of the augmented Lagrangian (`Options(constraints=ALOptions(...))`).

    Used by problems with general constraints (`Problem(..., inequality=..., equality=...)`);
    hashable, nested in `Options`. The inner iLQR uses the rest of `Options`.

    Attributes:
        tol: Violation tolerance: stop when max(g, 0) and |h| are <= tol everywhere (and
            the inner iLQR converged). Default 1e-6 (ALTRO's).
        penalty_init: Initial penalty rho (1).
        penalty_growth: Factor of a penalty update (10).
        penalty_max: Cap on every penalty (1e8).
        multiplier_max: Cap on |lam| (1e8, as ALTRO).
        max_outer_iterations: Cap on multiplier updates (30).
        shrink: Adaptive schedule: a constraint's penalty grows only where its violation
            is above `tol` and did not fall below ``shrink`` times the previous one (0.25).
        schedule: ``"adaptive"`` (default, per constraint and stage) or ``"trajax"`` (one
            penalty for all, multiplied by `penalty_growth` after every outer iteration; see
            `ALOptions.trajax()`).
        inner_tol: ``None`` (default): every inner solve converges to the solver's own
            `Options.tol`. A float (experimental): the tolerance of the first inner solve;
            each later one gets the previous violation divided by `inner_tol_decrease`,
            clipped to [`Options.tol`, `inner_tol`], and `Options.tol` once the violation
            is within `tol`. The loop ends only after an inner solve at `Options.tol`;
            stopped by `max_outer_iterations` before one, the status is MAX_ITERATIONS.
            Each inner solve then starts from the previous one's regularization mu.
            Measured (benchmarks/bench_constraints.py, ``inner_tol=1e-2``): 104 instead of
            197 inner iterations on the point mass (same cost to 8e-7), 449 instead of 969
            on the unicycle, which then ends in another local minimum (cost 2.05 against
            1.87). With ``inner_tol=1e-3``: 111 on the point mass, 583 on the unicycle
            (the same minimum, 1.873718 against 1.873717) and 28 instead of 37 on the
            acrobot, 1.3-1.8 times fewer, short of the 2 times that would make it the
            default.
        inner_tol_decrease: The factor between the violation and the next inner
            tolerance (10; ``inner_tol_rule="violation"`` only).
        inner_tol_rule: How a loose inner tolerance is chosen (with `inner_tol` set).
            ``"violation"`` (default): the rule above. ``"penalty"``: the first inner
            solve converges to `Options.tol` (a loose first solve sent the unicycle of
            benchmarks/bench_constraints.py to another minimum); each later one gets
            ``sum_j rho_j v_j^2`` over every constraint j and stage, with the new
            penalties rho and the violations v of the current iterate, clipped to
            [`Options.tol`, `inner_tol`]: an inner solve stops once its progress is below
            the cost that the penalties still charge for the infeasibility. See
            `ALOptions.lean()`.
        hessian: The curvature of the penalty terms in the inner solves. ``"full"``
            (default): their exact Hessian, including the constraints' second derivatives
            times the multiplier estimates ``max(0, lam + rho g)`` and ``lam + rho h``,
            which is indefinite where a constraint is concave (an obstacle's
            ``r^2 - |p - c|^2``). ``"gauss-newton"``: the constraints' second derivatives
            are dropped (ALTRO's expansion), so each penalty term adds
            ``rho J^T J`` on its active rows, positive semidefinite. Values, gradients
            and so the optimum are the same; only the inner solver's model changes. It
            changes nothing where every constraint is affine in (x, u). Measured
            (benchmarks/bench_constraints.py): 82 instead of 197 inner iterations on
            the point mass, 777 instead of 969 on the unicycle, 37 as before on the
            acrobot (whose constraints are affine).

    Raises:
        ValueError: An unknown `schedule`, `max_outer_iterations` < 1, `penalty_init` <= 0,
            `penalty_growth` < 1, `penalty_max` < `penalty_init`, `shrink` outside (0, 1] or
            `tol` <= 0, `inner_tol` <= 0, `inner_tol_decrease` < 1, an unknown
            `inner_tol_rule` or an unknown `hessian`.
    """

    tol: float = 1e-6
    penalty_init: float = 1.0
    penalty_growth: float = 10.0
    penalty_max: float = 1e8
    multiplier_max: float = 1e8
    max_outer_iterations: int = 30
    shrink: float = 0.25
    schedule: str = "adaptive"
    inner_tol: float | None = None
    inner_tol_decrease: float = 10.0
    inner_tol_rule: str = "violation"
    hessian: str = "full"

    def __post_init__(self):
        if self.hessian not in ("full", "gauss-newton"):
            raise ValueError(f"hessian must be 'full' or 'gauss-newton', got {self.hessian!r}")
        if self.inner_tol_rule not in ("violation", "penalty"):
            raise ValueError(f"inner_tol_rule must be 'violation' or 'penalty', got {self.inner_tol_rule!r}")
        if self.inner_tol is not None and not self.inner_tol > 0:
            raise ValueError(f"inner_tol must be None or > 0, got {self.inner_tol}")
        if not self.inner_tol_decrease >= 1:
            raise ValueError(f"inner_tol_decrease must be >= 1, got {self.inner_tol_decrease}")
        if self.schedule not in ("adaptive", "trajax"):
            raise ValueError(f"schedule must be 'adaptive' or 'trajax', got {self.schedule!r}")
        if self.max_outer_iterations < 1:
            raise ValueError(f"max_outer_iterations must be >= 1, got {self.max_outer_iterations}")
        if not self.penalty_init > 0 or not self.penalty_growth >= 1 or not self.penalty_max >= self.penalty_init:
            raise ValueError("need penalty_init > 0, penalty_growth >= 1 and penalty_max >= penalty_init")
        if not 0 < self.shrink <= 1:
            raise ValueError(f"shrink must be in (0, 1], got {self.shrink}")
        if not self.tol > 0:
            raise ValueError(f"tol must be > 0, got {self.tol}")

    def replace(self, **changes) -> "ALOptions":
        """A copy with some fields changed.

        Args:
            **changes: Field names and their new values.

        Returns:
            A new `ALOptions`, checked like a fresh one.

        Raises:
            TypeError: An unknown field name.
            ValueError: An invalid value (see the class).
        """
        return dataclasses.replace(self, **changes)

    @classmethod
    def trajax(cls, **changes) -> "ALOptions":
        """trajax's `constrained_ilqr` schedule, for comparison.

        One penalty from 1, x10 after every outer iteration unconditionally, at most 5 outer
        iterations (with our tolerance).

        Args:
            **changes: Fields to change from that preset.

        Returns:
            The `ALOptions` of that schedule.
        """
        return dataclasses.replace(cls(schedule="trajax", max_outer_iterations=5), **changes)

    @classmethod
    def lean(cls, **changes) -> "ALOptions":
        """Fewer inner iterations: loose inner solves by the ``"penalty"`` rule (up to
        ``inner_tol=1e-2``), a steeper penalty schedule (``penalty_growth=100``,
        ``shrink=0.1``) capped lower (``penalty_max=1e6``), and the Gauss-Newton curvature
        of the penalty terms (``hessian="gauss-newton"``); the same violation tolerance.

        Measured (benchmarks/bench_constraints.py, docs/constraints.md, inner
        ``Options(tol=1e-8)``): 34 instead of 197 inner iterations on the point mass
        (5.8x), 115 instead of 969 on the unicycle (8.4x, the same local minimum) and 19
        instead of 37 on the acrobot (1.9x; its constraints are affine, so only the
        schedule helps there), at violations of 1e-9 to 1e-7. The point mass may end at
        the mirror image of the default's path around its obstacle (the same cost).
        Warm MPC (15 steps of the point mass, multipliers and penalties carried): 413
        inner iterations against the default's 430, but 379 against 233 over the 14 warm
        steps. In float32 (``ALOptions.lean(tol=1e-4)``, ``Options(tol=1e-5)``, the point
        mass from rest) it converges in 29 inner iterations against the default's 143.

        Args:
            **changes: Fields to change from that preset.

        Returns:
            The `ALOptions` of that preset.
        """
        return dataclasses.replace(cls(inner_tol=1e-2, inner_tol_rule="penalty", penalty_growth=100.0, shrink=0.1,
                                       penalty_max=1e6, hessian="gauss-newton"), **changes)


@dataclasses.dataclass(frozen=True)
class InteriorPointOptions:
    """Options of the primal-dual interior point (`Options(constraints=InteriorPointOptions())`).

    An IPDDP-style iteration (`jilqr._interior_point`): slacks and duals for the
    inequalities and a primal-dual augmented Lagrangian for the equalities, all condensed into
    each stage of the one Riccati backward pass, so that every multiplier moves every
    iteration; a fraction-to-the-boundary filter line search; IPOPT's monotone barrier
    schedule. The iteration cap, the step sizes and Tassa's regularization are those of
    `Options`. Hashable, nested in `Options`.

    Attributes:
        tol: KKT tolerance (1e-8): the solve converges when IPOPT's scaled KKT error (dual
            residual, primal residual g + s and h, complementarity s y) is at most
            ``max(tol, 100 eps)`` (eps of the dtype: 1.2e-5 in float32).
        barrier_init: The first barrier weight mu (0.1, IPOPT's).
        kappa_eps: The barrier subproblem counts as solved when its KKT error is at most
            ``kappa_eps * mu`` (30; IPOPT's is 10). Measured (benchmarks/bench_constraints.py,
            iterations on its six problems, IPOPT 23, 234, 31, 24, 39, 17): 3 gives 22, 54, 33,
            30, 39, 35; 10 gives 22, 54, 13, 26, 14, 30; 30 gives 22, 58, 18, 26, 23, 24;
            100 gives 22, 62, 16, 28, 34 (at 4.5e-4 from the minimum), 22.
        kappa_mu: mu <- min(kappa_mu mu, mu^theta_mu) (0.2, IPOPT's).
        theta_mu: See `kappa_mu` (1.5, IPOPT's): superlinear decrease.
        tau_min: Fraction to the boundary: ``tau = max(tau_min, 1 - mu)`` (0.99).
        equality_penalty: The first rho of the equalities' primal-dual augmented Lagrangian
            (10); rho = equality_penalty * barrier_init / mu as mu falls, up to
            1 / sqrt(eps) (6.7e7 in float64). The fixed point is the exact KKT point for any
            rho; rho sets how far each multiplier step goes (the multipliers' error
            contracts by about 1 / (1 + rho sigma) per iteration).
        hessian: The stage Hessian. ``"auto"`` (default): ``"constraints"``, and once, near
            the solution (KKT error at most 1e-2), a full step took off less than half of the
            KKT error (the linear rate of the neglected costate terms), the dynamics' second
            derivatives too wherever that backward pass succeeds; without second derivatives
            (``Problem(derivatives="fd")``) ``"constraints"``.
            ``"constraints"``: the costs' Hessians, the
            slacks' ``G^T (y / s) G``, the equalities' ``rho C^T C`` and the constraints'
            second derivatives times their multipliers, without the dynamics' second
            derivatives; in an iteration where that backward pass fails (an indefinite stage
            near a concave obstacle) the Gauss-Newton terms alone are used for the rest of
            the barrier phase.
            ``"gauss-newton"``: always without the constraints' second derivatives.
            ``"exact"``: ``"constraints"`` plus the dynamics' second derivatives times the
            costates (as ``Options(hessian="exact")``), with the same fallback. Measured
            (benchmarks/bench_constraints.py, iterations on its six problems from their
            rollouts): ``"gauss-newton"`` 28, 101, 11, 26, 17, 30; ``"constraints"`` 22, 200
            (unconverged, at IPOPT's minimum to 6 decimals), 11, 26, 17, 24; ``"exact"`` 22,
            200 (constraint_violation), 11, 63, 17, 110, and each iteration costs the
            dynamics' Hessians; ``"auto"`` 22, 90, 11, 26, 17, 24, and
            benchmarks/fingerprint.py's unicycle around a disc 111 where ``"constraints"``
            is unconverged after 600.

    Raises:
        ValueError: A value out of range or an unknown `hessian`.
    """

    tol: float = 1e-8
    barrier_init: float = 0.1
    kappa_eps: float = 30.0
    kappa_mu: float = 0.2
    theta_mu: float = 1.5
    tau_min: float = 0.99
    equality_penalty: float = 10.0
    hessian: str = "auto"

    def __post_init__(self):
        if self.hessian not in ("gauss-newton", "constraints", "auto", "exact"):
            raise ValueError(f"hessian must be 'gauss-newton', 'constraints', 'auto' or 'exact', got {self.hessian!r}")
        if not self.tol > 0 or not self.barrier_init > 0 or not self.equality_penalty > 0:
            raise ValueError("InteriorPointOptions: tol, barrier_init and equality_penalty must be > 0")
        if not 0 < self.kappa_mu < 1 or not 1 < self.theta_mu < 2 or not 0 < self.tau_min < 1:
            raise ValueError("InteriorPointOptions: need 0 < kappa_mu < 1, 1 < theta_mu < 2, 0 < tau_min < 1")
        if not self.kappa_eps > 0:
            raise ValueError(f"kappa_eps must be > 0, got {self.kappa_eps}")

    def replace(self, **changes) -> "InteriorPointOptions":
        """A copy with some fields changed (checked like a fresh one).

        Args:
            **changes: Field names and their new values.

        Returns:
            A new `InteriorPointOptions`.
        """
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------- constraint values


@dataclasses.dataclass(frozen=True)
class Options:
    """Every number of the solver, as keyword fields.

    `Options` is hashable and passed to `jax.jit` as a static argument: two calls with
    equal options and the same shapes share one compilation; changing a field compiles
    once more for the new value. `Options()` is the plain algorithm of Tassa et al.;
    `Options.paper()` reproduces the paper's solves.

    Attributes:
        max_iterations: Cap on iLQR iterations (200 in the paper).
        tol: Absolute tolerance on the accepted cost decrease ``dcost`` (1e-4 in the paper).
            A rejected step whose model predicts less than the dtype's resolution of the
            cost, ``10 eps max(1, |J|)`` (1.2e-6 |J| in float32), is convergence whatever tol.
        mu_init: Initial state-space regularization mu of eq. 6 (0 in the paper).
        mu_min: Smallest nonzero mu of the schedule of eq. 10, 11 (Tassa's 1e-6).
        mu_max: The solve stops with `Status.REGULARIZATION_LIMIT` above this mu (1e10).
        delta_0: Factor of the mu schedule of eq. 10, 11 (1.6).
        alphas: Step sizes of the line search of eq. 8, largest first
            (Tassa's ``10**linspace(0, -3, 11)``).
        z_min: Minimum ratio of actual to expected reduction (eq. 9) to accept a step.
        accept_tol: The paper's relaxed acceptance: also accept a step when
            ``|dcost| < accept_tol``. ``None`` (default) turns it off; the paper uses 1e-3.
        line_search: ``"parallel"`` evaluates every alpha at once with `vmap`;
            ``"staged"`` tries alpha = 1 first and runs the parallel search over the
            remaining alphas only when the full step is rejected. Both accept the same alpha
            (and gave bit-identical solves in float64; in float32 the acrobot's cold solve
            took 55 iterations with the parallel search and 56 with the staged one). Under
            `vmap`, with `batch_decisions`, the staged search is the faster (its fallback
            runs only for the members that need it: 336 against 249 member-iterations/s on
            64 cold acrobot solves, and 3.67 against 4.64 ms per iteration unbatched;
            benchmarks/RESULTS.md). ``"sequential"`` tries the alphas one by one, largest
            first, stopping at the first acceptable one (the same alpha again): the fewest
            rollouts, for CPUs and expensive dynamics whose steps are often shortened (the
            Panda reach of benchmarks/bench_robots.py); under reverse-mode autodiff through
            the iterations (`UnrolledAdjoint`) it is the staged search. The default stays
            ``"parallel"`` so that single solves keep their results; `jilqr.mpc.MPCOptions`
            and `jilqr.sweep` use the staged search. The interior point runs its staged
            search for ``"parallel"`` and ``"staged"``; with ``"sequential"`` it traces its
            trial step once, which compiles faster (the 7-DoF arm with joint ranges, an
            obstacle and bounds: first call 13 s against 47 s, the same iterations).
        hessian: ``"gauss-newton"`` (default: second derivatives of the dynamics dropped,
            as in the paper, trajax and Crocoddyl) or ``"exact"`` (DDP: adds V'_x . f_zz to
            Q_xx, Q_uu and Q_ux, computed as the Hessian in z of the scalar V'_x^T f(x, u)).
        qp: `BoxQPOptions` of the projected-Newton box QP used with input bounds and m > 1.
        backward_pass: ``"sequential"`` (default: one `lax.scan` over the horizon, the
            faster one on CPU at every N measured, benchmarks/RESULTS.md) or ``"parallel"``
            (an associative scan over conditional value functions, depth O(log N), meant
            for GPUs). The parallel pass equals the sequential one at mu = 0 and is used
            only while mu == 0; iterations with mu > 0 run the sequential pass (the
            regularized value update has no parallel form, `jilqr._parallel_riccati`). It
            needs l_uu positive definite and does not support input bounds or
            ``hessian="exact"`` (NotImplementedError).
        constraints: How problems with general constraints (`Problem(..., inequality=...,
            equality=...)`) are solved: `InteriorPointOptions` (default: the primal-dual
            interior point, whose multipliers move every iteration) or `ALOptions` (the
            augmented Lagrangian around iLQR: for ``backward_pass="parallel"``, and for its
            schedules' presets). docs/constraints.md compares both with IPOPT.
        batch_decisions: Under `jax.vmap`, take the loop's decisions once per batch
            (default True, `jilqr._batching`): a member that has converged pays for no
            further iteration of the others, the lazy derivatives and the staged line
            search's fallback run only for the members that need them, and nothing runs when
            none does. The results equal the single runs bit for bit either way. False gives
            plain `vmap` semantics (`lax.cond` becomes `select`: every member runs both
            branches, and every iteration until the slowest member converges), kept for
            comparison.
        shooting: ``"single"`` (default: every iterate is a rollout of its inputs from
            ``X[0]``) or ``"multiple"``: the iterates of `jilqr.solve_from` keep the gaps
            ``difference(X[i+1], f(X[i], U[i]))`` of the given (X, U), which the backward
            pass takes as affine terms and each accepted step closes by (1 - alpha), as in
            Crocoddyl's FDDP; a full step (alpha = 1) makes the iterate a rollout, and from
            then on the solve is single shooting. So a state trajectory (a planner's, an
            interpolation, a shifted MPC plan) can be the warm start. Only a gap-free
            iterate converges; `Solution.gap` reports the largest gap. `jilqr.solve`
            starts from a rollout and is the same either way.

    Raises:
        ValueError: `max_iterations` < 1, `alphas` empty, not positive or not sorted from
            largest to smallest, an unknown `line_search`, `hessian`, `backward_pass` or
            `shooting`, or `delta_0` <= 1.
        NotImplementedError: ``backward_pass="parallel"`` with ``hessian="exact"``.
        TypeError: `qp` is not a `BoxQPOptions` or `constraints` not an `ALOptions` or
            `InteriorPointOptions`.
    """

    max_iterations: int = 200
    tol: float = 1e-4
    mu_init: float = 0.0
    mu_min: float = 1e-6
    mu_max: float = 1e10
    delta_0: float = 1.6
    alphas: tuple = _TASSA_ALPHAS
    z_min: float = 0.0
    accept_tol: float | None = None
    line_search: str = "parallel"
    hessian: str = "gauss-newton"
    qp: BoxQPOptions = BoxQPOptions()
    backward_pass: str = "sequential"
    constraints: ALOptions | InteriorPointOptions = InteriorPointOptions()
    batch_decisions: bool = True
    shooting: str = "single"

    def __post_init__(self):
        object.__setattr__(self, "alphas", tuple(float(a) for a in self.alphas))
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")
        if not self.alphas or any(a <= 0 for a in self.alphas):
            raise ValueError(f"alphas must be a non-empty set of positive numbers, got {self.alphas}")
        if list(self.alphas) != sorted(self.alphas, reverse=True):
            raise ValueError("alphas must be sorted from largest to smallest")
        if self.line_search not in ("parallel", "staged", "sequential"):
            raise ValueError(f"line_search must be 'parallel', 'staged' or 'sequential', got {self.line_search!r}")
        if self.hessian not in ("gauss-newton", "exact"):
            raise ValueError(f"hessian must be 'gauss-newton' or 'exact', got {self.hessian!r}")
        if self.backward_pass not in ("sequential", "parallel"):
            raise ValueError(f"backward_pass must be 'sequential' or 'parallel', got {self.backward_pass!r}")
        if self.shooting not in ("single", "multiple"):
            raise ValueError(f"shooting must be 'single' or 'multiple', got {self.shooting!r}")
        if self.backward_pass == "parallel" and self.hessian == "exact":
            raise NotImplementedError("backward_pass='parallel' does not support hessian='exact' (the exact "
                                      "term depends on V'_x inside the recursion); use backward_pass='sequential'")
        if not isinstance(self.qp, BoxQPOptions):
            raise TypeError(f"qp must be a jilqr.BoxQPOptions, got {type(self.qp).__name__}")
        if not isinstance(self.constraints, (ALOptions, InteriorPointOptions)):
            raise TypeError(f"constraints must be a jilqr.ALOptions or jilqr.InteriorPointOptions, got "
                            f"{type(self.constraints).__name__}")
        if self.delta_0 <= 1:
            raise ValueError(f"delta_0 must be > 1, got {self.delta_0}")

    def replace(self, **changes) -> "Options":
        """A copy with some fields changed, e.g. ``options.replace(tol=1e-8)``.

        Args:
            **changes: Field names and their new values.

        Returns:
            A new `Options`, checked like a fresh one.

        Raises:
            TypeError: An unknown field name.
            ValueError: An invalid value (see the class).
        """
        return dataclasses.replace(self, **changes)

    @classmethod
    def paper(cls, **changes) -> "Options":
        """The paper's settings: mu_init 0, tol 1e-4, relaxed acceptance 1e-3, 200 iterations.

        Args:
            **changes: Fields to change from the preset, e.g. ``line_search="staged"``
                (what `jilqr.mpc.MPCOptions` uses).

        Returns:
            The `Options` of the paper's solves.
        """
        base = cls(max_iterations=200, tol=1e-4, mu_init=0.0, accept_tol=1e-3)
        return dataclasses.replace(base, **changes)
