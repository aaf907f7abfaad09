# A planar double integrator (a thruster-driven point mass in free space) with per-axis
# acceleration bounds: ṗ = v, v̇ = a. SI units.
name: double_integrator
description: planar double integrator, per-axis acceleration bounds

parameters:
  a_max: {value: 1.0, unit: m/s^2}

states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}

inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}

dynamics:
  p: v
  v: a

constraints:
  accel: {kind: linear, expr: "[a - a_max, -a - a_max]"}
