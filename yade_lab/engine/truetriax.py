"""True-triaxial test at constant p and b in a periodic cell (the lab's CellServo on the cell's velocity gradient).

Stages (steps and wall time of each recorded in the run's provenance):

1. ``prepare`` (cached, independent of p): a seeded random cloud of spheres of the card's size
   distribution (equal solid volume per size interval, n(d) ~ d^-3, YADE's makeCloud with
   ``distributeMass``) in a periodic cube, compressed isotropically with zero friction and no rolling
   resistance to ``prepare_kpa``; fabric anisotropy alpha of Eq. 1 in the XY, YZ and ZX planes.
2. ``hydrostatic`` (cached per p): the card's friction and rolling resistance switched on (interactions
   rebuilt from the new material: a frictionless packing carries no shear force, so nothing is lost),
   hydrostatic loading to p by the servo until stress and unbalanced force are within tolerance.
3. ``shear``: axis 1 (x) strain-controlled at the rate of the target inertial number; axes 2 (y) and 3
   (z) stress-controlled with goals recomputed every ``goal_period`` steps from the measured sigma_1
   (``stress_path_goals``: p and b constant). Two PyRunners run inside YADE's loop: this goal update, and in
   the periodic cell of spheres the collider schedule after every step (``schedule_collider``, about 1 ms: it
   replaces YADE's collider trigger, which fires at every step once the cell moves faster than 1 m/s). Every
   other lab action runs between ``O.run`` chunks.

Axes: 1 = x (major, compressed), 2 = y (intermediate), 3 = z (minor). Strains are logarithmic,
compression positive, stresses compression positive (kPa at the edges).

Options: ``particle_shape: clump`` (each particle a two-sphere dyad of the same volume and mass,
``contact.add_dyads``), ``crushing`` (``Crusher``: a sphere whose mean stress exceeds its size-dependent
Weibull strength splits into two fragments of half its volume and mass; docs/true-triaxial.md).
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import time

import numpy as np

from . import load_yade, yade_version
from .common import (ColliderSchedule, Stopwatch, check_finite, inertial_number, mat3_to_np,
                     shear_rate_for_inertial_number)
from .contact import add_dyads, dyad_geometry, interaction_loop, make_particle_material, make_wall_material
from ..errors import RunFailed
from ..experiments.true_triaxial import (BASE_PREPARATION_KEYS, PREPARATION_KEYS, check_stress_path,
                                         path_feed_forward,
                                         crush_strength_of, fragment_radius, psd_bounds, psd_mean_cube,
                                         stress_path_goals)
from ..spec import canonical_json

PREP_VERSION = 4  # 4: the collider runs on the lab's displacement bound (ColliderSchedule), not every step
N_WALLS = 6  # walled box: x-, x+, y-, y+, z-, z+ (utils.aabbWalls order, TriaxialStressController's default ids)
CHUNK = 200  # steps between servo convergence checks
# The periodic cell's collider sweep (verletDist) with ColliderSchedule, times the smallest radius. Measured on the
# 2.4 MPa, b = 0.5 shear of the 8,927-sphere cell, 500 steps each, interleaved (docs/true-triaxial.md, "The collider in the deforming cell"):
# 0.05 / 0.1 / 0.2 gave the same 15.9 s (mean of 2), YADE's own trigger 21.7 s.
SWEEP_RADIUS_FRACTION = 0.1
GEOMETRY_CARD_KEYS = ("diameter", "size_ratio", "density", "bulk_density", "stiffness", "stiffness_ratio",
                      "particle_shape", "clump_aspect_ratio")


def _hash(obj) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:16]


def _base_key(card, params, seed):
    return _hash({"card": {k: card.values[k] for k in GEOMETRY_CARD_KEYS},
                  "params": {k: params[k] for k in BASE_PREPARATION_KEYS}, "seed": seed, "yade": yade_version(),
                  "v": PREP_VERSION})


def _p_key(card, params, seed):
    return _hash({"card": card.to_dict(), "params": {k: params[k] for k in PREPARATION_KEYS}, "seed": seed,
                  "yade": yade_version(), "v": PREP_VERSION})


@contextlib.contextmanager
def _lock(path):
    """An exclusive file lock, so parallel workers build a shared specimen once."""
    import fcntl
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path + ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _density(card) -> float:
    if not card.get("density"):
        from ..errors import LabInputError
        raise LabInputError(card.path or "<card>", "density", "true-triaxial needs the particle density "
                                                              "(Table 1: 2600 kg/m3), not bulk_density")
    return float(card["density"])


def _particles(O):
    """Bodies standing for particles: spheres that are not clump members, and clumps (not the walls)."""
    return [b for b in O.bodies if b is not None and (b.isClump or (not b.isClumpMember and b.id >= _first_particle(O)))]


def _first_particle(O):
    """Id of the first particle: the walled box's 6 walls come first."""
    return 0 if O.periodic else N_WALLS


def _wall_ctrl(O):
    return [e for e in O.engines if e.label == "wallservo"][0]


def _dims(O) -> np.ndarray:
    """Specimen dimensions (m) on x, y, z: the periodic cell, or the walled box between the walls' inner faces
    (as TriaxialStressController's width, height, depth, read from the wall positions so that it holds right
    after loading a saved scene)."""
    if O.periodic:
        h = O.cell.hSize
        return np.array([h[0, 0], h[1, 1], h[2, 2]])
    t = _wall_ctrl(O).thickness
    pos = [O.bodies[i].state.pos for i in range(N_WALLS)]
    return np.array([pos[2 * a + 1][a] - pos[2 * a][a] - t for a in range(3)])


def _volume(O) -> float:
    return float(O.cell.volume) if O.periodic else float(np.prod(_dims(O)))


def solid_volume(O, density) -> dict:
    """Solid volume (m3): geometric (sum of sphere volumes; clumps by mass / density) and by mass."""
    geo, mass = 0.0, 0.0
    for b in _particles(O):
        mass += b.state.mass
        geo += b.state.mass / density if b.isClump else 4.0 / 3.0 * math.pi * b.shape.radius ** 3
    return {"geometric_m3": geo, "mass_kg": mass, "by_mass_m3": mass / density}


def critical_timestep(card, density, d_smallest, d_mean, d_max) -> float:
    """sqrt(m_min / k_max) (s) of the lightest sphere on its stiffest contact. One material of Young's modulus
    E = k / R_mean gives kn = 2 E R1 R2 / (R1 + R2), largest for the lightest sphere against the largest."""
    E = card["stiffness"] / (0.5 * d_mean)
    r, R = 0.5 * d_smallest, 0.5 * d_max
    k = 2.0 * E * r * R / (r + R) * max(1.0, card["stiffness_ratio"])
    m = density * 4.0 / 3.0 * math.pi * r ** 3
    return math.sqrt(m / k)


def contact_normals(O) -> np.ndarray:
    """Unit normals of the real particle-particle contacts (not the walls')."""
    first = _first_particle(O)
    return np.array([list(i.geom.normal) for i in O.interactions if i.isReal and min(i.id1, i.id2) >= first])


def fabric(O) -> dict:
    from ..post.fabric import fabric_anisotropy_planes
    n = contact_normals(O)
    if len(n) < 2:
        return {}
    res = fabric_anisotropy_planes(n)
    return {plane: {"alpha": v["alpha"], "theta0_deg": v["theta0_deg"], "n_contacts": v["n_contacts"]}
            for plane, v in res.items()}


def _build_scene(card, params, seed):
    """Random cloud in a periodic cube, frictionless material, engines. Returns geometry info."""
    Y = load_yade()
    O = Y.O
    O.reset()
    rho = _density(card)
    d_mean = float(card["diameter"])
    d_min, d_max = psd_bounds(d_mean, card["size_ratio"])
    n = int(params["n_particles"])
    clumps = card["particle_shape"] == "clump"
    grow = 1.0
    if clumps:  # the cloud holds each dyad's bounding sphere, so no two clumps overlap at the start
        rc, sc = dyad_geometry(4.0 / 3.0 * math.pi, card["clump_aspect_ratio"])  # unit equivalent radius
        grow = rc + 0.5 * sc
    vs = n * math.pi / 6.0 * psd_mean_cube(d_min, d_max)
    side = (vs * grow ** 3 / params["cloud_solid_fraction"]) ** (1.0 / 3.0)
    periodic = params["specimen"] == "periodic"
    prep_card = card.with_values(friction=0.0, rolling_resistance=0.0)
    if periodic:
        O.periodic = True
        O.cell.hSize = Y.Matrix3(side, 0, 0, 0, side, 0, 0, 0, side)
    else:  # frictionless walls (Table 1: particle/wall friction 0), first in the body list
        wmat = make_wall_material(card.with_values(wall_friction=float(card["wall_friction"])))
        O.materials.append(wmat)
        O.bodies.append(Y.utils.aabbWalls([Y.Vector3(0, 0, 0), Y.Vector3(side, side, side)], thickness=0.1 * side,
                                          material=wmat))
    sp = Y.pack.SpherePack()
    if d_max > d_min * (1 + 1e-9):
        got = sp.makeCloud((0, 0, 0), (side, side, side), num=n, psdSizes=[d_min * grow, d_max * grow],
                           psdCumm=[0.0, 1.0], distributeMass=True, periodic=periodic, seed=seed)
    else:
        got = sp.makeCloud((0, 0, 0), (side, side, side), rMean=0.5 * d_min * grow, rRelFuzz=0.0, num=n,
                           periodic=periodic, seed=seed)
    if got != n:
        raise RunFailed("generation_failed", f"makeCloud placed {got} of {n} particles: lower cloud_solid_fraction")
    mat = make_particle_material(prep_card, rho, 0.5 * d_mean)
    O.materials.append(mat)
    if clumps:
        rng = np.random.default_rng(seed)
        for c, r in sp:
            add_dyads([c], r / grow, card["clump_aspect_ratio"], mat, rng)
    else:
        sp.toSimulation(material=mat)
    engines = [Y.ForceResetter(),
               Y.InsertionSortCollider([Y.Bo1_Sphere_Aabb()] + ([] if periodic else [Y.Bo1_Box_Aabb()]),
                                       label="collider"),
               interaction_loop(card)]
    if not periodic:  # three independent axes, each stress- or strain-controlled (stressMask bits x, y, z)
        engines.append(Y.TriaxialStressController(label="wallservo", internalCompaction=False, stressMask=7,
                                                  thickness=0.1 * side, stressDamping=0.25, strainDamping=0.0,
                                                  computeStressStrainInterval=1,
                                                  goal1=0.0, goal2=0.0, goal3=0.0, max_vel=0.0))
    O.engines = engines + [Y.NewtonIntegrator(damping=params["prepare_damping"], label="newton")]
    d_small = d_min
    if clumps:
        d_small = 2 * dyad_geometry(math.pi / 6 * d_min ** 3, card["clump_aspect_ratio"])[0]
    dt_crit = critical_timestep(card, rho, d_small, d_mean, d_max)
    O.dt = params["prepare_timestep_safety"] * dt_crit  # frictionless compression; hydrostatic and shear: timestep_safety
    return {"density": rho, "d_min_m": d_min, "d_max_m": d_max, "d_mean_m": d_mean, "dt_critical_s": dt_crit,
            "cloud_side_m": side}


def _switch_on_friction(card, density):
    """The card's friction and rolling resistance on the material; interactions rebuilt from it (the
    frictionless packing has no shear force; normal forces are geometric and come back at once)."""
    Y = load_yade()
    O = Y.O
    mat = [m for m in O.materials if m.label == "grains"][0]
    new = make_particle_material(card, density, 0.5 * float(card["diameter"]))
    for attr in ("frictionAngle", "momentRotationLaw", "etaRoll", "alphaKr", "alphaKtw", "etaTwist"):
        setattr(mat, attr, getattr(new, attr))
    before = O.interactions.countReal()
    O.interactions.clear()
    O.engines[1].doSort = True
    O.step()
    after = O.interactions.countReal()
    return {"contacts_before": before, "contacts_after": after}


def _strip_servo(O):
    """The cached scene holds no servo and no collider schedule (their PyRunners call objects of this process):
    cell at rest, collider on its own trigger."""
    Y = load_yade()
    ColliderSchedule.remove()
    O.engines = [e for e in O.engines if e.label != "cellservo"]
    if O.periodic:
        O.cell.velGrad = Y.Matrix3(0, 0, 0, 0, 0, 0, 0, 0, 0)


def _void_ratio(O, density):
    return _volume(O) / solid_volume(O, density)["by_mass_m3"] - 1.0


def prepare(card, params, seed, cache_dir, log=None) -> dict:
    """Load or build the specimen hydrostatically loaded to p (and the frictionless one it comes from)."""
    cell, info = _prepared(card, params, seed, cache_dir, log)
    return info


def _prepared(card, params, seed, cache_dir, log=None):
    Y = load_yade()
    O = Y.O
    cache_dir = cache_dir or os.path.join("/tmp", f"yade-lab-cache-{os.getuid()}")
    os.makedirs(cache_dir, exist_ok=True)
    pkey = _p_key(card, params, seed)
    ppath = os.path.join(cache_dir, f"truetriax-p-{pkey}.yade")
    with _lock(ppath):
        if os.path.exists(ppath) and os.path.exists(ppath + ".json"):
            O.reset()
            O.load(ppath)
            with open(ppath + ".json") as fh:
                info = json.load(fh)
            info["cached"] = True
            return None, info
        base = _base_specimen(card, params, seed, cache_dir, log)
        t0 = time.perf_counter()
        rho = base["density"]
        O.dt = params["timestep_safety"] * base["dt_critical_s"]
        switch = _switch_on_friction(card, rho)
        p = params["mean_stress_kpa"] * 1e3
        max_rate = shear_rate_for_inertial_number(params["prepare_inertial_number"], base["d_mean_m"], rho, p)
        it0 = O.iter
        v0, p_start = _volume(O), float(np.mean(_stresses(O)))
        conv = servo_hydrostatic(p, params, "hydrostatic", max_rate, card["stiffness"], 0.5 * base["d_mean_m"],
                                 rho, log)
        conv["bulk_modulus_secant_kpa"] = (p - p_start) / max(math.log(v0 / _volume(O)), 1e-12) / 1e3
        info = dict(base)
        info.update({"key": pkey, "hydrostatic": {"steps": O.iter - it0, "wall_time_s": time.perf_counter() - t0,
                                                  "convergence": conv, "contacts": switch,
                                                  "void_ratio": _void_ratio(O, rho), "fabric": fabric(O),
                                                  "coordination": float(Y.utils.avgNumInteractions())},
                     "cached": False})
        _strip_servo(O)
        tmp = ppath + f".{os.getpid()}.part.yade"
        O.save(tmp)
        os.replace(tmp, ppath)
        from ..fileio import atomic_write_json
        atomic_write_json(ppath + ".json", info)
        # continue from the cached file, exactly as every later test of this p will
        O.reset()
        O.load(ppath)
        return None, info


def _base_specimen(card, params, seed, cache_dir, log):
    """The frictionless specimen at prepare_kpa: loaded from the cache or built; leaves it in O."""
    Y = load_yade()
    O = Y.O
    key = _base_key(card, params, seed)
    path = os.path.join(cache_dir, f"truetriax-base-{key}.yade")
    with _lock(path):
        if os.path.exists(path) and os.path.exists(path + ".json"):
            O.reset()
            O.load(path)
            with open(path + ".json") as fh:
                return dict(json.load(fh), base_cached=True)
        t0 = time.perf_counter()
        geo = _build_scene(card, params, seed)
        rho = geo["density"]
        pressure = params["prepare_kpa"] * 1e3
        max_rate = shear_rate_for_inertial_number(params["prepare_inertial_number"], geo["d_mean_m"], rho, pressure)
        conv = servo_hydrostatic(pressure, params, "prepare", max_rate, card["stiffness"], 0.5 * geo["d_mean_m"],
                                 rho, log)
        info = dict(geo)
        info.update({"base_key": key, "dt_prepare_s": O.dt, "prepare": {"steps": O.iter, "convergence": conv,
                                                                "wall_time_s": time.perf_counter() - t0},
                     "particles": len(_particles(O)), "cell_side_m": float(_dims(O)[0]),
                     "void_ratio_frictionless": _void_ratio(O, rho), "fabric_frictionless": fabric(O),
                     "coordination_frictionless": float(Y.utils.avgNumInteractions()),
                     "solid_volume": solid_volume(O, rho)})
        _strip_servo(O)
        tmp = path + f".{os.getpid()}.part.yade"
        O.save(tmp)
        os.replace(tmp, path)
        from ..fileio import atomic_write_json
        atomic_write_json(path + ".json", info)
        O.reset()
        O.load(path)
        return dict(info, base_cached=False)


# --- stress path control ------------------------------------------------------------------------

class CellServo:
    """The periodic cell's boundary: a PI controller on the cell's diagonal velocity gradient.

    Every ``period`` steps (a PyRunner; nothing else of the lab runs inside YADE's loop) it reads the
    contact stress tensor and sets, for each stress-controlled axis i, the compressive strain rate
    rate_i = ff_i + (e_i + I_i / tau_i) / (E tau), e_i = goal_i - sigma_i, I_i += e_i * period * dt, clipped to
    +-max_rate, with E = Z phi k / (4 pi R_mean) the packing modulus estimated from the coordination Z and
    solid fraction phi (linear contacts). tau = ``tau_steps`` dt is the closed-loop time constant (longer
    than the wave transit time of the cell), tau_i = 2 tau; the integral term removes the lag behind a
    moving goal (the goals of the constant-p, constant-b path follow sigma_1). A strain-controlled axis
    gets ``strain_rate`` (compression positive). Goals come from ``goals(sigma) -> (g1, g2, g3)``.
    ``feed_forward`` adds constant rates: in shear the elastic constant-p, constant-b rates (``path_feed_forward``),
    so that the loop only corrects the departure from them (plastic dilatancy, changing stiffness).
    YADE's PeriTriaxController was tried first: its one-step stiffness correction with momentum (prevGrow)
    tracked the moving goals with a steady lag (p 5-9 % high, b 0.1 low at b = 1 on 600 particles).
    """

    def __init__(self, stress_axes, goals, max_rate, tau_steps, period, stiffness, radius, density,
                 strain_rate=0.0, feed_forward=(0.0, 0.0, 0.0)):
        self.stress_axes = tuple(bool(a) for a in stress_axes)
        self.goals = goals
        self.max_rate = float(max_rate)
        self.tau_steps = float(tau_steps)
        self.period = int(period)
        self.k = float(stiffness)
        self.radius = float(radius)
        self.density = float(density)
        self.strain_rate = float(strain_rate)
        self.feed_forward = np.asarray(feed_forward, float)
        self.integral = np.zeros(3)
        self.last_stress = np.zeros(3)
        self.last_goal = np.zeros(3)
        self.n_particles = 1
        self.solid_volume = 0.0

    def refresh(self, O):
        """Particle count and solid volume (by mass, which crushing conserves) read once per scene: a pass over
        the bodies in Python costs more than a step; ``Crusher`` calls this when the count changes."""
        self.n_particles = max(1, len(_particles(O)))
        self.solid_volume = solid_volume(O, self.density)["by_mass_m3"]

    def modulus(self, O):
        # coordination from YADE's C++ interaction count (utils.avgNumInteractions loops in Python: too slow here)
        z = 2.0 * O.interactions.countReal() / self.n_particles
        phi = self.solid_volume / _volume(O)
        return max(z * phi * self.k / (4.0 * math.pi * self.radius), 1e-30)

    def __call__(self):
        Y = load_yade()
        O = Y.O
        t = Y.utils.getStress()
        s = -np.array([t[0, 0], t[1, 1], t[2, 2]])
        g = np.asarray(self.goals(s), float)
        E = self.modulus(O)
        tau = self.tau_steps * O.dt
        rates = np.zeros(3)
        for i in range(3):
            if not self.stress_axes[i]:
                rates[i] = self.strain_rate
                continue
            e = g[i] - s[i]
            self.integral[i] += e * self.period * O.dt
            r = self.feed_forward[i] + (e + self.integral[i] / (2.0 * tau)) / (E * tau)
            if abs(r) > self.max_rate:  # anti-windup: no integration while saturated
                self.integral[i] -= e * self.period * O.dt
                r = math.copysign(self.max_rate, r)
            rates[i] = r
        O.cell.velGrad = Y.Matrix3(-rates[0], 0, 0, 0, -rates[1], 0, 0, 0, -rates[2])
        self.last_stress, self.last_goal = s, g

    def install(self):
        """Put this servo into YADE's loop (a PyRunner named 'cellservo' calling it)."""
        Y = load_yade()
        O = Y.O
        import __main__
        __main__._yade_lab_cell_servo = self
        self.refresh(O)
        runners = [e for e in O.engines if e.label == "cellservo"]
        if runners:
            runners[0].iterPeriod = self.period
        else:
            O.engines = O.engines + [Y.PyRunner(iterPeriod=self.period, label="cellservo",
                                                command="_yade_lab_cell_servo()")]
        self()


class WallServo:
    """The walled box's boundary: YADE's TriaxialStressController with axis 1 (x) under strain control
    (stressMask bit 0 off, goal1 = -rate, compression negative in YADE) and axes 2 (y) and 3 (z) under its own
    stress servo (wall displacement from the stress error over the wall's contact stiffness, stressDamping 0.25);
    every ``period`` steps a PyRunner moves the two stress goals along the constant-p, constant-b path from the
    measured sigma_1 on the x walls. Frictionless walls (card wall_friction, Table 1: 0)."""

    def __init__(self, goals, period, rate, max_rate, density):
        self.goals = goals
        self.period = int(period)
        self.rate = float(rate)
        self.max_rate = float(max_rate)
        self.density = float(density)
        self.n_particles = 1
        self.solid_volume = 0.0
        self.last_stress = np.zeros(3)
        self.last_goal = np.zeros(3)

    def refresh(self, O):
        self.n_particles = max(1, len(_particles(O)))
        self.solid_volume = solid_volume(O, self.density)["by_mass_m3"]

    def __call__(self):
        Y = load_yade()
        O = Y.O
        c = _wall_ctrl(O)
        s = _stresses(O)
        g = np.asarray(self.goals(s), float)
        c.goal2, c.goal3 = -float(g[1]), -float(g[2])
        self.last_stress, self.last_goal = s, g

    def install(self):
        Y = load_yade()
        O = Y.O
        import __main__
        __main__._yade_lab_cell_servo = self
        self.refresh(O)
        c = _wall_ctrl(O)
        c.stressMask = 6
        c.computeStressStrainInterval = 1  # its wall stresses fresh at every goal update (YADE's default: every 10)
        c.goal1 = -self.rate
        c.max_vel = self.max_rate * float(max(_dims(O)))
        O.engines = [e for e in O.engines if e.label != "cellservo"] + [
            Y.PyRunner(iterPeriod=self.period, label="cellservo", command="_yade_lab_cell_servo()")]
        O.run(1, True)  # the controller measures its wall stresses (not stored in a saved scene)
        self()


def schedule_collider(O) -> bool:
    """In a periodic cell of spheres, run the collider on the lab's displacement bound (``ColliderSchedule``:
    YADE's own trigger fires at every step once the cell boundary moves faster than 1 m/s), with a sweep of
    SWEEP_RADIUS_FRACTION of the smallest radius. Not with clumps or walls (YADE's trigger then). Returns
    whether the schedule is on."""
    Y = load_yade()
    if not O.periodic or any(b.isClump for b in O.bodies):
        return False
    ColliderSchedule().install(sweep=SWEEP_RADIUS_FRACTION * min(b.shape.radius for b in _particles(O)))
    return True


def servo_hydrostatic(pressure, params, stage, max_rate, k, radius, density, log=None):
    """All three axes to ``pressure`` (Pa) by the CellServo until every stress is within servo_tolerance
    and the unbalanced force below unbalanced_tolerance. Returns the convergence record."""
    Y = load_yade()
    O = Y.O
    if O.periodic:
        servo = CellServo((True, True, True), lambda s: (pressure, pressure, pressure), max_rate,
                          params["servo_tau_steps"], params["prepare_servo_period"], k, radius, density)
        servo.install()
        schedule_collider(O)
    else:
        c = _wall_ctrl(O)
        c.stressMask = 7
        c.goal1 = c.goal2 = c.goal3 = -pressure
        c.max_vel = max_rate * float(max(_dims(O)))
    start = O.iter
    tol = params["servo_tolerance"]
    ub_tol = params["prepare_unbalanced"] if stage == "prepare" else params["unbalanced_tolerance"]
    budget = int(params["servo_step_budget"])
    while True:
        O.run(CHUNK, True)
        check_finite(stage, quasi_static=stage != "prepare", energy_scale=pressure * _volume(O))
        s = _stresses(O)
        err = float(np.max(np.abs(s / pressure - 1.0)))
        ub = Y.utils.unbalancedForce()
        if err < tol and ub < ub_tol:
            if O.periodic:
                O.cell.velGrad = Y.Matrix3(0, 0, 0, 0, 0, 0, 0, 0, 0)
            return {"steps": O.iter - start, "stress_error": err, "unbalanced_force": ub,
                    "stress_kpa": (s / 1e3).tolist(), "target_kpa": pressure / 1e3}
        if O.iter - start > budget:
            raise RunFailed("servo_not_converged",
                            f"{stage}: stress error {err:.3g} (tolerance {tol}) and unbalanced force {ub:.3g} "
                            f"(tolerance {ub_tol}) after {O.iter - start} steps: raise servo_step_budget or the "
                            "tolerances")
        if log and (O.iter - start) % (CHUNK * 25) == 0:
            log(f"  {stage}: step {O.iter - start}, stress error {err:.3f}, unbalanced {ub:.3f}")

def start_shear(params, rate, p, b, k, radius, density, collider_schedule=True):
    """Axis 1 strain-controlled at ``rate`` (1/s), axes 2 and 3 on the constant-p, constant-b path; in the
    periodic cell the collider on the lab's schedule unless ``collider_schedule`` is False (crushing: bodies and
    radii change between chunks)."""
    def goals(sig):
        s2, s3 = stress_path_goals(float(sig[0]), p, b)
        return (0.0, s2, s3)
    Y = load_yade()
    if not Y.O.periodic:
        servo = WallServo(goals, params["goal_period"], rate, params["stress_axes_rate_factor"] * rate, density)
        servo.install()
        return servo
    servo = CellServo((False, True, True), goals, params["stress_axes_rate_factor"] * rate,
                      params["shear_tau_steps"], params["goal_period"], k, radius, density, strain_rate=rate,
                      feed_forward=path_feed_forward(rate, b))
    servo.install()
    if collider_schedule:
        schedule_collider(Y.O)
    return servo


# --- crushing ----------------------------------------------------------------------------------------

class Crusher:
    """Particle crushing: a sphere whose mean stress (Love stress from its contact forces, YADE's
    bodyStressTensors) exceeds its strength sigma_c = sigma_0 (d/d_0)^(-3/m) (-ln U)^(1/m) splits into two
    fragments of half its mass, side by side along its least compressed principal direction. Fragments
    start at half the parent's radius (inside the parent, no new overlap with its neighbours) with half
    its mass each (mass is conserved exactly at every step) and grow over ``crush_growth_checks`` checks
    to R 2^(-1/3), where their total volume equals the parent's (solid volume conserved exactly once
    grown; the deficit while growing is reported). No fragment smaller than ``crush_min_diameter``."""

    def __init__(self, params, density, seed, servo=None):
        self.params = params
        self.servo = servo
        self.density = density
        self.rng = np.random.default_rng(seed + 7919)
        self.strength = {}
        self.growing = []  # [id, r_start, r_final, checks done]
        self.broken = 0
        self.fragments = 0

    def assign(self, O):
        for b in _particles(O):
            self.strength[b.id] = crush_strength_of(2 * b.shape.radius, self.params, self.rng.uniform(1e-12, 1.0))

    def _grow(self, O):
        k_max = int(self.params["crush_growth_checks"])
        still = []
        for g in self.growing:
            g[3] += 1
            b = O.bodies[g[0]]
            r = g[1] + (g[2] - g[1]) * min(1.0, g[3] / k_max)
            b.shape.radius = r
            b.state.inertia = Y_vec(2.0 / 5.0 * b.state.mass * r * r)
            if g[3] < k_max:
                still.append(g)
        self.growing = still

    def finish_growth(self, O):
        """Grow every fragment to its final radius at once (end of the test)."""
        for g in self.growing:
            b = O.bodies[g[0]]
            b.shape.radius = g[2]
            b.state.inertia = Y_vec(2.0 / 5.0 * b.state.mass * g[2] ** 2)
        self.growing = []

    def check(self, O) -> int:
        """Grow the fragments, then break the overstressed spheres; returns the number broken now."""
        Y = load_yade()
        self._grow(O)
        tensors = Y.utils.bodyStressTensors()
        growing = {g[0] for g in self.growing}
        dmin = self.params["crush_min_diameter"]
        cand = []
        for b in _particles(O):
            if b.isClump or b.id in growing or 2 * fragment_radius(b.shape.radius) < dmin:
                continue
            t = mat3_to_np(tensors[b.id])
            sm = -np.trace(t) / 3.0
            strength = self.strength.get(b.id)
            if strength is not None and sm > strength:
                cand.append((sm / strength, b.id, t))
        cand.sort(reverse=True)
        limit = max(1, int(self.params["crush_max_fraction"] * len(self.strength)))
        for _, bid, t in cand[:limit]:
            self._split(O, bid, t)
        if cand or self.growing:
            O.engines[1].doSort = True  # radii changed: the collider re-sorts at the next step
        if cand and self.servo is not None:
            self.servo.refresh(O)
        return min(len(cand), limit)

    def _split(self, O, bid, t):
        Y = load_yade()
        b = O.bodies[bid]
        R, m = b.shape.radius, b.state.mass
        pos, vel, ang = np.array(b.state.pos), b.state.vel, b.state.angVel
        w, v = np.linalg.eigh(0.5 * (t + t.T))
        axis = v[:, -1]  # least compressive principal direction (compression negative in YADE)
        mat = b.material
        O.bodies.erase(bid)
        self.strength.pop(bid, None)
        r0, rf = 0.5 * R, fragment_radius(R)
        for sign in (1.0, -1.0):
            s = Y.utils.sphere(tuple(pos + sign * 0.5 * R * axis), r0, material=mat)
            s.state.mass = 0.5 * m
            s.state.inertia = Y_vec(2.0 / 5.0 * 0.5 * m * r0 * r0)
            s.state.vel = vel
            s.state.angVel = ang
            nid = O.bodies.append(s)
            self.strength[nid] = crush_strength_of(2 * rf, self.params, self.rng.uniform(1e-12, 1.0))
            self.growing.append([nid, r0, rf, 0])
        self.broken += 1
        self.fragments += 2

    def to_dict(self):
        return {"broken": self.broken, "fragments": self.fragments, "growing": len(self.growing)}


def Y_vec(x):
    Y = load_yade()
    return Y.Vector3(x, x, x)


# --- the test ------------------------------------------------------------------------------------------

def _stresses(O):
    """sigma_1, sigma_2, sigma_3 (Pa, compression positive) on the axes x, y, z: the periodic cell's contact stress
    tensor, or the walled box's wall stresses (TriaxialStressController, mean of the two walls of an axis)."""
    Y = load_yade()
    if not O.periodic:
        c = _wall_ctrl(O)
        return -0.5 * np.array([c.stress(2 * a)[a] + c.stress(2 * a + 1)[a] for a in range(3)])
    s = Y.utils.getStress()
    return -np.array([s[0, 0], s[1, 1], s[2, 2]])


def wall_vs_contact_stress(O) -> float:
    """Largest |sigma_wall - sigma_contact| / p over the three axes of the walled box, with the contact stress
    the Love-Weber stress of the particles (wall contacts at their true lever arm, common.contact_stress_tensor)."""
    from .common import contact_stress_tensor
    wall = _stresses(O)
    contact = -np.diag(contact_stress_tensor(_volume(O), first_sphere_id=N_WALLS))
    return float(np.max(np.abs(wall - contact)) / max(abs(float(np.mean(wall))), 1e-30))


def run_true_triaxial(card, params, seed, cache_dir=None, log=None) -> dict:
    Y = load_yade()
    O = Y.O
    watch = Stopwatch()
    watch.start("prepare")
    cell, prep = _prepared(card, params, seed, cache_dir, log)
    rho = prep["density"]
    d = prep["d_mean_m"]
    p0, b0 = params["mean_stress_kpa"] * 1e3, float(params["b"])
    watch.start("shear")
    [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
    rate = shear_rate_for_inertial_number(params["inertial_number"], d, rho, p0)
    if params["crushing"]:  # the sphere specimen of this p; the time step for the smallest possible fragment
        O.dt = params["timestep_safety"] * critical_timestep(card, rho, params["crush_min_diameter"], d,
                                                             prep["d_max_m"])
    servo = start_shear(params, rate, p0, b0, card["stiffness"], 0.5 * d, rho,
                        collider_schedule=not params["crushing"])
    crusher = None
    if params["crushing"]:
        crusher = Crusher(params, rho, seed, servo)
        crusher.assign(O)
    mass0 = solid_volume(O, rho)
    dims0 = _dims(O)
    wall_contact = []  # walled box: (major strain, |sigma_wall - sigma_contact| / p) every 10th record
    total_steps = int(math.ceil(params["major_strain_max"] / rate / O.dt))
    n_events = int(params["records"]) if crusher is None else max(int(params["records"]), int(params["crush_checks"]))
    chunk = max(1, total_steps // n_events)
    it0 = O.iter
    rows = []
    t_shear = time.perf_counter()
    while True:
        dims = _dims(O)
        eps = np.log(dims0 / dims)
        s = _stresses(O)
        p = float(np.mean(s))
        q = float(math.sqrt(0.5 * ((s[0] - s[1]) ** 2 + (s[1] - s[2]) ** 2 + (s[2] - s[0]) ** 2)))
        # solid volume by mass is constant (crushing conserves mass); the Python pass over the bodies only with crushing
        sv = solid_volume(O, rho) if crusher is not None else mass0
        row = {"strain_1": eps[0], "strain_2": eps[1], "strain_3": eps[2], "volumetric_strain": float(eps.sum()),
               "sigma_1": s[0], "sigma_2": s[1], "sigma_3": s[2], "p": p, "q": q,
               "b_measured": float((s[1] - s[2]) / (s[0] - s[2])) if abs(s[0] - s[2]) > 1e-9 * p else float("nan"),
               "deviatoric_strain": float(math.sqrt(2.0) / 3.0 * math.sqrt((eps[0] - eps[1]) ** 2 + (eps[1] - eps[2]) ** 2
                                                                         + (eps[2] - eps[0]) ** 2)),
               "void_ratio": float(_volume(O) / sv["by_mass_m3"] - 1.0),
               "coordination": 2.0 * O.interactions.countReal() / servo.n_particles,
               "unbalanced_force": float(Y.utils.unbalancedForce()),
               "inertial_number": inertial_number(rate, d, rho, max(p, 1.0)),
               "step": float(O.iter - it0), "time": float((O.iter - it0) * O.dt)}
        if crusher is not None:
            row.update(broken_particles=float(crusher.broken), particles=float(len(_particles(O))),
                       solid_volume_change=sv["geometric_m3"] / mass0["geometric_m3"] - 1.0,
                       mass_change=sv["mass_kg"] / mass0["mass_kg"] - 1.0)
        rows.append(row)
        if not O.periodic and len(rows) % 10 == 1:
            wall_contact.append((float(eps[0]), wall_vs_contact_stress(O)))
        if eps[0] >= params["major_strain_max"] - 1e-12 or O.iter - it0 >= total_steps:
            break
        O.run(min(chunk, total_steps - (O.iter - it0)), True)
        check_finite("shear", quasi_static=True)
        if crusher is not None:
            crusher.check(O)
        if log and len(rows) % 20 == 0:
            log(f"  shear: e1 {eps[0]:.4f}, q {q / 1e3:.0f} kPa, p {p / 1e3:.0f} kPa, b {row['b_measured']:.3f}")
    shear_wall = time.perf_counter() - t_shear
    steps = O.iter - it0
    watch.stop()
    series = {k: np.array([r[k] for r in rows], dtype=float) for k in rows[0]}
    checks = {"stress_path": check_stress_path(series["p"][1:], series["b_measured"][1:], series["q"][1:], p0, b0,
                                               params["p_tolerance"], params["b_tolerance"],
                                               params["b_check_stress_ratio"])}
    conv = prep["hydrostatic"]["convergence"]
    tol = params["servo_tolerance"]
    checks["hydrostatic_servo"] = {"target_kpa": conv["target_kpa"], "stress_kpa": conv["stress_kpa"],
                                   "relative_error": conv["stress_error"], "tolerance": tol,
                                   "ok": bool(conv["stress_error"] < tol)}
    inertial, ub = series["inertial_number"][1:], series["unbalanced_force"][1:]
    checks["quasi_static"] = {"target_inertial_number": params["inertial_number"],
                              "median_inertial_number": float(np.median(inertial)),
                              "median_unbalanced_force": float(np.median(ub)),
                              "unbalanced_tolerance": params["quasi_static_unbalanced"],
                              "ok": bool(np.median(inertial) <= 10 * params["inertial_number"]
                                         and np.median(ub) <= params["quasi_static_unbalanced"])}
    if O.periodic:
        checks["wall_vs_contact_stress"] = {"ok": None, "note": "periodic cell: the boundary stress is the contact "
                                                                "stress tensor itself, nothing to compare"}
    else:
        wall_contact.append((float(series["strain_1"][-1]), wall_vs_contact_stress(O)))
        worst = max(w for _, w in wall_contact[1:]) if len(wall_contact) > 1 else wall_contact[-1][1]
        checks["wall_vs_contact_stress"] = {
            "max_relative_difference": worst, "tolerance": params["wall_stress_tolerance"],
            "samples": [{"major_strain": e, "relative_difference": w} for e, w in wall_contact],
            "ok": bool(worst <= params["wall_stress_tolerance"]),
            "note": "|sigma_wall - sigma_contact| / p on each axis, contact stress = Love-Weber stress of the particles "
                    "in the box (the sample at the start of shear, one step after loading, is reported, not checked)"}
    info = {"preparation": prep, "shear_rate_per_s": rate, "dt_s": O.dt,
            "stage_steps": {"prepare": prep["prepare"]["steps"], "hydrostatic": prep["hydrostatic"]["steps"],
                            "shear": steps},
            "stage_wall_time_s": watch.stages, "particles": len(_particles(O)),
            "shear_wall_time_s": shear_wall,
            "shear_particle_steps_per_s": len(_particles(O)) * steps / max(shear_wall, 1e-9),
            "void_ratio_at_shear_start": float(series["void_ratio"][0]),
            "fabric_at_shear_start": prep["hydrostatic"]["fabric"],
            "axes": "1 = x (strain-controlled, major), 2 = y, 3 = z (stress-controlled)",
            "boundary": params["specimen"],
            "controller": ("CellServo (PI on the cell's velocity gradient): axis 1 strain rate, axes 2-3 goals from "
                           "sigma_1 every goal_period steps") if O.periodic else
                          ("TriaxialStressController (frictionless walls): axis 1 strain rate (stressMask 6), axes 2-3 "
                           "its wall stress servo with goals from sigma_1 every goal_period steps")}
    if crusher is not None:
        before = solid_volume(O, rho)
        crusher.finish_growth(O)
        after = solid_volume(O, rho)
        bal = {"mass_relative_change": after["mass_kg"] / mass0["mass_kg"] - 1.0,
               "solid_volume_relative_change_end": before["geometric_m3"] / mass0["geometric_m3"] - 1.0,
               "solid_volume_relative_change_grown": after["geometric_m3"] / mass0["geometric_m3"] - 1.0,
               "tolerance": 1e-9, **crusher.to_dict()}
        bal["ok"] = bool(abs(bal["mass_relative_change"]) <= 1e-9
                         and abs(bal["solid_volume_relative_change_grown"]) <= 1e-9)
        checks["crushing_mass_balance"] = bal
        info["crushing"] = crusher.to_dict()
    if card["particle_shape"] == "clump":
        clumps = [b for b in O.bodies if b is not None and b.isClump]
        info["clumps"] = {"count": len(clumps), "mass_kg": float(sum(b.state.mass for b in clumps))}
    units = {k: "-" for k in series}
    units.update({k: "Pa" for k in ("sigma_1", "sigma_2", "sigma_3", "p", "q")})
    units.update(time="s")
    return {"series": series, "units": units, "checks": checks, "info": info}


def bare_shear_throughput(card, params, seed, cache_dir, steps: int, schedule=None) -> dict:
    """A bare YADE loop on the lab's specimen at p: the same engines, no servo PyRunner, no records. Without
    ``schedule``: the cell's velocity gradient fixed at the axis-1 rate with axes 2 and 3 at rest, one
    ``O.run(steps, True)``. With ``schedule`` (rows [steps, rate_1, rate_2, rate_3], compression positive, 1/s):
    the lab test's own cell deformation replayed chunk by chunk (the mean rates of each record interval of the
    lab run, taken from its strain series), so that the bare loop crosses the same states (dilation, contact
    count) as the lab loop it is compared with; ``steps`` is then ignored. Returns particle-steps per second."""
    Y = load_yade()
    O = Y.O
    _, prep = _prepared(card, params, seed, cache_dir)
    p0 = params["mean_stress_kpa"] * 1e3
    [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0].damping = card["damping"]
    rate = shear_rate_for_inertial_number(params["inertial_number"], prep["d_mean_m"], prep["density"], p0)
    O.engines = [e for e in O.engines if e.label != "cellservo"]
    n = len(_particles(O))
    if schedule is None:
        O.cell.velGrad = Y.Matrix3(-rate, 0, 0, 0, 0, 0, 0, 0, 0)
        t0 = time.perf_counter()
        O.run(int(steps), True)
        wall = time.perf_counter() - t0
        return {"particles": n, "steps": int(steps), "wall_time_s": wall, "particle_steps_per_s": n * steps / wall,
                "deformation": "axis 1 at the shear rate, axes 2 and 3 at rest"}
    rows = [(int(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in schedule if int(r[0]) > 0]
    total = sum(r[0] for r in rows)
    t0 = time.perf_counter()
    for k, r1, r2, r3 in rows:
        O.cell.velGrad = Y.Matrix3(-r1, 0, 0, 0, -r2, 0, 0, 0, -r3)
        O.run(k, True)
    wall = time.perf_counter() - t0
    return {"particles": n, "steps": total, "chunks": len(rows), "wall_time_s": wall,
            "particle_steps_per_s": n * total / wall,
            "deformation": "the lab test's cell deformation replayed (mean rates of each record interval)",
            "contacts_end": int(O.interactions.countReal())}
