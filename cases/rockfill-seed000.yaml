# Rockfill of seed 000 (Adajar et al. 2020): calibrate particle stiffness, friction and rolling
# resistance to the measured shear strengths at 5 % shear strain of Table 4 (61, 70.2, 87.6 kPa at
# normal stresses 50, 75, 100 kPa), each given as a single-point sparse CSV. The objective is the three
# points (relative errors); the Mohr-Coulomb features are off because three points determine them.
# Run: make calibrate CASE=cases/rockfill-seed000.yaml OUT=results/calibration/rockfill-seed000
experiment: rockfill-shear
material: rockfill-seed000/start-card.yaml
measured:
  - rockfill-seed000/measured/shear-50kpa.csv
  - rockfill-seed000/measured/shear-75kpa.csv
  - rockfill-seed000/measured/shear-100kpa.csv
quick: true                 # half-size box, ~1,040 spheres (the paper: 8,317)
seed: 1
parameters:
  stiffness: {bounds: [5.0e4, 1.0e6], scale: log}
  friction: [0.2, 1.5]
  rolling_resistance: [0.0, 0.6]
budget: 40                  # session 9: 20 points stopped still improving; resumed to 40 it converged at 27
seeds: [2, 3]
weights: {points: 1.0, mc_phi: 0.0, mc_c: 0.0}
tolerance: 0.01             # J = 1 %: each strength within about 1-2 %
batch: 2
# the quick answer does not carry over to the paper's box (session 9: -4.8 / -2.9 / -2.5 % on the quick box,
# -9.7 / +0.8 / -10.6 % at full size), so it is refined there: Gauss-Newton steps on the paper's 8,317-sphere
# box, two packings per point (seeds 1 and 1001) averaged, as the clay case
refine:
  quick: false
  steps: 3
  replicates: 2
  tolerance: 0.003
sensitivity:
  parameters: [stiffness, friction, rolling_resistance]
  levels: 3
