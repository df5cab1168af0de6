# Clay of the earthfill dam core: seed 000 (Adajar et al.), Table 1, linear parallel-bond model.
# Read from the paper: stiffness, friction, bond stiffness, bond strength (Table 1); 5 mm spheres (2.2.1).
# Assumed (the paper does not give it): bulk density 1900 kg/m3 of a lacustrine high-plasticity clay;
# the particle density is matched to it over the vessel volume (5,155 spheres in 71 x 142 mm).
card: 1
name: clay, seed 000 Table 1
source: Adajar et al. 2020, Table 1
contact_model: linear
stiffness: 3.5e4          # N/m, k = kn = ks
stiffness_ratio: 1.0      # ks / kn
friction: 0.15
bond_stiffness: 1.0e9     # Pa/m
bond_strength: 1.1e5      # Pa, tensile = cohesive
rolling_resistance: 0.0
wall_friction: 0.0        # frictionless membrane and platens
diameter: 0.005           # m
bulk_density: 1900        # kg/m3 (assumed)
damping: 0.0              # local damping during shear (0: the energy budget closes exactly)
