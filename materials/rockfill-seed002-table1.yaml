# Rockfill of seed 002 (true-triaxial FDEM study), Table 1, mapped to YADE spheres (docs/true-triaxial.md).
# From the paper: mass density 2600 kg/m3; inter-particle friction 0.40; normal contact stiffness
# 30e9 N/m3 (a stiffness per unit contact area); Ks/Kn = 0.5; particle/wall friction 0; particles
# 10-24 mm with equal volume per size interval (n(d) ~ d^-3), number-mean diameter 14.1 mm (paper: d50 14 mm).
# Mapping: stiffness = 30e9 N/m3 x pi (d_mean / 2)^2 = 4.696e6 N/m (contact_stiffness_from_table1);
# YADE gets one Young's modulus E = k / R_mean, so kn = 2 E R1 R2 / (R1 + R2) (k for two mean spheres,
# proportional to the pair's size otherwise). diameter is the number mean, size_ratio = d_max / d_min.
# Assumed (not in the paper): rolling resistance 0.1 stands for the polyhedra's shape (not calibrated);
# local damping 0.2 (the lab's default). The finite-element values (E 30 GPa, nu 0.2, tensile 15 MPa,
# cohesion 34.97 MPa, 45 deg) describe the grains' own deformation and fracture, which rigid spheres do
# not have; the tensile strength sets the default crushing strength (experiment parameter crush_strength).
card: 1
name: rockfill, seed 002 Table 1
source: seed 002 (true-triaxial FDEM study of rockfill), Table 1
contact_model: linear
stiffness: 4.696e6        # N/m, 30e9 N/m3 x pi (0.014118 m / 2)^2
stiffness_ratio: 0.5      # Ks / Kn
friction: 0.40
rolling_resistance: 0.1   # stands for particle shape (assumed)
bond_strength: 0.0        # cohesionless
wall_friction: 0.0        # particle/wall friction (Table 1; the periodic cell has no walls)
diameter: 0.014118        # m, number-mean diameter of n(d) ~ d^-3 on 10-24 mm
size_ratio: 2.4           # d_max / d_min = 24 / 10
density: 2600             # kg/m3
damping: 0.2              # local damping (assumed)
