# 3-DoF powered-descent lander (Acikmese & Ploen 2007; Szmuk & Acikmese's 3-DoF examples):
# a point mass with a throttleable engine, minimum fuel. Nondimensional units: U_M, U_L, U_T.
# Frame: X East, Y North, Z Up. The thrust T is inertial (3-DoF: no attitude dynamics).
name: lander3dof
description: 3-DoF powered descent, minimum fuel, thrust pointing, glide slope, thrust lower bound

parameters:
  g_I:         {value: [0.0, 0.0, -1.0], unit: U_L/U_T^2}   # gravity
  alpha_mdot:  {value: 0.05, unit: U_T/U_L}                 # fuel consumption per unit thrust
  m_dry:       {value: 1.0, unit: U_M}
  T_min:       {value: 0.8, unit: U_M*U_L/U_T^2}            # the engine cannot throttle below this
  T_max:       {value: 4.0, unit: U_M*U_L/U_T^2}
  theta_point: {value: 30.0, unit: deg}                     # thrust within 30 deg of vertical
  gamma_gs:    {value: 20.0, unit: deg}                     # glide slope: elevation >= 20 deg

states:
  r: {size: 3, names: [rx, ry, rz], unit: U_L}
  v: {size: 3, names: [vx, vy, vz], unit: U_L/U_T}
  m: {unit: U_M}

inputs:
  T: {size: 3, names: [Tx, Ty, Tz], unit: U_M*U_L/U_T^2}

dynamics:
  r: v
  v: T / m + g_I
  m: -alpha_mdot * norm_2(T)

constraints:
  mass_min:    {kind: linear, expr: m_dry - m}
  thrust_max:  {kind: soc, norm: T, bound: T_max}
  # ||T|| cos(theta_point) <= T_z: a cone about +Z (convex)
  pointing:    {kind: soc, norm: T, bound: "T[2] / cos(theta_point)"}
  # ||r_xy|| tan(gamma_gs) <= r_z; degenerate at the landing node r = 0, where it is left out
  glide_slope: {kind: soc, norm: "r[0:2]", bound: "r[2] / tan(gamma_gs)", where: all_but_last}
  # the non-convex lower bound ||T|| >= T_min, linearized every PTR iteration
  thrust_min:  {kind: nonconvex, expr: T_min - norm_2(T)}

# No `violations:` section: one entry per constraint is derived, normalized by its constant part
# (thrust_min: pos(T_min - ||T||) / T_min, thrust_max: pos(||T|| - T_max) / T_max, ...).
