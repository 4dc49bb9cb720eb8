# The default simulated run (`./run main`, a few minutes): the paper's protocol (Table I) in small,
# with short settle and averaging times. matrices/paper.yaml is the full protocol.
name: quick
settle_s: 0.6          # after the table has settled and the controller has taken the shape
average_s: 1.2         # balance running average (the paper: 40 s)
phases:
  - baseline: {psi: {from: -18, to: 10, step: 2}}   # jig-shape sweep of table angles
  - misalignment: {alpha0_theory: -6.246}           # Algorithm 2; this wing's zero-lift alpha (lifting line)
  # tunnel time goes where the answer is decided: 30 wandering samples teach the model its shape, 36
  # optimisation samples refine it about the optimum (docs/results.md: the split against 60 + 12)
  - wandering: {samples: 30, seed: 1}               # pseudo-random inputs over the domain
  - optimisation: {CLt: 0.65, samples: 36}          # Algorithm 1
