"""Guided policy search via SCP (the paper's Algorithm 1).

    initialize θ (Xavier)
    while not converged:
        reference (x̄, ū): straight-line at the first iteration, then the last update
        linearize and discretize; trajectory update: one policy-penalized SCP step per trajectory
            (paper eq. 15 with J_trp = w_trp ‖u_k − π_θ(x̄_k)‖², eq. 16; ū instead of π at first)
        samples: S LQR-perturbed trajectories per trajectory through the linearized model (eq. 17)
        policy update: fit π_θ to the samples (eq. 18)
        validation: roll π_θ out through the nonlinear dynamics; stop when |ΔJ_val| < ε_J

Trajectory updates, LQR and sampling run per trajectory in the executor's workers; every random
draw is seeded by (seed, iteration, trajectory), so results do not depend on the executor or on
an interruption. After every iteration a checkpoint is written atomically; ``resume`` continues
from the last one and ends where an uninterrupted run would.

Modes: ``paper`` (as above) and ``optimal``: after the policy-penalized step every trajectory
takes ``optimal_steps`` plain PTR steps (a list: per iteration) with the trust-region weight
``optimal_w_tr``, and its samples are drawn around that final iterate, so the references, and the
policy trained around them, approach the optimum rather than the plateau where the paper's PTR
rule stops (docs/decisions). ``optimal_steps: auto`` ends a trajectory's steps once the last one
moved it by less than PTR's own stop measures (:func:`reference_settled`, decision record 0038).
``project_labels`` fits the samples' labels projected onto the input-only constraints, the inputs
the deployed policy can apply.

The default recipe (decision record 0036): under a scaled PTR, ``gps.start``, ``gps.mode`` and
``gps.on_policy`` left at ``auto`` start the references at the training states' straight-line
PTR solutions (not the straight-line guess), run the optimal mode and add 4 rollouts of the
deployed policy per trajectory; ``gps.on_policy_reach`` and ``gps.keep`` at ``auto`` fit those
rollouts only while the LQR teacher's correction stays within one input magnitude, and write the
policy of the iteration with the lowest validation J_sel (record 0039). With ``ptr.scaling:
none`` (the rocket files) every ``auto`` is the paper's Algorithm 1 above.

Free final time: every reference carries its t_f; the trajectory update's J_trp adds
w_trp (t_f − π_t(x_0))², with π_t the policy's time head (network.TimeHead), refitted after each
update on the updated (x_0, t_f); samples are drawn with the updated t_f held; rollouts use
t_f = π_t(x_0) clipped to [t_f_min, t_f_max].
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ..dynamics.discretize import Discretization
from ..dynamics.metrics import rollout_metrics
from ..errors import InputError, RunError
from ..formats.rundir import (
    DATASET_ARRAYS,
    RunDir,
    checksum_path,
    checksum_problem,
    datasets_definition,
    record_datasets,
    write_checksum,
)
from ..scp import trust_region
from ..scp.batch import solve_batch
from ..scp.initial import interpolation
from ..scp.linearization import linearize
from ..scp.scaling import Scaling, make_scaling
from ..scp.solver import GOOD_STATUS
from ..scp.subproblem import Penalty
from ..scp.workspace import ProblemRef, lagrangian_hessian, problem_discretizer, workspace_of
from ..spec.problem import EULER_COLUMNS, Problem, gps_mode, optimal_curvature, reference_problem
from ..spec.settings import AdaptiveTrustRegion, LastNode, PTRSettings
from ..util.atomic import atomic_npz, atomic_text, atomic_write
from ..util.files import read_npz
from .deploy import deployed_projection, final_times, rollout
from .lqr import held_last_input, linear_samples, lqr_gains, on_policy_labels, perturb_initial
from .network import (
    FitResult,
    Policy,
    TimeHead,
    Trainer,
    fit_time_head,
    problem_fit_plan,
    save_policy,
    torch_load,
    torch_save,
)
from .projection import InputProjection
from .projection_torch import polish_loss
from .selection import selection_objective
from .sensitivity import node_weights


@dataclass
class IterationLog:
    iteration: int
    n_trajectories: int
    n_failed: int
    n_samples: int
    train_loss: float
    val_cost: float
    dJ: float
    sigma_scale: float
    t_update: float
    t_train: float
    t_validate: float
    val_metrics: dict = field(default_factory=dict)
    selection: float = float("nan")  # J_sel of the validation rollouts (learning/selection.py)
    optimal_steps: float | None = None  # optimal mode: the mean plain PTR steps a trajectory took (None: paper)


def sigma_vectors(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """σ per state (state units) and σ of roll/pitch/yaw (radians) from ``gps.sigma``."""
    model = problem.model
    sig = problem.gps.sigma_map
    s = np.zeros(model.nx)
    for name, v in sig.items():
        if name in model.state_names:
            s[model.state_index(name)] = float(v)
    e = np.deg2rad([float(sig.get(n, 0.0)) for n in EULER_COLUMNS])
    return s, e


def lqr_weights(problem: Problem, scaling: Scaling | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Q, R, Q_f) of the samples' LTV-LQR, as given (``gps.lqr.weights: given``, or any
    problem with ``ptr.scaling: none``): Q = diag(q) with q = Q, the weights of ``Q_states``
    (by component or group) in their places and 0 on ``skip_states``; R = R I;
    Q_f = Q_f_factor diag(q_f), q_f = q with the weights of ``Q_f_states`` in their places (0 on
    ``skip_states`` too). ``weights: auto`` under a scaled PTR: :func:`derived_lqr_weights`
    (``scaling``: the problem's, computed when not given)."""
    cfg = problem.gps.lqr
    if cfg.weights == "auto" and problem.ptr.scaling != "none":
        return derived_lqr_weights(problem, scaling if scaling is not None else problem_scaling(problem))
    q = _state_weights(problem, np.full(problem.model.nx, cfg.Q), cfg.Q_states)
    q_f = _state_weights(problem, q.copy(), cfg.Q_f_states)
    return np.diag(q), np.eye(problem.model.nu) * cfg.R, np.diag(q_f) * cfg.Q_f_factor


def derived_lqr_weights(problem: Problem, scaling: Scaling) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The teacher's weights from the problem (``gps.lqr.weights: auto``, decision record 0034):

        Q = diag(f_j m_j / S_x,j²),   R = R diag(S_u⁻²),   Q_f = Q_f_factor diag(f_j m_f,j / S_x,j²)

    with S_x, S_u the magnitudes of ``ptr.scaling`` (gps_casadi.scp.scaling), f_j = 1 where the
    final conditions fix x_j(t_f) and 0 where it is free, m the multipliers Q with ``Q_states`` in
    their places and m_f those with ``Q_f_states`` in theirs (0 on ``skip_states``). A deviation of
    one magnitude then costs alike in every component, whatever its unit, and a state the problem
    leaves free at t_f (a lander's mass) is not held to its reference: the gains still see it
    through the dynamics, as the Riccati recursion carries the fixed components' weights back."""
    cfg = problem.gps.lqr
    fixed = ~np.isnan(problem.final_state_target())
    per_magnitude = np.where(fixed, 1.0 / scaling.x**2, 0.0)
    m = _state_weights(problem, np.full(problem.model.nx, cfg.Q), cfg.Q_states)
    m_f = _state_weights(problem, m.copy(), cfg.Q_f_states)
    R = np.diag(cfg.R / scaling.u**2)
    return np.diag(m * per_magnitude), R, np.diag(m_f * per_magnitude) * cfg.Q_f_factor


def problem_scaling(problem: Problem) -> Scaling:
    """The problem's ``ptr.scaling`` resolved (the identity for ``none``), as its subproblem has it."""
    disc, _ = problem_discretizer(problem)
    return make_scaling(problem, disc.sym, problem.ptr.scaling)


def policy_penalty(
    w_trp: float, X_ref: np.ndarray, U_policy: np.ndarray, t_policy: float | None, scaling: Scaling | None
) -> Penalty:
    """J_trp of the trajectory update (paper eq. 16): w_trp (‖u_k − π_θ(x̄_k)‖² + (t_f − π_t(x_0))²);
    with ``scaling`` (``gps.scaling: auto`` under a scaled PTR) in the units of PTR's trust
    region, σ_J w_trp (‖S_u⁻¹(u_k − π_θ(x̄_k))‖² + ((t_f − π_t(x_0)) / S_t)²), so that w_trp weighs
    the policy against the problem's cost alike on every vehicle. Raw, a quadrotor's w_trp = 1
    per (m/s²)² and per s² let the references' free t_f drift from 1.7 to 2.9 s in four
    iterations (issue 27)."""
    pen = Penalty.policy(w_trp, X_ref, U_policy, t_policy)
    if scaling is None:
        return pen
    _, pen.w_u = scaling.trust_weights(w_trp)
    if t_policy is not None:
        pen.w_t = scaling.time_weight(w_trp)
    return pen


def optimal_step_penalty(w_tr: float, X: np.ndarray, U: np.ndarray, t_f: float | None, scaling: Scaling | None):
    """The optimal mode's plain PTR steps: w_tr (‖x − x̄‖² + ‖u − ū‖² + (t_f − t̄_f)²), scaled as
    PTR's own trust region is (``scp/ptr.py``) with ``scaling``."""
    pen = Penalty.trust_region(w_tr, X, U, t_f, scaling=scaling)
    if scaling is not None and t_f is not None:
        pen.w_t = scaling.time_weight(w_tr)
    return pen


def _gps_scaling(problem: Problem, scaling: Scaling) -> Scaling | None:
    """The scaling of GPS's penalties: the subproblem's under ``gps.scaling: auto`` (None when it is
    the identity, so an unscaled problem runs the unscaled expressions bitwise), else None."""
    return None if problem.gps.scaling == "none" or scaling.identity else scaling


AUTO_ON_POLICY = 4  # gps.on_policy: auto under a scaled PTR (decision record 0036)


def start_mode(problem: Problem) -> str:
    """``gps.start`` resolved: ``auto`` is ``solutions`` under a scaled PTR and the paper's
    ``straight-line`` with ``ptr.scaling: none`` (the rocket files and their golden runs)."""
    start = problem.gps.start
    if start == "auto":
        return "straight-line" if problem.ptr.scaling == "none" else "solutions"
    return start


def on_policy_count(problem: Problem) -> int:
    """``gps.on_policy`` resolved: ``auto`` is :data:`AUTO_ON_POLICY` rollouts of the deployed
    policy per trajectory under a scaled PTR (at most gps.samples + 1, the starts there are), 0 (the paper's samples only) with ``ptr.scaling:
    none``. Why: the LQR samples lie around the references; the deployed policy drifts off them,
    and its own states, labelled by the references' LQR, are the states PTR's initial guesses
    are made of (DAgger)."""
    n = problem.gps.on_policy
    if n == "auto":  # (at most the samples' starts and the training state: _on_policy_states)
        return 0 if problem.ptr.scaling == "none" else min(AUTO_ON_POLICY, problem.gps.samples + 1)
    return int(n)


def updates_ptr(problem: Problem) -> PTRSettings:
    """The PTR settings of the updates' subproblem: ``ptr`` with :func:`optimal_curvature`, so that
    its layout has room for the Lagrangian's blocks when the optimal mode's steps carry them (the
    training set's and the evaluation's PTR keep ``ptr`` as it is); ``ptr`` itself when equal."""
    c = optimal_curvature(problem)
    return problem.ptr if c == problem.ptr.curvature else problem.ptr.with_overrides(curvature=c)


def guard_mode(problem: Problem) -> str:
    """``gps.optimal_guard`` resolved to ``on`` (the defect guard), ``merit`` or ``off``: ``auto`` is
    ``merit`` when the steps carry the Lagrangian's curvature (:func:`optimal_curvature`), else
    ``on`` under a scaled PTR and ``off`` with ``ptr.scaling: none`` (the rocket files' records).
    Why merit with the term: the steps are then SQP steps whose defect falls as they near the
    optimum; the defect guard's 1/factor² after every step above defect_tol cycled the rocket's
    weight 2e-2 → 3e-1 → 6e-2 and left them 1.5e-3 short after 20 steps, where the ratio test,
    accepting them all at optimal_w_tr, reached 6.7e-5 (decision record 0060)."""
    guard = problem.gps.optimal_guard
    if guard != "auto":
        return guard
    if optimal_curvature(problem) == "lagrangian":
        return "merit"
    return "off" if problem.ptr.scaling == "none" else "on"


def optimal_guard(problem: Problem) -> tuple[float, float, float] | None:
    """The defect guard's (defect_tol, w_tr_factor, w_tr) of ``ptr`` when :func:`guard_mode` is
    ``on``, else None."""
    if guard_mode(problem) != "on":
        return None
    opt = problem.ptr.optimal
    return (opt.defect_tol, opt.w_tr_factor, problem.ptr.w_tr)


def optimal_merit(problem: Problem) -> AdaptiveTrustRegion | None:
    """The merit guard's ratio-test rule when :func:`guard_mode` is ``merit``: ``ptr.adaptive``
    with its floor at ``gps.optimal_w_tr`` (the steps' own weight), else None."""
    if guard_mode(problem) != "merit":
        return None
    return replace(problem.ptr.adaptive, w_tr_min=problem.gps.optimal_w_tr)


def keep_mode(problem: Problem) -> str:
    """``gps.keep`` resolved: ``auto`` is ``best`` under a scaled PTR, the paper's ``last`` with
    ``ptr.scaling: none``. Why: an iteration's fit can undo the previous one (a cart-pole's
    validation J_sel rose tenfold at the second of two quick iterations, record 0039), and the
    imitation baseline it is compared with keeps its best checkpoint by the same rule."""
    keep = problem.gps.keep
    if keep == "auto":
        return "last" if problem.ptr.scaling == "none" else "best"
    return keep


def on_policy_reach(problem: Problem) -> str:
    """``gps.on_policy_reach`` resolved: ``auto`` is ``inputs`` under a scaled PTR, ``all`` with
    ``ptr.scaling: none``. Why: an on-policy label û_k + K_k (x_k^π − x̂_k) is the LQR's linear
    extrapolation; once the rollout has left the reference by more than the teacher can correct
    with the vehicle's inputs, the label is no teacher (record 0039)."""
    reach = problem.gps.on_policy_reach
    if reach == "auto":
        return "all" if problem.ptr.scaling == "none" else "inputs"
    return reach


def polish_steps(problem: Problem, iteration: int) -> int:
    """``gps.train.polish_steps`` resolved for the polish after GPS iteration ``iteration``
    (0-based): ``auto`` is 2 × that iteration's ``train.steps`` under a scaled PTR and none with
    ``ptr.scaling: none`` (the paper's Algorithm 1; the golden policy). Why: each iteration's fit
    stops after a fixed number of steps at ``lr_final``, so the kept network is one draw of the
    fit's noise (record 0028); a longer fit down to ``polish_lr_final`` lifted the quick suite's
    bar from 14 to 17 of 22 (vehicle, seed) pairs, losing none (record 0048)."""
    return problem.gps.train.polish_steps_at(iteration, problem.ptr.scaling != "none")


def within_reach(U_hat: np.ndarray, U_label: np.ndarray, S_u: np.ndarray) -> np.ndarray:
    """(N, n, K) mask of the on-policy nodes kept under ``on_policy_reach: inputs``, for the
    references' inputs U_hat (N, K, nu) and their rollouts' labels U_label (N, n, K, nu): node k
    of a rollout while every node up to k has max_i |u_label − û|_i / S_u,i ≤ 1, the LQR
    correction within one input magnitude; from the first node beyond, the rest of that rollout
    is dropped (its states are the consequence of the divergence)."""
    inside = np.all(np.abs(U_label - U_hat[:, None]) <= S_u, axis=-1)
    return np.cumprod(inside, axis=-1).astype(bool)


def initial_references(
    problem: Problem, data: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(X, U, T) of the first GPS iteration's references, one per training state of ``data``
    (datasets.npz); T the free final times (None for a fixed t_f).

    ``straight-line`` (the paper): the straight-line guess with t_f at its guess. ``solutions``
    (decision record 0036): the straight-line PTR solutions ``run`` already solved to build the
    training set. Why: the paper's first penalized step from straight-line is one SCP step from
    an infeasible guess, so GPS's first samples lie far from the optimum the imitation baseline
    trains on from the start (a free t_f fell to its bound on that step, record 0034); from the
    solutions, J_trp's first target ū is the optimum itself, the step stays there, and the time
    head is fitted to the optimal t_f."""
    X0 = data["train"]
    if start_mode(problem) == "solutions":
        T = np.array(data["train_ptr_T"], dtype=float) if problem.free_t_f is not None else None
        return np.array(data["train_ptr_X"]), np.array(data["train_ptr_U"]), T
    init = interpolation(problem, "straight-line")
    guesses = [init.guess(x) for x in X0]
    T = np.full(len(X0), problem.t_f) if problem.free_t_f is not None else None
    return np.stack([a for a, _ in guesses]), np.stack([b for _, b in guesses]), T


def _state_weights(problem: Problem, q: np.ndarray, weights: tuple[tuple[str, float], ...]) -> np.ndarray:
    """``q`` with ``weights`` (state component or group → weight) in their places, then 0 on the
    LQR's ``skip_states``."""
    model = problem.model
    groups = {g.name: g for g in model.states}
    for name, w in weights:
        q[groups[name].slice if name in groups else model.state_index(name)] = w
    for s in problem.gps.lqr.skip_states:
        q[model.state_index(s)] = 0.0
    return q


def sample_starts(
    problem: Problem, x0: np.ndarray, sigma: np.ndarray, sigma_euler: np.ndarray, count: int, seed: int, it: int, i: int
) -> np.ndarray:
    """The perturbed initial states of trajectory ``i``'s samples at GPS iteration ``it``, from
    a generator seeded by (seed, it, i): the LQR samples and the on-policy rollouts start from
    the same draws, whichever process makes them."""
    rng = np.random.default_rng([seed, it, i])
    return perturb_initial(x0, sigma, sigma_euler, problem.model.quaternion_slice, count, rng)


_PROJECTIONS: dict[str, InputProjection] = {}


def projected_labels(problem: Problem, digest: str, Us: np.ndarray) -> np.ndarray:
    """``gps.project_labels``: every label u_k (samples × K × nu) replaced by its projection onto
    the node's input-only constraints, the input the deployed policy can apply. An LQR label
    û + K (x − x̂) around a reference that rides a bound (the optimum's thrust at T_max or T_min)
    leaves the set about half the time: the network then learns a target the deployed policy's
    projection cuts back, a bias the closed loop integrates (decision record 0027)."""
    proj = _PROJECTIONS.get(digest)
    if proj is None:
        proj = _PROJECTIONS[digest] = InputProjection(problem.model, problem.K)
    out = Us.copy()
    for k in range(Us.shape[1]):
        out[:, k] = proj(k, Us[:, k])
    return out


@dataclass(frozen=True, kw_only=True)
class GPSItem:
    """One trajectory of a GPS iteration, as it travels to a worker (module level, so that it
    pickles): the reference, the policy's targets, and what the penalized step (eq. 15), the
    optimal mode's PTR steps and the samples (eq. 17) read."""

    problem: ProblemRef  # the problem's file contents
    ptr: PTRSettings  # the subproblem's settings
    index: int  # the trajectory's row
    x0: np.ndarray  # (nx,) its initial state
    t_f: float | None  # the reference's free final time (None: fixed)
    t_target: float | None  # π_t(x_0), the time head's target for t_f (None: fixed)
    X: np.ndarray  # (K, nx) the reference
    U: np.ndarray  # (K, nu)
    U_target: np.ndarray  # (K, nu) π_θ(x̄_k), the policy penalty's target
    w_trp: float  # the policy penalty's weight
    w_nu: float  # the virtual-control weight
    lqr: tuple[np.ndarray, np.ndarray, np.ndarray]  # (Q, R, Q_f) of the LTV-LQR
    sigma: np.ndarray  # (nx,) σ of the perturbed initial states at this iteration
    sigma_euler: np.ndarray  # σ of the attitude perturbation (Euler angles)
    S: int  # perturbed samples per trajectory
    seed: int  # with (iteration, index): the samples' generator
    iteration: int  # 0-based GPS iteration
    optimal_steps: int  # optimal mode: plain PTR steps after the penalized one (0: paper mode) ...
    optimal_w_tr: float  # ... with this trust-region weight
    optimal_until_settled: bool = False  # gps.optimal_steps: auto: at most that many, until settled
    X_policy: np.ndarray | None  # gps.on_policy: the policy's own rollouts (None: off)
    project_labels: bool  # gps.project_labels
    # gps.optimal_guard resolved on: (defect_tol, w_tr_factor, w_tr cap) of ptr.optimal (None: off)
    optimal_guard: tuple[float, float, float] | None = None
    # gps.optimal_guard resolved merit: the ratio test's rule, its floor optimal_w_tr (None: off)
    optimal_merit: AdaptiveTrustRegion | None = None


def optimal_mode_steps(
    item: GPSItem, problem: Problem, disc, sub, sc: Scaling | None, X: np.ndarray, U: np.ndarray, t_f: float | None
) -> tuple[np.ndarray, np.ndarray, float | None, int]:
    """The optimal mode's plain PTR steps after the policy-penalized one, with PTR's own
    feasibility guard when ``gps.optimal_guard`` resolved on (``item.optimal_guard``).

    Step j solves the convexified problem at the iterate z_j (z_0 = (X, U, t_f), the penalized
    step's solution) with the trust-region penalty :func:`optimal_step_penalty` of weight w_j,
    w_0 = ``optimal_w_tr``, and returns z_{j+1}. Without the guard (``off``; ``auto`` with
    ``ptr.scaling: none``: problems/rocket_paper.yaml and its overlays, the golden iterates) every w_j = ``optimal_w_tr``
    and the reference returned is the last iterate. With it, δ_{j+1} = max_k ‖S_x⁻¹ (x_{k+1} − F(x_k, u_k))‖∞, the new
    iterate's nonlinear defect (scaled as PTR's stop measures it), sets the next weight:

        δ_{j+1} > defect_tol:  w_{j+1} = min(w_cap, w_j / factor²)    (the step outran the model)
        otherwise:             w_{j+1} = max(optimal_w_tr, factor · w_j)

    (ptr.optimal's defect_tol and w_tr_factor, w_cap = ptr.w_tr), the rule of PTR's optimal
    continuation (``scp/ptr.py``), and the reference returned is the last iterate within
    defect_tol, or the last one when none is. In both, ``optimal_steps: auto``
    (``optimal_until_settled``) ends the steps after the first one whose iterate
    :func:`reference_settled` (record 0038), and a failed solve ends them at the last iterate
    solved (after a new Clarabel solver failed it too, where Clarabel equilibrates: record 0047). Returned with the number of steps solved. Why the guard: at the scaled
    ``optimal_w_tr`` floor one step of the rocket's landing moves so far that its defect stays
    ~3e-3 (scaled) every iteration; unguarded references were infeasible and kept ~8e-3 more final
    mass than the guarded ones, which meet the dynamics (J −1.8715 against −1.8633), and the quick
    policy learnt from them landed 0.058 U_L off the pad against 0.0254 guarded (decision record
    0041)."""
    if item.optimal_steps == 0:
        return X, U, t_f, 0
    if item.optimal_merit is not None:
        return merit_guarded_steps(item, problem, disc, sub, sc, X, U, t_f)
    guard = item.optimal_guard
    scaling = sub.scaling
    w = item.optimal_w_tr
    d, _ = linearize(disc, X, U, t_f)
    best = (X, U, t_f) if guard is None or scaling.defect(X[1:] - d.x_next) <= guard[0] else None
    taken = 0
    hessian = lagrangian_hessian(problem) if item.ptr.curvature == "lagrangian" else None
    while taken < item.optimal_steps:
        # ptr.curvature: lagrangian: the Lagrangian's term at the last solve's multipliers (the
        # penalized step's at the first), as PTR's own iterations have it (scp/curvature.py)
        curv = None if hessian is None else sub.lagrangian_curvature(hessian, X, U, item.ptr.eps_nu)
        sub.write(item.x0, d, optimal_step_penalty(w, X, U, t_f, sc), w_nu=item.w_nu, curvature=curv)
        s = sub.solve()  # a failed update is solved again by a new solver there (record 0047)
        if s.status not in GOOD_STATUS:
            break
        moved = step_moved(problem, X, U, t_f, s.X, s.U, s.t_f, scaling) if item.optimal_until_settled else None
        X, U, t_f = s.X, s.U, s.t_f
        taken += 1
        if guard is None and taken == item.optimal_steps:
            best = (X, U, t_f)
            break  # unguarded, nothing reads the last iterate's linearization
        d, _ = linearize(disc, X, U, t_f)
        if guard is not None:
            tol, factor, w_cap = guard
            if scaling.defect(X[1:] - d.x_next) > tol:
                w = min(w_cap, w / factor**2)
                continue
            w = max(item.optimal_w_tr, w * factor)
        best = (X, U, t_f)
        if moved is not None and reference_settled(moved, d, X, scaling, item.ptr):
            break  # the step moved nothing: the reference sits at the optimum
    X, U, t_f = best if best is not None else (X, U, t_f)
    return X, U, t_f, taken


def merit_guarded_steps(
    item: GPSItem, problem: Problem, disc, sub, sc: Scaling | None, X: np.ndarray, U: np.ndarray, t_f: float | None
) -> tuple[np.ndarray, np.ndarray, float | None, int]:
    """The optimal mode's plain steps under ``gps.optimal_guard: merit``: PTR's ratio test
    (gps_casadi.scp.trust_region) on each step from z_j, with the rule ``item.optimal_merit``
    (ptr.adaptive, its floor w_0 = ``optimal_w_tr``):

        ρ_j = (φ(z_j) − φ(ẑ)) / (φ(z_j) − L(ẑ)),   (w_{j+1}, accepted) = update(w_j, ρ_j),

    φ the merit of ptr.adaptive.merit and L the subproblem's model at its solution ẑ, with the
    Lagrangian's term when the steps carry it (the model's second order, as in PTR's own ratio
    test). An accepted step moves z_{j+1} = ẑ; a rejected one keeps z_{j+1} = z_j at the raised
    weight. The reference returned is the last accepted iterate (z_0, the penalized step's
    solution, when none is). Why: with the curvature term the steps are SQP steps, accepted at
    ρ ≈ 1.3 at the floor weight while their defect falls with the gap (the rocket from the paper
    rule's solutions: 6.7e-5 from the optimum after 20 steps at a defect of 5e-6, against the
    defect guard's 1.5e-3, whose 1/factor² after every step above defect_tol cycled the weight;
    decision record 0060); the ratio test still undoes a step that outruns the model. Returned
    with the number of subproblems solved."""
    rule = item.optimal_merit
    assert rule is not None
    scaling = sub.scaling
    hessian = lagrangian_hessian(problem) if item.ptr.curvature == "lagrangian" else None
    w, streak, taken = item.optimal_w_tr, 0, 0
    d, _ = linearize(disc, X, U, t_f)
    while taken < item.optimal_steps:
        curv = None if hessian is None else sub.lagrangian_curvature(hessian, X, U, item.ptr.eps_nu)
        sub.write(item.x0, d, optimal_step_penalty(w, X, U, t_f, sc), w_nu=item.w_nu, curvature=curv)
        s = sub.solve()
        if s.status not in GOOD_STATUS:
            break
        taken += 1
        J_model = trust_region.model_cost(problem, sub, s.X, s.U, s.t_f, X, U, t_f, problem.cost(s.X, s.U, s.t_f))
        m = trust_region.step_model(
            problem,
            sub,
            rule,
            item.w_nu,
            item.ptr.eps_nu,
            d,
            X,
            U,
            t_f,
            J_model,
            s.vc,
            scaling.virtual_control(s.vc),
            scaling.buffers(s.vb),
        )
        d_new, _ = linearize(disc, s.X, s.U, s.t_f)
        phi_new = trust_region.penalized_cost(problem, d_new, s.X, s.U, m.mu, sub.lay.nc_rows >= 0, scaling, s.t_f, m.y)
        rho = trust_region.ratio(m.phi_ref, phi_new, m.model_new)
        moved = step_moved(problem, X, U, t_f, s.X, s.U, s.t_f, scaling) if item.optimal_until_settled else None
        w, accepted, streak = trust_region.update(w, rho, rule, streak)
        if not accepted:
            continue
        X, U, t_f, d = s.X, s.U, s.t_f, d_new
        if moved is not None and reference_settled(moved, d, X, scaling, item.ptr):
            break  # the step moved nothing: the reference sits at the optimum
    return X, U, t_f, taken


@dataclass(frozen=True)
class StepMoved:
    """What one plain PTR step of the optimal mode changed, in the units of PTR's own stop
    (``ptr.scaling``; the unscaled sums with ``none``)."""

    dtr: float  # Σ_k ‖S_x⁻¹ Δx_k‖² + ‖S_u⁻¹ Δu_k‖² (+ (Δt_f / S_t)²), the paper rule's Σ‖Δ‖²
    cost: float  # J at the new iterate
    cost_before: float  # J at the step's reference


def step_moved(
    problem: Problem,
    X: np.ndarray,
    U: np.ndarray,
    t_f: float | None,
    X_new: np.ndarray,
    U_new: np.ndarray,
    t_new: float | None,
    scaling: Scaling,
) -> StepMoved:
    """The step from (X̄, Ū, t̄_f) to (X̂, Û, t̂_f) measured as PTR measures its iterations
    (``scp/ptr.py``): Σ‖Δ‖² through :meth:`Scaling.step` and :meth:`Scaling.time_step`, and the
    problem's cost J at both ends."""
    dtr = scaling.step(X_new - X, U_new - U)
    if t_f is not None and t_new is not None:
        dtr += scaling.time_step(t_new - t_f)
    return StepMoved(dtr, problem.cost(X_new, U_new, t_new), problem.cost(X, U, t_f))


def reference_settled(moved: StepMoved, d: Discretization, X: np.ndarray, scaling: Scaling, ptr: PTRSettings) -> bool:
    """``gps.optimal_steps: auto``: the reference X̂ has stopped moving when the plain PTR step
    that produced it met all of

        Σ_k ‖S_x⁻¹ Δx_k‖² + ‖S_u⁻¹ Δu_k‖² (+ (Δt_f / S_t)²) ≤ ε_tr      (ptr.eps_tr, the paper rule's step)
        |J(X̂) − J(X̄)| ≤ rel_cost_tol · |J(X̂)|                           (ptr.optimal.rel_cost_tol)
        max_k ‖S_x⁻¹ (x̂_{k+1} − F(x̂_k, û_k))‖∞ ≤ defect_tol              (ptr.optimal.defect_tol)

    the measures of PTR's own stop rules in its scaled units, so a step that would not count as
    movement to PTR does not count here; the defect is read from ``d``, the discretization at X̂
    the next step linearizes anyway (``d.x_next`` = F(x̂_k, û_k)). A plain step from a point
    where the convexified problem's solution is its own reference returns Δ = 0: further steps
    repeat it."""
    if moved.dtr > ptr.eps_tr:
        return False
    if abs(moved.cost - moved.cost_before) > ptr.optimal.rel_cost_tol * abs(moved.cost):
        return False
    return scaling.defect(X[1:] - d.x_next) <= ptr.optimal.defect_tol


def _update_task(item: GPSItem) -> dict:
    """One trajectory: a policy-penalized SCP step (in the optimal mode followed by
    :func:`optimal_mode_steps`), then LQR gains and S perturbed samples."""
    ctx = workspace_of(item.problem, item.ptr)
    p, disc, sub = ctx.problem, ctx.disc, ctx.sub
    X, U, x0, t_f = item.X, item.U, item.x0, item.t_f
    d, _ = linearize(disc, X, U, t_f)
    sc = _gps_scaling(p, sub.scaling)
    pen = policy_penalty(item.w_trp, X, item.U_target, item.t_target, sc)
    sub.write(x0, d, pen, w_nu=item.w_nu, fresh=True)
    sol = sub.solve()
    if sol.status not in GOOD_STATUS:
        return {
            "index": item.index,
            "ok": False,
            "status": sol.status,
            "X": X,
            "U": U,
            "t_f": t_f,
            "Xs": np.zeros((0, p.K, p.model.nx)),
            "Us": np.zeros((0, p.K, p.model.nu)),
        }
    vch = sol.vc
    # optimal mode: plain PTR steps with a small trust region pull the reference to the optimum
    Xh, Uh, th, taken = optimal_mode_steps(item, p, disc, sub, sc, sol.X, sol.U, sol.t_f)
    if item.optimal_steps or th is not None:
        # samples around the final iterate, on the model linearized there (ν = its own defect);
        # with a free final time at the updated t_f, held fixed for the samples
        d = disc.discretize(Xh, Uh, th)
        vch = Xh[1:] - d.x_next
    # x_{k+1} = A_k x_k + B_k u_k + z'_k with t_f held: z'_k = z_k + S_k t_f
    z = d.z if th is None else d.z + d.S * th
    Q, R, Qf = item.lqr
    gains = lqr_gains(d.A, d.B, Q, R, Qf)
    X0s = sample_starts(p, x0, item.sigma, item.sigma_euler, item.S, item.seed, item.iteration, item.index)
    Xs, Us = linear_samples(Xh, Uh, vch, d.A, d.B, z, gains, X0s)
    Xs = np.concatenate([Xh[None], Xs])  # the updated trajectory itself is a sample too
    Us = np.concatenate([Uh[None], Us])
    if item.X_policy is not None:  # gps.on_policy: the policy's own states, LQR-labelled
        Xp = item.X_policy
        Xs = np.concatenate([Xs, Xp])
        Us = np.concatenate([Us, on_policy_labels(Xh, Uh, gains, Xp)])
    if item.project_labels:
        Us = projected_labels(p, item.problem.digest, Us)
    return {
        "index": item.index,
        "ok": True,
        "status": sol.status,
        "X": Xh,
        "U": Uh,
        "t_f": th,
        "Xs": Xs,
        "Us": Us,
        "vc": float(np.abs(vch).sum()),
        "optimal_steps": taken,
    }


def _settled(logs: list[dict], eps_J: float) -> bool:
    """The ε_J stop: between the last two iterations the validation cost, the mean max violation
    and every mean final-state error each changed by less than ε_J (absolute).

    The cost alone is not enough: on a feasibility problem (zero cost) or a flat one it never
    changes, while the policy still misses the final conditions or violates the constraints."""
    if len(logs) < 2:
        return False
    prev, last = logs[-2]["val_metrics"], logs[-1]["val_metrics"]
    keys = ["cost", "max_violation"] + sorted(k for k in last if k.startswith("final_"))
    return all(k in prev and abs(last[k] - prev[k]) < eps_J for k in keys)


def best_iteration(logs: list[dict]) -> int:
    """The 1-based iteration of ``logs`` with the lowest validation J_sel (``gps.keep: best``);
    the last one when no log holds a finite J_sel (a checkpoint written before the rule)."""
    sel = np.array([float(lg.get("selection", np.nan)) for lg in logs])
    if not np.isfinite(sel).any():
        return int(logs[-1]["iteration"])
    return int(logs[int(np.nanargmin(sel))]["iteration"])


@dataclass(frozen=True)
class GPSLoop:
    """What every iteration of a run reads and none changes: the data sets, the training
    states, σ of the samples' starts, the LQR weights and the mode's resolved settings."""

    data: dict[str, np.ndarray]
    X0: np.ndarray  # (N, nx) the training states
    sig: np.ndarray  # σ of the perturbed initial states (before gps.sigma_decay)
    sig_e: np.ndarray  # σ of the attitude perturbation (Euler angles)
    lqr: tuple[np.ndarray, np.ndarray, np.ndarray]
    optimal: bool  # gps.mode resolved to optimal
    n_on_policy: int  # gps.on_policy resolved
    guard: tuple[float, float, float] | None  # gps.optimal_guard resolved on: the defect guard
    merit: AdaptiveTrustRegion | None  # gps.optimal_guard resolved merit: the ratio test's rule
    ptr: PTRSettings  # the updates' subproblem: ptr with gps.optimal_curvature resolved
    ref: ProblemRef  # the problem as it travels to the workers


@dataclass
class GPSState:
    iteration: int  # completed iterations
    X: np.ndarray  # references (N, K, nx)
    U: np.ndarray
    logs: list[dict]
    val_costs: list[float]
    stopped: bool = False
    T: np.ndarray | None = None  # (N,) the references' final times (free final time)


class GPSRun:
    """A GPS run in a run directory (docs/formats.md): datasets, checkpoints, policy, logs."""

    def __init__(
        self,
        problem: Problem,
        run_dir: Path,
        executor,
        say: Callable[[str], None] = print,
        progress=None,
        data_dir: Path | None = None,
        fit_alone: bool = True,
    ):
        self.p = problem
        self.dir = Path(run_dir)
        self.run_dir = RunDir(self.dir)
        self.data_dir = RunDir(data_dir if data_dir is not None else self.dir)  # where datasets.npz lives
        self.ex = executor
        self.say = say
        self.progress = progress  # factory: progress(description, total) -> advance(n)
        g = problem.gps
        self.g = g
        model = problem.model
        torch.manual_seed(g.seed)
        self.policy = Policy(model.nx, model.nu, list(g.network.hidden), g.network.activation)
        # the fit's network, precision, device and threads, and Adam's state (decision record 0037);
        # ``fit_alone`` False: an ensemble's lockstep member, whose fits share the cores (record 0065)
        self.trainer = Trainer(self.policy, g.train.lr, problem_fit_plan(problem, executor, alone=fit_alone))
        self.run_dir.checkpoints.mkdir(parents=True, exist_ok=True)
        self.disc, _ = problem_discretizer(problem)
        self.projection = deployed_projection(problem)  # validation rolls out the deployed policy
        self.polish_loss = polish_loss(problem)  # gps.train.polish_loss: refused here, before any work
        self.polish_log: dict | None = None  # gps.train.polish_steps: the polish fit's record
        self._S_u: np.ndarray | None = None  # the input magnitudes (on_policy_reach), when first needed

    # -- data sets ---------------------------------------------------------------------------
    def datasets(self) -> dict[str, np.ndarray]:
        """Training states on which straight-line PTR converges (the paper: 707 of 729)."""
        path = self.data_dir.datasets
        definition = datasets_definition(self.p)
        stored = self._stored_datasets(path, definition)
        if stored is not None:
            return stored
        p = self.p
        train = p.sets[p.gps.train_set].states
        init = interpolation(p, "straight-line")
        settings = p.ptr.with_overrides(stop="paper")
        adv = self.progress("straight-line PTR on the training set", len(train)) if self.progress else None
        res = solve_batch(p, train, [init.guess(x) for x in train], settings, self.ex, progress=adv)
        keep = res.converged
        self.say(
            f"training set: straight-line PTR converged on {keep.sum()} of {keep.size} states "
            f"({(~keep).sum()} removed; the paper removed 22 of 729) in {res.seconds:.1f} s"
        )
        data = {
            "train_all": train,
            "train_converged": keep,
            "train": train[keep],
            "train_ptr_X": res.X[keep],
            "train_ptr_U": res.U[keep],
            "train_ptr_iterations": res.iterations,
            "validation": p.sets["validation"].states,
            "test": p.sets["test"].states,
        }
        if res.t_f is not None:  # free final time: each training solution's own (the imitation baseline's)
            data["train_ptr_T"] = res.t_f[keep]
        atomic_npz(path, **data, definition=np.array(definition))
        if self.data_dir.manifest.is_file():
            record_datasets(self.data_dir.root, path)
        return data

    def _stored_datasets(self, path: Path, definition: str) -> dict[str, np.ndarray] | None:
        """datasets.npz when it was computed from this definition; None (recompute) when it is
        absent, from another definition (a changed training grid, other PTR settings) or unreadable."""
        if not path.is_file():
            return None
        try:  # bounded, members checked before loading; a damaged file is computed again
            data = read_npz(path, DATASET_ARRAYS, "data sets file", DATASET_ARRAYS - {"definition"})
        except InputError as exc:
            self.say(f"warning: {exc}; computing the data sets again")
            return None
        if str(data.pop("definition", "")) != definition:
            self.say(
                f"{path}: made from another definition of the data sets (sets or PTR settings "
                "changed); computing them again"
            )
            return None
        if self.p.free_t_f is not None and "train_ptr_T" not in data:
            self.say(f"{path}: holds no final times of the training solutions (older format); computing them again")
            return None
        return data

    # -- checkpoints -------------------------------------------------------------------------
    def _ckpt_path(self, it: int) -> Path:
        return self.run_dir.checkpoint(it)

    def save_checkpoint(self, st: GPSState) -> None:
        """The checkpoint (atomically), then its sha256 sidecar: a checkpoint with a matching
        sidecar is intact; one without (killed between the two writes) is complete, since the
        write was atomic, and is still checked by loading it."""
        obj = {
            "iteration": st.iteration,
            "X": torch.as_tensor(st.X),
            "U": torch.as_tensor(st.U),
            "logs": json.dumps(st.logs),
            "val_costs": list(st.val_costs),
            "stopped": st.stopped,
            "policy": self.policy.state_dict(),
            "optimizer": self.trainer.state_dict(),
        }
        if st.T is not None:
            obj["T"] = torch.as_tensor(st.T)
            obj["time_head"] = self.policy.time_head.to_file() if self.policy.time_head is not None else {}
        path = self._ckpt_path(st.iteration)
        atomic_write(path, lambda tmp: torch_save(obj, tmp), suffix=".pt")
        write_checksum(path)

    def load_latest(self) -> GPSState | None:
        """The newest intact checkpoint; damaged newer ones are skipped with a warning (their
        iterations are computed again, with the same result since every draw is seeded)."""
        for path in reversed(self.run_dir.checkpoint_files()):
            why = checksum_problem(path)
            if why is not None and checksum_path(path).is_file():
                self.say(f"warning: {path} is damaged ({why}); falling back to an earlier checkpoint")
                continue
            try:
                st = self._load_checkpoint(path)
            except Exception as exc:  # noqa: BLE001 - a damaged pickle fails in many ways
                self.say(
                    f"warning: {path} cannot be loaded ({type(exc).__name__}); falling back to an earlier checkpoint"
                )
                continue
            self._rewrite_log(st)
            return st
        return None

    def _load_checkpoint(self, path: Path) -> GPSState:
        obj = torch_load(path)  # bounded: a regular file within the binary limit
        self.policy.load_state_dict(obj["policy"])
        self.trainer.load_state_dict(obj["optimizer"])
        if obj.get("time_head"):
            self.policy.time_head = TimeHead.from_file(obj["time_head"])
        return GPSState(
            int(obj["iteration"]),
            obj["X"].numpy(),
            obj["U"].numpy(),
            json.loads(obj["logs"]),
            list(obj["val_costs"]),
            bool(obj["stopped"]),
            obj["T"].numpy() if "T" in obj else None,
        )

    def _rewrite_log(self, st: GPSState) -> None:
        """log.jsonl as of the checkpoint resumed from: lines of later iterations (killed after
        the log line, or a damaged checkpoint) would otherwise appear twice."""
        atomic_text(self.run_dir.log, "".join(json.dumps(lg) + "\n" for lg in st.logs))

    # -- the loop ----------------------------------------------------------------------------
    # One GPS iteration in phases, so that an ensemble can run its members' iterations in
    # lockstep (gps_casadi/learning/ensemble.py): start, then while active: update_items → the
    # executor's map of _update_task → absorb → fit → conclude; finish at the end.
    def run(
        self,
        resume: bool = False,
        stop_after: int | None = None,
        on_iteration: Callable[[IterationLog], None] | None = None,
        before_polish: Callable[[], Callable[[], bool] | None] | None = None,
    ) -> GPSState:
        """Algorithm 1 from :meth:`start`'s state until :meth:`active` ends it (or ``stop_after``
        iterations), then :meth:`finish`; ``before_polish`` is called just before the polish fit
        when there is one (the caller's chance to use the cores it leaves idle; it returns a probe
        of whether the tasks it left on a spare worker still run, or None when it left none)."""
        st = self.start(resume)
        while self.active(st):
            t0 = time.perf_counter()
            items = self.update_items(st)
            adv = (
                self.progress(f"GPS {st.iteration + 1}: trajectory update + samples", len(items))
                if self.progress
                else None
            )
            res = self.ex.map(_update_task, items, adv)
            t_update = time.perf_counter() - t0
            self.absorb(st, res)
            # -- policy update
            t1 = time.perf_counter()
            rows, fr = self.fit(st.iteration)
            t_train = time.perf_counter() - t1
            self.conclude(st, res, rows, fr, t_update, t_train, on_iteration)
            if stop_after is not None and st.iteration >= stop_after:
                break
        return self.finish(st, before_polish)

    def start(self, resume: bool) -> GPSState:
        """The state to run from (the newest checkpoint when ``resume``, else the initial
        references), and the loop's constants (:class:`GPSLoop`) in ``self.loop``."""
        p = self.p
        data = self.datasets()
        X0 = data["train"]
        if len(X0) == 0:
            raise RunError(
                f"straight-line PTR converged on none of the {len(data['train_all'])} training states: "
                "there is nothing to train on (check the training set and the PTR settings)"
            )
        st = self.load_latest() if resume else None
        if st is None:
            X_ref, U_ref, T_ref = initial_references(p, data)
            st = GPSState(0, X_ref, U_ref, [], [], T=T_ref)
        sig, sig_e = sigma_vectors(p)
        optimal = gps_mode(p) == "optimal"
        self.loop = GPSLoop(
            data=data,
            X0=X0,
            sig=sig,
            sig_e=sig_e,
            lqr=lqr_weights(p),
            optimal=optimal,
            n_on_policy=on_policy_count(p),
            guard=optimal_guard(p) if optimal else None,
            merit=optimal_merit(p) if optimal else None,
            # gps.optimal_curvature: the updates' subproblem makes room for the Lagrangian's blocks
            ptr=updates_ptr(p) if optimal else p.ptr,
            # gps.reference_parameters: the updates solve a variant of the problem (record 0052)
            ref=ProblemRef.of(reference_problem(p)),
        )
        return st

    def active(self, st: GPSState) -> bool:
        """Another iteration is due: not stopped by ε_J and below gps.max_iterations."""
        return not st.stopped and st.iteration < self.g.max_iterations

    def update_items(self, st: GPSState) -> list[GPSItem]:
        """The iteration's trajectories, as they travel to the workers (:func:`_update_task`)."""
        p, g, lp = self.p, self.g, self.loop
        X0, sig, sig_e = lp.X0, lp.sig, lp.sig_e
        it = st.iteration  # 0-based index of the iteration being run
        scale = g.sigma_decay**it
        # J_trp's target is the network itself, π_θ(x̄_k) (paper eq. 15): the subproblem enforces
        # the input constraints, so the deployed policy's projection is not needed here
        U_target = st.U if it == 0 else np.stack([self.policy(x) for x in st.X])
        # free final time: J_trp also pulls t_f toward the time head's π_t(x_0) (the reference's
        # own t_f at the first iteration, as ū stands in for π there)
        T_target = None if st.T is None else (st.T if it == 0 else final_times(self.policy, p, X0))
        X_policy = (
            self._on_policy_states(X0, it, sig * scale, sig_e * scale, lp.n_on_policy)
            if lp.n_on_policy and it
            else None
        )
        return [
            GPSItem(
                problem=lp.ref,
                ptr=lp.ptr,
                index=i,
                x0=X0[i],
                t_f=None if st.T is None else float(st.T[i]),
                t_target=None if T_target is None else float(T_target[i]),
                X=st.X[i],
                U=st.U[i],
                U_target=U_target[i],
                w_trp=g.w_trp,
                w_nu=p.ptr.w_nu,
                lqr=lp.lqr,
                sigma=sig * scale,
                sigma_euler=sig_e * scale,
                S=g.samples,
                seed=g.seed,
                iteration=it,
                optimal_steps=g.optimal_steps_at(it) if lp.optimal else 0,
                optimal_w_tr=g.optimal_w_tr,
                optimal_until_settled=lp.optimal and g.optimal_until_settled,
                X_policy=None if X_policy is None else X_policy[i],
                project_labels=g.project_labels,
                optimal_guard=lp.guard,
                optimal_merit=lp.merit,
            )
            for i in range(len(X0))
        ]

    def absorb(self, st: GPSState, res: list[dict]) -> None:
        """The updated references (and the time head) into ``st``; the samples into the
        iteration's samples file, which :meth:`fit` reads."""
        it = st.iteration
        st.X = np.stack([r["X"] for r in res])
        st.U = np.stack([r["U"] for r in res])
        if st.T is not None:
            st.T = np.array([r["t_f"] for r in res], dtype=float)
            # the time head: the updated final times against the initial states
            self.policy.time_head = fit_time_head(self.loop.X0, st.T)
        Xs = np.concatenate([r["Xs"] for r in res])
        Us = np.concatenate([r["Us"] for r in res])
        atomic_npz(self.run_dir.samples(it), X=Xs, U=Us)

    def fit(self, it: int) -> tuple[int, FitResult]:
        """The policy update of iteration ``it`` (0-based) on its samples: (rows, the fit)."""
        g = self.g
        xs, us = self._training_data(it)
        if it == 0:
            self.policy.set_normalization(xs, us)
        tr = g.train
        fr = self.trainer.fit(xs, us, tr.steps_at(it), tr.batch, tr.lr, tr.lr_final, seed=g.seed * 1000 + it)
        return xs.shape[0], fr

    def conclude(
        self,
        st: GPSState,
        res: list[dict],
        rows: int,
        fr: FitResult,
        t_update: float,
        t_train: float,
        on_iteration: Callable[[IterationLog], None] | None = None,
    ) -> IterationLog:
        """Validation rollouts through the nonlinear dynamics, the log, the ε_J stop and the checkpoint."""
        p, g, lp = self.p, self.g, self.loop
        it = st.iteration
        scale = g.sigma_decay**it
        n_failed = sum(not r["ok"] for r in res)
        t2 = time.perf_counter()
        Xv, Uv = rollout(self.policy, p, self.disc, lp.data["validation"], self.projection)
        Tv = final_times(self.policy, p, lp.data["validation"])
        vm = rollout_metrics(p, Xv, Uv, Tv)
        sel = selection_objective(p, Xv, Uv, Tv)["objective"]
        t_val = time.perf_counter() - t2
        J = vm["cost"]
        dJ = float("nan") if not st.val_costs else J - st.val_costs[-1]
        st.val_costs.append(J)
        log = IterationLog(
            it + 1, len(lp.X0), n_failed, rows, fr.loss_last, J, dJ, scale, t_update, t_train, t_val, vm, sel
        )
        if lp.optimal:
            log.optimal_steps = float(np.mean([r.get("optimal_steps", 0) for r in res]))
        st.logs.append(asdict(log))
        st.iteration = it + 1
        if st.iteration >= g.min_iterations and _settled(st.logs, g.eps_J):
            st.stopped = True
        self.save_checkpoint(st)
        self.run_dir.append_log(json.dumps(asdict(log)) + "\n")
        if on_iteration:
            on_iteration(log)
        return log

    def finish(self, st: GPSState, before_polish: Callable[[], Callable[[], bool] | None] | None = None) -> GPSState:
        """After the loop: the kept iteration (gps.keep), the polish fit (gps.train.polish_steps;
        ``before_polish()`` first: while the tasks it leaves on a spare worker run, the polish
        takes one thread fewer than the iterations' fits, so that the two never share a core, and
        the plan's threads once they have ended: the rocket's 7-minute polish otherwise left a
        core idle for its last 5, record 0066)."""
        p, g = self.p, self.g
        extra: dict = {"problem": str(p.file), "iterations": st.iteration}
        final = st.iteration  # the iteration whose network is written (1-based)
        if keep_mode(p) == "best" and st.iteration:
            final = extra["selected_iteration"] = self.keep_best(st)
        steps = polish_steps(p, final - 1) if st.iteration else 0
        if steps and (st.stopped or st.iteration >= g.max_iterations):
            busy = before_polish() if before_polish is not None else None
            self.polish_log = self.polish(final - 1, spare_busy=busy)
            extra["polish_steps"] = steps
        save_policy(self.policy, self.run_dir.policy, extra)
        return st

    def keep_best(self, st: GPSState) -> int:
        """``gps.keep: best``: the network, time head and optimizer of :func:`best_iteration`
        loaded from its checkpoint (nothing to load when it is the last); returns it (1-based)."""
        final = best_iteration(st.logs)
        if final != st.iteration:
            self._load_checkpoint(self._ckpt_path(final))
        self.say(f"GPS: kept iteration {final} of {st.iteration} (the lowest validation J_sel)")
        return final

    def polish(self, it: int, threads: int | None = None, spare_busy: Callable[[], bool] | None = None) -> dict:
        """One more fit after the last GPS iteration (0-based ``it``) on its training data, with the
        learning rate decaying from ``lr`` to ``polish_lr_final`` over ``polish_steps``; writes
        ``polish.json`` (the fit's loss and the validation rollouts before and after).

        Why: every iteration's fit restarts at ``lr`` and stops at ``lr_final`` after a fixed
        number of steps, so the last iteration's network is one noisy draw: its validation
        ‖Δr_f‖ moved by ±25 % from iteration to iteration over the last eight of the precise
        mode (decision record 0028 in docs/decisions/). The polish starts from the last
        iteration's network and optimizer (the checkpoint, so a resumed run repeats it bitwise).
        ``gps.train.polish_weights`` weights its rows by node, or leaves out the last node
        (decision record 0056). ``threads``: its torch threads (default the fit plan's; at least
        1), written to polish.json. ``spare_busy()``: whether a task on a spare worker still runs;
        the polish then starts on one thread fewer and takes ``threads`` once it returns False
        (the steps at which the count changed are in polish.json's ``thread_changes``)."""
        p, tr = self.p, self.g.train
        steps = polish_steps(p, it)
        full = self.trainer.threads(threads)
        threads_at = None
        if spare_busy is not None and full > 1:

            def threads_at() -> int:
                return full - 1 if spare_busy() else full

        threads = threads_at() if threads_at is not None else full
        val = self.datasets()["validation"]

        def validation() -> dict:
            Xv, Uv = rollout(self.policy, p, self.disc, val, self.projection)
            return rollout_metrics(p, Xv, Uv, final_times(self.policy, p, val))

        before = validation()
        t0 = time.perf_counter()
        files = self.samples_files(it)
        if tr.polish_weights == "applied":  # the last node's input is never applied (ZOH): not fitted
            files = [replace(f, last_node="skip") for f in files]
        xs, us, nodes = read_sample_rows(files)
        w_nodes = self.polish_node_weights(it) if tr.polish_weights == "sensitivity" else None
        fr = self.trainer.fit(
            xs,
            us,
            steps,
            tr.batch,
            tr.lr,
            tr.polish_lr_final,
            seed=self.g.seed * 1000 + 999,
            loss=self.polish_loss,
            weights=None if w_nodes is None else w_nodes[nodes],
            threads=threads,
            threads_at=threads_at,
        )
        t_fit = time.perf_counter() - t0
        info = {
            "iteration": it + 1,
            "steps": steps,
            "lr": tr.lr,
            "lr_final": tr.polish_lr_final,
            "loss": tr.polish_loss,
            "weights": tr.polish_weights,
            "rows": int(xs.shape[0]),
            "threads": threads,
            "thread_changes": [list(c) for c in fr.thread_changes],
            **({} if w_nodes is None else {"node_weights": [round(float(w), 6) for w in w_nodes]}),
            "train_loss": fr.loss_last,
            "seconds": t_fit,
            "validation_before": before,
            "validation_after": validation(),
        }
        atomic_text(self.run_dir.polish, json.dumps(info, indent=2))
        after = info["validation_after"]
        changes = ", ".join(f"{k} {before[k]:.4g} -> {after[k]:.4g}" for k in before if k.startswith("final_"))
        self.say(
            f"polish: {steps} Adam steps on iteration {it + 1}'s samples in {t_fit:.1f} s "
            f"(loss {fr.loss_last:.2e}); validation {changes or 'cost'}"
            + ("" if changes else f" {before['cost']:.5g} -> {after['cost']:.5g}")
        )
        return info

    def polish_node_weights(self, it: int) -> np.ndarray:
        """w (K,) of ``gps.train.polish_weights: sensitivity`` along the references iteration
        ``it`` (0-based) drew its samples around, those of its checkpoint
        (gps_casadi.learning.sensitivity)."""
        obj = torch_load(self._ckpt_path(it + 1))  # bounded: a checkpoint this run wrote
        T = obj["T"].numpy() if "T" in obj else None
        scaling = problem_scaling(self.p)
        return node_weights(self.p, self.disc, obj["X"].numpy(), obj["U"].numpy(), self.loop.lqr, scaling, T)

    def _on_policy_states(
        self, X0: np.ndarray, it: int, sigma: np.ndarray, sigma_euler: np.ndarray, n: int | None = None
    ) -> np.ndarray:
        """(N, n, K, nx) for ``gps.on_policy`` resolved to n: the deployed policy's rollouts (the RK4 map
        validation uses) from each training state and from the first n − 1 of the perturbed
        initial states its LQR samples start from (the same draws: :func:`sample_starts`)."""
        p = self.p
        n = on_policy_count(p) if n is None else n
        starts = []
        for i, x0 in enumerate(X0):
            X0s = sample_starts(p, x0, sigma, sigma_euler, self.g.samples, self.g.seed, it, i)
            starts.append(np.concatenate([x0[None], X0s[: n - 1]]))
        S0 = np.concatenate(starts)
        Xr, _ = rollout(self.policy, p, self.disc, S0, self.projection)
        return Xr.reshape(len(X0), len(S0) // len(X0), p.K, p.model.nx)

    def _training_data(self, it: int) -> tuple[np.ndarray, np.ndarray]:
        """(x, u) pairs of the samples: this iteration's (``latest``) or all so far (``all``),
        the on-policy nodes beyond the teacher's reach left out (:func:`fitted_nodes`)."""
        return read_samples(self.samples_files(it))

    def samples_files(self, it: int) -> list[SamplesFile]:
        """The samples files the fit of iteration ``it`` reads (gps.train.samples_from)."""
        its = [it] if self.g.train.samples_from == "latest" else list(range(it + 1))
        return [self._samples_file(j) for j in its]

    def _samples_file(self, it: int) -> SamplesFile:
        """Iteration ``it``'s samples file as its fit reads it (:func:`samples_file`), S_u computed once."""
        if self._S_u is None and samples_reach_filtered(self.p, it):
            self._S_u = problem_scaling(self.p).u
        return samples_file(self.p, self.run_dir.samples(it), it, self._S_u)


@dataclass(frozen=True)
class SamplesFile:
    """One iteration's samples file as a fit reads it (in this process or a worker's)."""

    path: Path
    samples: int  # gps.samples: the LQR samples of each trajectory's block
    on_policy: int  # the block's on-policy rollouts the reach rule filters (0: every node is fitted)
    S_u: np.ndarray | None  # the input magnitudes of the reach rule (None: off)
    last_node: LastNode = "fit"  # gps.train.last_node: fit, skip or hold the last node's rows


def samples_reach_filtered(problem: Problem, it: int) -> bool:
    """Iteration ``it``'s (0-based) samples hold on-policy rollouts whose nodes the reach rule
    filters: the first iteration has none, and ``on_policy_reach: all`` fits every node."""
    return bool(it and on_policy_count(problem)) and on_policy_reach(problem) != "all"


def samples_file(problem: Problem, path: Path, it: int, S_u: np.ndarray | None = None) -> SamplesFile:
    """Iteration ``it``'s (0-based) samples file at ``path`` and its reach rule: under
    ``on_policy_reach: inputs`` the on-policy rollouts' nodes are filtered by the input
    magnitudes S_u (``S_u``: given, or computed from the problem's scaling)."""
    last = problem.gps.train.last_node
    if not samples_reach_filtered(problem, it):
        return SamplesFile(path, problem.gps.samples, 0, None, last)
    S_u = problem_scaling(problem).u if S_u is None else S_u
    return SamplesFile(path, problem.gps.samples, on_policy_count(problem), S_u, last)


def read_samples(files: list[SamplesFile]) -> tuple[np.ndarray, np.ndarray]:
    """The (x, u) rows the fit takes from samples files, in order (bounded reads)."""
    xs, us, _ = read_sample_rows(files)
    return xs, us


def read_sample_rows(files: list[SamplesFile]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`read_samples` and each row's node index k (0..K−1)."""
    xs, us, ks = [], [], []
    for sf in files:
        f = read_npz(sf.path, ("X", "U"), "samples file", ("X", "U"))  # bounded
        U = held_last_input(f["U"]) if sf.last_node == "hold" else f["U"]
        keep = fitted_nodes(U, sf)
        M, K = U.shape[:2]
        if keep is None:  # every node: the paper's flattening, bitwise
            xs.append(f["X"].reshape(-1, f["X"].shape[-1]))
            us.append(U.reshape(-1, U.shape[-1]))
            ks.append(np.tile(np.arange(K), M))
        else:
            xs.append(f["X"][keep])
            us.append(U[keep])
            ks.append(np.nonzero(keep)[1])
    return np.concatenate(xs), np.concatenate(us), np.concatenate(ks)


def fitted_nodes(U: np.ndarray, sf: SamplesFile) -> np.ndarray | None:
    """(M, K) mask of a samples file's nodes to fit (None: all). Each trajectory's block is its
    reference, its ``gps.samples`` LQR samples, then its on-policy rollouts (:func:`_update_task`);
    under ``on_policy_reach: inputs`` the rollouts' nodes are kept by :func:`within_reach` against
    the block's reference inputs; under ``gps.train.last_node: skip`` no row's last node is."""
    reach = bool(sf.on_policy) and sf.S_u is not None
    if not reach and sf.last_node != "skip":
        return None
    K = U.shape[1]
    keep = np.ones(U.shape[:2], bool)
    if reach:
        assert sf.S_u is not None
        b = 1 + sf.samples + sf.on_policy
        blocks = U.reshape(-1, b, K, U.shape[-1])
        kb = keep.reshape(-1, b, K)
        kb[:, 1 + sf.samples :] = within_reach(blocks[:, 0], blocks[:, 1 + sf.samples :], sf.S_u)
    if sf.last_node == "skip":
        keep[:, K - 1] = False
    return keep
