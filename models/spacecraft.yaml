# A rigid spacecraft slewing with three reaction torques (body axes), with a star tracker whose
# boresight must stay outside a keep-out cone about the Sun. SI units; scalar-first quaternion
# q = q_{B/I}, dcm(q) = C_{I/B} (docs/model-language.md).
#   q̇ = ½ Ω(ω) q,   J ω̇ = τ − ω × J ω
name: spacecraft
description: attitude slew, reaction torques, a Sun keep-out cone on a body-fixed boresight

parameters:
  J_B:       {value: [0.10, 0.12, 0.08], unit: kg*m^2}     # principal inertias
  tau_max:   {value: 0.01, unit: N*m}                      # per axis
  b_B:       {value: [1.0, 0.0, 0.0], unit: "-"}           # star-tracker boresight, body frame
  # the Sun's direction (inertial, unit): azimuth 40 deg, elevation 5 deg
  s_I:       {value: [0.763129, 0.640342, 0.087156], unit: "-"}
  alpha_sun: {value: 25.0, unit: deg}                      # keep-out half angle

states:
  q: {size: 4, names: [qw, qx, qy, qz], unit: "-", quaternion: true}
  w: {size: 3, names: [wx, wy, wz], unit: rad/s}

inputs:
  tau: {size: 3, names: [tx, ty, tz], unit: N*m}

dynamics:
  q: 0.5 * omega(w) @ q
  w: inv(diag(J_B)) @ (tau - cross(w, diag(J_B) @ w))

constraints:
  torque: {kind: linear, expr: "[tau - tau_max, -tau - tau_max]"}
  # the angle between the boresight (in the inertial frame) and the Sun exceeds alpha_sun
  sun_keep_out:
    kind: nonconvex
    expr: dot(dcm(q) @ b_B, s_I) - cos(alpha_sun)
    scale: 1.0
    continuous: true
