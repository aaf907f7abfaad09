# Underactuated vessel docking: from 4–6 m off the berth, up to 1 m to either side and 20° off
# the heading, at a slow surge, to the berth at the quay wall (the origin, ψ = 0) at rest in 30 s
# without crossing the wall, minimum ∫ τ_u² + (5 τ_r)² dt. The sway is unactuated: the straight
# line's sideways slide is no motion the vessel can make, it turns through the offset instead.
# 30 s leaves the surge thrust some room: at its bound a rest-to-rest 6 m takes 25 s undamped.
# Quick: for the vehicle suite (tools/bench_suite.py) and CI.
model: ../models/vessel.yaml

horizon: {t_f: 30.0, K: 31, substeps: 4}   # 4 substeps: the nodes within 6e-7 of solve_ivp (2: 7e-6)

boundary:
  final: {px: 0.0, py: 0.0, psi: 0.0, u: 0.0, v: 0.0, r: 0.0}

cost:
  running: "sum_sq([tau_u, 5 * tau_r])"    # ∫ τ_u² + (5 τ_r)² dt: τ_r weighted by the bounds' ratio

initial_states:
  test:
    base: {px: -5.0, py: 0.0, psi: 0.0, u: 0.1, v: 0.0, r: 0.0}
    uniform: {px: [-6.0, -4.0], py: [-1.0, 1.0], psi: [-0.35, 0.35], u: [0.0, 0.2]}
    count: 6
    seed: 8
