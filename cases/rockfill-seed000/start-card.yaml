# Starting card of the rockfill calibration case: seed 000 Table 3 with particle stiffness, friction and
# rolling resistance moved away from the paper's calibrated values (3e5 N/m, 1.0, 0.2).
card: 1
name: rockfill, calibration start (away from seed 000 Table 3)
source: Adajar et al. 2020, Table 3, stiffness, friction and rolling resistance changed
contact_model: linear
stiffness: 1.0e5          # N/m, Table 3: 3e5
stiffness_ratio: 1.0
friction: 0.5             # Table 3: 1.0
rolling_resistance: 0.05  # Table 3: 0.2
bond_strength: 0.0
wall_friction: 0.0
diameter: 0.025           # m
density: 2650             # kg/m3 (assumed, as the Table 3 card)
damping: 0.7
