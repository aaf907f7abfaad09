# A truck with one on-axle trailer, kinematic (Laumond 1993; Altafini 2002), the reference point at
# the trailer's axle. Reversing, the trailer angle is unstable: left alone the combination folds.
# SI units. θ0 the truck's heading, θ1 the trailer's, v the truck's speed (negative: reversing).
#   ẋ = v cos(θ0 − θ1) cos θ1,  ẏ = v cos(θ0 − θ1) sin θ1,
#   θ̇0 = v tan(φ) / L0,         θ̇1 = v sin(θ0 − θ1) / L1,   v̇ = a
name: truck_trailer
description: truck and trailer (kinematic, on-axle hitch), steering and acceleration bounds, no jackknife

parameters:
  L0:        {value: 3.5, unit: m}          # truck wheelbase
  L1:        {value: 7.0, unit: m}          # hitch to trailer axle
  phi_max:   {value: 35.0, unit: deg}       # steering angle
  a_max:     {value: 1.0, unit: m/s^2}
  v_max:     {value: 2.0, unit: m/s}        # manoeuvring speed, either direction
  fold_max:  {value: 50.0, unit: deg}       # |θ0 − θ1| below this: no jackknife

states:
  p:     {size: 2, names: [px, py], unit: m}
  theta: {size: 2, names: [th0, th1], unit: rad}
  v:     {unit: m/s}

inputs:
  u: {size: 2, names: [phi, acc], unit: "-"}   # [rad, m/s^2]

dynamics:
  p: "[v * cos(theta[0] - theta[1]) * cos(theta[1]), v * cos(theta[0] - theta[1]) * sin(theta[1])]"
  theta: "[v * tan(phi) / L0, v * sin(theta[0] - theta[1]) / L1]"
  v: acc

constraints:
  steer: {kind: linear, expr: "[phi - phi_max, -phi - phi_max]"}
  accel: {kind: linear, expr: "[acc - a_max, -acc - a_max]"}
  speed: {kind: linear, expr: "[v - v_max, -v - v_max]"}
  fold:  {kind: linear, expr: "[theta[0] - theta[1] - fold_max, theta[1] - theta[0] - fold_max]", continuous: true}
