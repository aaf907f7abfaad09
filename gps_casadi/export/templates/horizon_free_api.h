/* One interval of the time-dilated RK4-ZOH map (t = t_f tau, dx/dtau = t_f f(t_f tau, x, u)) with
 * final time t_f: node k spans tau in [tau0, tau0 + DTAU], tau0 = k DTAU (dilated time, not
 * seconds); x_next = F(tau0, x, u, t_f). 0 or @P@_ERR_EVALUATION. */
int @P@_x_next(double tau0, double t_f, const double x[@P@_NX], const double u[@P@_NU], double x_next[@P@_NX]);

/* The same map with its Jacobians A = dF/dx, B = dF/du (row-major) and S = dF/dt_f (the column
 * PTR linearizes the final time with): x_{k+1} ~ A x_k + B u_k + S t_f + z_k. */
int @P@_discretize(double tau0, double t_f, const double x[@P@_NX], const double u[@P@_NU],
                   double x_next[@P@_NX], double A[@P@_NX][@P@_NX], double B[@P@_NX][@P@_NU],
                   double S[@P@_NX]);
