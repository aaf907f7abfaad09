# The double integrator p' = v, v' = a (tests/test_free_time.py; decision record 0021).
name: dint
states:
  p: {unit: m}
  v: {unit: m/s}
inputs:
  a: {unit: m/s^2}
dynamics:
  p: v
  v: a
