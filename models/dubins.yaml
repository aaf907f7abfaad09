# A Dubins car: constant forward speed, bounded turn rate (the curvature bound of Dubins 1957),
# among circular keep-out zones. SI units. ṗ = V [cos ψ, sin ψ], ψ̇ = ω.
name: dubins
description: Dubins car (constant speed, bounded turn rate) among circular obstacles

parameters:
  V:         {value: 1.0, unit: m/s}
  omega_max: {value: 60.0, unit: deg/s}
  # keep-out circles: rows [centre x, centre y, radius]
  obstacles:
    value: [[3.0, 0.5, 1.0],
            [6.5, -0.6, 0.9]]
    unit: m

states:
  p:   {size: 2, names: [px, py], unit: m}
  psi: {unit: rad}                  # heading from +X

inputs:
  omega: {unit: rad/s}

dynamics:
  p: "[V * cos(psi), V * sin(psi)]"
  psi: omega

constraints:
  turn: {kind: linear, expr: "[omega - omega_max, -omega - omega_max]"}
  keep_out:
    kind: nonconvex
    for_each: obstacles
    expr: "row[2] - norm_2(p - row[0:2])"
    scale: "row[2]"
