"""Large-scale direct shear test in YADE: split cylindrical box (seed 000, section 3.1, Fig. 8).

Geometry (axes: z vertical, gravity -z; shear along +x; the shear plane is z = lower ring height)

- lower ring: facet cylinder (``yade.geom.facetCylinder``, side only), diameter D = 600 mm, height
  270 mm, z in [0, H_l]; moves with the bottom disk in the shear stage;
- upper ring: facet cylinder, same diameter, height 150 mm, z in [H_l, H_l + H_u]; fixed;
- collar: a fixed frictionless facet cylinder above the upper ring that only holds the loose cloud
  during gravity deposition (and any spheres above the rim); it belongs to the upper half, so its
  horizontal force is counted with the upper ring's;
- bottom and top disks: one facet each, an equilateral triangle whose inscribed circle is larger
  than the ring (spheres only ever touch it inside the ring, so it acts as a disk of diameter D).
  Facets, not ``utils.wall``: YADE 2023.02a has no ``Ig2_Wall_Sphere_ScGeom6D``, and the
  cohesive-frictional law with rolling resistance needs ScGeom6D on every contact.

Ring and disk facets have friction ``wall_friction`` (card, 0 = smooth walls as in the paper) and
young = k / d, so that a sphere-facet contact has the same kn = k (and ks) as a sphere-sphere one
(Ip2_CohFrictMat_CohFrictMat_CohFrictPhys takes the facet's reference radius as 2 R).

Stages (each recorded with its steps and wall time):

1. ``deposit``: ``n_particles`` spheres of the card's diameter in a seeded random cloud
   (``makeCloud``, solid fraction ``cloud_solid_fraction``) inside the rings and collar fall under
   gravity onto the bottom disk, with friction ``deposition_friction``, no rolling resistance and
   local damping ``prepare_damping``, until the cloud has landed: kinetic energy below
   ``deposition_kinetic_ratio`` x the potential energy released by the fall (and, optionally, the
   unbalanced force below ``deposition_unbalanced``). The compression that follows settles the pile
   (its end criteria are strict); velocities are not kept.
   Only the sphere positions are kept (cached on disk as ``.npz`` keyed by everything that
   determines them), so one deposited specimen serves every card with the same stiffness, density
   and diameter: friction and rolling-resistance runs compare the same specimen.
2. ``compress``: the scene is built again from the positions with the card's material (contacts
   start with zero shear force) and the top disk is lowered onto the pile at ``v_max``, then servoed to
   the normal stress sigma_n (Python between chunks of ``servo_chunk`` steps, never inside YADE's step
   loop): ``v = -servo_gain * (F_target - F) / (K_c * chunk * dt)``, K_c = the sum of kn of the disk's
   contacts, within ``COMPRESSION_BAND`` of the target (default 0: not used), and
   ``v = -v_max * (F_target - F) / F_target`` outside it, v_max = rate * H with the rate from ``prepare_inertial_number``,
   its speed halved at every sign change of the error (down to ``SERVO_SCALE_MIN``) and restored by 5 % per chunk
   without one (oscillation guard: a dense, stiff pile otherwise drives the rate law into a limit cycle). Converged when
   (a) the normal stress is within ``servo_tolerance`` of sigma_n, (b) the top disk moved less
   than ``settle_displacement`` x d over the last ``settle_window`` steps (vertical displacement
   stopped), (c) the unbalanced force is below ``unbalanced_tolerance``; all three at once, within
   ``servo_step_budget`` steps (else ``RunFailed('servo_not_converged')``).
3. ``shear``: the lower ring and the bottom disk move at v along +x to ``shear_strain_max`` x D
   (5 % = 30 mm) while a PI servo keeps sigma_n on the top disk: velocity for the next chunk
   ``-servo_gain * (F_target - F) / (K_c * chunk * dt)`` (K_c = sum of kn of the disk's contacts, an
   upper bound of the specimen's stiffness, so it under-corrects and is stable) plus ``servo_integral``
   x the accumulated proportional part (follows a steady dilation without a lagging error). v = rate * L with the rate from
   ``inertial_number`` (I = rate d sqrt(rho / sigma_n)) and the length scale L = the shear band
   thickness ``shear_band_thickness`` x d (10 d by default): the band, not the box, carries the
   shear strain rate that sets the inertial number.

Measurements (SI, geotechnical signs): shear displacement = lower-half travel, shear strain =
displacement / D (paper 000's convention), shear stress = horizontal force of the spheres on the
upper ring + collar + top disk / overlap area of the two circles (``post.shear.circle_overlap_area``),
normal stress = vertical force on the top disk / (pi D^2 / 4), normal displacement = rise of the top
disk since shear started (dilation positive); also the lower half's force (the reaction, for a check),
unbalanced force, coordination number.
Gravity acts throughout: the normal stress at the shear plane exceeds sigma_n by the weight of the
upper half (reported as ``overburden_at_shear_plane_kpa``).
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time

import numpy as np

from . import load_yade, yade_version
from .common import (Stopwatch, check_finite, check_timestep, inertial_number, interleaved_stage_throughput,
                     run_steps, shear_rate_for_inertial_number, total_force)
from .contact import interaction_loop, make_particle_material, particle_density, radius_of
from ..errors import RunFailed
from ..spec import canonical_json

GRAVITY = 9.81
#: relative force error below which the compression servo turns stiffness-scaled. 0 = the rate law throughout:
#: with 0.03 the full-size 50 kPa compression had its stress error bounce back to 6 % at 3,500 steps as the
#: pile crept away from the quiet servo; the rate law reached 0.1 % at 6,500 steps (both measured, seed 1)
COMPRESSION_BAND = 0.0
#: the compression servo's speed is halved at each sign change of the stress error, down to this share of v_max
SERVO_SCALE_MIN = 1.0 / 64.0
SEGMENTS = 48  # facets around a ring (flat facets: effective radius D/2 cos(pi/48) = 0.998 D/2)


def box_geometry(params) -> dict:
    s = float(params["box_scale"])
    d, hl, hu = params["box_diameter"] * s, params["lower_height"] * s, params["upper_height"] * s
    return {"diameter": d, "radius": d / 2.0, "lower_height": hl, "upper_height": hu, "height": hl + hu,
            "area": math.pi * d * d / 4.0}


def _prep_key(card, params, seed) -> str:
    from ..experiments.rockfill_shear import PREPARATION_KEYS as keys
    # deposition uses its own friction and no rolling resistance: the card's friction, rolling resistance
    # and damping do not change the deposited specimen
    mat = {k: card[k] for k in ("stiffness", "stiffness_ratio", "diameter", "wall_friction")}
    mat["density"] = _density(card, params)
    blob = canonical_json({"card": mat, "params": {k: params[k] for k in keys}, "seed": seed,
                           "yade": yade_version(), "prep_version": 2})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _density(card, params):
    """Particle density: the card's ``density``, or its bulk density over the paper's solid fraction."""
    if card.get("density"):
        return float(card["density"])
    geo = box_geometry({**params, "box_scale": 1.0})
    r = radius_of(card)
    sf = params["reference_particles"] * 4.0 / 3.0 * math.pi * r ** 3 / (geo["area"] * geo["height"])
    return particle_density(card, sf)


def _critical_timestep(card, rho):
    """sqrt(m / k_max) of one sphere on its stiffest spring (s): the lab's stability scale."""
    r = radius_of(card)
    m = 4.0 / 3.0 * math.pi * r ** 3 * rho
    return math.sqrt(m / (card["stiffness"] * max(1.0, card["stiffness_ratio"])))


def _timestep(card, rho, params):
    """timestep_safety x the critical step; refused beyond it (RunFailed timestep_beyond_stable) unless
    ``allow_unstable_timestep`` (fault injection)."""
    dt = params["timestep_safety"] * _critical_timestep(card, rho)
    if not params.get("allow_unstable_timestep", False):
        check_timestep(dt, _critical_timestep(card, rho), "sqrt(m / k) of one sphere on its stiffest contact spring")
    return dt


class ShearBox:
    """The scene: ids of the boundary bodies and the measurements on them."""

    def __init__(self, card, params, rho, particle_mat_kw=None, collar_top=None):
        Y = load_yade()
        import yade.geom  # noqa: F401
        O = Y.O
        O.reset()
        self.geo = geo = box_geometry(params)
        self.card = card
        r = radius_of(card)
        self.r = r
        R = geo["radius"]
        wmat = Y.CohFrictMat(young=card["stiffness"] / (2 * r), poisson=card["stiffness_ratio"], density=1000.0,
                             frictionAngle=math.atan(card["wall_friction"]), label="walls", isCohesive=False,
                             normalCohesion=0.0, shearCohesion=0.0, momentRotationLaw=False)
        O.materials.append(wmat)
        if particle_mat_kw is None:
            pmat = make_particle_material(card, rho, r)
        else:
            pmat = Y.CohFrictMat(**particle_mat_kw)
        O.materials.append(pmat)
        self.pmat = pmat
        # facetCylinder's axis is +z in YADE 2023.02a with the identity orientation (its docstring says +x)

        def ring(z0, h):
            fs = Y.geom.facetCylinder(Y.Vector3(0, 0, z0 + h / 2), R, h, segmentsNumber=SEGMENTS,
                                      wallMask=4, material=wmat)
            return list(O.bodies.append(fs))

        def disk(z):
            rin = 1.1 * R  # inscribed circle of the triangle
            rc = 2 * rin
            pts = [Y.Vector3(rc * math.cos(a), rc * math.sin(a), z) for a in (math.pi / 2, math.pi * 7 / 6,
                                                                             math.pi * 11 / 6)]
            return O.bodies.append(Y.utils.facet(pts, material=wmat, fixed=True))

        self.bottom = disk(0.0)
        self.lower = ring(0.0, geo["lower_height"])
        self.upper = ring(geo["lower_height"], geo["upper_height"])
        top = collar_top if collar_top is not None else geo["height"] + 2 * r
        self.collar = ring(geo["height"], max(top - geo["height"], 2 * r))
        self.top = disk(top)
        self.first_sphere = len(O.bodies)
        self.upper_half = self.upper + self.collar + [self.top]
        self.lower_half = self.lower + [self.bottom]

    def ids(self) -> dict:
        """Body ids of the boundary and the spheres (stored in checkpoints)."""
        return {"bottom": self.bottom, "lower": self.lower, "upper": self.upper, "collar": self.collar,
                "top": self.top, "first_sphere": self.first_sphere, "spheres": [self.sphere_ids[0], len(self.sphere_ids)]}

    @classmethod
    def from_ids(cls, card, params, ids) -> "ShearBox":
        """The box of a scene loaded from a checkpoint (no bodies created)."""
        box = cls.__new__(cls)
        box.geo, box.card, box.r = box_geometry(params), card, radius_of(card)
        box.bottom, box.lower, box.upper, box.collar, box.top = (ids["bottom"], list(ids["lower"]), list(ids["upper"]),
                                                                 list(ids["collar"]), ids["top"])
        box.first_sphere = ids["first_sphere"]
        first, count = ids["spheres"]
        box.sphere_ids = list(range(first, first + count))
        box.upper_half = box.upper + box.collar + [box.top]
        box.lower_half = box.lower + [box.bottom]
        return box

    # --- scene ----------------------------------------------------------------------------------
    def add_spheres(self, centres):
        Y = load_yade()
        O = Y.O
        ids = O.bodies.append([Y.utils.sphere(tuple(c), self.r, material=self.pmat) for c in centres])
        self.sphere_ids = list(ids)

    def engines(self, card, damping, dt):
        Y = load_yade()
        O = Y.O
        O.engines = [Y.ForceResetter(),
                     Y.InsertionSortCollider([Y.Bo1_Sphere_Aabb(), Y.Bo1_Facet_Aabb()], label="collider"),
                     interaction_loop(card, extra_geoms=(Y.Ig2_Facet_Sphere_ScGeom6D(),)),
                     Y.NewtonIntegrator(damping=damping, gravity=Y.Vector3(0, 0, -GRAVITY), label="newton")]
        O.dt = dt

    # --- measurement ----------------------------------------------------------------------------
    def force(self, ids) -> np.ndarray:
        """Total force (N) of the spheres on the bodies ``ids``."""
        return total_force(ids)

    def top_z(self) -> float:
        return float(load_yade().O.bodies[self.top].state.pos[2])

    def normal_stress(self) -> float:
        """Vertical stress (Pa, compression positive) on the top disk."""
        return float(self.force([self.top])[2]) / self.geo["area"]

    def top_stiffness(self) -> float:
        O = load_yade().O
        return float(sum(i.phys.kn for i in O.interactions.withBody(self.top) if i.isReal))

    def sphere_positions(self) -> np.ndarray:
        O = load_yade().O
        return np.array([tuple(O.bodies[i].state.pos) for i in self.sphere_ids])

    def pile_height(self) -> float:
        z = self.sphere_positions()[:, 2]
        return float(np.sort(z)[-max(1, len(z) // 50):].mean() + self.r)  # mean of the top 2 %: surface

    def solid_volume(self) -> float:
        return len(self.sphere_ids) * 4.0 / 3.0 * math.pi * self.r ** 3

    def escaped(self) -> int:
        p = self.sphere_positions()
        return int(np.sum(p[:, 2] < -self.r) + np.sum(p[:, 2] > self.top_z() + self.r))

    # --- control --------------------------------------------------------------------------------
    def set_top_velocity(self, vz):
        O = load_yade().O
        O.bodies[self.top].state.vel = (0, 0, vz)

    def set_lower_velocity(self, vx):
        O = load_yade().O
        for i in self.lower_half:
            O.bodies[i].state.vel = (vx, 0, 0)

    def compression_velocity(self, e, target_pa, chunk_steps, gain, v_max) -> float:
        """Top disk velocity (m/s, + up) in compression for the relative force error ``e`` (> 0: too little):
        ``-v_max * e`` (clipped to v_max) while |e| > COMPRESSION_BAND, and within the band the proportional
        velocity removing ``gain`` of the force error per chunk against the stiffness of the disk's contacts
        (capped at v_max |e|). Far from the target the rate law loads at the inertial-number bound without
        overshoot (velocity scaled by the stiffness of the disk's few first contacts overshot to 5 x sigma_n
        on a loose pile at full size; scaled by the many contacts of a dense pile it loaded 15 times slower);
        near it the stiffness-scaled law is quiet (v_max x e would dither the disk by ~9 mm/s at 1 % stress
        noise, vibrating the pile)."""
        O = load_yade().O
        cap = v_max * min(1.0, abs(e))
        k = self.top_stiffness()
        if abs(e) > COMPRESSION_BAND or k <= 0:
            return -cap if e > 0 else cap
        vp = -gain * e * target_pa * self.geo["area"] / (k * chunk_steps * O.dt)
        return float(np.clip(vp, -cap, cap))

    def servo_velocity(self, target_pa, chunk_steps, gain, v_max, integral=0.0) -> float:
        """Top disk velocity (m/s, + up): proportional part removing ``gain`` of the force error in one chunk
        against the disk's contact stiffness, plus an integral part (``integral`` x the proportional part
        accumulated over chunks) that follows a steady contraction or dilation without a lagging error."""
        O = load_yade().O
        err = target_pa * self.geo["area"] - self.force([self.top])[2]  # > 0: too little force, move down
        k = self.top_stiffness()
        if k <= 0:
            return -v_max
        vp = -gain * err / (k * chunk_steps * O.dt)
        self.v_integral = float(np.clip(getattr(self, "v_integral", 0.0) + integral * vp, -v_max, v_max))
        return float(np.clip(vp + self.v_integral, -v_max, v_max))


def _deposit(card, params, seed, rho, log):
    """Gravity deposition; returns (sphere centres, info)."""
    Y = load_yade()
    O = Y.O
    r = radius_of(card)
    geo = box_geometry(params)
    R = geo["radius"]
    n = int(params["n_particles"])
    vs = n * 4.0 / 3.0 * math.pi * r ** 3
    rin = R - 1.05 * r  # centres inside the ring, clear of its flat facets
    h_cloud = vs / (params["cloud_solid_fraction"] * math.pi * rin * rin)
    centres = None
    for attempt in range(6):
        sp = Y.pack.SpherePack()
        num = int(math.ceil(n * 4.0 / math.pi * 1.15)) + 10
        sp.makeCloud((-rin, -rin, r * 1.05), (rin, rin, r * 1.05 + h_cloud), rMean=r, rRelFuzz=0.0, num=num,
                     seed=seed + attempt)
        c = np.array([tuple(s[0]) for s in sp])
        inside = c[np.hypot(c[:, 0], c[:, 1]) <= rin - r]
        if len(inside) >= n:
            centres = inside[np.argsort(inside[:, 2], kind="stable")][:n]
            break
        h_cloud *= 1.15
    if centres is None:
        raise RunFailed("generation_failed", f"could not place {n} spheres in the box: lower cloud_solid_fraction")
    collar_top = float(centres[:, 2].max() + 2 * r)
    mu = params["deposition_friction"]
    kw = dict(young=card["stiffness"] / r, poisson=card["stiffness_ratio"], density=rho, frictionAngle=math.atan(mu),
              label="deposition", isCohesive=False, momentRotationLaw=False)
    box = ShearBox(card.with_values(rolling_resistance=0.0, bond_strength=0.0), params, rho, particle_mat_kw=kw,
                   collar_top=collar_top)
    box.add_spheres(centres)
    box.engines(card.with_values(rolling_resistance=0.0, bond_strength=0.0), params["prepare_damping"],
                _timestep(card, rho, params))
    m = 4.0 / 3.0 * math.pi * r ** 3 * rho
    pe0 = m * GRAVITY * float(centres[:, 2].sum())
    lift = n * m * GRAVITY * r  # energy scale: every sphere lifted by one radius
    budget = int(params["servo_step_budget"])
    ratio_tol = params["deposition_kinetic_ratio"]
    chunk = 250
    while True:
        run_steps(chunk)
        check_finite("deposit")
        ub = Y.utils.unbalancedForce()
        ke = Y.utils.kineticEnergy()
        released = pe0 - m * GRAVITY * float(box.sphere_positions()[:, 2].sum())
        ratio = ke / released if released > 0 else float("inf")
        if ke > max(released, 0.0) + 0.01 * lift:
            # gravity is the only source of energy (damping and friction only dissipate): more kinetic energy
            # than the fall released is created by the integrator itself
            raise RunFailed("numerical_instability",
                            f"kinetic energy {ke:.3g} J exceeds the {max(released, 0.0):.3g} J of potential energy "
                            f"released by the fall during deposit at step {O.iter}: reduce timestep_safety")
        # landed: the cloud has dissipated all but ratio_tol of the potential energy it released by falling
        if ratio < ratio_tol and ub < params["deposition_unbalanced"]:
            break
        if O.iter > budget:
            raise RunFailed("deposition_not_settled", f"kinetic energy {ratio:.3g} of the released potential energy "
                                                      f"(bound {ratio_tol:g}), unbalanced force {ub:.3g} after "
                                                      f"{O.iter} steps of deposition: raise servo_step_budget or "
                                                      "prepare_damping")
        if log and O.iter % 2500 == 0:
            log(f"  deposit: step {O.iter}, kinetic / released energy {ratio:.2e}, unbalanced {ub:.3f}, "
                f"surface {box.pile_height():.3f} m")
    pos = box.sphere_positions()
    height = box.pile_height()
    info = {"particles": n, "steps": O.iter, "unbalanced_force": float(ub), "surface_height_m": height,
            "kinetic_over_released_energy": ratio, "released_potential_energy_J": released,
            "porosity": 1.0 - box.solid_volume() / (geo["area"] * height), "cloud_height_m": h_cloud,
            "escaped": box.escaped()}
    if info["escaped"]:
        raise RunFailed("particles_escaped", f"{info['escaped']} spheres left the box during deposition")
    return pos, info


def prepare(card, params, seed, cache_dir, log=None):
    """Deposited specimen (sphere centres) from the cache or by gravity deposition; returns (centres, info)."""
    rho = _density(card, params)
    key = _prep_key(card, params, seed)
    path = os.path.join(cache_dir, f"rockfill-{key}.npz") if cache_dir else None
    meta_path = path + ".json" if path else None
    if path and os.path.exists(path) and os.path.exists(meta_path):
        with np.load(path) as z:
            pos = z["centres"].copy()
        with open(meta_path) as fh:
            info = json.load(fh)
        info["cached"] = True
        return pos, info
    t0 = time.perf_counter()
    pos, info = _deposit(card, params, seed, rho, log)
    info.update(key=key, density=rho, wall_time_s=time.perf_counter() - t0, cached=False)
    if path:
        os.makedirs(cache_dir, exist_ok=True)
        tmp = path + f".{os.getpid()}.part.npz"
        np.savez(tmp, centres=pos)
        os.replace(tmp, path)
        from ..fileio import atomic_write_json
        atomic_write_json(meta_path, info)
    return pos, info


def servo_speed_scale(scale: float, e: float, e_prev: float) -> float:
    """The compression servo's oscillation guard (pure): the share of v_max for the next chunk, halved when the
    relative stress error ``e`` changed sign since ``e_prev`` (not below ``SERVO_SCALE_MIN``), else grown by 5 %
    (not above 1)."""
    if e * e_prev < 0.0:
        return max(scale * 0.5, SERVO_SCALE_MIN)
    return min(1.0, scale * 1.05)


def _servo_stage(box, target, params, v_max, log, stage="compress"):
    """Top-disk servo until stress, displacement and unbalanced force have all settled.

    Servo: ``ShearBox.compression_velocity`` (the stiffness-scaled proportional velocity, never faster than
    ``v_max`` x the relative error)."""
    Y = load_yade()
    O = Y.O
    chunk = int(params["servo_chunk"])
    tol = params["servo_tolerance"]
    window = int(params["settle_window"])
    dz_tol = params["settle_displacement"] * 2 * box.r
    budget = int(params["servo_step_budget"])
    start = O.iter
    hist = []  # (iter, top z)
    gain = params["servo_gain"]
    scale, e_prev, halvings, scale_min = 1.0, 0.0, 0, 1.0
    while True:
        e = (target - box.normal_stress()) / target
        # oscillation guard: the rate law's loop gain (pile stiffness x v_max x chunk dt / target force) grows as
        # the pile densifies; past ~2 the disk enters a limit cycle, bouncing on and off the pile every chunk
        # (measured at full size, friction 0.25: 2 <-> 150 kPa for a 75 kPa target from step ~4,000). A sign
        # change of the error halves the servo's speed; a chunk without one restores 5 % of it.
        halvings += int(e * e_prev < 0.0)
        scale = servo_speed_scale(scale, e, e_prev)
        scale_min = min(scale_min, scale)
        e_prev = e
        box.set_top_velocity(box.compression_velocity(e, target, chunk, gain, v_max * scale))
        run_steps(chunk)
        check_finite(stage, energy_scale=target * box.geo["area"] * box.geo["height"])
        s = box.normal_stress()
        z = box.top_z()
        hist.append((O.iter, z))
        while hist and hist[0][0] < O.iter - window:
            hist.pop(0)
        err = abs(s / target - 1.0)
        moved = abs(z - hist[0][1]) if O.iter - start >= window else float("inf")
        ub = Y.utils.unbalancedForce()
        if err < tol and moved < dz_tol and ub < params["unbalanced_tolerance"]:
            box.set_top_velocity(0.0)
            return {"steps": O.iter - start, "stress_error": err, "stress_kpa": s / 1e3, "target_kpa": target / 1e3,
                    "top_disk_movement_over_window_m": moved, "unbalanced_force": ub,
                    "servo_speed_halvings": halvings, "servo_speed_scale_min": scale_min}
        if O.iter - start > budget:
            raise RunFailed("servo_not_converged",
                            f"{stage}: normal stress error {err:.3g} (tolerance {tol}), top disk moved {moved:.3g} m "
                            f"over {window} steps (tolerance {dz_tol:.3g}), unbalanced force {ub:.3g} after "
                            f"{O.iter - start} steps: raise servo_step_budget or the tolerances")
        if log and (O.iter - start) % (chunk * 25) == 0:
            log(f"  {stage}: step {O.iter - start}, sigma_n {s / 1e3:.2f} kPa, error {err:.3f}, "
                f"moved {moved:.2e} m, unbalanced {ub:.3f}, servo speed x{scale:.3g}")


#: test parameters that only act in the shear stage: they do not change a compressed specimen
SHEAR_ONLY_KEYS = ("tag", "normal_stress_kpa", "consolidation_stages_kpa", "shear_strain_max", "inertial_number",
                   "shear_band_thickness", "records", "normal_stress_tolerance", "servo_integral",
                   "quasi_static_unbalanced", "checkpoint_every")
COMPRESSION_VERSION = 2  # 2: the servo's oscillation guard


def compression_path(params) -> tuple:
    """Normal stresses (kPa) the specimen of a test is compressed through, ending at ``normal_stress_kpa``: every
    ``consolidation_stages_kpa`` below it, then itself (monotonic loading, the top disk servoed to each in turn)."""
    s = float(params["normal_stress_kpa"])
    return tuple(sorted({float(x) for x in params["consolidation_stages_kpa"]
                         if 0.0 < float(x) < s * (1 - 1e-9)})) + (s,)


def _stage_key(card, params, seed, path) -> str:
    keep = {k: v for k, v in params.items() if k not in SHEAR_ONLY_KEYS}
    blob = canonical_json({"prep": _prep_key(card, params, seed), "card": card.to_dict(), "params": keep,
                           "path_kpa": list(path), "yade": yade_version(), "version": COMPRESSION_VERSION})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _stage_files(cache_dir, key):
    base = os.path.join(cache_dir, f"rockfill-compressed-{key}")
    return base + ".yade", base + ".json"


def _load_stage(path):
    """Load a saved compressed state and run one step at rest: a saved scene keeps no forces, and the servo and
    the first record read the top disk's force (both the test that computed the stage and the tests that find
    it cached continue this way)."""
    O = load_yade().O
    O.reset()
    O.load(path)
    run_steps(1)


def compressed_specimen(card, params, seed, cache_dir=None, log=None, upto=None):
    """The specimen compressed along ``compression_path(params)`` (or its first ``upto`` stages): the scene is
    left in ``O``; returns (box, deposition info, list of stage infos).

    Each stage's end state is cached in ``cache_dir`` (uncompressed ``O.save`` + JSON, keyed by the deposited
    specimen, the whole card, every parameter acting before the shear and the path up to that stage), and the
    run continues from the saved file itself, so a test that finds a stage cached and one that computed it
    continue from the same state bit for bit (on one thread). A series (50, 75, 100 kPa with the default stages)
    compresses once: deposit -> 50 (cached), -> 75 (cached), -> 100."""
    Y = load_yade()
    O = Y.O
    path = compression_path(params)
    if upto is not None:
        path = path[:max(1, int(upto))]
    keys = [_stage_key(card, params, seed, path[:j + 1]) for j in range(len(path))]
    start, meta = -1, None
    if cache_dir:
        for j in reversed(range(len(path))):
            scene, mfile = _stage_files(cache_dir, keys[j])
            if os.path.exists(scene) and os.path.exists(mfile):
                with open(mfile) as fh:
                    meta = json.load(fh)
                start = j
                break
    r = radius_of(card)
    d = 2 * r
    if start >= 0:
        _load_stage(_stage_files(cache_dir, keys[start])[0])
        box = ShearBox.from_ids(card, params, meta["ids"])
        prep, stages = dict(meta["prep"], cached=True), [dict(st, cached=True) for st in meta["stages"]]
        if log:
            log(f"  compressed specimen at {path[start]:g} kPa from the cache ({keys[start]})")
    else:
        centres, prep = prepare(card, params, seed, cache_dir, log)
        box = _build_compression_scene(card, params, centres, prep["density"])
        stages = []
    rho = prep["density"]
    for j in range(start + 1, len(path)):
        t0 = time.perf_counter()
        it0 = O.iter
        sigma = path[j] * 1e3
        v_max = shear_rate_for_inertial_number(params["prepare_inertial_number"], d, rho, sigma) * box.geo["height"]
        if j == 0:
            # first bring the top disk down onto the specimen surface at v_max (no servo needed in free flight)
            surface = prep["surface_height_m"] + 0.5 * r
            if box.top_z() > surface:
                box.set_top_velocity(-v_max)
                run_steps(max(1, int((box.top_z() - surface) / v_max / O.dt)))
        conv = _servo_stage(box, sigma, params, v_max, log, stage=f"compress {path[j]:g} kPa")
        h = box.top_z()
        st = dict(conv, stage_kpa=path[j], steps=O.iter - it0, height_m=h,
                  porosity=1.0 - box.solid_volume() / (box.geo["area"] * h), cached=False)
        if cache_dir:
            os.makedirs(cache_dir, exist_ok=True)
            scene, mfile = _stage_files(cache_dir, keys[j])
            tmp = scene + f".{os.getpid()}.part.yade"
            O.save(tmp)
            os.replace(tmp, scene)
            st["wall_time_s"] = time.perf_counter() - t0
            from ..fileio import atomic_write_json
            atomic_write_json(mfile, {"key": keys[j], "path_kpa": list(path[:j + 1]), "ids": box.ids(), "prep": prep,
                                      "stages": stages + [st]})
            _load_stage(scene)  # continue from the file, as a test that finds this stage cached does
        else:
            st["wall_time_s"] = time.perf_counter() - t0
        stages.append(st)
        if log:
            log(f"  compressed to {path[j]:g} kPa: {st['steps']} steps, {st['wall_time_s']:.1f} s, porosity "
                f"{st['porosity']:.4f}")
    return box, prep, stages


def _build_compression_scene(card, params, centres, rho):
    r = radius_of(card)
    box = ShearBox(card, params, rho, collar_top=float(centres[:, 2].max() + 2 * r))
    box.add_spheres(centres)
    box.engines(card, params["prepare_damping"], _timestep(card, rho, params))
    return box


def run_direct_shear(card, params, seed, cache_dir=None, log=None, checkpoint_dir=None, stop_after=None) -> dict:
    """One direct shear test. Returns {'series', 'units', 'checks', 'info'} (SI).

    With ``checkpoint_dir`` the run saves its state (scene + loop state, uncompressed ``O.save``) when the
    compression has converged (the start of shear) and then at every ``checkpoint_every`` share of the
    shear; a run that finds a checkpoint of the same test there resumes from it (a kill before the first
    checkpoint repeats the compression from the cached deposited specimen). Both an uninterrupted and a
    resumed run continue from the saved file itself, so on one thread they are bitwise identical.
    ``stop_after`` (tests only) raises KeyboardInterrupt after that many checkpoints, standing for a kill.
    """
    from ..post.shear import circle_overlap_area
    from .triaxial import Checkpointer
    Y = load_yade()
    O = Y.O
    watch = Stopwatch()
    ckpt = Checkpointer(checkpoint_dir, card, params, seed, stop_after)
    state = ckpt.load()
    r = radius_of(card)
    d = 2 * r
    sigma = params["normal_stress_kpa"] * 1e3
    if state is None:
        watch.start("compress")
        t_compress = time.perf_counter()
        box, prep, stages = compressed_specimen(card, params, seed, cache_dir, log)
        rho = prep["density"]
        geo = box.geo
        conv = stages[-1]
        v_max = shear_rate_for_inertial_number(params["prepare_inertial_number"], d, rho, sigma) * geo["height"]
        h0 = box.top_z()
        porosity = 1.0 - box.solid_volume() / (geo["area"] * h0)
        overburden = (1 - porosity) * rho * GRAVITY * max(h0 - geo["lower_height"], 0.0)
        [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
        L = params["shear_band_thickness"] * d
        rate = shear_rate_for_inertial_number(params["inertial_number"], d, rho, sigma)
        v = rate * L
        x0 = float(O.bodies[box.bottom].state.pos[0])
        box.set_lower_velocity(v)
        state = {"prep": prep, "conv": conv, "h0": h0, "porosity": porosity, "overburden": overburden,
                 "v": v, "L": L, "v_max": v_max, "x0": x0, "it0": O.iter, "k": 0, "rows": [], "v_integral": 0.0,
                 "ids": box.ids(), "stages": stages,
                 "stage_steps": {"deposit": prep["steps"], "compress": sum(st["steps"] for st in stages),
                                 "compress_computed": sum(st["steps"] for st in stages if not st["cached"])},
                 "shear_wall": 0.0, "resumed": 0,
                 "compress_wall": time.perf_counter() - t_compress - (
                     prep.get("wall_time_s") or 0.0 if not prep.get("cached") else 0.0),
                 "deposit_wall": prep.get("wall_time_s") if not prep.get("cached") else 0.0}
        resumed = False
    else:
        box = ShearBox.from_ids(card, params, state["ids"])
        state["resumed"] += 1
        resumed = True
        if log:
            log(f"  resumed from checkpoint at shear step {O.iter - state['it0']}")
    # ---- shear
    watch.start("shear")
    prep, conv, rho = state["prep"], state["conv"], state["prep"]["density"]
    geo = box.geo
    v, L, v_max, x0, h0, it0, rows = state["v"], state["L"], state["v_max"], state["x0"], state["h0"], \
        state["it0"], state["rows"]
    box.v_integral = state["v_integral"]
    D = geo["diameter"]
    u_max = params["shear_strain_max"] * D
    total = int(math.ceil(u_max / v / O.dt))
    n_rec = int(params["records"])
    chunk = int(params["servo_chunk"])
    per_rec = max(1, int(round(total / n_rec / chunk)))  # servo chunks per record
    n_ckpt = int(round(1.0 / params["checkpoint_every"])) if checkpoint_dir else 0
    ckpt_chunks = max(1, int(math.ceil(total / chunk / max(1, n_ckpt))))  # servo chunks between checkpoints
    t0 = time.perf_counter()
    k = state["k"]
    while True:
        if resumed:
            # the checkpoint was saved after this chunk's record and servo update: only the chunk is left to run
            n, resumed = state["n"], False
        else:
            u = float(O.bodies[box.bottom].state.pos[0]) - x0
            if k % per_rec == 0 or u >= u_max - 1e-12:
                fu = box.force(box.upper_half)
                fl = box.force(box.lower_half)
                area = float(circle_overlap_area(D, u))
                sn = box.normal_stress()
                rows.append({"shear_displacement": u, "shear_strain": u / D, "overlap_area": area,
                             "shear_force_upper": float(fu[0]), "shear_force_lower": float(-fl[0]),
                             "shear_stress": float(fu[0]) / area, "shear_stress_lower": float(-fl[0]) / area,
                             "normal_stress": sn, "normal_displacement": box.top_z() - h0,
                             "unbalanced_force": float(Y.utils.unbalancedForce()),
                             "coordination": float(Y.utils.avgNumInteractions(skipFree=False)),
                             "inertial_number": inertial_number(v / L, d, rho, max(sn, 1.0)),
                             "step": float(O.iter - it0), "time": float((O.iter - it0) * O.dt)})
                if log and len(rows) % 20 == 0:
                    log(f"  shear: strain {u / D:.4f}, tau {rows[-1]['shear_stress'] / 1e3:.2f} kPa, "
                        f"sigma_n {sn / 1e3:.2f} kPa")
            if u >= u_max - 1e-12:
                break
            n = min(chunk, max(1, int(math.ceil((u_max - u) / v / O.dt))))
            box.set_top_velocity(box.servo_velocity(sigma, n, params["servo_gain"], v_max, params["servo_integral"]))
            if n_ckpt and k % ckpt_chunks == 0:
                # the first one (k = 0) is the compressed specimen at the start of shear
                state.update(k=k, n=n, v_integral=box.v_integral,
                             shear_wall=state["shear_wall"] + time.perf_counter() - t0)
                ckpt.save(state, "compressed" if k == 0 else f"shear {u / D:.4f}")
                t0 = time.perf_counter()
        run_steps(n)
        check_finite("shear", quasi_static=True, energy_scale=sigma * geo["area"] * geo["height"])
        k += 1
    box.set_lower_velocity(0.0)
    box.set_top_velocity(0.0)
    wall = state["shear_wall"] + time.perf_counter() - t0
    steps = dict(state["stage_steps"], shear=O.iter - it0)
    watch.stop()
    escaped = box.escaped()
    series = {key: np.array([row[key] for row in rows]) for key in rows[0]}
    checks = _checks(series, params, conv, escaped)
    units = {"shear_displacement": "m", "shear_strain": "-", "overlap_area": "m2", "shear_force_upper": "N",
             "shear_force_lower": "N", "shear_stress": "Pa", "shear_stress_lower": "Pa", "normal_stress": "Pa",
             "normal_displacement": "m", "unbalanced_force": "-", "coordination": "-", "inertial_number": "-",
             "step": "-", "time": "s"}
    n_sph = len(box.sphere_ids)
    stages = dict(watch.stages)
    if state.get("compress_wall") is not None:
        stages["compress"] = state["compress_wall"]
    stages.setdefault("deposit", state.get("deposit_wall"))  # resumed: the stages before the checkpoint
    stages["shear"] = wall
    info = {"preparation": prep, "particles": n_sph, "porosity_at_shear_start": state["porosity"],
            "specimen_height_at_shear_start_m": h0, "box": geo, "density": rho, "dt_s": O.dt,
            "critical_timestep_s": _critical_timestep(card, rho),
            "shear_velocity_m_per_s": v, "shear_rate_per_s": v / L, "shear_rate_length_scale_m": L,
            "servo_max_velocity_m_per_s": v_max, "compression": conv, "stage_steps": steps,
            "compression_path_kpa": [st["stage_kpa"] for st in state.get("stages", [])],
            "compression_stages": state.get("stages", []),
            "stage_wall_time_s": stages, "overburden_at_shear_plane_kpa": state["overburden"] / 1e3,
            "solid_fraction_at_shear_start": 1.0 - state["porosity"],
            "shear_particle_steps_per_s": n_sph * steps["shear"] / max(wall, 1e-9),
            "resumed_from_checkpoint": state["resumed"], "checkpoints_saved": ckpt.count}
    ckpt.clear()
    return {"series": series, "units": units, "checks": checks, "info": info}


def expected_shear_steps(card, params) -> int:
    """Steps of the shear stage (no YADE needed): 5 % of D at the inertial-number velocity."""
    rho = _density(card, params)
    d = 2 * radius_of(card)
    v = shear_rate_for_inertial_number(params["inertial_number"], d, rho, params["normal_stress_kpa"] * 1e3) \
        * params["shear_band_thickness"] * d
    return int(math.ceil(params["shear_strain_max"] * box_geometry(params)["diameter"] / v
                         / _timestep(card, rho, params)))


def bare_shear_throughput(card, params, seed, cache_dir, steps: int) -> dict:
    """A bare YADE loop on the lab's compressed specimen (``compressed_specimen``: from the cache the lab's runs
    filled, else compressed here as the lab does it) with the same engines and shear boundary, then one
    ``O.run(steps, True)`` with the lower half moving and the top disk at rest (no lab code in or between
    steps). Returns particle-steps per second."""
    Y = load_yade()
    O = Y.O
    box, prep, _ = compressed_specimen(card, params, seed, cache_dir)
    rho = prep["density"]
    d = 2 * radius_of(card)
    sigma = params["normal_stress_kpa"] * 1e3
    [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
    rate = shear_rate_for_inertial_number(params["inertial_number"], d, rho, sigma)
    box.set_lower_velocity(rate * params["shear_band_thickness"] * d)
    n = len(box.sphere_ids)
    t0 = time.perf_counter()
    O.run(int(steps), True)
    wall = time.perf_counter() - t0
    return {"particles": n, "steps": int(steps), "wall_time_s": wall, "particle_steps_per_s": n * steps / wall}


def interleaved_throughput(card, params, seed, cache_dir, strain: float = 0.01, repeats: int = 2) -> dict:
    """Lab against bare YADE in one process, alternated A B B A (``repeats`` = 2) so that a drift of the machine's
    speed cancels: A = the lab's shear stage (``run_direct_shear``: servo, records, checks) over the first
    ``strain`` of the shear with ``records`` scaled to that share, B = ``bare_shear_throughput`` for as many
    steps, both from the same cached compressed specimen (``compressed_specimen``; loading it is outside the
    timed part). Returns the per-segment particle-steps/s and ratio = mean(lab) / mean(bare)."""
    return interleaved_stage_throughput(run_direct_shear, bare_shear_throughput, "shear_strain_max", card, params, seed,
                                        cache_dir, strain, repeats)


def _checks(series, params, conv, escaped) -> dict:
    target = params["normal_stress_kpa"] * 1e3
    sn = series["normal_stress"][1:]
    tol = params["normal_stress_tolerance"]
    err = float(np.max(np.abs(sn / target - 1.0))) if len(sn) else 0.0
    mean_err = float(abs(np.mean(sn) / target - 1.0)) if len(sn) else 0.0
    out = {"servo": {"target_kpa": target / 1e3, "stress_kpa": conv["stress_kpa"],
                     "relative_error": conv["stress_error"], "tolerance": params["servo_tolerance"],
                     "ok": bool(conv["stress_error"] < params["servo_tolerance"])},
           "normal_stress_held": {"target_kpa": target / 1e3, "max_relative_error": err,
                                  "mean_relative_error": mean_err, "tolerance": tol, "ok": bool(err <= tol)},
           "particles_contained": {"escaped": escaped, "ok": escaped == 0}}
    inertial = series["inertial_number"][1:]
    ub = series["unbalanced_force"][1:]
    q = {"target_inertial_number": params["inertial_number"],
         "median_inertial_number": float(np.median(inertial)) if len(inertial) else None,
         "median_unbalanced_force": float(np.median(ub)) if len(ub) else None,
         "unbalanced_tolerance": params["quasi_static_unbalanced"]}
    q["ok"] = bool((q["median_inertial_number"] or 0) <= 10 * params["inertial_number"]
                   and (q["median_unbalanced_force"] or 0) <= params["quasi_static_unbalanced"])
    out["quasi_static"] = q
    # the two halves carry the same shear force in a quasi-static test (upper ring vs lower ring reaction)
    fu, fl = series["shear_force_upper"][1:], series["shear_force_lower"][1:]
    if len(fu):
        scale = max(float(np.max(np.abs(fu))), 1e-30)
        dev = float(np.median(np.abs(fu - fl)) / scale)
        out["force_balance"] = {"median_relative_difference_upper_lower": dev, "tolerance": 0.25,
                                "ok": bool(dev <= 0.25)}
    return out
