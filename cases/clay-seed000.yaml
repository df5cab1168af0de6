# Clay of seed 000 (Adajar et al. 2020): calibrate friction, bond strength and particle stiffness to the measured peak
# (24.0 deg) and critical-state (18.4 deg) friction angles of Table 2 (undrained, OCR 4, 2, 1 from a
# 400 kPa preconsolidation). The measured CSVs are derived from the reported angles (one peak and one
# end point per OCR on the lines q = M p'), not digitised curves: only their q/p' ratios carry data,
# so the objective weighs the series' friction angles alone (points: 0).
# Run: make calibrate CASE=cases/clay-seed000.yaml OUT=results/calibration/clay-seed000
experiment: clay-triaxial
material: clay-seed000/start-card.yaml
measured:
  - clay-seed000/measured/undrained-ocr1-400kpa.csv
  - clay-seed000/measured/undrained-ocr2-200kpa.csv
  - clay-seed000/measured/undrained-ocr4-100kpa.csv
quick: true                 # 500 spheres (the paper: 5,155)
seed: 1
parameters:
  friction: [0.05, 1.0]
  bond_strength: {bounds: [2.0e4, 2.0e6], scale: log}
  stiffness: {bounds: [1.0e4, 1.0e6], scale: log}
budget: 30
seeds: [2, 3]
weights: {points: 0.0, phi_peak: 1.0, phi_cs: 1.0}
tolerance: 0.005            # J = 0.5 %: about 0.1 deg on each angle
batch: 2
# full-size correction of the quick calibration (docs/calibration.md, "Refinement"): the calibrated point at
# 5,155 spheres (the full-size verification), then at most three Gauss-Newton steps there, each point on two
# packings (seeds 1 and 1001) averaged: one full-size packing scatters the angles by ~0.5-1 deg
refine:
  quick: false
  steps: 3
  replicates: 2
  tolerance: 0.01           # J = 1 %: about 0.2 deg on each angle
sensitivity:
  parameters: [stiffness, friction, bond_strength, bond_stiffness]
  levels: 3
