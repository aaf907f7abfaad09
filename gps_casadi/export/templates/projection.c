/* ---------------------------------------------------------------------------------------------
 * Input projection u = argmin ½‖u − v‖² over the node's input-only constraints, the same
 * sequence as gps_casadi/projection.py (InputProjection.__call__ / project_one):
 *   1. an input whose worst violation is ≤ FEASIBLE_TOL is returned unchanged;
 *   2. otherwise the projection onto the convex rows (linear, SOC);
 *   3. while that point violates a non-convex row s(u) ≤ 0 (at most 3 times), the projection
 *      again with s linearized there: s(ū) + ∇s(ū)ᵀ(u − ū) ≤ 0.
 * ------------------------------------------------------------------------------------------- */
#if @P@_PROJECTION != 0
#define @P@_FEASIBLE_TOL 1e-9

/* Worst violation of the node's input-only rows (≤ 0: feasible), exactly as Python's residual(). */
static double @P@_residual(int k, const double u[@P@_NU]) {
  double worst = -HUGE_VAL;
  int i, j;
  for (i = 0; i < @P@_N_LIN; ++i) {
    double r = @P@_lin_g[i];
    if (!@P@_con_nodes[@P@_lin_con[i]][k]) continue;
    for (j = 0; j < @P@_NU; ++j) r += @P@_lin_G[i][j] * u[j];
    if (r > worst) worst = r;
  }
  for (i = 0; i < @P@_N_SOC; ++i) {
    /* E = G u + g; violation ‖E[1:]‖ − E[0] */
    double e0 = 0.0, n2 = 0.0;
    int r;
    if (!@P@_con_nodes[@P@_soc_con[i]][k]) continue;
    for (r = 0; r < @P@_soc_dim[i]; ++r) {
      int row = @P@_soc_off[i] + r;
      double e = @P@_soc_g[row];
      for (j = 0; j < @P@_NU; ++j) e += @P@_soc_G[row][j] * u[j];
      if (r == 0) e0 = e; else n2 += e * e;
    }
    if (sqrt(n2) - e0 > worst) worst = sqrt(n2) - e0;
  }
#if @P@_N_NC > 0
  {
    double s[@P@_NC_ROWS], J[@P@_NC_ROWS * @P@_NU];
    @P@_nonconvex_eval(u, s, J);
    for (i = 0; i < @P@_N_NC; ++i) {
      if (!@P@_con_nodes[@P@_nc_con[i]][k]) continue;
      for (j = 0; j < @P@_nc_count[i]; ++j)
        if (s[@P@_nc_first[i] + j] > worst) worst = s[@P@_nc_first[i] + j];
    }
  }
#endif
  return worst;
}

#if @P@_N_NC > 0 && @P@_PROJECTION == 2
/* max s(u) over the node's non-convex rows (−inf when none is active): Python's _nonconvex_residual. */
static double @P@_nonconvex_residual(int k, const double u[@P@_NU]) {
  double s[@P@_NC_ROWS], J[@P@_NC_ROWS * @P@_NU], worst = -HUGE_VAL;
  int i, j;
  @P@_nonconvex_eval(u, s, J);
  for (i = 0; i < @P@_N_NC; ++i) {
    if (!@P@_con_nodes[@P@_nc_con[i]][k]) continue;
    for (j = 0; j < @P@_nc_count[i]; ++j)
      if (s[@P@_nc_first[i] + j] > worst) worst = s[@P@_nc_first[i] + j];
  }
  return worst;
}

static int @P@_has_nonconvex(int k) {
  int i;
  for (i = 0; i < @P@_N_NC; ++i)
    if (@P@_con_nodes[@P@_nc_con[i]][k]) return 1;
  return 0;
}
#endif

#if @P@_PROJECTION == 2 || @P@_CF_NS > 0
static double @P@_dot(int n, const double *a, const double *b) {
  double s = 0.0;
  int i;
  for (i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}
#endif

#if @P@_PROJECTION == 1
/* ---- Closed form (the export detected box rows lo_j ≤ u_j ≤ hi_j, and on the components S,
 * disjoint from the boxed ones, balls ‖u_S‖ ≤ R, one circular cone with its vertex at 0 and
 * shells R_min − ‖u_S‖ ≤ 0, see docs/export-c.md). The set is then a product and the
 * projection separates: the clip on the boxed components, on S (CF_NS of them, cf_support)
 * with P_K the projection onto the cone and P_B onto the ball:
 *   convex step   p = P_B(P_K(v_S))      (exact for a ball centred on the cone's vertex);
 *   shell step    u_S = R_min p / ‖p‖    if R_min − ‖p‖ > FEASIBLE_TOL and p ≠ 0.
 * The shell step is the exact projection onto cone ∩ ball ∩ {pᵀu ≥ R_min ‖p‖}, the set Python
 * projects onto after linearizing s at p: v − u = (v − P_K v) + (1 − R_min/‖p‖) p lies in the
 * normal cone of that intersection at u (the first term is normal to the cone along the ray of
 * p, the second points out of the half-space), so the linearized QP has this u as its solution
 * and Python stops there, its residual being 0. At p = 0 ∇s is undefined and Python keeps p. */
#if @P@_CF_NS > 0

/* Projection onto {u : ‖u − (aᵀu) a‖ ≤ τ aᵀu}, the circular cone of unit axis a, tan(half-angle) τ. */
static void @P@_cone_project(const double a[@P@_CF_NS], double tau, double p[@P@_CF_NS]) {
  double t = @P@_dot(@P@_CF_NS, a, p), w[@P@_CF_NS], r, c;
  int j;
  for (j = 0; j < @P@_CF_NS; ++j) w[j] = p[j] - t * a[j];
  r = sqrt(@P@_dot(@P@_CF_NS, w, w));
  if (r <= tau * t) return;                    /* inside */
  if (tau * r <= -t) {                         /* in the polar cone: the vertex */
    for (j = 0; j < @P@_CF_NS; ++j) p[j] = 0.0;
    return;
  }
  c = (t + tau * r) / (1.0 + tau * tau);       /* onto the boundary ray through w */
  for (j = 0; j < @P@_CF_NS; ++j) p[j] = c * (a[j] + tau * w[j] / r);
}

/* cone ∩ ball ∩ shell on the components S: v and u in the coordinates of S (cf_support). */
static void @P@_project_norm_forms(int k, const double v[@P@_CF_NS], double u[@P@_CF_NS]) {
  double R = HUGE_VAL, R_min = -HUGE_VAL, n;
  int i, j, cone = -1;
  for (i = 0; i < @P@_N_CON; ++i) {
    if (!@P@_con_nodes[i][k]) continue;
    if (@P@_cf_role[i] == 1 && @P@_cf_radius[i] < R) R = @P@_cf_radius[i];
    if (@P@_cf_role[i] == 2) cone = i;
    if (@P@_cf_role[i] == 3 && @P@_cf_radius[i] > R_min) R_min = @P@_cf_radius[i];
  }
  for (j = 0; j < @P@_CF_NS; ++j) u[j] = v[j];
  if (cone >= 0) @P@_cone_project(@P@_cf_axis[cone], @P@_cf_tan[cone], u);
  n = sqrt(@P@_dot(@P@_CF_NS, u, u));
  if (n == 0.0 && R_min > 0.0 && cone >= 0) {
    /* v in the polar cone: P_K(v) = 0, where ∇‖u‖ is undefined. The exact (non-convex)
     * projection onto cone ∩ shell is R_min along the boundary ray nearest to v, the ray of
     * v's azimuth; with no azimuth (v on the axis) the axis itself. Python's answer here is
     * set by the direction from which Clarabel's iterates approach 0 and is not reproduced. */
    const double *a = @P@_cf_axis[cone];
    double tau = @P@_cf_tan[cone], t = @P@_dot(@P@_CF_NS, a, v), w[@P@_CF_NS], r;
    for (j = 0; j < @P@_CF_NS; ++j) w[j] = v[j] - t * a[j];
    r = sqrt(@P@_dot(@P@_CF_NS, w, w));
    for (j = 0; j < @P@_CF_NS; ++j) u[j] = R_min * (r > 0.0 ? (a[j] + tau * w[j] / r) / sqrt(1.0 + tau * tau) : a[j]);
    return;
  }
  if (n > R) {
    for (j = 0; j < @P@_CF_NS; ++j) u[j] *= R / n;
    n = sqrt(@P@_dot(@P@_CF_NS, u, u));
  }
  if (R_min - n > @P@_FEASIBLE_TOL && n > 0.0)
    for (j = 0; j < @P@_CF_NS; ++j) u[j] *= R_min / n;
}
#endif /* CF_NS > 0 */

/* Python's project_closed_form: the clip to the node's box (cf_lo, cf_hi; ±HUGE_VAL where a
 * component is not bounded, a NaN stays NaN), then S gathered from the clipped u, projected
 * and put back. */
static void @P@_project_closed_form(int k, const double v[@P@_NU], double u[@P@_NU]) {
  int j;
  for (j = 0; j < @P@_NU; ++j) u[j] = v[j];
#if @P@_CF_BOX
  for (j = 0; j < @P@_NU; ++j) {
    if (u[j] < @P@_cf_lo[k][j]) u[j] = @P@_cf_lo[k][j];
    else if (u[j] > @P@_cf_hi[k][j]) u[j] = @P@_cf_hi[k][j];
  }
#else
  (void)k;
#endif
#if @P@_CF_NS > 0
  {
    double vs[@P@_CF_NS], us[@P@_CF_NS];
    for (j = 0; j < @P@_CF_NS; ++j) vs[j] = u[@P@_cf_support[j]];
    @P@_project_norm_forms(k, vs, us);
    for (j = 0; j < @P@_CF_NS; ++j) u[@P@_cf_support[j]] = us[j];
  }
#endif
}

static void @P@_project(int k, const double v[@P@_NU], double u[@P@_NU]) {
  int j;
  if (@P@_residual(k, v) <= @P@_FEASIBLE_TOL) {
    for (j = 0; j < @P@_NU; ++j) u[j] = v[j];
    return;
  }
  @P@_project_closed_form(k, v, u);
}
#endif /* closed form */

#if @P@_PROJECTION == 2
/* ---- General path: a dense primal-dual interior-point method (Mehrotra predictor-corrector
 * with Nesterov-Todd scaling, the algorithm of CVXOPT's coneqp) for
 *     min ½‖u − v‖²  s.t.  G u + s = h,  s ∈ R₊^nl × Q^q1 × ... (second-order cones).
 * Each step solves (I + Gᵀ W⁻² G) Δu = rhs by Cholesky (NU × NU). The iterate with the smallest
 * scaled KKT residual is kept; it is "solved" below 1e-12 and accepted below 1e-8 (Clarabel's
 * AlmostSolved), else the caller keeps its fallback point, as Python does on a failed solve. */
#define @P@_QP_M (@P@_N_LIN + @P@_SOC_ROWS + @P@_NC_ROWS)
#define @P@_QP_MAXIT 60

typedef struct {
  int m, nl, nsoc;
  int dim[@P@_N_SOC + 1];
  double G[@P@_QP_M + 1][@P@_NU];
  double h[@P@_QP_M + 1];
} @P@_qp;

/* r = x ∘ y (Jordan product: elementwise on R₊, (xᵀy, x₀y₁ + y₀x₁) on a cone). */
static void @P@_jprod(const @P@_qp *q, const double *x, const double *y, double *r) {
  int i, b, o = q->nl;
  for (i = 0; i < q->nl; ++i) r[i] = x[i] * y[i];
  for (b = 0; b < q->nsoc; ++b) {
    int d = q->dim[b];
    r[o] = @P@_dot(d, x + o, y + o);
    for (i = 1; i < d; ++i) r[o + i] = x[o] * y[o + i] + y[o] * x[o + i];
    o += d;
  }
}

/* r solves l ∘ r = d. */
static void @P@_jdiv(const @P@_qp *q, const double *l, const double *d, double *r) {
  int i, b, o = q->nl;
  for (i = 0; i < q->nl; ++i) r[i] = d[i] / l[i];
  for (b = 0; b < q->nsoc; ++b) {
    int n = q->dim[b];
    double det = l[o] * l[o] - @P@_dot(n - 1, l + o + 1, l + o + 1);
    double r0 = (l[o] * d[o] - @P@_dot(n - 1, l + o + 1, d + o + 1)) / det;
    r[o] = r0;
    for (i = 1; i < n; ++i) r[o + i] = (d[o + i] - r0 * l[o + i]) / l[o];
    o += n;
  }
}

/* The identity e of the cone product, added with weight a. */
static void @P@_add_e(const @P@_qp *q, double a, double *x) {
  int i, b, o = q->nl;
  for (i = 0; i < q->nl; ++i) x[i] += a;
  for (b = 0; b < q->nsoc; ++b) { x[o] += a; o += q->dim[b]; }
}

/* The smallest eigenvalue: min over s_i, and x₀ − ‖x₁‖ per cone. */
static double @P@_lambda_min(const @P@_qp *q, const double *x) {
  double lo = HUGE_VAL;
  int i, b, o = q->nl;
  for (i = 0; i < q->nl; ++i) if (x[i] < lo) lo = x[i];
  for (b = 0; b < q->nsoc; ++b) {
    int d = q->dim[b];
    double e = x[o] - sqrt(@P@_dot(d - 1, x + o + 1, x + o + 1));
    if (e < lo) lo = e;
    o += d;
  }
  return lo;
}

/* The largest α with x + α d in the cone (HUGE_VAL if unbounded): the first positive root of
 * (x₀ + α d₀)² − ‖x₁ + α d₁‖² per cone (it is the exit point of the ray), and of x₀ + α d₀. */
static double @P@_max_step(const @P@_qp *q, const double *x, const double *d) {
  double amax = HUGE_VAL;
  int i, b, o = q->nl;
  for (i = 0; i < q->nl; ++i) if (d[i] < 0.0 && -x[i] / d[i] < amax) amax = -x[i] / d[i];
  for (b = 0; b < q->nsoc; ++b) {
    int n = q->dim[b];
    double A = d[o] * d[o] - @P@_dot(n - 1, d + o + 1, d + o + 1);
    double B = 2.0 * (x[o] * d[o] - @P@_dot(n - 1, x + o + 1, d + o + 1));
    double C = x[o] * x[o] - @P@_dot(n - 1, x + o + 1, x + o + 1);
    double roots[3];
    int nr = 0, r;
    if (fabs(A) < 1e-300) {
      if (B < 0.0) roots[nr++] = -C / B;
    } else {
      double disc = B * B - 4.0 * A * C;
      if (disc >= 0.0) {
        double qq = -0.5 * (B + (B >= 0.0 ? sqrt(disc) : -sqrt(disc)));
        roots[nr++] = qq / A;
        if (qq != 0.0) roots[nr++] = C / qq;
      }
    }
    if (d[o] < 0.0) roots[nr++] = -x[o] / d[o];
    for (r = 0; r < nr; ++r) if (roots[r] > 0.0 && roots[r] < amax) amax = roots[r];
    o += n;
  }
  return amax;
}

/* Nesterov-Todd scaling W (symmetric, block diagonal) with W z = W⁻¹ s = λ; dense m × m. For a
 * cone: W = β (2 w wᵀ − J), W⁻¹ = (2 J w wᵀ J − J) / β, J = diag(1, −1, ..., −1) (CVXOPT §4). */
static void @P@_nt_scaling(const @P@_qp *q, const double *s, const double *z, double W[][@P@_QP_M + 1],
                           double Wi[][@P@_QP_M + 1]) {
  int i, j, b, o = q->nl, m = q->m;
  for (i = 0; i < m; ++i) for (j = 0; j < m; ++j) { W[i][j] = 0.0; Wi[i][j] = 0.0; }
  for (i = 0; i < q->nl; ++i) { W[i][i] = sqrt(s[i] / z[i]); Wi[i][i] = 1.0 / W[i][i]; }
  for (b = 0; b < q->nsoc; ++b) {
    int n = q->dim[b];
    double w[@P@_QP_M + 1] = {0.0}, Jw[@P@_QP_M + 1] = {0.0};
    double a = sqrt(s[o] * s[o] - @P@_dot(n - 1, s + o + 1, s + o + 1));
    double c = sqrt(z[o] * z[o] - @P@_dot(n - 1, z + o + 1, z + o + 1));
    double g = sqrt((1.0 + @P@_dot(n, s + o, z + o) / (a * c)) / 2.0), beta = sqrt(a / c), nrm;
    for (i = 0; i < n; ++i) w[i] = (s[o + i] / a + (i == 0 ? 1.0 : -1.0) * z[o + i] / c) / (2.0 * g);
    w[0] += 1.0;
    nrm = sqrt(2.0 * w[0]);
    for (i = 0; i < n; ++i) { w[i] /= nrm; Jw[i] = (i == 0 ? 1.0 : -1.0) * w[i]; }
    for (i = 0; i < n; ++i) {
      for (j = 0; j < n; ++j) {
        double Jij = (i == j) ? (i == 0 ? 1.0 : -1.0) : 0.0;
        W[o + i][o + j] = beta * (2.0 * w[i] * w[j] - Jij);
        Wi[o + i][o + j] = (2.0 * Jw[i] * Jw[j] - Jij) / beta;
      }
    }
    o += n;
  }
}

/* y = M x for an m × m block matrix. */
static void @P@_matvec(int m, double M[][@P@_QP_M + 1], const double *x, double *y) {
  int i;
  for (i = 0; i < m; ++i) y[i] = @P@_dot(m, M[i], x);
}

/* In-place Cholesky of an NU × NU matrix; 0 if not positive definite. */
static int @P@_cholesky(double H[@P@_NU][@P@_NU]) {
  int i, j, l;
  for (j = 0; j < @P@_NU; ++j) {
    double d = H[j][j];
    for (l = 0; l < j; ++l) d -= H[j][l] * H[j][l];
    if (!(d > 0.0)) return 0;
    H[j][j] = sqrt(d);
    for (i = j + 1; i < @P@_NU; ++i) {
      double t = H[i][j];
      for (l = 0; l < j; ++l) t -= H[i][l] * H[j][l];
      H[i][j] = t / H[j][j];
    }
  }
  return 1;
}

static void @P@_cholesky_solve(double L[@P@_NU][@P@_NU], double b[@P@_NU]) {
  int i, l;
  for (i = 0; i < @P@_NU; ++i) { for (l = 0; l < i; ++l) b[i] -= L[i][l] * b[l]; b[i] /= L[i][i]; }
  for (i = @P@_NU - 1; i >= 0; --i) { for (l = i + 1; l < @P@_NU; ++l) b[i] -= L[l][i] * b[l]; b[i] /= L[i][i]; }
}

static double @P@_inf_norm(int n, const double *x) {
  double m = 0.0;
  int i;
  for (i = 0; i < n; ++i) {
    if (isnan(x[i])) return NAN;                /* NaN must not look small */
    if (fabs(x[i]) > m) m = fabs(x[i]);
  }
  return m;
}

/* The Newton direction for complementarity right-hand side ds:
 *   Δu = (I + MᵀM)⁻¹ (−r_x − Mᵀ(W⁻¹ r_s + λ \ ds)),  M = W⁻¹ G,
 *   Δz = W⁻¹ (M Δu + W⁻¹ r_s + λ \ ds),   Δs = −r_s − G Δu (keeps the primal residual exact). */
static void @P@_newton(const @P@_qp *q, double L[@P@_NU][@P@_NU], double M[][@P@_NU], double Wi[][@P@_QP_M + 1],
                       const double *lam, const double *rx, const double *rs, const double *ds,
                       double *du, double *dz, double *dsl) {
  double t[@P@_QP_M + 1], a[@P@_QP_M + 1], Wrs[@P@_QP_M + 1];
  int i, j, m = q->m;
  @P@_jdiv(q, lam, ds, t);
  @P@_matvec(m, Wi, rs, Wrs);
  for (i = 0; i < m; ++i) a[i] = Wrs[i] + t[i];
  for (j = 0; j < @P@_NU; ++j) {
    du[j] = -rx[j];
    for (i = 0; i < m; ++i) du[j] -= M[i][j] * a[i];
  }
  @P@_cholesky_solve(L, du);
  for (i = 0; i < m; ++i) a[i] += @P@_dot(@P@_NU, M[i], du);
  @P@_matvec(m, Wi, a, dz);
  for (i = 0; i < m; ++i) dsl[i] = -rs[i] - @P@_dot(@P@_NU, q->G[i], du);
}

/* Solve the n × n system A x = b in place (Gaussian elimination, partial pivoting); 0 if singular. */
static int @P@_gauss(int n, double A[][2 * @P@_NU], double *b) {
  int i, j, c, p;
  for (c = 0; c < n; ++c) {
    p = c;
    for (i = c + 1; i < n; ++i) if (fabs(A[i][c]) > fabs(A[p][c])) p = i;
    if (!(fabs(A[p][c]) > 1e-300)) return 0;
    if (p != c) {
      double t;
      for (j = 0; j < n; ++j) { t = A[c][j]; A[c][j] = A[p][j]; A[p][j] = t; }
      t = b[c]; b[c] = b[p]; b[p] = t;
    }
    for (i = c + 1; i < n; ++i) {
      double f = A[i][c] / A[c][c];
      for (j = c; j < n; ++j) A[i][j] -= f * A[c][j];
      b[i] -= f * b[c];
    }
  }
  for (i = n - 1; i >= 0; --i) {
    for (j = i + 1; j < n; ++j) b[i] -= A[i][j] * b[j];
    b[i] /= A[i][i];
  }
  return 1;
}

/* Polish of the interior-point answer: Newton on the KKT system of the rows active there, as
 * equalities c_j(u) = 0 (a linear row G_i u − h_i; a cone ‖s₁‖ − s₀ with s = h − G u, smooth
 * away from the apex):  [I + Σ y_j ∇²c_j, ∇cᵀ; ∇c, 0] [Δu; y] = [v − u; −c].
 * An interior-point method stops at a gap of ~1e-12 with u accurate to ~1e-6 along a curved
 * active row (Clarabel too); the polish brings it to round-off. It is kept only if the result
 * is feasible, its multipliers are ≥ 0 and it moved less than 1e-4; otherwise u is unchanged. */
static void @P@_polish(const @P@_qp *q, const double v[@P@_NU], double u[@P@_NU]) {
  int act[@P@_QP_M + 1], na = 0, i, j, l, b, o, it;
  double w[@P@_NU], y[2 * @P@_NU];
  for (i = 0; i < q->nl; ++i) {
    double s = q->h[i] - @P@_dot(@P@_NU, q->G[i], u);
    if (s <= 1e-7 * (1.0 + fabs(q->h[i]))) act[na++] = i;
  }
  for (b = 0, o = q->nl; b < q->nsoc; o += q->dim[b++]) {
    double s0 = q->h[o] - @P@_dot(@P@_NU, q->G[o], u), n1 = 0.0;
    for (i = 1; i < q->dim[b]; ++i) { double si = q->h[o + i] - @P@_dot(@P@_NU, q->G[o + i], u); n1 += si * si; }
    n1 = sqrt(n1);
    if (s0 - n1 > 1e-7 * (1.0 + s0)) continue;
    if (n1 <= 1e-6 * (1.0 + s0)) return;            /* at the apex: not smooth, keep u */
    act[na++] = -1 - b;                              /* cone b, first row o */
  }
  if (na == 0 || na > @P@_NU) return;
  for (j = 0; j < @P@_NU; ++j) w[j] = u[j];
  for (l = 0; l < na; ++l) y[l] = 0.0;
  for (it = 0; it < 8; ++it) {
    double K[2 * @P@_NU][2 * @P@_NU], r[2 * @P@_NU], cmax = 0.0;
    int n = @P@_NU + na;
    for (i = 0; i < n; ++i) for (j = 0; j < n; ++j) K[i][j] = (i == j && i < @P@_NU) ? 1.0 : 0.0;
    for (j = 0; j < @P@_NU; ++j) r[j] = v[j] - w[j];
    for (l = 0; l < na; ++l) {
      double grad[@P@_NU], c;
      if (act[l] >= 0) {
        const double *g = q->G[act[l]];
        c = @P@_dot(@P@_NU, g, w) - q->h[act[l]];
        for (j = 0; j < @P@_NU; ++j) grad[j] = g[j];
      } else {
        int bb = -1 - act[l], d = q->dim[bb], oo = q->nl, rr, a2;
        double s1[@P@_QP_M + 1], n1 = 0.0, s0;
        for (a2 = 0; a2 < bb; ++a2) oo += q->dim[a2];
        s0 = q->h[oo] - @P@_dot(@P@_NU, q->G[oo], w);
        for (rr = 1; rr < d; ++rr) { s1[rr] = q->h[oo + rr] - @P@_dot(@P@_NU, q->G[oo + rr], w); n1 += s1[rr] * s1[rr]; }
        n1 = sqrt(n1);
        if (!(n1 > 0.0)) return;
        c = n1 - s0;
        /* ∇c = G₀ − G₁ᵀ ŝ₁ ;  ∇²c = G₁ᵀ (I − ŝ₁ŝ₁ᵀ) G₁ / ‖s₁‖ */
        for (j = 0; j < @P@_NU; ++j) {
          grad[j] = q->G[oo][j];
          for (rr = 1; rr < d; ++rr) grad[j] -= q->G[oo + rr][j] * s1[rr] / n1;
        }
        for (i = 0; i < @P@_NU; ++i) for (j = 0; j < @P@_NU; ++j) {
          double hij = 0.0, gi = 0.0, gj = 0.0;
          for (rr = 1; rr < d; ++rr) {
            hij += q->G[oo + rr][i] * q->G[oo + rr][j];
            gi += q->G[oo + rr][i] * s1[rr] / n1;
            gj += q->G[oo + rr][j] * s1[rr] / n1;
          }
          K[i][j] += y[l] * (hij - gi * gj) / n1;
        }
      }
      for (j = 0; j < @P@_NU; ++j) { K[@P@_NU + l][j] = grad[j]; K[j][@P@_NU + l] = grad[j]; r[j] -= y[l] * grad[j]; }
      r[@P@_NU + l] = -c;
      if (fabs(c) > cmax) cmax = fabs(c);
    }
    if (!@P@_gauss(n, K, r)) return;
    for (j = 0; j < @P@_NU; ++j) w[j] += r[j];
    for (l = 0; l < na; ++l) y[l] += r[@P@_NU + l];
    if (@P@_inf_norm(n, r) <= 1e-15 * (1.0 + @P@_inf_norm(@P@_NU, w)) && cmax <= 1e-14) break;
  }
  for (l = 0; l < na; ++l) if (!(y[l] >= -1e-9)) return;           /* wrong active set */
  for (i = 0; i < @P@_NU; ++i) if (!(fabs(w[i] - u[i]) <= 1e-4)) return;
  for (i = 0; i < q->nl; ++i)                                           /* still feasible */
    if (@P@_dot(@P@_NU, q->G[i], w) - q->h[i] > 1e-12 * (1.0 + fabs(q->h[i]))) return;
  for (b = 0, o = q->nl; b < q->nsoc; o += q->dim[b++]) {
    double s0 = q->h[o] - @P@_dot(@P@_NU, q->G[o], w), n1 = 0.0;
    for (i = 1; i < q->dim[b]; ++i) { double si = q->h[o + i] - @P@_dot(@P@_NU, q->G[o + i], w); n1 += si * si; }
    if (sqrt(n1) - s0 > 1e-12 * (1.0 + fabs(s0))) return;
  }
  for (j = 0; j < @P@_NU; ++j) u[j] = w[j];
}

/* min ½‖u − v‖² over q; 1 if solved (u written), 0 otherwise (u untouched). */
static int @P@_qp_solve(const @P@_qp *q, const double v[@P@_NU], double u_out[@P@_NU]) {
  double u[@P@_NU], s[@P@_QP_M + 1], z[@P@_QP_M + 1], best[@P@_NU], best_merit = HUGE_VAL;
  double W[@P@_QP_M + 1][@P@_QP_M + 1], Wi[@P@_QP_M + 1][@P@_QP_M + 1], M[@P@_QP_M + 1][@P@_NU];
  double L[@P@_NU][@P@_NU], lam[@P@_QP_M + 1], rx[@P@_NU], rs[@P@_QP_M + 1];
  double du[@P@_NU], dz[@P@_QP_M + 1], ds[@P@_QP_M + 1], c[@P@_QP_M + 1], t1[@P@_QP_M + 1], t2[@P@_QP_M + 1];
  int i, j, l, it, stall = 0, m = q->m, deg = q->nl + q->nsoc;
  double vs = 1.0 > @P@_inf_norm(@P@_NU, v) ? 1.0 : @P@_inf_norm(@P@_NU, v);
  double hs = 1.0 > @P@_inf_norm(m, q->h) ? 1.0 : @P@_inf_norm(m, q->h);
  /* start (CVXOPT): u = (I + GᵀG)⁻¹(Gᵀh + v), s = h − G u, z = −s, both shifted into the cone */
  for (i = 0; i < @P@_NU; ++i) {
    u[i] = v[i];
    for (l = 0; l < m; ++l) u[i] += q->G[l][i] * q->h[l];
    for (j = 0; j < @P@_NU; ++j) {
      L[i][j] = (i == j) ? 1.0 : 0.0;
      for (l = 0; l < m; ++l) L[i][j] += q->G[l][i] * q->G[l][j];
    }
  }
  if (!@P@_cholesky(L)) return 0;
  @P@_cholesky_solve(L, u);
  for (j = 0; j < @P@_NU; ++j) best[j] = u[j];
  for (i = 0; i < m; ++i) { s[i] = q->h[i] - @P@_dot(@P@_NU, q->G[i], u); z[i] = -s[i]; }
  {
    double ts = -@P@_lambda_min(q, s), tz = -@P@_lambda_min(q, z);
    double ns = sqrt(@P@_dot(m, s, s));
    if (ts >= -1e-8 * (ns > 1.0 ? ns : 1.0)) @P@_add_e(q, 1.0 + ts, s);
    if (tz >= -1e-8 * (ns > 1.0 ? ns : 1.0)) @P@_add_e(q, 1.0 + tz, z);
  }
  for (it = 0; it < @P@_QP_MAXIT; ++it) {
    double gap, mu, merit, a, sigma, us;
    for (j = 0; j < @P@_NU; ++j) {
      rx[j] = u[j] - v[j];
      for (i = 0; i < m; ++i) rx[j] += q->G[i][j] * z[i];
    }
    for (i = 0; i < m; ++i) rs[i] = @P@_dot(@P@_NU, q->G[i], u) + s[i] - q->h[i];
    gap = @P@_dot(m, s, z);
    mu = gap / deg;
    us = 1.0 > @P@_inf_norm(@P@_NU, u) ? 1.0 : @P@_inf_norm(@P@_NU, u);
    merit = @P@_inf_norm(@P@_NU, rx) / vs;
    if (@P@_inf_norm(m, rs) / hs > merit) merit = @P@_inf_norm(m, rs) / hs;
    if (fabs(gap) / us > merit) merit = fabs(gap) / us;
    if (!(merit < HUGE_VAL)) break;                       /* non-finite: stop with the best */
    if (merit < best_merit) { best_merit = merit; for (j = 0; j < @P@_NU; ++j) best[j] = u[j]; stall = 0; }
    else if (++stall >= 3) break;                         /* round-off floor reached */
    if (merit <= 1e-12) break;
    @P@_nt_scaling(q, s, z, W, Wi);
    @P@_matvec(m, W, z, lam);
    for (i = 0; i < m; ++i) for (j = 0; j < @P@_NU; ++j) {
      M[i][j] = 0.0;
      for (l = 0; l < m; ++l) M[i][j] += Wi[i][l] * q->G[l][j];
    }
    for (i = 0; i < @P@_NU; ++i) for (j = 0; j < @P@_NU; ++j) {
      L[i][j] = (i == j) ? 1.0 : 0.0;
      for (l = 0; l < m; ++l) L[i][j] += M[l][i] * M[l][j];
    }
    if (!@P@_cholesky(L)) break;
    /* predictor: ds = −λ∘λ */
    @P@_jprod(q, lam, lam, c);
    for (i = 0; i < m; ++i) c[i] = -c[i];
    @P@_newton(q, L, M, Wi, lam, rx, rs, c, du, dz, ds);
    a = 1.0;
    if (@P@_max_step(q, s, ds) < a) a = @P@_max_step(q, s, ds);
    if (@P@_max_step(q, z, dz) < a) a = @P@_max_step(q, z, dz);
    for (i = 0; i < m; ++i) { t1[i] = s[i] + a * ds[i]; t2[i] = z[i] + a * dz[i]; }
    sigma = @P@_dot(m, t1, t2) / gap;
    sigma = sigma * sigma * sigma;
    /* corrector: ds = −λ∘λ − (W⁻¹Δs_a)∘(WΔz_a) + σμe */
    @P@_matvec(m, Wi, ds, t1);
    @P@_matvec(m, W, dz, t2);
    @P@_jprod(q, t1, t2, c);
    @P@_jprod(q, lam, lam, t1);
    for (i = 0; i < m; ++i) c[i] = -t1[i] - c[i];
    @P@_add_e(q, sigma * mu, c);
    @P@_newton(q, L, M, Wi, lam, rx, rs, c, du, dz, ds);
    a = @P@_max_step(q, s, ds);
    if (@P@_max_step(q, z, dz) < a) a = @P@_max_step(q, z, dz);
    a = 0.99 * a < 1.0 ? 0.99 * a : 1.0;
    for (j = 0; j < @P@_NU; ++j) u[j] += a * du[j];
    for (i = 0; i < m; ++i) { s[i] += a * ds[i]; z[i] += a * dz[i]; }
  }
  if (!(best_merit <= 1e-8)) return 0;
  @P@_polish(q, v, best);
  for (j = 0; j < @P@_NU; ++j) u_out[j] = best[j];
  return 1;
}

/* The QP of Python's _solve(k, v, lin_at): the node's linear rows (G u ≤ −g), the non-convex
 * rows linearized at lin_at when given and finite there, and the SOC rows (−G u + s = g). */
static void @P@_qp_build(int k, const double *lin_at, @P@_qp *q) {
  int i, j, r;
  q->m = 0; q->nl = 0; q->nsoc = 0;
  /* all of dim set: without SOC rows GCC cannot see that the polish never reads it */
  for (i = 0; i <= @P@_N_SOC; ++i) q->dim[i] = 0;
  for (i = 0; i < @P@_N_LIN; ++i) {
    if (!@P@_con_nodes[@P@_lin_con[i]][k]) continue;
    for (j = 0; j < @P@_NU; ++j) q->G[q->m][j] = @P@_lin_G[i][j];
    q->h[q->m++] = -@P@_lin_g[i];
  }
#if @P@_N_NC > 0
  if (lin_at != 0) {
    double s[@P@_NC_ROWS], J[@P@_NC_ROWS * @P@_NU];
    @P@_nonconvex_eval(lin_at, s, J);
    for (i = 0; i < @P@_N_NC; ++i) {
      int finite = 1;
      if (!@P@_con_nodes[@P@_nc_con[i]][k]) continue;
      for (r = @P@_nc_first[i]; r < @P@_nc_first[i] + @P@_nc_count[i]; ++r)
        for (j = 0; j < @P@_NU; ++j) if (!isfinite(J[r + j * @P@_NC_ROWS])) finite = 0;
      if (!finite) continue;                 /* ∇s undefined at lin_at: convex rows only */
      for (r = @P@_nc_first[i]; r < @P@_nc_first[i] + @P@_nc_count[i]; ++r) {
        double hr = -s[r];
        for (j = 0; j < @P@_NU; ++j) {
          q->G[q->m][j] = J[r + j * @P@_NC_ROWS];
          hr += J[r + j * @P@_NC_ROWS] * lin_at[j];
        }
        q->h[q->m++] = hr;
      }
    }
  }
#else
  (void)lin_at;
#endif
  q->nl = q->m;
  for (i = 0; i < @P@_N_SOC; ++i) {
    if (!@P@_con_nodes[@P@_soc_con[i]][k]) continue;
    for (r = 0; r < @P@_soc_dim[i]; ++r) {
      int row = @P@_soc_off[i] + r;
      for (j = 0; j < @P@_NU; ++j) q->G[q->m][j] = -@P@_soc_G[row][j];
      q->h[q->m++] = @P@_soc_g[row];
    }
    q->dim[q->nsoc++] = @P@_soc_dim[i];
  }
  (void)r;
}

/* _solve: the projection, or v itself without rows; the fallback point when the QP fails. */
static void @P@_solve(int k, const double v[@P@_NU], const double *lin_at, double u[@P@_NU]) {
  @P@_qp q;
  int j;
  @P@_qp_build(k, lin_at, &q);
  if (q.m == 0) {
    for (j = 0; j < @P@_NU; ++j) u[j] = v[j];
  } else if (!@P@_qp_solve(&q, v, u)) {          /* empty set: keep the best we have */
    for (j = 0; j < @P@_NU; ++j) u[j] = lin_at != 0 ? lin_at[j] : v[j];
  }
}

static void @P@_project(int k, const double v[@P@_NU], double u[@P@_NU]) {
  int j;
  if (@P@_residual(k, v) <= @P@_FEASIBLE_TOL) {
    for (j = 0; j < @P@_NU; ++j) u[j] = v[j];
    return;
  }
  @P@_solve(k, v, 0, u);
#if @P@_N_NC > 0
  {
    int pass;
    for (pass = 0; pass < 3; ++pass) {
      double lin[@P@_NU];
      if (!@P@_has_nonconvex(k) || @P@_nonconvex_residual(k, u) <= @P@_FEASIBLE_TOL) break;
      for (j = 0; j < @P@_NU; ++j) lin[j] = u[j];
      @P@_solve(k, v, lin, u);
    }
  }
#endif
}
#endif /* general */
#endif /* PROJECTION != 0 */
