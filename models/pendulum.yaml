# A torque-limited pendulum: a point mass on a massless rod about a fixed pivot, viscous friction
# at the pivot, θ = 0 hanging down. The torque limit is below m g l, so it must pump to swing up.
# SI units. m l² θ̈ = τ − b θ̇ − m g l sin θ.
name: pendulum
description: torque-limited pendulum with pivot friction

parameters:
  m:       {value: 1.0, unit: kg}
  l:       {value: 1.0, unit: m}
  g:       {value: 9.81, unit: m/s^2}
  b:       {value: 0.1, unit: N*m*s}      # viscous friction at the pivot
  tau_max: {value: 4.0, unit: N*m}        # < m g l = 9.81 N m: no direct lift

states:
  theta: {unit: rad}
  omega: {unit: rad/s}

inputs:
  tau: {unit: N*m}

dynamics:
  theta: omega
  omega: "(tau - b * omega - m * g * l * sin(theta)) / (m * l**2)"

constraints:
  torque: {kind: linear, expr: "[tau - tau_max, -tau - tau_max]"}
