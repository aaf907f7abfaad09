/* One interval of the RK4-ZOH map from time t0 (node k: t0 = k DT): x_next = F(t0, x, u).
 * 0 or @P@_ERR_EVALUATION. */
int @P@_x_next(double t0, const double x[@P@_NX], const double u[@P@_NU], double x_next[@P@_NX]);

/* The same map with its Jacobians A = dF/dx, B = dF/du (row-major), as `gps-casadi codegen`. */
int @P@_discretize(double t0, const double x[@P@_NX], const double u[@P@_NU], double x_next[@P@_NX],
                   double A[@P@_NX][@P@_NX], double B[@P@_NX][@P@_NU]);
