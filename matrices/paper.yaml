# The paper's full protocol at CLt 0.65 (Table I, first run): 18 baseline + 150 wandering + 15 optimal
# samples. The paper averaged 40 s after 20 s of settling (60 s a sample, three hours); these times keep
# the balance noise of an average well below the morphing effect and take about 30 minutes.
name: paper
settle_s: 1.0
average_s: 8.0
# wind-off zeros of the balance before the first sample and every 20 samples: its zero drifts (about
# 0.2 N over the run at the rig's default drift), which would bias CL by ~0.003 by the end
zero: {every: 20, settle_s: 2.0, average_s: 8.0}
phases:
  - baseline: {psi: {from: -18, to: 16, step: 2}}   # 18 table angles
  - misalignment: {alpha0_theory: -6.246}
  - wandering: {samples: 150, seed: 1}
  - optimisation: {CLt: 0.65, samples: 15}
