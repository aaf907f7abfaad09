# A quadrotor as a point mass with a thrust-acceleration input (the usual convexified model of
# e.g. Szmuk, Pascucci & Acikmese 2018), flying among cylindrical keep-out zones given as a table.
# SI units. Frame: X East, Y North, Z Up.
name: quadrotor
description: point-mass quadrotor, minimum control effort, keep-out zones as a table

parameters:
  g_I:      {value: [0.0, 0.0, -9.81], unit: m/s^2}
  drag:     {value: 0.1, unit: 1/s}                 # linear drag per unit mass
  a_max:    {value: 15.0, unit: m/s^2}              # maximum thrust acceleration
  a_min:    {value: 2.0, unit: m/s^2}               # motors cannot stop: ||a|| >= a_min
  tilt_max: {value: 40.0, unit: deg}                # thrust within 40 deg of vertical
  z_min:    {value: 0.3, unit: m}                   # stay above the floor
  # keep-out cylinders: one row [centre x, centre y, radius] each (a table parameter)
  obstacles:
    value: [[2.0, 0.9, 0.6],
            [4.0, -0.3, 0.7]]
    unit: m

states:
  r: {size: 3, names: [rx, ry, rz], unit: m}
  v: {size: 3, names: [vx, vy, vz], unit: m/s}

inputs:
  a: {size: 3, names: [ax, ay, az], unit: m/s^2}

dynamics:
  r: v
  v: a + g_I - drag * v

constraints:
  thrust_max: {kind: soc, norm: a, bound: a_max}
  tilt:       {kind: soc, norm: "a[0:2]", bound: "a[2] * tan(tilt_max)"}
  thrust_min: {kind: nonconvex, expr: a_min - norm_2(a)}
  floor:      {kind: linear, expr: z_min - rz}
  # one constraint per row of `obstacles`: row = [cx, cy, R]; R - ||r_xy - c|| <= 0 (non-convex).
  # Its violation entry is normalized by the radius (scale), not by the constant part R - ||c||.
  keep_out:
    kind: nonconvex
    for_each: obstacles
    expr: "row[2] - norm_2(r[0:2] - row[0:2])"
    scale: "row[2]"
