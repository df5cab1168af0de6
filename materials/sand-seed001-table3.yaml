# Coarse sand (SP), seed 001 (Salazar, Saez & Pardo 2015), calibrated specimen C of Table 3.
# Read from the paper: E = 5.0e9 (Table 3, printed "kg/m2", read as Pa = N/m2), nu = 0.256, shear-phase
#   friction mu = 0.3, rolling viscous damping eta = 0.1, rolling friction mu_r = 0.4 (Table 3); solid
#   density 2650 kg/m3 (Table 2, "unit solid weight"); fines (< 0.075 mm, 1 % of the mass) left out and
#   the coarsest diameter capped at 1.6 mm (2.4); most mass on sieve No. 16 between 1.18 mm and 2.16 mm
#   (2.1; the paper prints 2.16 mm for the sieve above No. 16); poorly graded, retained on four sieves.
#   The generation friction mu_i = 0.3 of Table 3 is a test parameter (generation_friction) of sand-shear.
# Assumed (the paper shows the curve only as Fig. 2b): the retained masses 84 / 13 / 2 % on No. 16 / 30 / 50,
#   0 on No. 100 and No. 200, 1 % in the pan. With them the modelled mean diameter by number is 0.99 mm
#   (the paper's mean radius 0.5 mm) and a 60 x 60 x 24 mm box at e = 0.679 holds ~66,000 spheres (the
#   paper: ~70,000; Table 4: 64,944). Smooth walls (wall_friction 0) and local damping 0.1: not given.
# eta is recorded but YADE's Hertz-Mindlin law has no rolling viscous damping (docs/sand.md).
card: 1
name: coarse sand SP, seed 001 specimen C (Table 3)
source: Salazar et al. 2015, Computers and Geotechnics 67, Tables 1-3, section 2.4
contact_model: hertz_mindlin
young_modulus: 5.0e9        # Pa
poisson_ratio: 0.256
friction: 0.3               # shear phase (Table 3 mu)
rolling_resistance: 0.4     # Table 3 mu_r (Ai et al. rolling friction coefficient)
rolling_damping: 0.1        # Table 3 eta (not modelled by YADE, recorded)
wall_friction: 0.0          # assumed: smooth box walls
density: 2650               # kg/m3, solid density (Table 2)
damping: 0.1                # assumed: YADE local damping in shear
sieve_table:                # [opening mm, retained mass %], coarsest first; first row = top sieve
  - [2.16, 0]               # everything passes (bounds the coarsest class; capped by max_diameter)
  - [1.18, 84]              # No. 16
  - [0.60, 13]              # No. 30
  - [0.30, 2]               # No. 50
  - [0.15, 0]               # No. 100
  - [0.075, 0]              # No. 200
sieve_pan: 1                # % fines passing No. 200 (left out)
max_diameter: 0.0016        # m, coarsest modelled diameter (2.4)
fines_diameter: 0.000075    # m
