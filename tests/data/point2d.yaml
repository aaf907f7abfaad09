# 2-D point mass (double integrator) with two circular keep-out zones: a test vehicle for the
# non-convex machinery (virtual buffers, singular linearizations, continuous-time constraints).
name: point2d
description: double integrator in the plane, minimum control effort, circular keep-out zones

parameters:
  a_max: {value: 2.0, unit: m/s^2}
  c1: {value: [2.5, 2.5], unit: m}        # obstacle centres
  c2: {value: [4.2, 3.0], unit: m}
  R1: {value: 0.8, unit: m}               # obstacle radii
  R2: {value: 0.5, unit: m}

states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}

inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}
  s: {unit: m/s^2}                         # slack: ||a|| <= s, the running cost

dynamics:
  p: v
  v: a

constraints:
  accel_max: {kind: soc, norm: a, bound: a_max, where: all}
  effort:    {kind: soc, norm: a, bound: s, where: all}
  obstacle1: {kind: nonconvex, expr: "R1 - norm_2(p - c1)", where: all}
  obstacle2: {kind: nonconvex, expr: "R2 - norm_2(p - c2)", where: all}

violations:
  obstacle1: {expr: "pos(R1 - norm_2(p - c1)) / R1", where: all}
  obstacle2: {expr: "pos(R2 - norm_2(p - c2)) / R2", where: all}
  accel:     {expr: "pos(norm_2(a) - a_max) / a_max", where: all}
