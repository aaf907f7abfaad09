# Rest to rest over d = 1 with min ∫ a² dt + λ t_f and a free final time: the optimum is known
# (t_f* = (36/λ)^¼ in continuous time); tests/test_free_time.py and decision record 0021.
model: dint.yaml
horizon: {t_f: {min: 0.5, max: 10.0, guess: 4.0}, K: 21, substeps: 2}
boundary:
  final: {p: 1.0, v: 0.0}
cost:
  terminal: 1.0 * t_f           # λ t_f, λ = 1 (tests set other λ)
  running: a * a
ptr:
  w_tr: 0.1
  stop: optimal
initial_states:
  train:
    base: {v: 0.0}
    grid: {p: [0.0]}
