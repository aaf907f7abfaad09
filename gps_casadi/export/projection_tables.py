"""The deployed input projection as constant C tables, and the choice of its C algorithm.

The rows are exactly those of :class:`gps_casadi.learning.projection.InputProjection` (the
constraints that involve the input only), in its order, and so is the choice of the closed form:
the structure (balls, a cone with its vertex at 0, minimum-norm shells) is recognized once, in
:mod:`gps_casadi.learning.projection_forms`, and the C computes what that module computes. Three
C algorithms exist (``PROJECTION`` in the header):

- 0, identity: ``gps.network.project_inputs`` is off, or the model has no input-only constraint;
- 1, closed form: ``InputProjection.closed_form`` (every row a ball ``‖u_S‖ ≤ R``, a circular
  cone with its vertex at 0, at most one, a shell ``R_min − ‖u_S‖ ≤ 0`` inside every ball, all
  on the same components S, or a box row bounding one input outside S): the boxed inputs are
  clipped to the node's box and on S the projection is P_B(P_K(v_S)), rescaled to R_min when it
  lies inside the shell, in the same floating-point operations as
  ``projection_forms.project_closed_form``;
- 2, general: a dense interior-point QP solver in C over the linear and SOC rows, with the
  non-convex rows linearized as in ``project_one``, and the same KKT polish as Python's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..learning.projection import InputProjection
from ..learning.projection_forms import ROLE_BOX, ClosedFormRole, NodeForm


@dataclass
class ProjectionTables:
    """Everything the C projection needs: the row tables and the algorithm."""

    mode: int  # 0 identity, 1 closed form, 2 interior-point QP
    names: list[str]
    nodes: np.ndarray  # (n_con, K) 0/1: constraint i applies at node k
    lin_G: np.ndarray  # (n_lin, nu): rows G_u u + g_0 <= 0
    lin_g: np.ndarray
    lin_con: list[int]
    soc_dim: list[int]  # per SOC constraint: rows of E = G_u u + g_0 ∈ SOC
    soc_off: list[int]
    soc_G: np.ndarray  # (soc_rows, nu)
    soc_g: np.ndarray
    soc_con: list[int]
    nc_con: list[int]  # per non-convex constraint: its rows in the stacked s(u)
    nc_first: list[int]
    nc_count: list[int]
    nonconvex: ca.Function | None  # u -> (s, dense ∂s/∂u), stacked over the non-convex rows
    roles: list[ClosedFormRole] = field(default_factory=list)
    forms: list[NodeForm] = field(default_factory=list)  # closed form: per node (its box, its support)

    @property
    def has_boxes(self) -> bool:
        return any(r.role == ROLE_BOX for r in self.roles)

    @property
    def cf_support(self) -> tuple[int, ...]:
        """The components of the ball, cone and shell rows (() without them)."""
        return self.forms[0].support if self.forms else ()

    @property
    def description(self) -> str:
        if self.mode == 0:
            return "none (identity): " + ("no input-only constraint" if not self.names else "project_inputs is off")
        kinds = ", ".join(self.names)
        if self.mode == 1:
            how = {
                (False, True): "u = P_ball(P_cone(v)), scaled to R_min when inside the minimum-norm shell",
                (True, False): "u clipped to the node's box lo <= u <= hi (per-input bounds)",
                (True, True): "the boxed inputs clipped to the node's box, and on the inputs "
                f"{list(self.cf_support)} u = P_ball(P_cone(v)), scaled to R_min when inside the minimum-norm shell",
            }[(self.has_boxes, bool(self.cf_support))]
            return (
                f"closed form over [{kinds}]: {how}, as gps_casadi.learning.projection_forms.project_closed_form "
                "(docs/export-c.md)"
            )
        return (
            f"interior-point QP (Mehrotra, Nesterov-Todd scaling) and KKT polish over [{kinds}], non-convex "
            "rows linearized as in gps_casadi.learning.projection.project_one (docs/export-c.md)"
        )


def projection_tables(model, K: int, project_inputs: bool, force_general: bool = False) -> ProjectionTables:
    """The C tables of InputProjection(model, K) and the algorithm (``force_general``: never closed form)."""
    proj = InputProjection(model, K)
    nu = model.nu
    lin_G, lin_g, lin_con = [], [], []
    soc_dim, soc_off, soc_g, soc_con = [], [], [], []
    soc_G: list[np.ndarray] = []
    nc_con, nc_first, nc_count, nc_s, nc_J = [], [], [], [], []
    u = ca.SX.sym("u", nu)
    n_soc_rows = n_nc_rows = 0
    for i, r in enumerate(proj.rows):
        if r.kind == "linear":
            for G_row, g in zip(np.atleast_2d(r.G_u), np.atleast_1d(r.g_0), strict=False):
                lin_G.append(G_row)
                lin_g.append(float(g))
                lin_con.append(i)
        elif r.kind == "soc":
            G, g = np.atleast_2d(r.G_u), np.atleast_1d(r.g_0)
            soc_dim.append(len(g))
            soc_off.append(n_soc_rows)
            soc_G.extend(G)
            soc_g.extend(g.tolist())
            soc_con.append(i)
            n_soc_rows += len(g)
        else:
            s, J = r.function()(u)
            nc_s.append(s)
            nc_J.append(ca.densify(J))
            nc_con.append(i)
            nc_first.append(n_nc_rows)
            nc_count.append(int(s.shape[0]))
            n_nc_rows += int(s.shape[0])
    nonconvex = None
    if nc_s:
        nonconvex = ca.Function(
            "nonconvex", [u], [ca.vertcat(*nc_s), ca.densify(ca.vertcat(*nc_J))], ["u"], ["s", "J"], {"cse": True}
        )
    if not project_inputs or not proj.rows:
        mode = 0
    elif not force_general and proj.closed_form:
        mode = 1
    else:
        mode = 2
    return ProjectionTables(
        mode,
        proj.names,
        proj.nodes,
        np.reshape(lin_G, (-1, nu)),
        np.asarray(lin_g, float),
        lin_con,
        soc_dim,
        soc_off,
        np.reshape(soc_G, (-1, nu)),
        np.asarray(soc_g, float),
        soc_con,
        nc_con,
        nc_first,
        nc_count,
        nonconvex,
        list(proj.roles),
        list(proj.forms),
    )
