# Starting card of the clay calibration case: seed 000 Table 1 with friction and bond strength moved
# away from the paper's calibrated values (0.15 and 1.1e5 Pa), to show the calibration find its way.
card: 1
name: clay, calibration start (away from seed 000 Table 1)
source: Adajar et al. 2020, Table 1, friction and bond strength changed
contact_model: linear
stiffness: 3.5e4          # N/m
stiffness_ratio: 1.0
friction: 0.45            # Table 1: 0.15
bond_stiffness: 1.0e9     # Pa/m
bond_strength: 5.0e5      # Pa, Table 1: 1.1e5
rolling_resistance: 0.0
wall_friction: 0.0
diameter: 0.005           # m
bulk_density: 1900        # kg/m3 (assumed, as the Table 1 card)
damping: 0.0
