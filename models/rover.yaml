# A wheeled rover as a unicycle with speed and turn-rate dynamics, for minimum-time problems
# (free final time). SI units.
name: rover
description: unicycle rover with bounded acceleration and turn rate

parameters:
  a_max:     {value: 1.0, unit: m/s^2}
  omega_max: {value: 45.0, unit: deg/s}
  v_max:     {value: 2.0, unit: m/s}

states:
  p:     {size: 2, names: [px, py], unit: m}
  theta: {unit: rad}                # heading from +X
  v:     {unit: m/s}                # forward speed

inputs:
  u: {size: 2, names: [acc, omega], unit: "-"}   # [m/s^2, rad/s]

dynamics:
  p: "[v * cos(theta), v * sin(theta)]"
  theta: omega
  v: acc

constraints:
  acc_bound:   {kind: linear, expr: "[acc - a_max, -acc - a_max]"}
  turn_bound:  {kind: linear, expr: "[omega - omega_max, -omega - omega_max]"}
  speed_bound: {kind: linear, expr: "[v - v_max, -v]"}
