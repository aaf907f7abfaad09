"""The deployed projection as a differentiable torch function, for a fit through it.

The deployed policy is u = Proj_𝒰(π_θ(x)) (:mod:`.projection`); a fit of the raw network to the
labels, min ‖π_θ(x) − u‖², leaves the policy that is deployed unfitted where the network leaves
𝒰 (the rocket's optimum rides T_min and the gimbal cone; the projection's cuts bias the closed
loop). ``gps.train.polish_loss: projected`` fits min ‖Proj_𝒰(π_θ(x)) − u‖² instead (``both``: the mean
of that and the raw loss), which needs Proj_𝒰 in torch with its gradient (decision record 0046).

Only the closed form of :mod:`.projection_forms` is provided: a clip on boxed components, then on
the support S of the norm rows u_S ↦ P_shell(P_ball(P_cone(u_S))), each a few smooth pieces
selected by the point's position (the gradient is that of the piece the point is in; on a boundary
between pieces torch takes the piece ``torch.where`` selects, a set of measure zero). The general
path (Clarabel and a Newton polish) has no such form and is refused, as is a problem whose nodes
have different closed forms: the fit's rows are flattened over the nodes and carry no node index
(:func:`polish_loss`). Inputs whose worst violation is ≤ FEASIBLE_TOL are passed through
unchanged, as :class:`~.projection.InputProjection` passes them.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..errors import InputError
from ..spec.problem import Problem
from .network import ProjectedLoss
from .projection import InputProjection
from .projection_forms import FEASIBLE_TOL, ROLE_SHELL, NodeForm


def _safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    """√max(x, tiny) with tiny the dtype's smallest normal number: the gradient of ‖w‖ stays
    finite at w = 0, where the result is never selected (a float64 constant such as 1e-300
    would round to 0 in a float32 fit, and 0 · ∞ would put NaN in the network's gradient)."""
    return torch.sqrt(torch.clamp(x, min=torch.finfo(x.dtype).tiny))


class TorchProjection:
    """Proj_𝒰 of one closed form (every node's): a batch (n, nu) of raw outputs to (n, nu).

    ``rows``: the affine input-only rows (kind, G_u, g_0) and the shells' (support, R_min), for
    the feasibility test; ``form``: the closed form that projects the others."""

    def __init__(self, proj: InputProjection):
        if not proj.rows:
            raise ValueError("no input-only constraint to project onto")
        if not proj.closed_form:
            raise ValueError("the input-only constraints have no closed-form projection")
        forms = set(proj.forms)
        if len(forms) != 1:
            raise ValueError("the closed form differs between nodes and the fit's rows carry no node index")
        if any(not np.all(proj.nodes[i]) for i in range(len(proj.rows))):
            # an identical form at every node with a row active only at some: impossible in
            # node_form's reduction except for a redundant row; refused rather than reasoned about
            raise ValueError("an input-only constraint applies at some nodes only")
        self.form: NodeForm = forms.pop()
        self.nu = proj.nu
        self._affine = [
            (r.kind, np.atleast_2d(r.G_u).astype(float), np.atleast_1d(r.g_0).astype(float))
            for r in proj.rows
            if r.kind in ("linear", "soc")
        ]
        self._shells = [(role.support, role.radius) for role in proj.roles if role.role == ROLE_SHELL]
        self._cache: dict[tuple[torch.dtype, torch.device], dict[str, object]] = {}

    def _tensors(self, like: torch.Tensor) -> dict[str, object]:
        """The form's constants in ``like``'s dtype and device (built once per pair)."""
        key = (like.dtype, like.device)
        if key not in self._cache:
            f = self.form

            def t(a: object) -> torch.Tensor:
                return torch.as_tensor(np.asarray(a, float), dtype=like.dtype, device=like.device)

            self._cache[key] = {
                "lo": t(f.lo) if f.lo else None,
                "hi": t(f.hi) if f.hi else None,
                "S": torch.as_tensor(f.support, dtype=torch.long, device=like.device),
                "axis": t(f.axis) if f.axis is not None else None,
                "affine": [(kind, t(G), t(g)) for kind, G, g in self._affine],
                "shells": [(torch.as_tensor(S, dtype=torch.long, device=like.device), R) for S, R in self._shells],
            }
        return self._cache[key]

    def residual(self, V: torch.Tensor) -> torch.Tensor:
        """Per row of V: the worst violation of the input-only rows (≤ 0 feasible), as
        :meth:`InputProjection.residual` computes it (the shells as R_min − ‖u_S‖)."""
        c = self._tensors(V)
        worst = torch.full(V.shape[:1], -math.inf, dtype=V.dtype, device=V.device)
        for kind, G, g in c["affine"]:  # type: ignore[attr-defined]
            E = V @ G.T + g
            if kind == "linear":
                worst = torch.maximum(worst, E.max(dim=1).values)
            else:
                worst = torch.maximum(worst, torch.linalg.vector_norm(E[:, 1:], dim=1) - E[:, 0])
        for S, R in c["shells"]:  # type: ignore[attr-defined]
            worst = torch.maximum(worst, R - torch.linalg.vector_norm(V[:, S], dim=1))
        return worst

    def __call__(self, V: torch.Tensor) -> torch.Tensor:
        """Proj_𝒰(v) for every row v of V; rows feasible to FEASIBLE_TOL unchanged."""
        with torch.no_grad():
            move = self.residual(V) > FEASIBLE_TOL
        return torch.where(move[:, None], self.project(V), V)

    def project(self, V: torch.Tensor) -> torch.Tensor:
        """:func:`~.projection_forms.project_closed_form` of every row (feasible or not)."""
        c = self._tensors(V)
        U = V
        if c["lo"] is not None:
            U = torch.minimum(torch.maximum(U, c["lo"]), c["hi"])  # type: ignore[arg-type]
        S = c["S"]
        if len(self.form.support):
            U = U.clone() if U is V else U
            U[:, S] = self._norm_forms(U[:, S], c["axis"])  # type: ignore[index, arg-type]
        return U

    def _norm_forms(self, P: torch.Tensor, axis: torch.Tensor | None) -> torch.Tensor:
        """:func:`~.projection_forms._project_norm_forms` on rows of the support's coordinates:
        the cone (inside: itself; in the polar cone: 0; else the foot on the boundary ray
        c (a + τ w/r), c = (t + τ r)/(1 + τ²)), the ball (scaled onto radius R), the shell
        (scaled onto R_min when R_min − ‖p‖ > FEASIBLE_TOL), and R_min along the nearest boundary
        ray for a point in the polar cone (:func:`~.projection_forms.polar_cone_point`)."""
        f = self.form
        U = P
        polar_point = None
        if axis is not None:
            tau = f.tan
            t = P @ axis
            W = P - t[:, None] * axis
            r = _safe_sqrt((W * W).sum(dim=1))
            r_exact = torch.sqrt((W * W).sum(dim=1))
            c = (t + tau * r) / (1.0 + tau * tau)
            ray = c[:, None] * (axis + tau * W / r[:, None])
            inside = (r_exact <= tau * t)[:, None]
            polar = (tau * r_exact <= -t)[:, None]
            U = torch.where(inside, P, torch.where(polar, torch.zeros_like(P), ray))
            if f.R_min > 0.0:
                edge = f.R_min * (axis + tau * W / r[:, None]) / math.sqrt(1.0 + tau * tau)
                polar_point = torch.where((r_exact > 0.0)[:, None], edge, (f.R_min * axis).expand_as(P))
        n2 = (U * U).sum(dim=1)
        n_exact = torch.sqrt(n2)
        n = _safe_sqrt(n2)
        at_zero = (n_exact == 0.0)[:, None]  # after the cone: the polar cone's 0 (or v = 0 itself)
        if math.isfinite(f.R):
            over = (n_exact > f.R)[:, None]
            U = torch.where(over, U * (f.R / n)[:, None], U)
            n2 = (U * U).sum(dim=1)
            n_exact = torch.sqrt(n2)
            n = _safe_sqrt(n2)
        if f.R_min > -math.inf:
            under = ((f.R_min - n_exact > FEASIBLE_TOL) & (n_exact > 0.0))[:, None]
            U = torch.where(under, U * (f.R_min / n)[:, None], U)
        if polar_point is not None:
            U = torch.where(at_zero, polar_point, U)
        return U


def polish_loss(problem: Problem) -> ProjectedLoss | None:
    """The polish's loss (``gps.train.polish_loss``): None for ``raw``, else the fit through the
    deployed projection (``projected``; ``both``: with the raw loss beside it). Refused in one
    line, naming the key, where that projection has no closed form the same at every node
    (:class:`TorchProjection`); the refusals of :mod:`gps_casadi.spec.problem` (``project_inputs``
    off, no input-only constraint, no polish) come first, at load time."""
    mode = problem.gps.train.polish_loss
    if mode == "raw":
        return None
    try:
        projection = TorchProjection(InputProjection(problem.model, problem.K))
    except ValueError as exc:
        raise InputError(
            f"{problem.file}: gps.train.polish_loss: expected raw for this model, got {mode} ({exc}; "
            "the fit through the projection needs its closed form, the same at every node)"
        ) from None
    return ProjectedLoss(projection, with_raw=mode == "both")
