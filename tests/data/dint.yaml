# The double integrator p' = v, v' = a (tests/test_free_time.py, tools/freetime_cost.py).
name: dint
states:
  p: {unit: m}
  v: {unit: m/s}
inputs:
  a: {unit: m/s^2}
dynamics:
  p: v
  v: a
