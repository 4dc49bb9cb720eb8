# The paper's full protocol at CLt 0.65 (Table I, first run): 18 baseline + 150 wandering + 15 optimal
# samples. The paper averaged 40 s after 20 s of settling (60 s a sample, three hours). 30 s averages
# after 1 s (the control and the table say when they have settled) take about 1 h 50 min: the balance's
# slow wander (tau 8 s) leaves 0.73 of an 8 s average's scatter (0.63 of its std against 0.86; the
# paper's 40 s: 0.57), and 8 s averages left CD's scatter (0.0014) past the 1 % of the offline
# prediction at CLt 0.35 and 0.50 (README, the 2026-12-24 run).
name: paper
settle_s: 1.0
average_s: 30.0
# wind-off zeros of the balance before the first sample and every 7 samples (about 4 minutes): its zero
# drifts (0.1 mN/s at the rig's default, 0.6 N over the run), which would bias CL by ~0.008 by the end;
# with a zero every 20 samples of 30 s (11 min) the drift between them took CD up to 0.0013 off online
zero: {every: 7, settle_s: 2.0, average_s: 8.0}
phases:
  - baseline: {psi: {from: -18, to: 16, step: 2}}   # 18 table angles
  - misalignment: {alpha0_theory: -6.246}
  - wandering: {samples: 150, seed: 1}
  - optimisation: {CLt: 0.65, samples: 15}
