# 6-DoF reusable rocket for minimum-fuel powered descent (Kim, Elango, Malyuta, Acikmese,
# section 3; Szmuk & Acikmese 2018). Nondimensional units: U_M (mass), U_L (length), U_T (time).
# Frames: inertial X East, Y North, Z Up; body z along the thrust axis.
# Quaternion q = q_{B/I} = [qw, qx, qy, qz], scalar first, Hamilton product; dcm(q) = C_{I/B}.
name: rocket6dof
description: 6-DoF rocket with gimballed engine, Table 1 of the paper

parameters:
  alpha_mdot: {value: 0.01, unit: U_T/U_L}                 # fuel consumption per unit thrust
  g_I:        {value: [0.0, 0.0, -1.0], unit: U_L/U_T^2}   # gravity, inertial frame
  J_B:        {value: [0.186, 0.186, 0.00372], unit: U_M*U_L^2}  # principal inertia diag(Jxx, Jyy, Jzz)
  r_T:        {value: [0.0, 0.0, -0.25], unit: U_L}        # engine position, body frame
  m_wet:      {value: 2.0, unit: U_M}                      # initial (wet) mass
  m_dry:      {value: 1.0, unit: U_M}                      # dry mass
  T_min:      {value: 1.5, unit: U_M*U_L/U_T^2}            # minimum thrust magnitude
  T_max:      {value: 6.0, unit: U_M*U_L/U_T^2}            # maximum thrust magnitude
  delta_max:  {value: 20.0, unit: deg}                     # maximum gimbal angle
  theta_max:  {value: 90.0, unit: deg}                     # maximum tilt angle
  omega_max:  {value: 60.0, unit: deg/U_T}                 # maximum angular rate
  gamma_gs:   {value: 20.0, unit: deg}                     # glide-slope angle (min elevation)

states:
  m: {unit: U_M}
  r: {size: 3, names: [rx, ry, rz], unit: U_L}
  v: {size: 3, names: [vx, vy, vz], unit: U_L/U_T}
  q: {size: 4, names: [qw, qx, qy, qz], unit: "-", quaternion: true}
  w: {size: 3, names: [wx, wy, wz], unit: rad/U_T}

inputs:
  T: {size: 3, names: [Tx, Ty, Tz], unit: U_M*U_L/U_T^2}   # thrust, body frame

# xdot = f(x, u): one expression per state group, in the order of `states`.
dynamics:
  m: -alpha_mdot * norm_2(T)
  r: v
  v: dcm(q) @ T / m + g_I
  q: 0.5 * omega(w) @ q
  w: inv(diag(J_B)) @ (cross(r_T, T) - cross(w, diag(J_B) @ w))

# Kinds: linear (expr <= 0, affine in x, u), soc (norm_2(norm) <= bound, both affine),
# nonconvex (expr <= 0, linearized at the reference every iteration, paper eq. 10).
# where: all | all_but_last | all_but_first | first | last | [list of node indices]
constraints:
  mass_min:    {kind: linear, expr: m_dry - m, where: all}
  omega_max:   {kind: soc, norm: w, bound: omega_max, where: all}
  # Degenerate at the landing node (r = 0), where it is left out.
  glide_slope: {kind: soc, norm: "r[0:2]", bound: "r[2] / tan(gamma_gs)", where: all_but_last}
  # cos(theta_max) <= 1 - 2 (qx^2 + qy^2)  <=>  ||[qx, qy]|| <= sqrt((1 - cos(theta_max)) / 2)
  tilt:        {kind: soc, norm: "q[1:3]", bound: "sqrt((1 - cos(theta_max)) / 2)", where: all}
  thrust_max:  {kind: soc, norm: T, bound: T_max, where: all}
  gimbal:      {kind: soc, norm: T, bound: "T[2] / cos(delta_max)", where: all}
  thrust_min:  {kind: nonconvex, expr: T_min - norm_2(T), where: all}

# The paper's normalized violation vector c_k (Table 2), one entry per name, in this order.
violations:
  mass:        {expr: "pos(m_dry - m) / m_dry", where: all}
  omega:       {expr: "pos(norm_2(w) - omega_max) / omega_max", where: all}
  glide_slope: {expr: "pos(gamma_gs - atan2(r[2], norm_2(r[0:2]))) / gamma_gs", where: all_but_last}
  tilt:        {expr: "pos(acos(fmin(1, 1 - 2 * (q[1]**2 + q[2]**2))) - theta_max) / theta_max", where: all}
  thrust_min:  {expr: "pos(T_min - norm_2(T)) / T_min", where: all}
  thrust_max:  {expr: "pos(norm_2(T) - T_max) / T_max", where: all}
  gimbal:      {expr: "pos(acos(fmin(1, T[2] / norm_2(T))) - delta_max) / delta_max", where: all}
