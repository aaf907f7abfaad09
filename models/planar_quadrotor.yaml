# A planar (2-D) quadrotor: a rigid body in the x-z plane with two rotors at ±l from the centre,
# each thrusting along the body's z axis; θ is the pitch (positive tilts the thrust towards −x).
# SI units. m ẍ = −(T1 + T2) sin θ,  m z̈ = (T1 + T2) cos θ − m g,  I ω̇ = l (T2 − T1).
name: planar_quadrotor
description: planar quadrotor, two rotor thrusts, tilt and floor bounds, keep-out circles

parameters:
  mass:      {value: 0.5, unit: kg}
  I_yy:      {value: 2.5e-3, unit: kg*m^2}
  arm:       {value: 0.2, unit: m}
  g:         {value: 9.81, unit: m/s^2}
  T_max:     {value: 5.0, unit: N}          # per rotor; hover needs 2.45 N each
  tilt_max:  {value: 45.0, unit: deg}
  z_min:     {value: 0.2, unit: m}
  # keep-out circles in the x-z plane: rows [centre x, centre z, radius]
  obstacles:
    value: [[2.0, 1.3, 0.5],
            [4.0, 0.6, 0.5]]
    unit: m

states:
  x:     {unit: m}
  z:     {unit: m}
  theta: {unit: rad}
  vx:    {unit: m/s}
  vz:    {unit: m/s}
  omega: {unit: rad/s}

inputs:
  T: {size: 2, names: [T1, T2], unit: N}

dynamics:
  x: vx
  z: vz
  theta: omega
  vx: "-(T1 + T2) * sin(theta) / mass"
  vz: "(T1 + T2) * cos(theta) / mass - g"
  omega: "arm * (T2 - T1) / I_yy"

constraints:
  thrust: {kind: linear, expr: "[T1 - T_max, T2 - T_max, -T1, -T2]"}
  tilt:   {kind: linear, expr: "[theta - tilt_max, -theta - tilt_max]", continuous: true}
  floor:  {kind: linear, expr: z_min - z, continuous: true}
  keep_out:
    kind: nonconvex
    for_each: obstacles
    expr: "row[2] - norm_2([x, z] - row[0:2])"
    scale: "row[2]"
    continuous: true
