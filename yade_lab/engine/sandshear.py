"""Direct shear test of a coarse sand in YADE: rectangular split box, Hertz-Mindlin, rolling friction (seed 001).

Geometry (z vertical, gravity -z, shear along +x; the shear plane is z = H_l):

- inner box [0, L] x [0, W] x [0, H_l + H_u]: lower half z < H_l, upper half z > H_l (paper: three layers of
  8 mm, so H = 24 mm; L = W = 60 mm assumed, docs/sand.md);
- every wall is a YADE ``Box`` (one body each, so its force is read directly): lower half = bottom plate,
  left block (x in [-ext, 0], z in [0, H_l]; its top face is the shelf that closes the gap under the upper
  box when the lower box has moved), right wall, front and back walls (long enough in x for the whole
  travel); upper half = left wall, right block (x in [L, L + ext], z > H_l: closes the top of the lower box
  where it sticks out), front, back walls and the top plate. ext = travel + 2 d_max.
- Walls are FrictMat with the particles' E and nu and friction ``wall_friction`` (Hertz contacts).

Stages (each timed, steps counted):

1. ``generate``: the sieve table's diameters (``yade_lab.gradation``) for the solid volume of the 24 mm box
   at ``fill_void_ratio`` are split at random into three layers; each layer is placed at random (random
   sequential addition, no overlap) in a slab above the surface at solid fraction ``cloud_solid_fraction``
   and falls under gravity (x ``generation_gravity_factor``) until the unbalanced force is below
   ``generation_unbalanced``, then the next layer (paper 2.5). Friction ``generation_friction`` (mu_i),
   no rolling friction, Young's modulus x ``generation_young_factor`` (a numerical device: under the
   sand's own weight the overlaps stay below 1e-3 of a radius with either modulus, and the confinement
   that follows uses the card's modulus), local damping ``prepare_damping``. Positions and radii are
   cached (``.npz`` keyed by everything that determines them).
2. ``confine``: the scene is rebuilt with the card's E (contacts start unloaded), still mu_i and no
   rolling; the top plate comes down at v_max to the surface, then the PID servo of Eq. 12 holds the
   target force sigma_n L W until stress, top-plate movement and unbalanced force have settled.
3. ``shear``: friction and rolling friction switch to the card's (every existing contact updated), the
   lower half moves at v along +x to ``shear_displacement_mm`` while the servo keeps the force.
   v = I L_b sqrt(sigma_n / rho) / d50 with L_b = ``shear_band_thickness`` x d50 (the band carries the
   shear rate; so v = I x 10 x sqrt(sigma_n / rho), the same at every upscaling).

Servo (paper Eq. 12, Python between chunks of ``servo_chunk`` steps): with the force error
e = F_target - F_top (N, > 0: too little force), the top plate's velocity for the next chunk is
``v = -(kp e + ki sum(e) + kd (e - e_prev) / dt_s)``, dt_s = chunk x dt, clipped to v_max. The gains are
given dimensionless in PARAMS (``servo_kp``, ``servo_ki``, ``servo_kd``) and turned into the paper's
(m/s/N, m/s/N, m/N) by the top plate's contact stiffness K_c (sum of kn of its contacts):
kp = servo_kp / (K_c dt_s), ki = servo_ki / (K_c dt_s), kd = servo_kd / K_c, so one set of gains works at
every scale and pressure; the SI gains used are reported.

Contact law: Ip2_FrictMat_FrictMat_MindlinPhys + Law2_ScGeom_MindlinPhys_Mindlin(includeMoment=True):
Hertz normal force, Mindlin tangential stiffness, Coulomb limit (Eqs. 3-6 exactly); rolling: an elastic
spring capped at maxBendPl |Fn| (the elastic-plastic spring of Ai et al., Eqs. 8-9). Its stiffness is Ai's
type-C value kr = 2.25 kn mu_r^2 R*^2 per contact from its current normal stiffness, and maxBendPl = mu_r R*,
set on every contact at the start of shear and refreshed every ``rolling_refresh_steps``; a contact formed
between two refreshes has YADE's constant ``krot`` (the 5th percentile of the refreshed values) and
maxBendPl = eta Rmean = (mu_r / 2) (R1 + R2) / 2 until the next one. No rolling viscous damping (Eq. 11), no
twisting resistance. See docs/sand.md.

Time step: generation and confinement ``timestep_safety`` x the Rayleigh step of the smallest sphere; the
shear ``stiffness_timestep_safety`` x YADE's stiffness-based critical step (GlobalStiffnessTimeStepper, every
contact's normal, tangential and rolling stiffness), never above the Rayleigh step. The servo's chunk and
the rolling refresh are counted in steps of the confinement's step, so they keep their physical intervals.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time

import numpy as np

from . import load_yade, yade_version
from .common import Stopwatch, check_finite, inertial_number, run_steps, shear_rate_for_inertial_number, total_force
from ..errors import RunFailed
from ..spec import canonical_json

GRAVITY = 9.81
PREP_VERSION = 1
_LAST = None  # (box, shear velocity) of the last run_sand_shear: bare_continuation_throughput continues it


# ---- geometry and sizes (no YADE) --------------------------------------------------------------------
def box_geometry(params) -> dict:
    s = float(params["box_scale"])
    L, W = params["box_length"] * s, params["box_width"] * s
    hl, hu = params["lower_height"], params["upper_height"]
    return {"length": L, "width": W, "lower_height": hl, "upper_height": hu, "height": hl + hu, "area": L * W}


def gradation_classes(card, params):
    from ..gradation import size_classes
    if card.get("sieve_table") is None:
        d = float(card["diameter"]) * params["upscale"]
        return [(d, d, 1.0)]
    return size_classes(card["sieve_table"], card.get("max_diameter"), card.get("fines_diameter"),
                        scale=params["upscale"], source=card.get("source") or "<card>")


def specimen_diameters(card, params, seed) -> np.ndarray:
    """Diameters (m) of the specimen: the solid volume of the box of height H at ``fill_void_ratio``."""
    from ..gradation import diameters_for_volume
    geo = box_geometry(params)
    vs = geo["area"] * geo["height"] / (1.0 + params["fill_void_ratio"])
    return diameters_for_volume(gradation_classes(card, params), vs, np.random.default_rng(seed))


def rayleigh_timestep(r_min, density, young, poisson) -> float:
    """Rayleigh wave time step (s) of the smallest sphere: pi r sqrt(rho / G) / (0.1631 nu + 0.8766)."""
    g = young / (2.0 * (1.0 + poisson))
    return math.pi * r_min * math.sqrt(density / g) / (0.1631 * poisson + 0.8766)


def shear_velocity(params, d50, density) -> tuple[float, float]:
    """(v in m/s, length scale L in m): v = rate L, rate from the target inertial number at sigma_n with d50."""
    sigma = params["normal_stress_kpa"] * 1e3
    L = params["shear_band_thickness"] * d50
    return shear_rate_for_inertial_number(params["inertial_number"], d50, density, sigma) * L, L


def _d50(diam) -> float:
    d = np.sort(diam)
    cm = np.cumsum(d ** 3) / np.sum(d ** 3)
    return float(d[np.searchsorted(cm, 0.5)])


# ---- the scene ----------------------------------------------------------------------------------------
class SandBox:
    """The split box: wall ids, materials, measurements and control."""

    def __init__(self, card, params, young, friction, wall_top, d_max):
        Y = load_yade()
        O = Y.O
        O.reset()
        self.geo = g = box_geometry(params)
        self.params = params
        L, W, hl = g["length"], g["width"], g["lower_height"]
        t = max(d_max, 1e-4)  # wall thickness
        ext = params["shear_displacement_mm"] * 1e-3 + 2 * d_max
        self.ext = ext
        nu = card["poisson_ratio"]
        rho = card["density"]
        self.wmat = Y.FrictMat(young=young, poisson=nu, density=rho, frictionAngle=math.atan(card["wall_friction"]),
                               label="walls")
        self.pmat = Y.FrictMat(young=young, poisson=nu, density=rho, frictionAngle=math.atan(friction),
                               label="grains")
        O.materials.append(self.wmat)
        O.materials.append(self.pmat)

        def box(lo, hi):
            c = tuple((a + b) / 2 for a, b in zip(lo, hi))
            e = tuple((b - a) / 2 for a, b in zip(lo, hi))
            return O.bodies.append(Y.utils.box(center=c, extents=e, fixed=True, material=self.wmat, wire=True))

        top = wall_top
        self.bottom = box((-ext - t, -t, -t), (L + ext + t, W + t, 0.0))
        self.lower_left = box((-ext, -t, 0.0), (0.0, W + t, hl))
        self.lower_right = box((L, -t, 0.0), (L + t, W + t, hl))
        self.lower_front = box((-ext - t, -t, 0.0), (L + ext + t, 0.0, hl))
        self.lower_back = box((-ext - t, W, 0.0), (L + ext + t, W + t, hl))
        self.upper_left = box((-t, -t, hl), (0.0, W + t, top))
        self.upper_right = box((L, -t, hl), (L + ext, W + t, top))
        self.upper_front = box((-ext - t, -t, hl), (L + ext + t, 0.0, top))
        self.upper_back = box((-ext - t, W, hl), (L + ext + t, W + t, top))
        self.top = box((0.0, 0.0, top), (L, W, top + t))
        self.t = t
        self.lower_half = [self.bottom, self.lower_left, self.lower_right, self.lower_front, self.lower_back]
        self.upper_half = [self.upper_left, self.upper_right, self.upper_front, self.upper_back, self.top]
        self.n_walls = len(O.bodies)
        self.sphere_ids = []
        self.radius_by_id = np.zeros(self.n_walls)
        self.v_sum = 0.0
        self.e_prev = None

    def add_spheres(self, centres, radii):
        Y = load_yade()
        ids = Y.O.bodies.append([Y.utils.sphere(tuple(c), float(r), material=self.pmat) for c, r in zip(centres, radii)])
        self.sphere_ids += list(ids)
        rad = np.zeros(len(Y.O.bodies))
        rad[:len(self.radius_by_id)] = self.radius_by_id
        rad[list(ids)] = radii
        self.radius_by_id = rad  # sphere radius (m) by body id, 0 for the walls
        return ids

    def engines(self, dt, damping, gravity, rolling=None):
        """rolling: None (no rolling friction) or (krot, eta); dt (s) constant until ``add_stepper``."""
        Y = load_yade()
        O = Y.O
        krot, eta = rolling if rolling else (0.0, 0.0)
        self.ip2 = Y.Ip2_FrictMat_FrictMat_MindlinPhys(krot=krot, ktwist=0.0, eta=eta, label="ip2")
        self.law = Y.Law2_ScGeom_MindlinPhys_Mindlin(includeMoment=rolling is not None, label="law")
        O.engines = [Y.ForceResetter(),
                     Y.InsertionSortCollider([Y.Bo1_Sphere_Aabb(), Y.Bo1_Box_Aabb()], label="collider"),
                     Y.InteractionLoop([Y.Ig2_Sphere_Sphere_ScGeom(), Y.Ig2_Box_Sphere_ScGeom()], [self.ip2],
                                       [self.law]),
                     Y.NewtonIntegrator(damping=damping, gravity=Y.Vector3(0, 0, -gravity), label="newton")]
        O.dt = dt

    def add_stepper(self, safety, interval, max_dt):
        """YADE's GlobalStiffnessTimeStepper before NewtonIntegrator: every ``interval`` steps dt becomes
        ``safety`` x its critical step estimate sqrt(2 m / K) over the translational and rotational stiffness K
        (normal, tangential and rolling) of every body's contacts, never above ``max_dt`` (s) and growing by
        at most 5 % per update from the current dt."""
        Y = load_yade()
        O = Y.O
        engines = [e for e in O.engines if not isinstance(e, Y.GlobalStiffnessTimeStepper)]
        k = next(j for j, e in enumerate(engines) if isinstance(e, Y.NewtonIntegrator))
        engines.insert(k, Y.GlobalStiffnessTimeStepper(timestepSafetyCoefficient=safety,
                                                       timeStepUpdateInterval=int(interval), defaultDt=O.dt,
                                                       maxDt=max_dt, previousDt=O.dt, label="stepper"))
        O.engines = engines

    # ---- measurement
    def force(self, ids) -> np.ndarray:
        """Total force (N) of the spheres on the bodies ``ids``."""
        return total_force(ids)

    def top_z(self) -> float:
        """z of the top plate's lower face (m)."""
        return float(load_yade().O.bodies[self.top].state.pos[2]) - self.t / 2.0

    def lower_x(self) -> float:
        return float(load_yade().O.bodies[self.bottom].state.pos[0])

    def top_force(self) -> float:
        """Vertical force (N, compression positive) of the spheres on the top plate."""
        return float(self.force([self.top])[2])

    def top_stiffness(self) -> float:
        O = load_yade().O
        return float(sum(i.phys.kn for i in O.interactions.withBody(self.top) if i.isReal))

    def positions(self) -> np.ndarray:
        O = load_yade().O
        return np.array([tuple(O.bodies[i].state.pos) for i in self.sphere_ids])

    def radii(self) -> np.ndarray:
        O = load_yade().O
        return np.array([O.bodies[i].shape.radius for i in self.sphere_ids])

    def solid_volume(self) -> float:
        return float(np.sum(4.0 / 3.0 * math.pi * self.radii() ** 3))

    def void_ratio(self, height=None) -> float:
        h = self.top_z() if height is None else height
        return self.geo["area"] * h / self.solid_volume() - 1.0

    def escaped(self) -> int:
        p = self.positions()
        g = self.geo
        e = self.ext + 2 * self.t
        bad = (p[:, 2] < -self.t) | (p[:, 2] > self.top_z() + self.t) | (p[:, 1] < -self.t) | \
              (p[:, 1] > g["width"] + self.t) | (p[:, 0] < -e) | (p[:, 0] > g["length"] + e)
        return int(np.sum(bad))

    # ---- control
    def set_lower_velocity(self, vx):
        O = load_yade().O
        for i in self.lower_half:
            O.bodies[i].state.vel = (vx, 0, 0)

    def set_top_velocity(self, vz):
        load_yade().O.bodies[self.top].state.vel = (0, 0, vz)

    def pid_velocity(self, target_force, dt_s, kp, ki, kd, v_max) -> tuple[float, dict]:
        """Eq. 12: top plate velocity (m/s, + up) from the force error, its running sum and its derivative.
        The dimensionless gains become SI ones through the top plate's contact stiffness K_c."""
        e = target_force - self.top_force()
        k = self.top_stiffness()
        if k <= 0.0:
            self.e_prev = None
            return -v_max, {}
        kp_si, ki_si, kd_si = kp / (k * dt_s), ki / (k * dt_s), kd / k
        self.v_sum += e
        # anti-windup: the integral part alone never asks for more than v_max
        if ki_si > 0:
            self.v_sum = float(np.clip(self.v_sum, -v_max / ki_si, v_max / ki_si))
        de = 0.0 if self.e_prev is None else (e - self.e_prev) / dt_s
        self.e_prev = e
        v = -(kp_si * e + ki_si * self.v_sum + kd_si * de)
        return float(np.clip(v, -v_max, v_max)), {"kp": kp_si, "ki": ki_si, "kd": kd_si}


# ---- generation (three layers under gravity) -----------------------------------------------------------
def _place_layer(radii, x_rng, y_rng, z0, solid_fraction, rng, others=None):
    """Random sequential addition of spheres (largest first) in the slab x_rng x y_rng x [z0, z0 + h]."""
    area = (x_rng[1] - x_rng[0]) * (y_rng[1] - y_rng[0])
    vol = float(np.sum(4.0 / 3.0 * math.pi * radii ** 3))
    h = vol / (solid_fraction * area)
    order = np.argsort(-radii, kind="stable")
    rmax = float(radii.max())
    cell = 2 * rmax
    for attempt in range(8):
        grid = {}
        pos = np.zeros((len(radii), 3))
        ok = True
        for j in order:
            r = radii[j]
            placed = False
            for _ in range(400):
                p = np.array([rng.uniform(x_rng[0] + r, x_rng[1] - r), rng.uniform(y_rng[0] + r, y_rng[1] - r),
                              rng.uniform(z0 + r, z0 + h - r)])
                key = tuple((p // cell).astype(int))
                clash = False
                for dx in (-1, 0, 1):
                    for dy in (-1, 0, 1):
                        for dz in (-1, 0, 1):
                            for q, rq in grid.get((key[0] + dx, key[1] + dy, key[2] + dz), ()):
                                if (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2 < (r + rq) ** 2:
                                    clash = True
                                    break
                            if clash:
                                break
                        if clash:
                            break
                    if clash:
                        break
                if not clash:
                    grid.setdefault(key, []).append((p, r))
                    pos[j] = p
                    placed = True
                    break
            if not placed:
                ok = False
                break
        if ok:
            return pos, h
        h *= 1.2
    raise RunFailed("generation_failed", "could not place a layer's spheres without overlap: lower "
                                         "cloud_solid_fraction")


def _generate(card, params, seed, log):
    Y = load_yade()
    O = Y.O
    rng = np.random.default_rng(seed + 7919)
    diam = specimen_diameters(card, params, seed)
    if len(diam) > params["max_particles"]:
        raise RunFailed("too_many_particles", f"{len(diam)} spheres exceed max_particles "
                                              f"{params['max_particles']}: raise it or the upscale")
    radii = diam / 2.0
    geo = box_geometry(params)
    n_layers = int(params["layers"])
    layers = np.array_split(np.arange(len(radii)), n_layers)  # the diameters are already shuffled
    d_max = float(diam.max())
    sf = params["cloud_solid_fraction"]
    vs = float(np.sum(4 / 3 * math.pi * radii ** 3))
    h_cloud = vs / n_layers / (sf * geo["area"])
    wall_top = geo["height"] + 2.5 * h_cloud + 4 * d_max
    young = card["young_modulus"] * params["generation_young_factor"]
    box = SandBox(card, params, young, params["generation_friction"], wall_top, d_max)
    dt = params["timestep_safety"] * rayleigh_timestep(float(radii.min()), card["density"], young,
                                                       card["poisson_ratio"])
    g = GRAVITY * params["generation_gravity_factor"]
    box.engines(dt, params["prepare_damping"], g)
    surface = 0.0
    info_layers = []
    budget = int(params["step_budget"])
    for k, idx in enumerate(layers):
        r = radii[idx]
        pos, h = _place_layer(r, (0.0, geo["length"]), (0.0, geo["width"]), surface + 0.2 * d_max, sf, rng)
        box.add_spheres(pos, r)
        t_fall = math.sqrt(2.0 * (h + 0.2 * d_max) / g)
        it0 = O.iter
        min_steps = int(1.5 * t_fall / O.dt)
        while True:
            run_steps(200)
            check_finite("generate")
            ub = Y.utils.unbalancedForce()
            if O.iter - it0 >= min_steps and ub < params["generation_unbalanced"]:
                break
            if O.iter - it0 > budget:
                raise RunFailed("generation_not_settled", f"layer {k + 1}: unbalanced force {ub:.3g} after "
                                                          f"{O.iter - it0} steps: raise step_budget")
        p = box.positions()
        rr = box.radii()
        surface = float(np.max(p[:, 2] + rr))
        info_layers.append({"layer": k + 1, "particles": int(len(idx)), "steps": O.iter - it0,
                            "unbalanced_force": float(ub), "surface_m": surface, "cloud_height_m": h})
        if log:
            log(f"  generate: layer {k + 1}/{n_layers} settled in {O.iter - it0} steps, surface {surface * 1e3:.2f} mm")
    pos = box.positions()
    rr = box.radii()
    top = _surface_height(pos, rr)
    info = {"particles": int(len(rr)), "steps": O.iter, "layers": info_layers, "dt_s": O.dt,
            "surface_height_m": float(top), "escaped": box.escaped(),
            "void_ratio_loose": float(geo["area"] * top / vs - 1.0)}
    if info["escaped"]:
        raise RunFailed("particles_escaped", f"{info['escaped']} spheres left the box during generation")
    return pos, rr, info


def _surface_height(centres, radii) -> float:
    """Surface of a packing (m): the mean top z + r of its highest 2 % of spheres."""
    top = np.asarray(centres)[:, 2] + np.asarray(radii)
    return float(np.sort(top)[-max(1, len(top) // 50):].mean())


def _prep_key(card, params, seed) -> str:
    from ..experiments.sand_shear import PREPARATION_KEYS as keys
    mat = {k: card.get(k) for k in ("young_modulus", "poisson_ratio", "density", "wall_friction", "sieve_table",
                                    "max_diameter", "fines_diameter", "diameter")}
    blob = canonical_json({"card": mat, "params": {k: params[k] for k in keys}, "seed": seed,
                           "yade": yade_version(), "prep_version": PREP_VERSION})
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def prepare(card, params, seed, cache_dir, log=None):
    """Generated specimen (centres, radii, info) from the cache or by three-layer gravity generation."""
    key = _prep_key(card, params, seed)
    path = os.path.join(cache_dir, f"sand-{key}.npz") if cache_dir else None
    meta = path + ".json" if path else None
    if path and os.path.exists(path) and os.path.exists(meta):
        with np.load(path) as z:
            pos, rr = z["centres"].copy(), z["radii"].copy()
        with open(meta) as fh:
            info = json.load(fh)
        info["cached"] = True
        return pos, rr, info
    t0 = time.perf_counter()
    pos, rr, info = _generate(card, params, seed, log)
    info.update(key=key, wall_time_s=time.perf_counter() - t0, cached=False)
    if path:
        os.makedirs(cache_dir, exist_ok=True)
        tmp = path + f".{os.getpid()}.part.npz"
        np.savez(tmp, centres=pos, radii=rr)
        os.replace(tmp, path)
        from ..fileio import atomic_write_json
        atomic_write_json(meta, info)
    return pos, rr, info


# ---- confinement and shear -----------------------------------------------------------------------------
def _servo_until_settled(box, target_force, params, v_max, log):
    Y = load_yade()
    O = Y.O
    chunk = int(params["servo_chunk"])
    tol = params["servo_tolerance"]
    window = int(params["settle_window"])
    dz_tol = params["settle_displacement"] * box.d50
    budget = int(params["step_budget"])
    start = O.iter
    hist = []
    gains = {}
    while True:
        v, g = box.pid_velocity(target_force, chunk * O.dt, params["servo_kp"], params["servo_ki"], params["servo_kd"],
                                v_max)
        gains = g or gains
        box.set_top_velocity(v)
        run_steps(chunk)
        check_finite("confine")
        f = box.top_force()
        z = box.top_z()
        hist.append((O.iter, z))
        while hist and hist[0][0] < O.iter - window:
            hist.pop(0)
        err = abs(f / target_force - 1.0)
        moved = abs(z - hist[0][1]) if O.iter - start >= window else float("inf")
        ub = Y.utils.unbalancedForce()
        if err < tol and moved < dz_tol and ub < params["unbalanced_tolerance"]:
            return {"steps": O.iter - start, "stress_error": err, "stress_kpa": f / box.geo["area"] / 1e3,
                    "target_kpa": target_force / box.geo["area"] / 1e3, "top_movement_over_window_m": moved,
                    "unbalanced_force": ub, "gains_si": gains}
        if O.iter - start > budget:
            raise RunFailed("servo_not_converged", f"confine: normal stress error {err:.3g} (tolerance {tol}), top "
                                                   f"plate moved {moved:.3g} m over {window} steps, unbalanced "
                                                   f"{ub:.3g} after {O.iter - start} steps")
        if log and (O.iter - start) % (chunk * 200) == 0:
            log(f"  confine: step {O.iter - start}, sigma_n {f / box.geo['area'] / 1e3:.2f} kPa, error {err:.3f}, "
                f"unbalanced {ub:.3f}")


def _stepper(params, dt_rayleigh):
    """(safety, interval, max_dt) of the stiffness-based time step of the shear, or None (the Rayleigh step x
    ``timestep_safety`` throughout, as generation and confinement). max_dt is the Rayleigh step of the smallest
    sphere: never above the paper's (the minimum of the Hertz and Rayleigh steps)."""
    safety = params["stiffness_timestep_safety"]
    if safety <= 0:
        return None
    return safety, params["timestep_update_interval"], dt_rayleigh


#: quantile of the per-contact rolling stiffness given to contacts formed between two refreshes
NEW_CONTACT_KR_QUANTILE = 5.0


def _refresh_rolling(box, mur) -> tuple[float, np.ndarray]:
    """Ai et al.'s type-C rolling stiffness on every contact, from its current normal tangent stiffness:
    kr = 2.25 kn mu_r^2 R*^2 (N m/rad), and the plastic limit maxBendPl = mu_r R* (m; |M| <= mu_r R* |Fn|),
    R* = R1 R2 / (R1 + R2) (a wall contact: R* = R). Contacts formed before the next refresh get YADE's
    constant ``krot`` (set here to the NEW_CONTACT_KR_QUANTILE-th percentile of the values just set: low enough
    not to limit the time step on a small sphere) and maxBendPl = eta Rmean. Returns that constant and the
    values set."""
    Y = load_yade()
    O = Y.O
    rad = box.radius_by_id
    c = 2.25 * mur * mur
    krs = []
    for i in O.interactions:
        if not i.isReal:
            continue
        ra, rb = rad[i.id1], rad[i.id2]
        rs = rb if ra == 0.0 else ra if rb == 0.0 else ra * rb / (ra + rb)
        ph = i.phys
        k = c * ph.kn * rs * rs
        ph.kr = k
        ph.ktw = 0.0
        ph.maxBendPl = mur * rs
        krs.append(k)
    krot = float(np.percentile(krs, NEW_CONTACT_KR_QUANTILE)) if krs else 0.0
    box.ip2.krot = krot
    return krot, np.asarray(krs)


def per_body_critical_steps(mu_r=None) -> dict:
    """Critical time step (s) of every dynamic sphere of the current scene, by the estimate YADE's
    GlobalStiffnessTimeStepper uses: sqrt(2 m / K_t) and sqrt(2 I / K_r), with K_t the largest diagonal term of
    the translational stiffness of its loaded contacts (kn, ks) and K_r that of the rotational one (ks R^2 plus
    the rolling stiffness: each contact's own kr, or Ai's type C 2.25 kn mu_r^2 R*^2 when ``mu_r`` is given).
    Returns numpy arrays by sphere: ids, radius, translation, rotation, contacts, wall_contacts."""
    Y = load_yade()
    O = Y.O
    n = len(O.bodies)
    rad = np.array([b.shape.radius if isinstance(b.shape, Y.Sphere) else 0.0 for b in O.bodies])
    # one Python pass gathers the loaded contacts, numpy does the rest (both bodies of a contact in turn, so
    # every body sums its contacts in the order of the interaction container)
    rows = [(i.id1, i.id2, *i.geom.normal, i.phys.kn, i.phys.ks, i.phys.kr, i.geom.refR1, i.geom.refR2)
            for i in O.interactions if i.isReal and i.phys.normalForce.norm() != 0]
    kt, kr = np.zeros((n, 3)), np.zeros((n, 3))
    nc, nwall = np.zeros(n), np.zeros(n)
    if rows:
        c = np.array(rows, float)
        id1, id2 = c[:, 0].astype(int), c[:, 1].astype(int)
        nn = c[:, 2:5] ** 2
        kn, ks = c[:, 5], c[:, 6]
        ra, rb = rad[id1], rad[id2]
        if mu_r is None:
            k_roll = c[:, 7]
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                rs = np.where(ra == 0, rb, np.where(rb == 0, ra, ra * rb / (ra + rb)))
            k_roll = 2.25 * kn * mu_r ** 2 * rs ** 2
        t = nn * (kn - ks)[:, None] + ks[:, None]
        perp = np.stack([nn[:, 1] + nn[:, 2], nn[:, 0] + nn[:, 2], nn[:, 0] + nn[:, 1]], axis=1)
        wall = ((ra == 0) | (rb == 0)).astype(float)
        body = np.stack([id1, id2], axis=1).ravel()
        R = c[:, 8:10].ravel()
        np.add.at(kt, body, np.repeat(t, 2, axis=0))
        np.add.at(kr, body, np.repeat(perp * ks[:, None], 2, axis=0) * R[:, None] * R[:, None]
                  + np.repeat(k_roll, 2)[:, None])
        np.add.at(nc, body, 1.0)
        np.add.at(nwall, body, np.repeat(wall, 2))
    ids = np.array([b.id for b in O.bodies if b.dynamic and isinstance(b.shape, Y.Sphere)], dtype=int)
    m = np.array([O.bodies[int(b)].state.mass for b in ids])
    inertia = np.array([O.bodies[int(b)].state.inertia[0] for b in ids])
    with np.errstate(divide="ignore"):
        trans = np.sqrt(2 * m / kt[ids].max(1))
        rot = np.sqrt(2 * inertia / kr[ids].max(1))
    return {"ids": ids, "radius": rad[ids], "translation": trans, "rotation": rot, "contacts": nc[ids],
            "wall_contacts": nwall[ids]}


def _scale_masses(true_mass, true_inertia, quantile, factor_max) -> dict:
    """Selective mass scaling of the shear: every sphere whose critical step sqrt(2 m / K) (translation or
    rotation, ``per_body_critical_steps`` with its true mass) lies below the ``quantile``-th percentile of all
    loaded spheres' steps gets mass and rotational inertia times f = min(factor_max, (target / step)^2), so
    that its step reaches the percentile; the others keep (or get back) their true mass. ``true_mass``,
    ``true_inertia``: arrays by body id. Returns the summary of the factors set."""
    Y = load_yade()
    O = Y.O
    st = per_body_critical_steps()
    ids = st["ids"]
    cur = np.array([O.bodies[int(b)].state.mass for b in ids]) / true_mass[ids]   # factors in place now
    step = np.minimum(st["translation"], st["rotation"]) / np.sqrt(cur)          # at the true mass
    loaded = np.isfinite(step)
    if not loaded.any():
        return {"target_step_s": None, "scaled_fraction": 0.0, "max_factor": 1.0, "added_mass_fraction": 0.0}
    target = float(np.percentile(step[loaded], quantile))
    f = np.ones(len(ids))
    f[loaded] = np.clip((target / step[loaded]) ** 2, 1.0, factor_max)
    for b, fb in zip(ids, f):
        s = O.bodies[int(b)].state
        s.mass = float(true_mass[b] * fb)
        s.inertia = true_inertia[b] * float(fb)
    m = true_mass[ids]
    return {"target_step_s": target, "min_true_step_s": float(step[loaded].min()),
            "scaled_fraction": float(np.mean(f > 1.0)), "max_factor": float(f.max()),
            "added_mass_fraction": float(np.sum(m * (f - 1.0)) / np.sum(m))}


def _switch_to_shear_contacts(box, card, params):
    """Card friction and rolling friction on every existing contact (and for new ones); returns the rolling
    stiffness summary {'kr_median', 'kr_p5', 'krot_new'} (N m/rad) and eta of YADE's Ip2."""
    Y = load_yade()
    O = Y.O
    mu = card["friction"]
    mur = card.get("rolling_resistance", 0.0)
    box.pmat.frictionAngle = math.atan(mu)
    tw = math.tan(min(math.atan(mu), math.atan(card["wall_friction"])))
    for i in O.interactions:
        if not i.isReal:
            continue
        wall = i.id1 < box.n_walls or i.id2 < box.n_walls
        i.phys.tangensOfFrictionAngle = tw if wall else mu
    eta = 0.5 * mur
    box.ip2.eta, box.ip2.ktwist = (eta, 0.0) if mur > 0 else (0.0, 0.0)
    box.ip2.krot = 0.0
    box.law.includeMoment = mur > 0
    summary = {"kr_median": 0.0, "kr_p5": 0.0, "krot_new": 0.0}
    if mur > 0:
        krot, krs = _refresh_rolling(box, mur)
        if len(krs):
            summary = {"kr_median": float(np.median(krs)), "kr_p5": float(np.percentile(krs, 5.0)), "krot_new": krot}
    return summary, eta


def _contacts_array(box):
    """Sphere-sphere contacts: columns x1(3) x2(3) normal(3) fn fs id1 id2 (SI)."""
    Y = load_yade()
    O = Y.O
    rows = []
    for i in O.interactions:
        if not i.isReal or i.id1 < box.n_walls or i.id2 < box.n_walls:
            continue
        p1, p2 = O.bodies[i.id1].state.pos, O.bodies[i.id2].state.pos
        n = i.geom.normal
        rows.append((p1[0], p1[1], p1[2], p2[0], p2[1], p2[2], n[0], n[1], n[2], i.phys.normalForce.norm(),
                     i.phys.shearForce.norm(), i.id1, i.id2))
    return np.array(rows) if rows else np.zeros((0, 13))


def _vtk(box, base, tag):
    try:
        from yade import export
        vtk = export.VTKExporter(f"{base}-{tag}")
        vtk.exportSpheres(ids=list(box.sphere_ids), what=dict(radius="b.shape.radius", vel="b.state.vel"))
        vtk.exportInteractions(ids=[(i.id1, i.id2) for i in load_yade().O.interactions
                                    if i.isReal and i.id1 >= box.n_walls and i.id2 >= box.n_walls],
                               what=dict(fn="i.phys.normalForce.norm()", fs="i.phys.shearForce.norm()"))
        return True
    except Exception as exc:  # VTK files are a by-product: a failure is reported, not fatal
        return f"VTKExporter failed: {exc}"


def _confinement_scene(card, params, centres, radii):
    """The box with the specimen at the card's modulus, the generation friction, no rolling, the confinement's
    engines and step. Returns (box, target force N, Rayleigh step s, confinement step s, top plate speed limit
    m/s)."""
    rho = card["density"]
    sigma = params["normal_stress_kpa"] * 1e3
    geo = box_geometry(params)
    target_force = sigma * geo["area"]
    diam = 2 * radii
    d50 = _d50(diam)
    d_max = float(diam.max())
    highest = float(np.max(centres[:, 2] + radii))
    box = SandBox(card, params, card["young_modulus"], params["generation_friction"], highest + 0.05 * d_max, d_max)
    box.d50 = d50
    box.add_spheres(centres, radii)
    dt_rayleigh = rayleigh_timestep(float(radii.min()), rho, card["young_modulus"], card["poisson_ratio"])
    dt_ref = params["timestep_safety"] * dt_rayleigh  # the confinement's step; the servo's chunk is defined at it
    box.engines(dt_ref, params["prepare_damping"], GRAVITY)
    v_max = shear_rate_for_inertial_number(params["prepare_inertial_number"], d50, rho, sigma) * geo["height"]
    return box, target_force, dt_rayleigh, dt_ref, v_max


def _approach(box, surface, v_max) -> int:
    """Free travel of the top plate at ``v_max`` (m/s) down to ``surface`` (m: the mean top of the highest 2 % of
    the spheres); returns the steps."""
    gap = box.top_z() - surface
    if gap <= 0:
        return 0
    n = max(1, int(gap / v_max / load_yade().O.dt))
    box.set_top_velocity(-v_max)
    run_steps(n)
    return n


def _shear_scene(box, card, params, dt_rayleigh):
    """Shear contacts (card friction, rolling), the stiffness-based step and the card's damping. Returns the
    rolling summary, YADE's eta and the stepper settings (None: fixed step)."""
    Y = load_yade()
    rolling, eta = _switch_to_shear_contacts(box, card, params)
    stepper = _stepper(params, dt_rayleigh)
    if stepper:  # from the confinement's step, growing by at most 5 % per update
        box.add_stepper(*stepper)
    for e in Y.O.engines:
        if isinstance(e, Y.NewtonIntegrator):
            e.damping = card["damping"]
    return rolling, eta, stepper


def run_sand_shear(card, params, seed, cache_dir=None, log=None, snapshot_base=None) -> dict:
    """One sand direct shear test. Returns {'series', 'units', 'checks', 'info'} (SI).

    snapshot_base: path prefix; when given, micromechanics data (``<base>-micro.npz``) and VTK files of the
    start and end of shear are written."""
    from ..post.shear import rectangular_contact_area
    Y = load_yade()
    O = Y.O
    watch = Stopwatch()
    watch.start("generate")
    centres, radii, prep = prepare(card, params, seed, cache_dir, log)
    rho = card["density"]
    geo = box_geometry(params)
    diam = 2 * radii
    d_max = float(diam.max())
    # ---- confinement with the card's modulus, generation friction, no rolling
    watch.start("confine")
    box, target_force, dt_rayleigh, dt_ref, v_max = _confinement_scene(card, params, centres, radii)
    d50 = box.d50
    it_approach = O.iter
    _approach(box, prep["surface_height_m"], v_max)
    conv = _servo_until_settled(box, target_force, params, v_max, log)
    conv["approach_steps"] = O.iter - it_approach - conv["steps"]
    h0 = box.top_z()
    vs = box.solid_volume()
    e0 = geo["area"] * h0 / vs - 1.0
    emax, emin = params["e_max"], params["e_min"]
    # ---- shear
    watch.start("shear")
    rolling, eta, stepper = _shear_scene(box, card, params, dt_rayleigh)
    mur = card.get("rolling_resistance", 0.0)
    mass_q = float(params["mass_scaling_quantile"])
    mass_info = {"quantile_percent": mass_q, "factor_max": params["mass_scaling_max"], "rescales": 0}
    if mass_q > 0:  # the true masses, kept to rescale from
        true_mass = np.zeros(len(O.bodies))
        true_inertia = [None] * len(O.bodies)
        for b in box.sphere_ids:
            true_mass[b] = O.bodies[b].state.mass
            true_inertia[b] = Y.Vector3(O.bodies[b].state.inertia)
        mass_info["start"] = _scale_masses(true_mass, true_inertia, mass_q, params["mass_scaling_max"])
        mass_info["rescales"] = 1
        mass_info["last"] = mass_info["start"]
    v, L = shear_velocity(params, d50, rho)
    v_max = max(v_max, v)  # the top plate must be able to follow a dilation as fast as the shear itself
    u_max = params["shear_displacement_mm"] * 1e-3
    chunk = int(params["servo_chunk"])
    du_rec = u_max / int(params["records"])  # a record every du_rec of travel (the time step may change)
    # the servo acts every servo_chunk steps of the confinement's step dt_ref, and the rolling stiffness is
    # refreshed every rolling_refresh_steps of it: the same physical intervals whatever the time step
    refresh_time = int(params["rolling_refresh_steps"]) * dt_ref
    x0 = box.lower_x()
    micro = {}
    if snapshot_base:
        micro["contacts_start"] = _contacts_array(box)
        micro["ids"] = np.array(box.sphere_ids)
        micro["radii"] = box.radii()
        micro["pos_start"] = box.positions()
        micro["vtk_start"] = _vtk(box, snapshot_base, "start")
    window_u = params["velocity_window_mm"] * 1e-3
    marks = {"a": (0.0, "pos_start"), "b": (window_u, "pos_start_window"), "c": (u_max - window_u, "pos_end_window")}
    times = {}
    box.set_lower_velocity(v)
    state = os.environ.get("YADE_LAB_SAND_SAVE_SHEAR_START")
    if state:  # benchmark plumbing (scripts/sand_bench.py): the exact scene the shear stage starts from
        O.save(state)
    it0 = O.iter
    time0 = O.time
    t0 = time.perf_counter()
    rows = []
    next_rec = 0.0
    next_refresh = O.time + refresh_time
    refreshes = 1 if mur > 0 else 0
    ticks = 0
    A0 = geo["area"]
    while True:
        u = box.lower_x() - x0
        if snapshot_base:
            for tag, (um, name) in marks.items():
                if tag not in times and u >= um - 1e-12:
                    times[tag] = O.time
                    micro[name] = box.positions()
        if u >= next_rec - 1e-12 or u >= u_max - 1e-12:
            while next_rec <= u + 1e-12:
                next_rec += du_rec
            fu, fl = box.force(box.upper_half), box.force(box.lower_half)
            area = rectangular_contact_area(geo["width"], geo["length"], u)  # Eq. 13: A(dh) = W (L - dh)
            fn = box.top_force()
            rows.append({"shear_displacement": u, "contact_area": area, "shear_force_upper": float(fu[0]),
                         "shear_force_lower": float(-fl[0]), "shear_stress": float(fu[0]) / area,
                         "normal_force": fn, "normal_stress": fn / A0, "normal_stress_on_plane": fn / area,
                         "normal_displacement": box.top_z() - h0,
                         "void_ratio": geo["area"] * box.top_z() / vs - 1.0,
                         "unbalanced_force": float(Y.utils.unbalancedForce()),
                         "coordination": float(Y.utils.avgNumInteractions(skipFree=False)),
                         "inertial_number": inertial_number(v / L, d50, rho, max(fn / A0, 1.0)),
                         "step": float(O.iter - it0), "time": float(O.time - time0), "time_step": float(O.dt),
                         "elapsed_wall_time": time.perf_counter() - t0})
            if log and len(rows) % 20 == 0:
                log(f"  shear: u {u * 1e3:.2f} mm, tau {rows[-1]['shear_stress'] / 1e3:.2f} kPa, "
                    f"sigma_n {fn / A0 / 1e3:.2f} kPa")
        if u >= u_max - 1e-12:
            break
        n = min(max(1, int(round(chunk * dt_ref / O.dt))), max(1, int(math.ceil((u_max - u) / v / O.dt))))
        vz, _ = box.pid_velocity(target_force, n * O.dt, params["servo_kp"], params["servo_ki"], params["servo_kd"],
                                 v_max)
        box.set_top_velocity(vz)
        run_steps(n)
        check_finite("shear")
        if (mur > 0 or mass_q > 0) and O.time >= next_refresh:
            if mur > 0:
                _refresh_rolling(box, mur)
                refreshes += 1
            ticks += 1
            if mass_q > 0 and ticks % int(params["mass_scaling_refresh"]) == 0:
                mass_info["last"] = _scale_masses(true_mass, true_inertia, mass_q, params["mass_scaling_max"])
                mass_info["rescales"] += 1
            next_refresh = O.time + refresh_time
    wall = time.perf_counter() - t0
    steps = {"generate": prep["steps"], "confine": conv["steps"] + conv["approach_steps"], "shear": O.iter - it0}
    if snapshot_base:
        times["d"] = O.time
        micro["pos_end"] = box.positions()
        micro["contacts_end"] = _contacts_array(box)
        micro["vtk_end"] = _vtk(box, snapshot_base, "end")
        micro["times"] = np.array([times.get(t, np.nan) for t in "abcd"])
    box.set_lower_velocity(0.0)
    box.set_top_velocity(0.0)
    global _LAST
    _LAST = (box, v)  # benchmark plumbing: bare_continuation_throughput continues this scene
    watch.stop()
    escaped = box.escaped()
    series = {key: np.array([row[key] for row in rows]) for key in rows[0]}
    checks = _checks(series, params, conv, escaped)
    units = {"shear_displacement": "m", "contact_area": "m2", "shear_force_upper": "N", "shear_force_lower": "N",
             "shear_stress": "Pa", "normal_force": "N", "normal_stress": "Pa", "normal_stress_on_plane": "Pa",
             "normal_displacement": "m", "void_ratio": "-", "unbalanced_force": "-", "coordination": "-",
             "inertial_number": "-", "step": "-", "time": "s", "time_step": "s", "elapsed_wall_time": "s"}
    n_sph = len(box.sphere_ids)
    n_contacts = int(O.interactions.countReal())
    info = {"preparation": prep, "particles": n_sph, "contacts_end": n_contacts, "box": geo, "density": rho,
            "dt_s": O.dt, "d50_m": d50, "d_max_m": d_max, "d_min_m": float(diam.min()), "d_mean_m": float(diam.mean()),
            "specimen_height_over_d_max": geo["height"] / d_max, "box_length_over_d_max": geo["length"] / d_max,
            "void_ratio_at_shear_start": e0, "relative_density_at_shear_start": (emax - e0) / (emax - emin),
            "void_ratio_end": float(series["void_ratio"][-1]),
            "specimen_height_at_shear_start_m": h0, "shear_velocity_m_per_s": v, "shear_rate_length_scale_m": L,
            "shear_rate_per_s": v / L, "servo_max_velocity_m_per_s": v_max, "confinement": conv,
            "time_step": {"rayleigh_s": dt_rayleigh, "confinement_s": dt_ref,
                          "shear_min_s": float(np.min(series["time_step"])),
                          "shear_max_s": float(np.max(series["time_step"])),
                          "shear_mean_s": float(series["time"][-1] / max(steps["shear"], 1)),
                          "stiffness_based_in_shear": stepper is not None,
                          "stiffness_timestep_safety": params["stiffness_timestep_safety"]},
            "rolling": {"kr_model": "per contact: 2.25 kn mu_r^2 R*^2 (Ai type C), refreshed every "
                                    f"{refresh_time:.3g} s",  "kr_median_start_N_m_per_rad": rolling["kr_median"],
                        "kr_p5_start_N_m_per_rad": rolling["kr_p5"], "krot_new_contacts_start_N_m_per_rad":
                        rolling["krot_new"], "refreshes": refreshes, "eta_yade": eta, "mu_r": mur,
                        "rolling_damping_card": card.get("rolling_damping", 0.0),
                        "rolling_damping_modelled": False},
            "mass_scaling": mass_info,
            "stage_steps": steps, "stage_wall_time_s": watch.stages,
            "shear_particle_steps_per_s": n_sph * steps["shear"] / max(wall, 1e-9)}
    if snapshot_base:
        vtk = {k: micro.pop(k) for k in ("vtk_start", "vtk_end")}
        info["vtk"] = vtk
        meta = {"box_length": geo["length"], "box_width": geo["width"], "lower_height": geo["lower_height"],
                "height": h0, "shear_velocity": v, "d_mean": float(diam.mean()), "d50": d50,
                "upscale": params["upscale"], "normal_stress_kpa": params["normal_stress_kpa"],
                "window_m": window_u, "u_max_m": u_max}
        np.savez(snapshot_base + "-micro.npz", meta=json.dumps(meta), **micro)
        info["micro_file"] = os.path.basename(snapshot_base + "-micro.npz")
    return {"series": series, "units": units, "checks": checks, "info": info}


def _checks(series, params, conv, escaped) -> dict:
    target = params["normal_stress_kpa"] * 1e3
    sn = series["normal_stress"][1:]
    tol = params["normal_stress_tolerance"]
    tol_max = params["normal_stress_max_error"]
    err = float(np.max(np.abs(sn / target - 1.0))) if len(sn) else 0.0
    mean_err = float(abs(np.mean(sn) / target - 1.0)) if len(sn) else 0.0
    out = {"servo": {"target_kpa": target / 1e3, "stress_kpa": conv["stress_kpa"],
                     "relative_error": conv["stress_error"], "tolerance": params["servo_tolerance"],
                     "ok": bool(conv["stress_error"] < params["servo_tolerance"])},
           "normal_stress_held": {"target_kpa": target / 1e3, "max_relative_error": err,
                                  "mean_relative_error": mean_err, "tolerance_mean": tol, "tolerance_max": tol_max,
                                  "ok": bool(mean_err <= tol and err <= tol_max)},
           "particles_contained": {"escaped": escaped, "ok": escaped == 0}}
    inertial = series["inertial_number"][1:]
    ub = series["unbalanced_force"][1:]
    q = {"target_inertial_number": params["inertial_number"],
         "inertial_number_limit": params["quasi_static_inertial_number"],
         "median_inertial_number": float(np.median(inertial)) if len(inertial) else None,
         "median_unbalanced_force": float(np.median(ub)) if len(ub) else None,
         "unbalanced_tolerance": params["quasi_static_unbalanced"]}
    q["ok"] = bool((q["median_inertial_number"] or 0) <= params["quasi_static_inertial_number"]
                   and (q["median_unbalanced_force"] or 0) <= params["quasi_static_unbalanced"])
    out["quasi_static"] = q
    fu, fl = series["shear_force_upper"][1:], series["shear_force_lower"][1:]
    if len(fu):
        scale = max(float(np.max(np.abs(fu))), 1e-30)
        dev = float(np.median(np.abs(fu - fl)) / scale)
        out["force_balance"] = {"median_relative_difference_upper_lower": dev, "tolerance": 0.25,
                                "ok": bool(dev <= 0.25)}
    return out


def _bare_loop(steps, loop) -> float:
    """Wall time (s) of ``steps`` steps as YADE's ``O.run(steps, True)`` (loop "run") or ``O.step()`` in a Python
    loop ("step", the lab's stepping without the lab)."""
    O = load_yade().O
    if loop not in ("run", "step"):
        raise ValueError(f"loop must be 'run' or 'step', got {loop!r}")
    t0 = time.perf_counter()
    if loop == "run":
        O.run(int(steps), True)
    else:
        for _ in range(int(steps)):
            O.step()
    return time.perf_counter() - t0


def bare_continuation_throughput(steps, loop="run") -> dict:
    """Particle-steps/s of a bare loop continuing, in this process, the scene the last ``run_sand_shear`` left
    (same packing, contacts, engines, time stepper, in memory: not reloaded), the lower half moving at the
    shear velocity again and the top plate still; no servo, no sampling, no rolling refresh. ``loop`` "run"
    is YADE's ``O.run(steps, True)``, "step" ``O.step()`` called ``steps`` times. The reference of the lab's
    throughput over its last steps (scripts/sand_bench.py)."""
    if _LAST is None:
        raise RuntimeError("bare_continuation_throughput: no sand shear has run in this process")
    Y = load_yade()
    O = Y.O
    box, v = _LAST
    box.set_lower_velocity(v)
    box.set_top_velocity(0.0)
    wall = _bare_loop(steps, loop)
    box.set_lower_velocity(0.0)
    n = len(box.sphere_ids)
    return {"particles": n, "steps": int(steps), "wall_time_s": wall, "particle_steps_per_s": n * steps / wall,
            "contacts": int(O.interactions.countReal()), "loop": loop}


def bare_throughput_from_state(path, steps) -> dict:
    """Particle-steps/s of YADE's ``O.run(steps, True)`` from a scene saved at the start of the lab's shear stage
    and reloaded (same packing, contacts, engines and lower-box velocity; no servo, no sampling). A reloaded
    scene steps slower than the one in memory (docs/sand.md): the bench's reference is
    ``bare_continuation_throughput``."""
    Y = load_yade()
    O = Y.O
    O.load(path)
    n = sum(1 for b in O.bodies if isinstance(b.shape, Y.Sphere))
    wall = _bare_loop(steps, "run")
    return {"particles": n, "steps": int(steps), "wall_time_s": wall, "particle_steps_per_s": n * steps / wall,
            "contacts": int(O.interactions.countReal())}


def throughput_probe(card, params, centres, radii, confine_steps, shear_steps, warmup_steps=0) -> dict:
    """Cost probe, not a test: the lab's confinement scene (the plate's free travel to the surface, then the PID
    servo every ``servo_chunk`` steps) for ``confine_steps`` servo steps, then its shear scene (card friction,
    rolling, the stiffness-based step, the card's damping, the lower half at the shear velocity, the servo on)
    for ``warmup_steps`` + ``shear_steps`` steps, on the packing given (m). No settling criterion, rolling refresh,
    mass scaling or records. Returns wall time per step (s), particle-steps/s, contacts and time step of the
    confinement and of the timed shear steps."""
    Y = load_yade()
    O = Y.O
    box, target_force, dt_rayleigh, dt_ref, v_max = _confinement_scene(card, params, centres, radii)
    chunk = int(params["servo_chunk"])
    n_sph = len(box.sphere_ids)

    def servo_steps(n_steps, vmax) -> float:
        t0 = time.perf_counter()
        done = 0
        while done < n_steps:
            n = min(chunk, n_steps - done)
            vz, _ = box.pid_velocity(target_force, n * O.dt, params["servo_kp"], params["servo_ki"],
                                     params["servo_kd"], vmax)
            box.set_top_velocity(vz)
            run_steps(n)
            check_finite("probe")
            done += n
        return time.perf_counter() - t0

    def stage(wall, steps) -> dict:
        return {"steps": int(steps), "wall_time_s": wall, "wall_per_step_s": wall / max(steps, 1),
                "particle_steps_per_s": n_sph * steps / max(wall, 1e-12), "contacts": int(O.interactions.countReal()),
                "interactions": len(O.interactions), "dt_s": float(O.dt),
                "normal_stress_kpa": box.top_force() / box.geo["area"] / 1e3}

    t0 = time.perf_counter()
    approach = _approach(box, _surface_height(centres, radii), v_max)
    approach_wall = time.perf_counter() - t0
    confine = stage(servo_steps(int(confine_steps), v_max), confine_steps)
    confine.update(approach_steps=approach, approach_wall_time_s=approach_wall)
    _shear_scene(box, card, params, dt_rayleigh)
    v, _ = shear_velocity(params, box.d50, card["density"])
    box.set_lower_velocity(v)
    servo_steps(int(warmup_steps), max(v_max, v))
    shear = stage(servo_steps(int(shear_steps), max(v_max, v)), shear_steps)
    box.set_lower_velocity(0.0)
    return {"particles": n_sph, "d_min_m": float(2 * radii.min()), "rayleigh_dt_s": dt_rayleigh,
            "confinement_dt_s": dt_ref, "shear_velocity_m_per_s": v, "target_kpa": params["normal_stress_kpa"],
            "confine": confine, "shear_warmup_steps": int(warmup_steps), "shear": shear,
            "threads": os.environ.get("OMP_NUM_THREADS")}
