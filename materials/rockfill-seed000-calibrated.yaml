# The rockfill card calibrated by the lab against the Table 4 strengths of seed 000 (cases/rockfill-seed000.yaml):
# quick search on the 1,040-sphere box, then 3 refinement steps on the paper's 8,317-sphere box, 2 packings per
# point (session 11, docs/calibration.md). At full size: 57.1 / 74.9 / 87.8 kPa against 61 / 70.2 / 87.6 (-6.5 / +6.7 / +0.2 %).
card: 1
name: rockfill, calibrated to seed 000 Table 4 (yade-lab calibrate, full-size refinement)
source: Adajar et al. 2020 Table 3 card with stiffness, friction and rolling resistance calibrated by cases/rockfill-seed000.yaml
contact_model: linear
stiffness: 217705.0
stiffness_ratio: 1.0
friction: 1.5
bond_strength: 0.0
bond_stiffness: 0.0
rolling_resistance: 0.311546
wall_friction: 0.0
diameter: 0.025
size_ratio: 1.0
density: 2650.0
particle_shape: sphere
clump_aspect_ratio: 1.0
damping: 0.7
