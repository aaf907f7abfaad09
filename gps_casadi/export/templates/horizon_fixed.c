int @P@_x_next(double t0, const double x[@P@_NX], const double u[@P@_NU], double x_next[@P@_NX]) {
  const double *arg[@P@_STEP_SZ_ARG];
  double *res[@P@_STEP_SZ_RES];
  long long int iw[@P@_STEP_SZ_IW + 1];
  double w[@P@_STEP_SZ_W + 1];
  arg[0] = &t0; arg[1] = x; arg[2] = u;
  res[0] = x_next;
  return @P@_step_cs(arg, res, iw, w, 0) == 0 ? 0 : @P@_ERR_EVALUATION;
}

int @P@_discretize(double t0, const double x[@P@_NX], const double u[@P@_NU], double x_next[@P@_NX],
                   double A[@P@_NX][@P@_NX], double B[@P@_NX][@P@_NU]) {
  const double *arg[@P@_DISC_SZ_ARG];
  double *res[@P@_DISC_SZ_RES];
  long long int iw[@P@_DISC_SZ_IW + 1];
  double w[@P@_DISC_SZ_W + 1], Ac[@P@_NX * @P@_NX], Bc[@P@_NX * @P@_NU];
  arg[0] = &t0; arg[1] = x; arg[2] = u;
  res[0] = x_next; res[1] = Ac; res[2] = Bc;
  if (@P@_discretize_cs(arg, res, iw, w, 0) != 0) return @P@_ERR_EVALUATION;
  @P@_row_major(Ac, Bc, A, B);
  return 0;
}

double @P@_final_time(const double x0[@P@_NX]) {
  (void)x0;
  return @P@_T_F;
}
