# An underactuated surface vessel in the horizontal plane (Fossen's 3-DoF manoeuvring model with
# diagonal inertia and linear damping; Pettersen & Nijmeijer 2001, Do, Jiang & Pan 2002, the
# Cybership I scale model's coefficients). A surge thruster force and a yaw moment act; the sway
# is unactuated, so a sideways offset is reached only by turning through it. SI units.
#   ẋ = u cos ψ − v sin ψ,  ẏ = u sin ψ + v cos ψ,  ψ̇ = r
#   m11 u̇ =  m22 v r − d11 u + τ_u
#   m22 v̇ = −m11 u r − d22 v
#   m33 ṙ = (m11 − m22) u v − d33 r + τ_r
name: vessel
description: underactuated surface vessel (unactuated sway), thrust and moment bounds, a quay wall

parameters:
  m11:     {value: 25.8, unit: kg}         # mass + surge added mass
  m22:     {value: 33.8, unit: kg}         # mass + sway added mass
  m33:     {value: 2.76, unit: kg*m^2}     # yaw inertia + added inertia
  d11:     {value: 0.72, unit: kg/s}       # linear damping, surge
  d22:     {value: 0.89, unit: kg/s}       #                 sway
  d33:     {value: 1.90, unit: kg*m^2/s}   #                 yaw
  tau_u_max: {value: 1.0, unit: N}         # surge thrust, either direction
  tau_r_max: {value: 0.2, unit: N*m}       # yaw moment, either direction
  x_quay:  {value: 0.0, unit: m}           # the quay wall, at the berth: the reference point stays at x <= x_quay

states:
  p:   {size: 2, names: [px, py], unit: m}
  psi: {unit: rad}
  nu:  {size: 3, names: [u, v, r], unit: "-"}   # [m/s, m/s, rad/s], body frame

inputs:
  tau: {size: 2, names: [tau_u, tau_r], unit: "-"}   # [N, N m]

dynamics:
  p: "[nu[0] * cos(psi) - nu[1] * sin(psi), nu[0] * sin(psi) + nu[1] * cos(psi)]"
  psi: nu[2]
  nu: "[(m22 * nu[1] * nu[2] - d11 * nu[0] + tau[0]) / m11,
        (-m11 * nu[0] * nu[2] - d22 * nu[1]) / m22,
        ((m11 - m22) * nu[0] * nu[1] - d33 * nu[2] + tau[1]) / m33]"

constraints:
  surge:  {kind: linear, expr: "[tau[0] - tau_u_max, -tau[0] - tau_u_max]"}
  moment: {kind: linear, expr: "[tau[1] - tau_r_max, -tau[1] - tau_r_max]"}
  quay:   {kind: linear, expr: "px - x_quay", continuous: true}
