"""Triaxial test in YADE: walled cuboid (TriaxialStressController) or periodic cell.

Stages (each recorded in the run's provenance with its steps and wall time):

1. ``prepare``: a seeded random cloud of spheres (``makeCloud``) in a loose box, isotropically
   compressed by servo walls (or the periodic cell) to the preconsolidation stress with the card's
   friction, until every principal stress is within ``servo_tolerance`` of its target and the
   unbalanced force is below ``unbalanced_tolerance``. The prepared scene is cached on disk
   (keyed by the hash of everything that determines it), so every OCR of a series shears the same
   specimen.
2. ``consolidate``: servo to the confining stress (unloading for OCR > 1), same convergence rule.
3. ``bond``: bonds form on every particle contact present now, with the current forces as their
   reference (YADE's ``setCohesionNow``), when the card has a bond strength.
4. ``shear``: axial strain at a rate from the target inertial number; undrained = constant volume
   (lateral walls move at minus half the axial log-strain rate, or a traceless velocity gradient in
   the periodic cell), drained = lateral stresses held by the servo.

Axes: YADE's y axis is vertical (axial); x and z are lateral.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time

import numpy as np

from . import load_yade, yade_version
from .common import (Stopwatch, check_finite, check_timestep, contact_stress_tensor, energy_snapshot, inertial_number,
                     interleaved_stage_throughput, run_steps, shear_rate_for_inertial_number)
from .contact import (BondBook, add_dyads, critical_timestep, dyad_geometry, interaction_loop,
                      make_particle_material, make_wall_material, particle_density, radius_of)
from ..errors import RunFailed
from ..spec import canonical_json

N_WALLS = 6
PERIODIC_SERVO_TOLERANCE = 0.02  # PeriTriaxController settles within about 1.3 % of its goal (see servo)
CHUNK = 200  # steps between servo convergence checks


def vessel_geometry(params) -> dict:
    """Specimen box (m) of the run: a square cuboid of the vessel's volume, scaled to the particle count.

    The paper's vessel is a 71 x 142 mm cylinder holding 5,155 spheres; a run with fewer particles keeps
    the same solid fraction and aspect ratio in a proportionally smaller box.
    """
    d, h = params["vessel_diameter"], params["vessel_height"]
    scale = (params["n_particles"] / params["reference_particles"]) ** (1.0 / 3.0)
    side = math.sqrt(math.pi) * d / 2.0 * scale
    return {"side": side, "height": h * scale, "volume": side * side * h * scale}


def _prep_key(card, params, seed) -> str:
    from ..experiments.clay_triaxial import PREPARATION_KEYS as keys
    blob = canonical_json({"card": card.to_dict(), "params": {k: params[k] for k in keys}, "seed": seed,
                           "yade": yade_version(), "prep_version": 2})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class TriaxialCell:
    """Wraps the boundary (walls + TriaxialStressController, or periodic cell) behind one interface."""

    def __init__(self, periodic: bool):
        self.periodic = periodic
        self.ctrl = None

    # --- measurement -------------------------------------------------------------------------
    def dims(self) -> np.ndarray:
        Y = load_yade()
        if self.periodic:
            h = Y.O.cell.hSize
            return np.array([h[0, 0], h[1, 1], h[2, 2]])
        c = self.ctrl
        return np.array([c.width, c.height, c.depth])

    def volume(self) -> float:
        return float(np.prod(self.dims()))

    def boundary_stress(self) -> np.ndarray:
        """Principal stresses (Pa, compression positive) measured on the boundary, axes x, y, z."""
        Y = load_yade()
        if self.periodic:
            s = Y.utils.getStress()
            return -np.array([s[0, 0], s[1, 1], s[2, 2]])
        c = self.ctrl
        # stress(id) is the wall's normal stress in YADE's sign (compression negative) for both walls of an axis
        sx = -0.5 * (c.stress(c.wall_left_id)[0] + c.stress(c.wall_right_id)[0])
        sy = -0.5 * (c.stress(c.wall_bottom_id)[1] + c.stress(c.wall_top_id)[1])
        sz = -0.5 * (c.stress(c.wall_back_id)[2] + c.stress(c.wall_front_id)[2])
        return np.array([sx, sy, sz])

    def contact_stress(self) -> np.ndarray:
        """Principal-axis stresses (Pa, compression positive) from the contact stress tensor."""
        t = contact_stress_tensor(self.volume(), first_sphere_id=0 if self.periodic else N_WALLS)
        return -np.diag(t).copy()

    # --- control -----------------------------------------------------------------------------
    def servo(self, stress_pa: float, max_strain_rate: float):
        """Isotropic stress target (Pa, compression positive)."""
        Y = load_yade()
        if self.periodic:
            # PeriTriaxController extrapolates the stress from the packing stiffness and the strain rate: at the
            # walls' rate it oscillated +-8 % for ever; a tenth of it with growDamping 0.5 settles within about
            # 1.3 % (measured on 300 spheres), hence PERIODIC_SERVO_TOLERANCE
            rate = 0.1 * max_strain_rate
            self.ctrl.dead = False
            self.ctrl.stressMask = 7
            self.ctrl.growDamping = 0.5
            self.ctrl.goal = Y.Vector3(-stress_pa, -stress_pa, -stress_pa)
            self.ctrl.maxStrainRate = Y.Vector3(rate, rate, rate)
        else:
            c = self.ctrl
            c.stressMask = 7
            c.goal1 = c.goal2 = c.goal3 = -stress_pa
            c.max_vel = max_strain_rate * float(max(self.dims()))

    def shear(self, drainage: str, rate: float, confining_pa: float):
        """Start axial compression at strain rate ``rate`` (1/s, positive)."""
        Y = load_yade()
        if self.periodic:
            if drainage == "undrained":
                self.ctrl.dead = True
                Y.O.cell.velGrad = Y.Matrix3(0.5 * rate, 0, 0, 0, -rate, 0, 0, 0, 0.5 * rate)
            else:
                self.ctrl.stressMask = 5
                self.ctrl.goal = Y.Vector3(-confining_pa, -10.0, -confining_pa)
                self.ctrl.maxStrainRate = Y.Vector3(5 * rate, rate, 5 * rate)
        else:
            c = self.ctrl
            c.strainDamping = 0.0  # the rate is imposed at once, identically on all axes: volume is held exactly
            if drainage == "undrained":
                c.stressMask = 0
                c.goal1 = c.goal3 = 0.5 * rate
                c.goal2 = -rate
            else:
                c.stressMask = 5
                c.goal1 = c.goal3 = -confining_pa
                c.goal2 = -rate


def _build_scene(card, params, seed, periodic):
    Y = load_yade()
    O = Y.O
    O.reset()
    geo = vessel_geometry(params)
    r = radius_of(card)
    n = int(params["n_particles"])
    solid_fraction_vessel = n * 4.0 / 3.0 * math.pi * r ** 3 / geo["volume"]
    rho = particle_density(card, solid_fraction_vessel)
    clumps = card["particle_shape"] == "clump"
    r_cloud = r
    if clumps:  # the cloud holds each dyad's bounding sphere, so no two clumps overlap at the start
        rc, sc = dyad_geometry(4.0 / 3.0 * math.pi * r ** 3, card["clump_aspect_ratio"])
        r_cloud = rc + 0.5 * sc
    grow = (solid_fraction_vessel * (r_cloud / r) ** 3 / params["cloud_solid_fraction"]) ** (1.0 / 3.0)
    lx, ly = geo["side"] * grow, geo["height"] * grow
    sp = Y.pack.SpherePack()
    spread = 0.0
    if card["size_ratio"] > 1:
        spread = (card["size_ratio"] - 1) / (card["size_ratio"] + 1)
    mat = make_particle_material(card, rho, r)
    O.materials.append(mat)
    cell = TriaxialCell(periodic)
    if periodic:
        O.periodic = True
        O.cell.hSize = Y.Matrix3(lx, 0, 0, 0, ly, 0, 0, 0, lx)
        got = sp.makeCloud((0, 0, 0), (lx, ly, lx), rMean=r_cloud, rRelFuzz=spread, num=n, periodic=True,
                           seed=seed)
    else:
        wmat = make_wall_material(card)
        O.materials.append(wmat)
        walls = Y.utils.aabbWalls([Y.Vector3(0, 0, 0), Y.Vector3(lx, ly, lx)], thickness=0.1 * lx, material=wmat)
        O.bodies.append(walls)
        got = sp.makeCloud((0, 0, 0), (lx, ly, lx), rMean=r_cloud, rRelFuzz=spread, num=n, seed=seed)
    if got != n:
        raise RunFailed("generation_failed", f"makeCloud placed {got} of {n} spheres: lower cloud_solid_fraction")
    if clumps:
        rng = np.random.default_rng(seed)
        add_dyads([c for c, _ in sp], r, card["clump_aspect_ratio"], mat, rng)
    else:
        sp.toSimulation(material=mat)
    pressure = params["preconsolidation_kpa"] * 1e3
    max_rate = shear_rate_for_inertial_number(params["prepare_inertial_number"], 2 * r, rho, pressure)
    if periodic:
        ctrl = Y.PeriTriaxController(label="servo", dynCell=False, stressMask=7, maxUnbalanced=10,
                                     relStressTol=0.2 * params["servo_tolerance"],
                                     goal=Y.Vector3(-pressure, -pressure, -pressure), globUpdate=5)
    else:
        ctrl = Y.TriaxialStressController(label="servo", internalCompaction=False, stressMask=7, thickness=0.1 * lx,
                                          stressDamping=0.25, strainDamping=0.99)
    O.engines = [Y.ForceResetter(),
                 Y.InsertionSortCollider([Y.Bo1_Sphere_Aabb(), Y.Bo1_Box_Aabb()], label="collider"),
                 interaction_loop(card), ctrl,
                 Y.NewtonIntegrator(damping=params["prepare_damping"], label="newton")]
    cell.ctrl = ctrl
    O.dt = 1e-12
    O.run(1, True)  # lets the controller measure the box before its wall speed is set
    r_min = dyad_geometry(4.0 / 3.0 * math.pi * r ** 3, card["clump_aspect_ratio"])[0] if clumps else r
    dt_scale = critical_timestep(card, rho, r_min * (1 - spread), bonded=True)
    O.dt = params["timestep_safety"] * dt_scale
    if not params.get("allow_unstable_timestep", False):
        check_timestep(O.dt, dt_scale, "sqrt(m_min / k_max) of the lightest sphere on the stiffest contact")
    O.trackEnergy = True
    return cell, rho


def servo_to(cell, stress_pa, params, stage, max_rate, log):
    """Run the servo until every stress is within tolerance and the packing is in equilibrium."""
    Y = load_yade()
    O = Y.O
    cell.servo(stress_pa, max_rate)
    budget = int(params["servo_step_budget"])
    start = O.iter
    tol = max(params["servo_tolerance"], PERIODIC_SERVO_TOLERANCE) if cell.periodic else params["servo_tolerance"]
    ub_tol = params["unbalanced_tolerance"]
    while True:
        run_steps(CHUNK)
        if np.any(cell.dims() <= 0):
            raise RunFailed("numerical_instability", f"{stage}: the boundaries passed through the specimen at step "
                                                     f"{O.iter}: reduce timestep_safety or the servo rate")
        check_finite(stage, quasi_static=stage != "prepare", energy_scale=stress_pa * cell.volume())
        s = cell.boundary_stress()
        err = float(np.max(np.abs(s / stress_pa - 1.0)))
        ub = Y.utils.unbalancedForce()
        if err < tol and ub < ub_tol:
            return {"steps": O.iter - start, "stress_error": err, "unbalanced_force": ub,
                    "stress_kpa": (s / 1e3).tolist(), "target_kpa": stress_pa / 1e3}
        stalled = O.iter - start > budget // 4 and err > 0.99 and O.interactions.countReal() == 0
        if O.iter - start > budget or stalled:
            raise RunFailed("servo_not_converged",
                            f"{stage}: stress error {err:.3g} (tolerance {tol}) and unbalanced force {ub:.3g} "
                            f"(tolerance {ub_tol}) after {O.iter - start} steps: raise servo_step_budget, or "
                            f"the tolerances, or check that the card can carry {stress_pa / 1e3:g} kPa")
        if log and (O.iter - start) % (CHUNK * 25) == 0:
            log(f"  {stage}: step {O.iter - start}, stress error {err:.3f}, unbalanced {ub:.3f}")


def prepare(card, params, seed, cache_dir, log=None):
    """Build (or load from the cache) the specimen preconsolidated isotropically. Returns info dict."""
    Y = load_yade()
    O = Y.O
    periodic = params["specimen"] == "periodic"
    prep_card = _preparation_card(card, params)
    key = _prep_key(prep_card, params, seed)
    path = os.path.join(cache_dir, f"specimen-{key}.yade.gz") if cache_dir else None
    meta_path = path + ".json" if path else None
    if path and os.path.exists(path) and os.path.exists(meta_path):
        O.reset()
        O.load(path)
        with open(meta_path) as fh:
            info = json.load(fh)
        info["cached"] = True
        cell = TriaxialCell(periodic)
        cell.ctrl = [e for e in O.engines if e.label == "servo"][0]
        _switch_friction(card, prep_card)
        return cell, info
    t0 = time.perf_counter()
    cell, rho = _build_scene(prep_card, params, seed, periodic)
    pressure = params["preconsolidation_kpa"] * 1e3
    r = radius_of(card)
    max_rate = shear_rate_for_inertial_number(params["prepare_inertial_number"], 2 * r, rho, pressure)
    conv = servo_to(cell, pressure, params, "prepare", max_rate, log)
    info = {"key": key, "density": rho, "dt": O.dt, "steps": O.iter, "wall_time_s": time.perf_counter() - t0,
            "dims_m": cell.dims().tolist(), "porosity": 1 - _solid_volume() / cell.volume(),
            "convergence": conv, "particles": _n_spheres(), "cached": False}
    if path:
        os.makedirs(cache_dir, exist_ok=True)
        tmp = path + f".{os.getpid()}.part.yade.gz"
        O.save(tmp)
        os.replace(tmp, path)
        from ..fileio import atomic_write_json
        atomic_write_json(meta_path, info)
        # continue from the cached file, exactly as every later test of the series will (a save/load
        # round trip re-sorts the collider, which changes the order of force summation)
        O.reset()
        O.load(path)
        cell.ctrl = [e for e in O.engines if e.label == "servo"][0]
    _switch_friction(card, prep_card)
    return cell, info


def _preparation_card(card, params):
    """The card the specimen is prepared with: the test's card, with ``prepare_friction`` if given
    (a fixed preparation friction gives every friction value of a calibration the same specimen)."""
    if params.get("prepare_friction", -1.0) >= 0:
        return card.with_values(friction=params["prepare_friction"])
    return card


def _switch_friction(card, prep_card):
    """After preparation at another friction: the card's friction on the material and on every contact."""
    if card["friction"] == prep_card["friction"]:
        return
    Y = load_yade()
    O = Y.O
    tan_phi = float(card["friction"])
    for m in O.materials:
        if m.label == "grains":
            m.frictionAngle = math.atan(tan_phi)
    for i in O.interactions:
        if i.isReal and i.id1 >= N_WALLS and i.id2 >= N_WALLS or (i.isReal and O.periodic):
            i.phys.tangensOfFrictionAngle = tan_phi


def _solid_volume():
    """Solid volume (m3): standalone spheres plus clumps (mass / density, overlaps counted once)."""
    Y = load_yade()
    vol = 0.0
    for b in Y.O.bodies:
        if b.isClump:
            first = Y.O.bodies[list(b.shape.members.keys())[0]]
            vol += b.state.mass / first.material.density
        elif isinstance(b.shape, Y.Sphere) and not b.isClumpMember:
            vol += 4.0 / 3.0 * math.pi * b.shape.radius ** 3
    return vol


def _n_spheres():
    """Number of particles: standalone spheres plus clumps."""
    Y = load_yade()
    return sum(1 for b in Y.O.bodies if b.isClump or (isinstance(b.shape, Y.Sphere) and not b.isClumpMember))


def run_triaxial(card, params, seed, cache_dir=None, log=None, checkpoint_dir=None, stop_after=None) -> dict:
    """One consolidated triaxial test. Returns {'series', 'units', 'checks', 'info'} (SI).

    With ``checkpoint_dir`` the run saves its state at the start of shear (consolidated and bonded) and
    then at every ``checkpoint_every`` share of the shear (a kill before that resumes from the cached
    prepared specimen and repeats the deterministic consolidation); if that directory already holds a checkpoint of the same
    test, the run resumes from it. ``stop_after`` (tests only) raises KeyboardInterrupt after that many
    checkpoints, standing for a kill.
    """
    Y = load_yade()
    O = Y.O
    watch = Stopwatch()
    ckpt = Checkpointer(checkpoint_dir, card, params, seed, stop_after)
    state = ckpt.load()
    r = radius_of(card)
    d = 2 * r
    confining = params["confining_kpa"] * 1e3
    precons = params["preconsolidation_kpa"] * 1e3
    if confining > precons * (1 + 1e-9):
        raise RunFailed("bad_protocol", f"confining_kpa {confining / 1e3:g} exceeds preconsolidation_kpa "
                                        f"{precons / 1e3:g}: OCR must be >= 1")
    periodic = params["specimen"] == "periodic"
    if state is None:
        watch.start("prepare")
        cell, prep = prepare(card, params, seed, cache_dir, log)
        rho = prep["density"]
        stage_steps = {"prepare": prep["steps"]}
        # ---- consolidation (unloading to the confining stress)
        watch.start("consolidate")
        it0 = O.iter
        max_rate = shear_rate_for_inertial_number(params["prepare_inertial_number"], d, rho, confining)
        conv = servo_to(cell, confining, params, "consolidate", max_rate, log)
        stage_steps["consolidate"] = O.iter - it0
        tol = max(params["servo_tolerance"], PERIODIC_SERVO_TOLERANCE) if periodic else params["servo_tolerance"]
        checks = {"servo": {"target_kpa": confining / 1e3, "stress_kpa": conv["stress_kpa"],
                            "relative_error": conv["stress_error"], "tolerance": tol,
                            "ok": conv["stress_error"] < tol}}
        wall = cell.boundary_stress()
        contact = cell.contact_stress()
        rel = float(np.max(np.abs(contact - wall)) / np.mean(wall))
        # ---- bonds
        watch.start("bond")
        bonds = BondBook(card, 0 if periodic else N_WALLS)
        bonds.form()
        # ---- shear (the card's damping from here on; preparation used the numerical prepare_damping)
        watch.start("shear")
        [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
        rate = shear_rate_for_inertial_number(params["inertial_number"], d, rho, confining)
        law = _law()
        state = {"prep": prep, "stage_steps": stage_steps, "checks": checks, "rate": rate,
                 "stress_checks": [{"stage": "consolidated", "wall_kpa": (wall / 1e3).tolist(),
                                    "contact_kpa": (contact / 1e3).tolist(), "relative_difference": rel}],
                 "dims0": cell.dims().tolist(), "vol0": cell.volume(), "vs": _solid_volume(),
                 "e0": energy_snapshot(law), "rows": [], "it0": O.iter, "next_check": 1, "w_acc": 0.0,
                 "prev_dims": None, "prev_volume": None, "bonds": bonds.to_state(), "shear_wall": 0.0,
                 "resumed": 0}
        cell.shear(params["drainage"], rate, confining)
    else:
        watch.start("shear")
        cell = TriaxialCell(periodic)
        cell.ctrl = [e for e in O.engines if e.label == "servo"][0]
        bonds = BondBook.from_state(card, 0 if periodic else N_WALLS, state["bonds"])
        state["resumed"] += 1
        if log:
            log(f"  resumed from checkpoint at shear step {O.iter - state['it0']}")
    law = _law()
    prep, rate, rho = state["prep"], state["rate"], state["prep"]["density"]
    dims0 = np.array(state["dims0"])
    vol0, vs, e0, rows, it0 = state["vol0"], state["vs"], state["e0"], state["rows"], state["it0"]
    eps_max = params["axial_strain_max"]
    total_steps = int(math.ceil(math.log(1.0 / (1.0 - eps_max)) / rate / O.dt))
    n_rec = int(params["records"])
    chunk = max(1, total_steps // n_rec)
    n_ckpt = int(round(1.0 / params["checkpoint_every"])) if checkpoint_dir else 0
    interval = max(1, total_steps // max(1, n_ckpt))
    # the first checkpoint is taken at the start of shear (consolidated, bonded, first sample recorded)
    next_save = ((O.iter - it0) // interval + 1 if rows else 0) if n_ckpt else None
    n_stress_checks = 5
    t_shear = time.perf_counter()
    skip_record = bool(rows)  # resumed: the state of the checkpoint was recorded before it was saved
    while True:
        if skip_record:
            skip_record = False
            run_steps(min(chunk, total_steps - (O.iter - it0)))
            check_finite("shear", quasi_static=True)
        dims = cell.dims()
        eps = 1.0 - dims / dims0  # engineering strains, compression positive
        s = cell.boundary_stress()
        p = float(np.mean(s))
        en = energy_snapshot(law)
        if rows:
            # boundary work V sigma : d(ln L) by the trapezoid rule between records (compression positive)
            prev = rows[-1]
            s_mid = 0.5 * (s + np.array([prev["sigma_x"], prev["sigma_axial"], prev["sigma_z"]]))
            v_mid = 0.5 * (float(np.prod(dims)) + state["prev_volume"])
            state["w_acc"] += -v_mid * float(np.dot(s_mid, np.log(dims / np.array(state["prev_dims"]))))
        state["prev_dims"], state["prev_volume"] = dims.tolist(), float(np.prod(dims))
        rows.append({
            "axial_strain": eps[1], "strain_x": eps[0], "strain_z": eps[2],
            "volumetric_strain": 1.0 - cell.volume() / vol0,
            "sigma_x": s[0], "sigma_axial": s[1], "sigma_z": s[2],
            "p": p, "q": float(s[1] - 0.5 * (s[0] + s[2])),
            "void_ratio": cell.volume() / vs - 1.0,
            "coordination": float(Y.utils.avgNumInteractions()),
            "intact_bonds": float(bonds.update() if len(rows) % params["bond_check_records"] == 0 else bonds.intact),
            "broken_bonds": float(bonds.broken),
            "unbalanced_force": float(Y.utils.unbalancedForce()),
            "inertial_number": inertial_number(rate, d, rho, max(p, 1.0)),
            "boundary_work": state["w_acc"],
            "elastic_energy": en["elastic_energy"] - e0["elastic_energy"],
            "friction_dissipation": en["friction_dissipation"] - e0["friction_dissipation"],
            "damping_dissipation": en["damping_dissipation"] - e0["damping_dissipation"],
            "kinetic_energy": en["kinetic_energy"] - e0["kinetic_energy"],
            "step": float(O.iter - it0), "time": float((O.iter - it0) * O.dt),
        })
        if eps[1] >= eps_max - 1e-12 or O.iter - it0 >= total_steps:
            break
        k = state["next_check"]
        if eps[1] >= k * eps_max / n_stress_checks and k < n_stress_checks:
            state["next_check"] = k + 1
            contact = cell.contact_stress()
            state["stress_checks"].append({"stage": f"shear {eps[1]:.3f}", "wall_kpa": (s / 1e3).tolist(),
                                           "contact_kpa": (contact / 1e3).tolist(),
                                           "relative_difference": float(np.max(np.abs(contact - s)) / max(p, 1.0))})
        if n_ckpt and O.iter - it0 >= next_save * interval:
            next_save += 1
            state["bonds"] = bonds.to_state()
            state["shear_wall"] += time.perf_counter() - t_shear
            t_shear = time.perf_counter()
            ckpt.save(state, f"shear {eps[1]:.3f}")
            cell.ctrl, law = [e for e in O.engines if e.label == "servo"][0], _law()
        run_steps(min(chunk, total_steps - (O.iter - it0)))
        check_finite("shear", quasi_static=True)
        if log and len(rows) % 25 == 0:
            log(f"  shear: axial strain {eps[1]:.4f}, q {rows[-1]['q'] / 1e3:.1f} kPa, p {p / 1e3:.1f} kPa")
    shear_wall = state["shear_wall"] + time.perf_counter() - t_shear
    stage_steps = dict(state["stage_steps"], shear=O.iter - it0)
    watch.stop()
    series = {k: np.array([row[k] for row in rows]) for k in rows[0]}
    checks = dict(state["checks"])
    checks.update(_shear_checks(series, params, state["stress_checks"], card))
    units = {"axial_strain": "-", "strain_x": "-", "strain_z": "-", "volumetric_strain": "-", "sigma_x": "Pa",
             "sigma_axial": "Pa", "sigma_z": "Pa", "p": "Pa", "q": "Pa", "void_ratio": "-", "coordination": "-",
             "intact_bonds": "-", "broken_bonds": "-", "unbalanced_force": "-", "inertial_number": "-",
             "boundary_work": "J", "elastic_energy": "J", "friction_dissipation": "J", "damping_dissipation": "J",
             "kinetic_energy": "J", "step": "-", "time": "s"}
    info = {"preparation": prep, "bonds_formed": bonds.formed, "shear_rate_per_s": rate, "dt_s": O.dt,
            "stage_steps": stage_steps, "stage_wall_time_s": watch.stages, "particles": _n_spheres(),
            "shear_particle_steps_per_s": _n_spheres() * stage_steps["shear"] / max(shear_wall, 1e-9),
            "dims_at_shear_start_m": dims0.tolist(), "void_ratio_at_shear_start": vol0 / vs - 1.0,
            "resumed_from_checkpoint": state["resumed"]}
    ckpt.clear()
    return {"series": series, "units": units, "checks": checks, "info": info}


def _law():
    Y = load_yade()
    return [f for e in Y.O.engines if isinstance(e, Y.InteractionLoop) for f in e.lawDispatcher.functors][0]


class Checkpointer:
    """Scene + loop state saved atomically (YADE's O.save, then a JSON naming it, renamed last)."""

    def __init__(self, directory, card, params, seed, stop_after=None):
        self.dir = directory
        self.key = hashlib.sha256(canonical_json({"card": card.to_dict(), "params": params, "seed": seed})
                                  .encode()).hexdigest()[:16]
        self.count = 0
        self.stop_after = stop_after

    def _meta(self):
        return os.path.join(self.dir, "checkpoint.json")

    def load(self):
        Y = load_yade()
        if not self.dir or not os.path.exists(self._meta()):
            return None
        with open(self._meta()) as fh:
            meta = json.load(fh)
        if meta.get("key") != self.key or not os.path.exists(os.path.join(self.dir, meta["scene"])):
            return None
        Y.O.reset()
        Y.O.load(os.path.join(self.dir, meta["scene"]))
        return meta["state"]

    def save(self, state, stage):
        if not self.dir:
            return
        Y = load_yade()
        from ..fileio import atomic_write_json
        os.makedirs(self.dir, exist_ok=True)
        self.count += 1
        scene = f"scene-{Y.O.iter}.yade"  # uncompressed: 0.4 s to save at 5,155 spheres instead of 1.0 s
        tmp = os.path.join(self.dir, f".{scene}.{os.getpid()}.part.yade")
        Y.O.save(tmp)
        os.replace(tmp, os.path.join(self.dir, scene))
        old = None
        if os.path.exists(self._meta()):
            with open(self._meta()) as fh:
                old = json.load(fh).get("scene")
        atomic_write_json(self._meta(), {"key": self.key, "stage": stage, "scene": scene, "state": state})
        # continue from the saved file itself, so an uninterrupted run and a resumed one follow the same
        # state bit for bit (a save/load round trip re-sorts the collider and the interaction order)
        Y.O.reset()
        Y.O.load(os.path.join(self.dir, scene))
        if old and old != scene:
            try:
                os.remove(os.path.join(self.dir, old))
            except FileNotFoundError:
                pass
        if self.stop_after is not None and self.count >= self.stop_after:
            raise KeyboardInterrupt(f"stop_after={self.stop_after} checkpoints (test fault injection)")

    def clear(self):
        if self.dir and os.path.isdir(self.dir):
            import shutil
            shutil.rmtree(self.dir, ignore_errors=True)


def _shear_checks(series, params, stress_checks, card) -> dict:
    out = {}
    ev = np.abs(series["volumetric_strain"])
    if params["drainage"] == "undrained":
        out["constant_volume"] = {"max_abs_volumetric_strain": float(ev.max()), "tolerance": 1e-3,
                                  "ok": bool(ev.max() <= 1e-3)}
    else:
        lateral = 0.5 * (series["sigma_x"] + series["sigma_z"]) / (params["confining_kpa"] * 1e3)
        err = float(np.max(np.abs(lateral[1:] - 1.0))) if len(lateral) > 1 else 0.0
        out["confining_held"] = {"max_relative_error": err, "tolerance": params["servo_tolerance"] * 5,
                                 "ok": err <= params["servo_tolerance"] * 5}
    worst = max(c["relative_difference"] for c in stress_checks)
    if params["specimen"] == "periodic":
        out["wall_vs_contact_stress"] = {"ok": None, "note": "periodic cell: the boundary stress is the contact "
                                                             "stress tensor itself, nothing to compare"}
    else:
        out["wall_vs_contact_stress"] = {"points": stress_checks, "max_relative_difference": worst,
                                         "tolerance": 0.05, "ok": bool(worst <= 0.05)}
    inertial = series["inertial_number"][1:]
    ub = series["unbalanced_force"][1:]
    ok_i = bool(np.median(inertial) <= 10 * params["inertial_number"]) if len(inertial) else True
    quasi = {"target_inertial_number": params["inertial_number"],
             "median_inertial_number": float(np.median(inertial)) if len(inertial) else None,
             "max_inertial_number": float(np.max(inertial)) if len(inertial) else None,
             "median_unbalanced_force": float(np.median(ub)) if len(ub) else None,
             "unbalanced_tolerance": params["quasi_static_unbalanced"]}
    quasi["ok"] = bool(ok_i and (quasi["median_unbalanced_force"] or 0) <= params["quasi_static_unbalanced"])
    out["quasi_static"] = quasi
    w = series["boundary_work"][-1]
    stored = (series["elastic_energy"][-1] + series["friction_dissipation"][-1]
              + series["damping_dissipation"][-1] + series["kinetic_energy"][-1])
    residual = w - stored
    scale = max(abs(w), 1e-30)
    energy = {"boundary_work_J": float(w), "elastic_J": float(series["elastic_energy"][-1]),
              "friction_J": float(series["friction_dissipation"][-1]),
              "damping_J": float(series["damping_dissipation"][-1]),
              "kinetic_J": float(series["kinetic_energy"][-1]), "residual_J": float(residual),
              "relative_residual": float(residual / scale), "tolerance": 0.05}
    if card["damping"] > 0:
        energy["note"] = ("YADE 2023.02a's tracked local-damping energy (nonviscDamp) does not balance against "
                          "boundary work: measured residual ~ -damping term; the check is exact for damping 0 only")
        energy["ok"] = bool(abs((residual + series["damping_dissipation"][-1]) / scale) <= 0.05)
    elif card.has_bonds:
        energy["note"] = ("not assessed with bonds: YADE's elastic energy 0.5 F^2/kn ignores the bond's shifted "
                          "reference overlap and the energy released when bonds break is not tracked")
        energy["ok"] = None
    else:
        energy["ok"] = bool(abs(residual / scale) <= 0.05)
    out["energy_balance"] = energy
    return out


def bare_shear_throughput(card, params, seed, cache_dir, steps: int) -> dict:
    """A bare YADE loop on the lab's prepared packing with the same engines, bonds and shear boundary:
    one ``O.run(steps, True)`` with no lab code in or between steps. Returns particle-steps per second."""
    Y = load_yade()
    O = Y.O
    cell, prep = prepare(card, params, seed, cache_dir)
    confining = params["confining_kpa"] * 1e3
    r = radius_of(card)
    rho = prep["density"]
    if abs(confining - params["preconsolidation_kpa"] * 1e3) > 1e-6:
        max_rate = shear_rate_for_inertial_number(params["prepare_inertial_number"], 2 * r, rho, confining)
        servo_to(cell, confining, params, "consolidate", max_rate, None)
    if card.has_bonds:
        from .contact import find_functor
        find_functor("ip2").setCohesionNow = True
    [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
    rate = shear_rate_for_inertial_number(params["inertial_number"], 2 * r, rho, confining)
    cell.shear(params["drainage"], rate, confining)
    n = _n_spheres()
    t0 = time.perf_counter()
    O.run(int(steps), True)
    wall = time.perf_counter() - t0
    return {"particles": n, "steps": int(steps), "wall_time_s": wall, "particle_steps_per_s": n * steps / wall}


def interleaved_throughput(card, params, seed, cache_dir, strain: float = 0.03, repeats: int = 2) -> dict:
    """Lab against bare YADE in one process, alternated A B B A (``repeats`` = 2), so that a drift of the
    machine's speed cancels (as ``directshear.interleaved_throughput``): A = the lab's test (``run_triaxial``:
    consolidation, bonds, shear with its servo, records and checks) to ``strain`` of axial strain with
    ``records`` scaled to that share, timed over its shear stage; B = ``bare_shear_throughput`` for as many
    shear steps. Both start from the same cached prepared specimen. Returns per-segment particle-steps/s and
    ratio = mean(lab) / mean(bare)."""
    return interleaved_stage_throughput(run_triaxial, bare_shear_throughput, "axial_strain_max", card, params, seed,
                                        cache_dir, strain, repeats)
