# Cart-pole: a cart on a track pushed by a horizontal force, a pendulum hinged on it (massless
# rod, point mass at its end, no friction). θ = 0 hangs down, θ = π is upright. SI units.
# Equations of motion (Lagrange; e.g. Tedrake, Underactuated Robotics, ch. 3), with
# d = m_c + m_p sin²θ:
#   ẍ = (F + m_p sinθ (l θ̇² + g cosθ)) / d
#   θ̈ = (−F cosθ − m_p l θ̇² cosθ sinθ − (m_c + m_p) g sinθ) / (l d)
name: cartpole
description: cart-pole with a force on the cart, track and force bounds

parameters:
  m_c:   {value: 1.0, unit: kg}      # cart
  m_p:   {value: 0.3, unit: kg}      # pendulum bob
  l:     {value: 0.5, unit: m}       # rod length
  g:     {value: 9.81, unit: m/s^2}
  F_max: {value: 20.0, unit: N}
  x_max: {value: 1.0, unit: m}       # half length of the track

states:
  x:     {unit: m}
  theta: {unit: rad}
  xd:    {unit: m/s}
  thd:   {unit: rad/s}

inputs:
  F: {unit: N}

dynamics:
  x: xd
  theta: thd
  xd: "(F + m_p * sin(theta) * (l * thd**2 + g * cos(theta))) / (m_c + m_p * sin(theta)**2)"
  thd: "(-F * cos(theta) - m_p * l * thd**2 * cos(theta) * sin(theta) - (m_c + m_p) * g * sin(theta)) / (l * (m_c + m_p * sin(theta)**2))"

constraints:
  force: {kind: linear, expr: "[F - F_max, -F - F_max]"}
  track: {kind: linear, expr: "[x - x_max, -x - x_max]", continuous: true}
