# A kinematic bicycle (rear-axle reference; e.g. Rajamani, Vehicle Dynamics and Control, 2.2)
# on a two-lane road with a parked car. SI units.
#   ṗx = v cos ψ,  ṗy = v sin ψ,  ψ̇ = v tan δ / L,  v̇ = a
name: bicycle
description: kinematic bicycle car, steering and acceleration bounds, road edges, a parked car

parameters:
  L:         {value: 2.7, unit: m}          # wheelbase
  delta_max: {value: 25.0, unit: deg}
  a_max:     {value: 4.0, unit: m/s^2}
  y_right:   {value: -2.5, unit: m}         # road edges (the car's reference point)
  y_left:    {value: 2.5, unit: m}
  # the parked car, as a keep-out circle: rows [centre x, centre y, radius]
  parked:
    value: [[15.0, -1.8, 1.5]]
    unit: m

states:
  p:   {size: 2, names: [px, py], unit: m}
  psi: {unit: rad}
  v:   {unit: m/s}

inputs:
  u: {size: 2, names: [delta, acc], unit: "-"}   # [rad, m/s^2]

dynamics:
  p: "[v * cos(psi), v * sin(psi)]"
  psi: v * tan(delta) / L
  v: acc

constraints:
  steer: {kind: linear, expr: "[delta - delta_max, -delta - delta_max]"}
  accel: {kind: linear, expr: "[acc - a_max, -acc - a_max]"}
  road:  {kind: linear, expr: "[py - y_left, y_right - py]", continuous: true}
  keep_out:
    kind: nonconvex
    for_each: parked
    expr: "row[2] - norm_2(p - row[0:2])"
    scale: "row[2]"
