# A 3-D quadrotor as a point mass with a thrust-acceleration input and quadratic air drag,
# flown through two circular gates (the centre of mass within r_gate of a gate's centre at its
# node). SI units. Frame: X East, Y North, Z Up.  v̇ = a + g − c_d ‖v‖ v, with ‖v‖ smoothed to
# sqrt(‖v‖² + v_eps²) (v_eps = 1 cm/s): ‖v‖ v is differentiable at rest, its CasADi form is not.
name: gates_quadrotor
description: point-mass quadrotor with quadratic drag through two gates

parameters:
  g_I:      {value: [0.0, 0.0, -9.81], unit: m/s^2}
  c_d:      {value: 0.05, unit: 1/m}                # quadratic drag per unit mass
  v_eps:    {value: 0.01, unit: m/s}
  a_max:    {value: 18.0, unit: m/s^2}
  a_min:    {value: 3.0, unit: m/s^2}
  tilt_max: {value: 45.0, unit: deg}
  z_min:    {value: 0.2, unit: m}
  gate_1:   {value: [3.0, 1.5, 1.8], unit: m}
  gate_2:   {value: [6.0, -1.0, 1.2], unit: m}
  r_gate:   {value: 0.3, unit: m}

states:
  r: {size: 3, names: [rx, ry, rz], unit: m}
  v: {size: 3, names: [vx, vy, vz], unit: m/s}

inputs:
  a: {size: 3, names: [ax, ay, az], unit: m/s^2}

dynamics:
  r: v
  v: a + g_I - c_d * sqrt(dot(v, v) + v_eps**2) * v

constraints:
  thrust_max: {kind: soc, norm: a, bound: a_max}
  tilt:       {kind: soc, norm: "a[0:2]", bound: "a[2] * tan(tilt_max)"}
  thrust_min: {kind: nonconvex, expr: a_min - norm_2(a)}
  floor:      {kind: linear, expr: z_min - rz}
  through_gate_1: {kind: soc, norm: r - gate_1, bound: r_gate, where: [10]}
  through_gate_2: {kind: soc, norm: r - gate_2, bound: r_gate, where: [20]}
