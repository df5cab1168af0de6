"""Post-processing of triaxial, direct-shear and true-triaxial results (no YADE needed).

SI units inside (Pa, strains as fractions, Lode angle in radians, friction and dilatancy angles
in degrees), geotechnical signs (compression and contraction positive). Formulas follow paper
002 (Eqs. 1-17) and critical state soil mechanics; see docs/post.md.
"""
from yade_lab.post.invariants import (b_from_lode_angle, b_value, deviatoric_principal_strains,
                                      deviatoric_strain, deviator_stress, friction_angle_mobilised,
                                      geotechnical_to_yade, invariants_from_principal,
                                      invariants_from_tensors, lode_angle, lode_angle_from_b,
                                      mean_stress, octahedral_modulus, principal_stresses_from_pqb,
                                      principal_stresses_from_yade, principal_values, stress_invariants,
                                      volumetric_strain, yade_to_geotechnical)
from yade_lab.post.states import EndState, PeakState, end_state, find_peak, value_at
from yade_lab.post.strength import M_from_friction_angle, friction_angle_from_M, friction_angle_from_qp
from yade_lab.post.dilatancy import (STRESS_DILATANCY_MODELS, default_window, dilatancy_angle_direct_shear,
                                     dilatancy_angle_triaxial, fit_all_stress_dilatancy, fit_lagioia,
                                     fit_lode_dependence, fit_nova, fit_roscoe, fit_rowe,
                                     fit_stress_dilatancy, incremental_dilatancy, lagioia, local_slope,
                                     max_dilatancy_angle, moving_average, nova, roscoe, rowe,
                                     shape_function, stress_dilatancy_data)
from yade_lab.post.strains import (deviatoric_ratio_e2, deviatoric_ratio_e3, deviatoric_strain_ratios,
                                   fit_principal_strain_relations, plane_strain_b, strain_ratio)
from yade_lab.post.criteria import (ATMOSPHERIC_PRESSURE, CRITERIA, Criterion, criteria_table,
                                    fit_criterion, friction_angle_curve, meridian_trace,
                                    pi_plane_coordinates, pi_plane_trace, stress_state)
from yade_lab.post.shear import (circle_overlap_area, mohr_coulomb_envelope, rectangular_contact_area,
                                 shear_strain, shear_stress_on_contact)
from yade_lab.post.fabric import (anisotropy_from_angles, contact_angles, fabric_anisotropy,
                                  fabric_anisotropy_planes, orientation_density)
from yade_lab.post.fitting import FitResult

__all__ = [name for name in dir() if not name.startswith("_")]
