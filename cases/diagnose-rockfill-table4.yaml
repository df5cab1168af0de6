# The real case of issue 8: the rockfill end strengths of seed 000 (Adajar et al. 2020) Table 4 --
# 61, 70.2 and 87.6 kPa at 5 % shear strain under 50, 75 and 100 kPa (measured, Alfaro et al. 2009),
# one point per normal stress -- against a card of plain spheres without rolling resistance. The paper
# calibrated stiffness and friction first and found that "despite increasing the friction coefficient
# to 1, the model still cannot simulate the actual end shear strength", then added rolling resistance.
# The workflow must reach that conclusion on its own from these three numbers and the card.
# Run: make diagnose CASE=cases/diagnose-rockfill-table4.yaml OUT=results/diagnosis/rockfill-table4
experiment: rockfill-shear
material: diagnose-rockfill-table4/start-card.yaml
measured:
  - diagnose-rockfill-table4/measured/shear-50kpa.csv
  - diagnose-rockfill-table4/measured/shear-75kpa.csv
  - diagnose-rockfill-table4/measured/shear-100kpa.csv
quick: true
# the experiment's quick box (0.5 x the paper's 600 mm, ~1,040 spheres of 25 mm): 10 min on 2 jobs (session 6).
# The 0.35 box (360 spheres) could not form the measured strength intercept at any friction or rolling resistance
# (docs/diagnosis.md, "The Table 4 real case")
sets: {box_scale: 0.5, n_particles: 1040, records: 30}
seed: 1
seeds: [2, 3]
parameters:
  stiffness: {bounds: [5.0e4, 1.0e6], scale: log}
  friction: [0.05, 1.0]     # the paper's limit: mu = 1
weights: {points: 1.0, mc_phi: 0.0, mc_c: 0.0}
diagnosis:
  budget_existing: 12
  budget_effect: 12
  # 3 packings per recalibration point, the answer chosen by the gap beyond noise over them (without it: null),
  # and the recalibrations minimising the diagnosis' raw gap (docs/diagnosis.md, session 11): rolling_resistance
  # named, gap beyond noise 0.226 -> 0, raw 0.375 -> 0.094, strengths 53.8 / 66.9 / 77.2 kPa (mean of seeds 1-3)
  # against 61 / 70.2 / 87.6, intercept 30.8 kPa against 33.0; 20.6 min on 2 jobs
  recalibration_replicates: 3
  # the recalibrations with an effect minimise the diagnosis' own raw gap (the three strengths and the strength
  # line's slope and intercept, each region weighing the same), not the case's objective (the strengths alone)
  recalibration_objective: gap
