# Starting card of the rockfill diagnosis: seed 000 Table 3 WITHOUT rolling resistance (the paper's first
# attempt: particle stiffness and friction only, section 3.1.4), friction started at 0.5.
card: 1
name: rockfill, spheres without rolling resistance (diagnosis start)
source: Adajar et al. 2020, Table 3 with rolling_resistance removed and friction 0.5
contact_model: linear
stiffness: 3.0e5          # N/m (Table 3)
stiffness_ratio: 1.0
friction: 0.5             # calibrated in [0.05, 1.0]: the paper found mu = 1 not enough
rolling_resistance: 0.0   # the effect under question
bond_strength: 0.0
wall_friction: 0.0
diameter: 0.025           # m
density: 2650             # kg/m3 (assumed, as the Table 3 card)
damping: 0.7
