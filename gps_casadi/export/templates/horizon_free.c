int @P@_x_next(double tau0, double t_f, const double x[@P@_NX], const double u[@P@_NU], double x_next[@P@_NX]) {
  const double *arg[@P@_STEP_SZ_ARG];
  double *res[@P@_STEP_SZ_RES];
  long long int iw[@P@_STEP_SZ_IW + 1];
  double w[@P@_STEP_SZ_W + 1];
  arg[0] = &tau0; arg[1] = x; arg[2] = u; arg[3] = &t_f;
  res[0] = x_next;
  return @P@_step_cs(arg, res, iw, w, 0) == 0 ? 0 : @P@_ERR_EVALUATION;
}

int @P@_discretize(double tau0, double t_f, const double x[@P@_NX], const double u[@P@_NU],
                   double x_next[@P@_NX], double A[@P@_NX][@P@_NX], double B[@P@_NX][@P@_NU],
                   double S[@P@_NX]) {
  const double *arg[@P@_DISC_SZ_ARG];
  double *res[@P@_DISC_SZ_RES];
  long long int iw[@P@_DISC_SZ_IW + 1];
  double w[@P@_DISC_SZ_W + 1], Ac[@P@_NX * @P@_NX], Bc[@P@_NX * @P@_NU];
  arg[0] = &tau0; arg[1] = x; arg[2] = u; arg[3] = &t_f;
  res[0] = x_next; res[1] = Ac; res[2] = Bc; res[3] = S;  /* S is a column: no reordering */
  if (@P@_discretize_cs(arg, res, iw, w, 0) != 0) return @P@_ERR_EVALUATION;
  @P@_row_major(Ac, Bc, A, B);
  return 0;
}

/* The time head t_f = c_0 + sum_i c_{i+1} (x0_i - mean_i) / std_i (gps_casadi/learning/network.py
 * TimeHead), clipped to [T_F_MIN, T_F_MAX] as deploy.final_times (np.clip: a NaN stays NaN). */
double @P@_final_time(const double x0[@P@_NX]) {
  double s = 0.0, t;
  int i;
  for (i = 0; i < @P@_NX; ++i) s += (x0[i] - @P@_th_mean[i]) / @P@_th_std[i] * @P@_th_coef[i + 1];
  t = @P@_th_coef[0] + s;
  return t < @P@_T_F_MIN ? @P@_T_F_MIN : (t > @P@_T_F_MAX ? @P@_T_F_MAX : t);
}
