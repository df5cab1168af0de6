# Rockfill of the earthfill dam shell: seed 000 (Adajar et al.), Table 3, rolling resistance linear model.
# Read from the paper: particle stiffness k = kn = ks = 3e5 N/m, friction 1, rolling-resistance coefficient
# 0.2 (Table 3); uniform 25 mm spheres (3.1.1); smooth (frictionless) ring walls (3.1.1).
# Assumed (the paper gives neither): particle density 2650 kg/m3 (quartz/granite rock); local damping 0.7,
# PFC's default local damping, which the paper's PFC model presumably kept.
# Rolling resistance in YADE: etaRoll = mu_r / 2 = 0.1, alphaKr = 1/4 (see yade_lab/engine/contact.py).
card: 1
name: rockfill, seed 000 Table 3
source: Adajar et al. 2020, Table 3
contact_model: linear
stiffness: 3.0e5          # N/m, k = kn = ks
stiffness_ratio: 1.0      # ks / kn
friction: 1.0
rolling_resistance: 0.2
bond_strength: 0.0        # cohesionless
wall_friction: 0.0        # smooth ring walls and disks
diameter: 0.025           # m
density: 2650             # kg/m3, particle density (assumed)
damping: 0.7              # local damping during shear (assumed: PFC default)
