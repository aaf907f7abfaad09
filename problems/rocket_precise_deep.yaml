# The precise mode with references taken deeper toward the optimum and a stronger teacher (decision records
# 0030 and 0032 in docs/decisions/): problems/rocket_precise.yaml with gps.optimal_steps: 10 instead of 3 and
# the samples' LQR of record 0032 (gps.lqr), nothing else. Measured on the 100
# test states: the policy lands at |dr_f| 0.0030, |dv_f| 0.0028, attitude 0.04 deg, rate 0.18 deg/U_T,
# max c 0.0000, every final mass within 1e-3 of the optimum; PTR from it takes 1.56 iterations to the paper
# rule (44 % confirmed by the first subproblem) and 12.3 to the optimal stop (straight-line 120.7, 9.8x).
# 58 min on the 2-core machine, evaluation included (docs/results/2026-12-22/full-size-precise-deep-teacher.md).
extends: rocket_precise.yaml

gps:
  optimal_steps: 10
  # Q_f = 100 diag(q_f), attitude (q) and rate (w) weighted 30 and 10 in q_f. With Q_f = 10 Q the samples'
  # law flown from the policy's own states landed no closer than the policy (0.0047-0.0057 against
  # 0.0052-0.0056; tools/teacher_gap.py), with these weights at 0.0018-0.0022; the run's test |dr_f|
  # 0.0064 -> 0.0030 (decision record 0032).
  lqr: {Q_f_factor: 100.0, Q_f_states: {q: 30.0, w: 10.0}}
