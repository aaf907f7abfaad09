"""RK4 zero-order-hold discretization of the model and its exact Jacobians.

For one interval [t_k, t_k + Δt], Δt = t_f / (K - 1), with u held constant (ZOH),
``F(t_k, x, u)`` is M classical RK4 substeps of h = Δt / M on ``xdot = f(t, x, u)``. Linearized
at the reference (x̄_k, ū_k):

    x_{k+1} ≈ A_k x_k + B_k u_k + z_k,   A_k = ∂F/∂x,  B_k = ∂F/∂u,  z_k = F − A_k x̄_k − B_k ū_k.

One interval is built symbolically and *mapped* over the K - 1 intervals, so the generated C is
one small kernel in a loop (short cold builds) instead of K - 1 unrolled copies. A_k and B_k are
returned as the nonzeros of their structural sparsity pattern (about half of A_k is identically
zero for the rocket); :meth:`Discretization.dense_A` scatters them when a dense matrix is needed.
Non-convex constraints ``s(x, u) <= 0`` are linearized the same way at every node (paper eq. 10):
``C_k = ∂s/∂x``, ``D_k = ∂s/∂u``, ``r_k = s − C_k x̄_k − D_k ū_k``.

**Free final time** (``free_time=True``), by time dilation t = σ τ with τ ∈ [0, 1] and σ = t_f:

    dx/dτ = σ f(σ τ, x, u),   Δτ = 1 / (K − 1),

so F(τ_k, x, u, σ) and, with S_k = ∂F/∂σ (a column, compiled with A_k and B_k),

    x_{k+1} ≈ A_k x_k + B_k u_k + S_k σ + z_k,   z_k = F − A_k x̄_k − B_k ū_k − S_k σ̄.

It is built as the ZOH map of the augmented state [x; σ] with dσ/dτ = 0: the augmented A's
last column holds S_k above the 1 of σ⁺ = σ, and nothing else changes.

The between-node rows of ``continuous`` constraints (dynamics/continuous.py) integrate the
interval too, so with a free final time they depend on σ: they are linearized in it as well,

    C_k x_k + D_k u_k + E_k σ + r_k ≤ 0,   E_k = ∂s/∂σ,   r_k = s − C_k x̄_k − D_k ū_k − E_k σ̄,

E_k compiled in the same map (``E_nz``, only when some row depends on σ: a model without such
rows keeps its functions, and its cache entry, as they were).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..spec.model import Constraint, Model
from .codegen import BuildResult, compile_functions
from .continuous import between_node_constraints
from .rk4 import rk4_step


def nonzeros(M: ca.SX) -> ca.SX:
    """The structural nonzeros of ``M`` stacked in CSC order (a column)."""
    return ca.vertcat(*M.nonzeros()) if M.nnz() else ca.SX(0, 1)  # type: ignore[call-overload]  # casadi's stub: vertcat has no SXElem overload


@dataclass(frozen=True)
class Pattern:
    """A structural sparsity pattern in CasADi's column-major (CSC) nonzero order."""

    shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray

    @classmethod
    def of(cls, sp: ca.Sparsity) -> Pattern:
        r, c = sp.get_triplet()
        return cls((sp.size1(), sp.size2()), np.asarray(r, dtype=np.int64), np.asarray(c, dtype=np.int64))

    @property
    def nnz(self) -> int:
        return int(self.rows.size)

    def dense(self, nz: np.ndarray) -> np.ndarray:
        """(..., nnz) nonzeros -> (..., rows, cols) dense matrices."""
        out = np.zeros(nz.shape[:-1] + self.shape)
        out[..., self.rows, self.cols] = nz
        return out


@dataclass
class SymbolicDiscretizer:
    """The CasADi functions of the discretizer, before compilation."""

    functions: dict[str, ca.Function]
    A_pattern: Pattern
    B_pattern: Pattern
    C_pattern: Pattern
    D_pattern: Pattern
    nonconvex_rows: int
    K: int
    dt: float  # Δt; Δτ = 1/(K − 1) with a free final time
    nonconvex: list[Constraint] = field(default_factory=list)  # the rows of s, in order
    S_pattern: Pattern | None = None  # rows of S_k = ∂F/∂σ (free final time only)
    E_pattern: Pattern | None = None  # rows of E_k = ∂s/∂σ (free final time, rows that depend on σ)

    @property
    def free_time(self) -> bool:
        return self.S_pattern is not None

    def time_pattern(self) -> Pattern:
        """The pattern of S_k = ∂F/∂σ (free final time only)."""
        if self.S_pattern is None:
            raise AssertionError("internal: S_pattern asked of a fixed-final-time discretizer")
        return self.S_pattern

    def nonconvex_row(self, row: int) -> tuple[str, int]:
        """(constraint name, row within it) of row ``row`` of the stacked s(x, u)."""
        r0 = 0
        for c in self.nonconvex:
            if row < r0 + c.rows:
                return c.name, row - r0
            r0 += c.rows
        raise IndexError(row)


def _substep_jacobians(model: Model, h: float) -> tuple[ca.SX, ca.SX, ca.SX]:
    """One RK4 substep x⁺ = Φ_h(t, x, u) and its Jacobians J = ∂x⁺/∂x, G = ∂x⁺/∂u (SX)."""
    x, u, t = model.x, model.u, model.t
    xs = rk4_step(model.f_function(), t, x, u, h, 1)
    return xs, ca.jacobian(xs, x), ca.jacobian(xs, u)


def _chained_patterns(J: ca.Sparsity, G: ca.Sparsity, substeps: int) -> tuple[ca.Sparsity, ca.Sparsity]:
    """Structural patterns of A = J^M and B = Σ_i J^{M-i} G (boolean products, no cancellation)."""
    Jb = np.array(ca.DM(J, 1.0).full() != 0, dtype=np.int64)
    Ab = Jb.copy()
    Bb = np.array(ca.DM(G, 1.0).full() != 0, dtype=np.int64)
    Gb = Bb.copy()
    for _ in range(substeps - 1):
        Ab = ((Jb @ Ab) > 0).astype(np.int64)
        Bb = (((Jb @ Bb) + Gb) > 0).astype(np.int64)
    return ca.Sparsity.triplet(*Ab.shape, *map(list, np.nonzero(Ab))), ca.Sparsity.triplet(
        *Bb.shape, *map(list, np.nonzero(Bb))
    )


def _interval(model: Model, dt: float, substeps: int, cse: bool = True) -> tuple[ca.Function, Pattern, Pattern]:
    """F over one interval with A = ∂F/∂x, B = ∂F/∂u by the chain rule through the substeps.

    A = J_M ... J_1 and B = Σ_i J_M ... J_{i+1} G_i, where (J_i, G_i) are the substep Jacobians,
    carried forward as (A, B) ← (J_i A, J_i B + G_i). Each step is one SX kernel (x, A, B) →
    (x⁺, J A, J B + G) whose products are unrolled over the structural nonzeros of the final
    patterns; the substeps are chained in MX, so the generated C stays compact (~2 s cold builds).
    Unrolled, the products run ~25 % faster than sparse MX ``mtimes`` and give the same bits.
    Holding A and B in their *final* patterns from the first substep on is exact: an entry outside
    J^i is structurally zero after i substeps, and an entry the product adds outside the final
    pattern is structurally zero at every substep before the last, so it is projected away.
    """
    h = dt / substeps
    x, u, t = model.x, model.u, model.t
    xs, J, G = _substep_jacobians(model, h)
    spA, spB = _chained_patterns(J.sparsity(), G.sparsity(), substeps)
    A_in, B_in = ca.SX.sym("A", spA), ca.SX.sym("B", spB)
    first = ca.Function(
        "substep0",
        [t, x, u],
        [xs, ca.project(J, spA).nz[:], ca.project(G, spB).nz[:]],
        ["t", "x", "u"],
        ["x_next", "A_nz", "B_nz"],
        {"cse": cse},
    )
    carry = ca.Function(
        "substep",
        [t, x, u, A_in.nz[:], B_in.nz[:]],
        [xs, ca.project(ca.mtimes(J, A_in), spA).nz[:], ca.project(ca.mtimes(J, B_in) + G, spB).nz[:]],
        ["t", "x", "u", "A_nz", "B_nz"],
        ["x_next", "A_next_nz", "B_next_nz"],
        {"cse": cse},
    )
    t0 = ca.MX.sym("t0")
    x0 = ca.MX.sym("x", model.nx)
    u0 = ca.MX.sym("u", model.nu)
    xk, A_nz, B_nz = first(t0, x0, u0)
    for i in range(1, substeps):
        xk, A_nz, B_nz = carry(t0 + i * h, xk, u0, A_nz, B_nz)
    z = xk - ca.mtimes(ca.MX(spA, A_nz), x0) - ca.mtimes(ca.MX(spB, B_nz), u0)
    fn = ca.Function("interval", [t0, x0, u0], [xk, A_nz, B_nz, z], ["t0", "x", "u"], ["x_next", "A_nz", "B_nz", "z"])
    return fn, Pattern.of(spA), Pattern.of(spB)


def dilated_model(model: Model) -> Model:
    """The model in dilated time: state [x; σ], time τ, dynamics [σ f(σ τ, x, u); 0]."""
    sigma, tau = ca.SX.sym("t_f"), ca.SX.sym("tau")
    f = ca.substitute(model.f, model.t, sigma * tau)
    return dataclasses.replace(model, t=tau, x=ca.vertcat(model.x, sigma), f=ca.vertcat(sigma * f, 0), _cache={})


def dilated_step(dm: Model, dtau: float, substeps: int, cse: bool = True) -> ca.Function:
    """``step1_aug(tau0, [x; σ], u) -> [x; σ]⁺``: the RK4-ZOH step of the dilated model ``dm``
    (:func:`dilated_model`) over Δτ, what the free-final-time ``step1`` and export-c's C evaluate."""
    return ca.Function(
        "step1_aug", [dm.t, dm.x, dm.u], [rk4_step(dm.f_function(), dm.t, dm.x, dm.u, dtau, substeps)], {"cse": cse}
    )


def _split_dilated(Ap: Pattern, Bp: Pattern, nx: int) -> tuple[Pattern, Pattern, Pattern, int]:
    """The augmented patterns split into A (x columns), S (σ column) and B; checks the structure
    the slicing of the nonzeros relies on (CSC order: x columns first, σ⁺ = σ last)."""
    in_x = Ap.cols < nx
    nnzA = int(in_x.sum())
    S_rows = Ap.rows[~in_x]
    if (
        np.any(Ap.rows[in_x] >= nx)
        or not np.all(in_x[:nnzA])
        or S_rows[-1] != nx
        or np.any(S_rows[:-1] >= nx)
        or np.any(Bp.rows >= nx)
    ):
        raise AssertionError("internal: unexpected structure of the dilated Jacobians")
    A = Pattern((nx, nx), Ap.rows[:nnzA], Ap.cols[:nnzA])
    S = Pattern((nx, 1), S_rows[:-1], np.zeros(S_rows.size - 1, dtype=np.int64))
    B = Pattern((nx, Bp.shape[1]), Bp.rows, Bp.cols)
    return A, S, B, nnzA


def build_symbolic(
    model: Model, t_f: float, K: int, substeps: int, parallel: str = "serial", cse: bool = True, free_time: bool = False
) -> SymbolicDiscretizer:
    """All discretizer functions (the VM path; codegen compiles exactly these).

    - ``trajectory(X, U) -> (Xn, A_nz, B_nz, Z, S, C_nz, D_nz, R)``: the interval map over the
      K - 1 intervals and the non-convex linearization at the K nodes, in one call;
    - ``step(X, U) -> Xn`` and ``step1(t0, x, u) -> x_next``: F without Jacobians (rollouts).

    ``parallel`` is CasADi's map parallelization for the interval map ("serial" or "openmp").
    ``cse`` eliminates common subexpressions (a faster VM; ~30 ms to build). The cache key is
    computed from the functions without it, so a warm load skips that work.

    With ``free_time`` every function takes the final time σ as a last input and ``trajectory``
    returns S_nz (K-1, nnzS) last (``t_f`` is then unused: the map is in τ).
    """
    if free_time:
        return _build_free_time(model, K, substeps, parallel, cse)
    dt = t_f / (K - 1)
    x, u, t = model.x, model.u, model.t
    interval, Ap, Bp = _interval(model, dt, substeps, cse)
    step1 = ca.Function(
        "step1",
        [t, x, u],
        [rk4_step(model.f_function(), t, x, u, dt, substeps)],
        ["t0", "x", "u"],
        ["x_next"],
        {"cse": cse},
    )
    # the model's non-convex rows, then the between-node rows of its ``continuous`` constraints
    nc = [c for c in model.constraints if c.kind == "nonconvex"] + between_node_constraints(model, dt, substeps)
    s = ca.vertcat(*[c.expr for c in nc]) if nc else ca.SX(0, 1)
    C, D = ca.jacobian(s, x), ca.jacobian(s, u)
    r = s - ca.mtimes(C, x) - ca.mtimes(D, u)
    lin1 = ca.Function(
        "lin1", [x, u], [s, nonzeros(C), nonzeros(D), r], ["x", "u"], ["s", "C_nz", "D_nz", "r"], {"cse": cse}
    )

    X = ca.MX.sym("X", model.nx, K)
    U = ca.MX.sym("U", model.nu, K)
    T0 = ca.DM(np.arange(K - 1)[None, :] * dt)
    dmap = interval.map("interval_map", parallel, K - 1, [], [])
    lmap = lin1.map("lin_map", "serial", K, [], [])
    outs = list(dmap(T0, X[:, : K - 1], U[:, : K - 1])) + list(lmap(X, U))
    trajectory = ca.Function(
        "trajectory", [X, U], outs, ["X", "U"], ["Xn", "A_nz", "B_nz", "Z", "S", "C_nz", "D_nz", "R"]
    )
    smap = step1.map("step_map", "serial", K - 1, [], [])
    step = ca.Function("step", [X, U], [smap(T0, X[:, : K - 1], U[:, : K - 1])], ["X", "U"], ["Xn"])
    funcs = {"trajectory": trajectory, "step": step, "step1": step1}
    return SymbolicDiscretizer(
        funcs, Ap, Bp, Pattern.of(C.sparsity()), Pattern.of(D.sparsity()), int(s.shape[0]), K, dt, nc
    )


def _build_free_time(model: Model, K: int, substeps: int, parallel: str, cse: bool) -> SymbolicDiscretizer:
    """:func:`build_symbolic` in dilated time (see the module docstring)."""
    nx = model.nx
    dm = dilated_model(model)
    dtau = 1.0 / (K - 1)
    interval, Ap_aug, Bp_aug = _interval(dm, dtau, substeps, cse)
    Ap, Sp, Bp, nnzA = _split_dilated(Ap_aug, Bp_aug, nx)
    t0, x, u, sig = ca.MX.sym("t0"), ca.MX.sym("x", nx), ca.MX.sym("u", model.nu), ca.MX.sym("t_f")
    xn, A_nz, B_nz, z = interval(t0, ca.vertcat(x, sig), u)
    free_interval = ca.Function(
        "interval", [t0, x, u, sig], [xn[:nx], A_nz[:nnzA], B_nz, z[:nx], A_nz[nnzA : A_nz.shape[0] - 1]]
    )
    step1_aug = dilated_step(dm, dtau, substeps, cse)
    step1 = ca.Function(
        "step1", [t0, x, u, sig], [step1_aug(t0, ca.vertcat(x, sig), u)[:nx]], ["t0", "x", "u", "t_f"], ["x_next"]
    )
    # the model's non-convex rows, then the between-node rows, on the dilated interval
    nc = [c for c in model.constraints if c.kind == "nonconvex"] + between_node_constraints(model, dtau, substeps, dm)
    s = ca.vertcat(*[c.expr for c in nc]) if nc else ca.SX(0, 1)
    C, D = ca.jacobian(s, model.x), ca.jacobian(s, model.u)
    sigma = dm.x[nx]  # the dilated model's σ symbol, the one the between-node rows contain
    E = ca.jacobian(s, sigma)
    X, U, T = ca.MX.sym("X", nx, K), ca.MX.sym("U", model.nu, K), ca.MX.sym("t_f")
    TAU = ca.DM(np.arange(K - 1)[None, :] * dtau)
    dmap = free_interval.map("interval_map", parallel, K - 1, [3], [])
    Xn, A_o, B_o, Z, S_o = dmap(TAU, X[:, : K - 1], U[:, : K - 1], T)
    names = ["Xn", "A_nz", "B_nz", "Z", "S", "C_nz", "D_nz", "R", "S_nz"]
    if E.nnz():  # rows in σ: r_k = s − C x̄ − D ū − E σ̄, and E_k as a last output
        r = s - ca.mtimes(C, model.x) - ca.mtimes(D, model.u) - ca.mtimes(E, sigma)
        lin1 = ca.Function(
            "lin1", [model.x, model.u, sigma], [s, nonzeros(C), nonzeros(D), r, nonzeros(E)], {"cse": cse}
        )
        lin = list(lin1.map("lin_map", "serial", K, [2], [])(X, U, T))
        outs = [Xn, A_o, B_o, Z] + lin[:4] + [S_o, lin[4]]
        names.append("E_nz")
    else:
        r = s - ca.mtimes(C, model.x) - ca.mtimes(D, model.u)
        lin1 = ca.Function("lin1", [model.x, model.u], [s, nonzeros(C), nonzeros(D), r], {"cse": cse})
        outs = [Xn, A_o, B_o, Z] + list(lin1.map("lin_map", "serial", K, [], [])(X, U)) + [S_o]
    trajectory = ca.Function("trajectory", [X, U, T], outs, ["X", "U", "t_f"], names)
    smap = step1.map("step_map", "serial", K - 1, [3], [])
    step = ca.Function("step", [X, U, T], [smap(TAU, X[:, : K - 1], U[:, : K - 1], T)], ["X", "U", "t_f"], ["Xn"])
    return SymbolicDiscretizer(
        {"trajectory": trajectory, "step": step, "step1": step1},
        Ap,
        Bp,
        Pattern.of(C.sparsity()),
        Pattern.of(D.sparsity()),
        int(s.shape[0]),
        K,
        dtau,
        nc,
        S_pattern=Sp,
        E_pattern=Pattern.of(E.sparsity()) if E.nnz() else None,
    )


@dataclass
class Discretization:
    """The linearized discrete model along one reference trajectory (K nodes)."""

    x_next: np.ndarray  # (K-1, nx)  F(x̄_k, ū_k)
    A_nz: np.ndarray  # (K-1, nnzA)
    B_nz: np.ndarray  # (K-1, nnzB)
    z: np.ndarray  # (K-1, nx)
    A_pattern: Pattern
    B_pattern: Pattern
    s: np.ndarray  # (K, ns)   non-convex constraint values at the reference
    C_nz: np.ndarray  # (K, nnzC)
    D_nz: np.ndarray  # (K, nnzD)
    r: np.ndarray  # (K, ns)
    C_pattern: Pattern
    D_pattern: Pattern
    S_nz: np.ndarray | None = None  # (K-1, nnzS) ∂F/∂t_f (free final time)
    t_f: float | None = None  # the reference's final time (free final time)
    S_pattern: Pattern | None = None
    E_nz: np.ndarray | None = None  # (K, nnzE) ∂s/∂t_f of the non-convex rows (free final time)
    E_pattern: Pattern | None = None
    # the reference (X̄, Ū) itself (free final time: the running cost is linearized about it,
    # gps_casadi.spec.cost); None with a fixed final time
    X_ref: np.ndarray | None = None
    U_ref: np.ndarray | None = None

    def S_nonzeros(self) -> np.ndarray:
        """The nonzeros of S_k = ∂F/∂t_f, (K-1, nnzS) (free final time only)."""
        if self.S_nz is None:
            raise AssertionError("internal: S_nz asked of a fixed-final-time discretization")
        return self.S_nz

    def reference(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(X̄, Ū, t̄_f) of the reference (free final time only)."""
        if self.X_ref is None or self.U_ref is None:
            raise AssertionError("internal: the reference asked of a fixed-final-time discretization")
        return self.X_ref, self.U_ref, self.reference_t_f()

    def reference_t_f(self) -> float:
        """The reference's final time (free final time only)."""
        if self.t_f is None:
            raise AssertionError("internal: t_f asked of a fixed-final-time discretization")
        return self.t_f

    @property
    def S(self) -> np.ndarray:
        """S_k = ∂F/∂t_f as (K-1, nx) (free final time)."""
        if self.S_pattern is None:
            raise AssertionError("internal: S asked of a fixed-final-time discretization")
        return self.S_pattern.dense(self.S_nonzeros())[..., 0]

    @property
    def A(self) -> np.ndarray:
        return self.A_pattern.dense(self.A_nz)

    @property
    def B(self) -> np.ndarray:
        return self.B_pattern.dense(self.B_nz)

    @property
    def C(self) -> np.ndarray:
        return self.C_pattern.dense(self.C_nz)

    @property
    def D(self) -> np.ndarray:
        return self.D_pattern.dense(self.D_nz)

    def defects(self, X: np.ndarray) -> np.ndarray:
        """x_{k+1} − F(x_k, u_k) of the reference itself: (K-1, nx)."""
        return X[1:] - self.x_next


class BufferedFunction:
    """Zero-copy evaluation of a CasADi Function on numpy arrays (``Function.buffer``).

    A CasADi (rows × cols) matrix is column-major, which is exactly a C-ordered numpy array of
    shape (cols, rows): a trajectory X of shape (K, nx) *is* the nx × K matrix CasADi wants, and
    outputs come back as (K-1, nx) etc. without transposes. Inputs are copied into bound arrays;
    outputs are returned as fresh copies.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.args = [np.zeros((fn.size2_in(i), fn.size1_in(i))) for i in range(fn.n_in())]
        self.res = [np.zeros((fn.size2_out(i), fn.size1_out(i))) for i in range(fn.n_out())]
        for i in range(fn.n_out()):
            if fn.nnz_out(i) != fn.numel_out(i):
                raise ValueError(f"{fn.name()}: output {i} must be dense for buffered evaluation")
        self.buf, self.trigger = fn.buffer()
        # casadi's stub wants a size (optional at runtime); numpy's has no __buffer__ before Python 3.12
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        for a, x in zip(self.args, inputs, strict=False):
            np.copyto(a, np.reshape(x, a.shape))
        self.trigger()
        return [r.copy() for r in self.res]


class Discretizer:
    """Evaluates the (compiled or VM) discretizer functions on numpy trajectories."""

    def __init__(self, sym: SymbolicDiscretizer, functions: dict[str, ca.Function], kind: str):
        self.sym = sym
        self.functions = functions
        self.kind = kind  # "compiled" or "vm"
        self.K = sym.K
        self.dt = sym.dt
        self._trajectory = BufferedFunction(functions["trajectory"])
        self._step = BufferedFunction(functions["step"])
        self._step1 = BufferedFunction(functions["step1"])

    def __getstate__(self) -> dict:
        raise TypeError("Discretizer holds loaded C libraries; pass the Problem and call load_discretizer()")

    @property
    def free_time(self) -> bool:
        return self.sym.free_time

    def _tf(self, t_f: float | None) -> tuple[np.ndarray, ...]:
        """The extra input of the free-final-time functions (none with a fixed horizon)."""
        if not self.free_time:
            return ()
        if t_f is None:
            raise ValueError("a free-final-time discretizer needs the final time t_f")
        return (np.array([float(t_f)]),)

    def discretize(self, X: np.ndarray, U: np.ndarray, t_f: float | None = None) -> Discretization:
        """Linearize along the reference (X: (K, nx), U: (K, nu); its t_f with a free final time)."""
        out = self._trajectory(X, U, *self._tf(t_f))
        t_ref = float(t_f) if self.free_time and t_f is not None else None  # _tf refused a missing t_f
        Xn, A, B, Z, S, C, D, R = out[:8]
        s = self.sym
        return Discretization(
            Xn,
            A,
            B,
            Z,
            s.A_pattern,
            s.B_pattern,
            S,
            C,
            D,
            R,
            s.C_pattern,
            s.D_pattern,
            S_nz=out[8] if self.free_time else None,
            t_f=t_ref,
            S_pattern=s.S_pattern,
            X_ref=np.array(X, dtype=float) if self.free_time else None,
            U_ref=np.array(U, dtype=float) if self.free_time else None,
            E_nz=out[9] if s.E_pattern is not None else None,
            E_pattern=s.E_pattern,
        )

    def step_all(self, X: np.ndarray, U: np.ndarray, t_f: float | None = None) -> np.ndarray:
        """F(x_k, u_k) for k = 0..K-2 (no Jacobians): (K-1, nx)."""
        return self._step(X, U, *self._tf(t_f))[0]

    def step(self, k: int, x: np.ndarray, u: np.ndarray, t_f: float | None = None) -> np.ndarray:
        """One interval from node k: F(t_k, x, u) (τ_k = k Δτ and t_f with a free final time)."""
        return self._step1(np.array([k * self.dt]), x, u, *self._tf(t_f))[0].ravel()


def load_discretizer(
    model: Model,
    t_f: float,
    K: int,
    substeps: int,
    compiled: bool = True,
    cache=None,
    allow_vm: bool = True,
    free_time: bool = False,
) -> tuple[Discretizer, BuildResult]:
    """Build the symbolic discretizer and, with ``compiled``, compile and load it (cached);
    without a C compiler, CasADi's VM with a warning, or a CompileError unless ``allow_vm``.

    Returns the :class:`Discretizer` and the :class:`~gps_casadi.dynamics.codegen.BuildResult`.
    ``free_time``: the dilated map (module docstring), whose functions take t_f as an input.
    """
    if not compiled:
        sym = build_symbolic(model, t_f, K, substeps, free_time=free_time)
        return Discretizer(sym, sym.functions, "vm"), BuildResult(sym.functions, "vm", None, None, False, 0.0, "")
    # The key comes from the plain functions (cheap to build); the CSE'd ones, identical in
    # value, are built and compiled only on a cache miss.
    plain = build_symbolic(model, t_f, K, substeps, cse=False, free_time=free_time)
    res = compile_functions(
        plain.functions,
        cache=cache,
        key_tag="cse=1",
        allow_vm=allow_vm,
        build=lambda: build_symbolic(model, t_f, K, substeps, free_time=free_time).functions,
    )
    return Discretizer(plain, res.functions, res.kind), res


def standalone_function(model: Model, t_f: float, K: int, substeps: int) -> ca.Function:
    """``gps_discretize(t0, x, u) -> (x_next, A, B)`` with dense A, B, for standalone C.

    The same chained-substep kernel as the cached library, so the C stays small and quick to build.
    """
    interval, Ap, Bp = _interval(model, t_f / (K - 1), substeps)
    t = ca.MX.sym("t0")
    x = ca.MX.sym("x", model.nx)
    u = ca.MX.sym("u", model.nu)
    xn, A_nz, B_nz, _ = interval(t, x, u)
    A = ca.densify(ca.MX(ca.Sparsity.triplet(model.nx, model.nx, Ap.rows.tolist(), Ap.cols.tolist()), A_nz))
    B = ca.densify(ca.MX(ca.Sparsity.triplet(model.nx, model.nu, Bp.rows.tolist(), Bp.cols.tolist()), B_nz))
    return ca.Function("gps_discretize", [t, x, u], [xn, A, B], ["t0", "x", "u"], ["x_next", "A", "B"])


def standalone_free_time_function(model: Model, K: int, substeps: int) -> ca.Function:
    """``(tau0, x, u, t_f) -> (x_next, A, B, S)`` of the dilated map with dense A, B and S = ∂F/∂t_f
    (a column), for standalone C: the interval kernel of :func:`_build_free_time` (the augmented
    state [x; σ], Δτ = 1/(K − 1)), with the augmented A split into A and S as there."""
    nx = model.nx
    interval, Ap_aug, Bp_aug = _interval(dilated_model(model), 1.0 / (K - 1), substeps)
    t = ca.MX.sym("tau0")
    x = ca.MX.sym("x", nx)
    u = ca.MX.sym("u", model.nu)
    sig = ca.MX.sym("t_f")
    xn, A_nz, B_nz, _ = interval(t, ca.vertcat(x, sig), u)
    n = nx + 1
    A_aug = ca.densify(ca.MX(ca.Sparsity.triplet(n, n, Ap_aug.rows.tolist(), Ap_aug.cols.tolist()), A_nz))
    B_aug = ca.densify(ca.MX(ca.Sparsity.triplet(n, model.nu, Bp_aug.rows.tolist(), Bp_aug.cols.tolist()), B_nz))
    return ca.Function(
        "gps_discretize_free",
        [t, x, u, sig],
        [xn[:nx], A_aug[:nx, :nx], B_aug[:nx, :], A_aug[:nx, nx]],
        ["tau0", "x", "u", "t_f"],
        ["x_next", "A", "B", "S"],
    )
