# 2-D point mass to a target in minimum time around one circular keep-out zone declared
# `continuous: true`: a test vehicle for the between-node rows with a free final time
# (tests/test_continuous_free_time.py). The circle's centre lies off the straight line from the
# origin to (5, 5), so the optimum passes it on one side, close enough for a coarse grid to cut it.
name: point2d_mintime
description: double integrator in the plane, minimum time, one keep-out circle held between nodes

parameters:
  a_max: {value: 2.0, unit: m/s^2}
  c: {value: [2.6, 2.4], unit: m}          # the keep-out circle's centre
  R: {value: 2.0, unit: m}                 # and radius

states:
  p: {size: 2, names: [px, py], unit: m}
  v: {size: 2, names: [vx, vy], unit: m/s}

inputs:
  a: {size: 2, names: [ax, ay], unit: m/s^2}

dynamics:
  p: v
  v: a

constraints:
  accel_max: {kind: soc, norm: a, bound: a_max, where: all}
  keep_out:  {kind: nonconvex, expr: "R - norm_2(p - c)", where: all, continuous: true}
