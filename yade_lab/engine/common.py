"""Engine helpers shared by the experiments: stepping in chunks, stress from contacts, energy, checks.

The lab never puts Python in YADE's per-step loop: it advances the scene in chunks (``run_steps``:
``O.step()`` in the calling thread, which costs less than ``O.run(n, True)`` on small scenes) and samples
between chunks, so a lab run costs the same per step as a bare YADE loop.
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import load_yade
from ..errors import RunFailed


def mat3_to_np(m) -> np.ndarray:
    return np.array([[float(m[i, j]) for j in range(3)] for i in range(3)])


def contact_stress_tensor(volume: float, first_sphere_id: int = 0) -> np.ndarray:
    """Love-Weber stress (Pa, YADE sign: compression negative) of the spheres from their contact forces.

    sigma = (1/V) sum over spheres b, contacts c of f_c^b (x) (x_c - x_b), which counts wall contacts
    with their true lever arm (YADE's ``getStress`` uses centre-to-centre branch vectors, wrong for walls).
    """
    Y = load_yade()
    O = Y.O
    if any(b.isClump for b in O.bodies):
        return _contact_stress_rigid(volume, first_sphere_id)
    tensors = Y.utils.bodyStressTensors()
    total = np.zeros((3, 3))
    for b in O.bodies:
        if b is None or b.id < first_sphere_id or not isinstance(b.shape, Y.Sphere):
            continue
        vol = 4.0 / 3.0 * math.pi * b.shape.radius ** 3
        total += mat3_to_np(tensors[b.id]) * vol
    return total / volume


def _contact_stress_rigid(volume, first_sphere_id):
    """Love-Weber stress with clumps: each contact force's lever arm runs from the rigid particle's
    centre (the clump's, for a clump member) to the contact point."""
    Y = load_yade()
    O = Y.O
    total = np.zeros((3, 3))
    for i in O.interactions:
        if not i.isReal:
            continue
        f = np.array(i.phys.normalForce + i.phys.shearForce)  # force on id2; -f on id1
        c = np.array(i.geom.contactPoint)
        for bid, sign in ((i.id1, -1.0), (i.id2, 1.0)):
            if bid < first_sphere_id:
                continue
            b = O.bodies[bid]
            ref = O.bodies[b.clumpId].state.pos if b.isClumpMember else b.state.pos
            x = np.array(b.state.pos)
            arm = (c - x) if bid == i.id1 or not O.periodic else (c - (x + np.array(O.cell.hSize * i.cellDist)))
            arm = arm + (x - np.array(ref))
            total += sign * np.outer(f, arm)
    return total / volume


def energy_snapshot(law) -> dict:
    """Energies (J) from YADE's tracker: elastic, friction (incl. rolling), damping, kinetic."""
    Y = load_yade()
    O = Y.O
    e = O.energy
    keys = e.keys()
    friction = sum(e[k] for k in keys if k in ("shearDissip", "normalDissip", "bendingDissip", "twistDissip"))
    damping = e["nonviscDamp"] if "nonviscDamp" in keys else 0.0
    return {"elastic_energy": float(law.elasticEnergy()), "friction_dissipation": float(friction),
            "damping_dissipation": float(damping), "kinetic_energy": float(Y.utils.kineticEnergy())}


MAX_OVERLAP_RATIO = 1.0  # penetration depth / smaller radius: particles passing through each other


def check_finite(stage: str, law=None, quasi_static: bool = False, energy_scale: float | None = None) -> None:
    """Stop with a named cause when the run became numerically unstable (documented bounds):
    NaN forces or kinetic energy; or a kinetic energy that jumped 100-fold since the last check *and*
    exceeds the elastic energy stored in the contacts (a quasi-static run keeps it orders of magnitude
    below; not applied with quasi_static=False, e.g. while a loose cloud is compacted), or exceeds
    ``energy_scale`` (J; the servo passes target stress x volume, more than its boundary can supply), or an overlap beyond MAX_OVERLAP_RATIO of the smaller radius. Cheap: the unbalanced force and
    kinetic energy come from YADE's C++; the rest is read only after such a jump."""
    Y = load_yade()
    O = Y.O
    ub = Y.utils.unbalancedForce()
    ke = Y.utils.kineticEnergy()
    if not (math.isfinite(ub) or O.interactions.countReal() == 0) or not math.isfinite(ke):
        raise RunFailed("numerical_instability", f"NaN force or kinetic energy during {stage} at step {O.iter}: "
                                                 "reduce the time step (timestep_safety) or the loading rate")
    if energy_scale is not None and ke > energy_scale:
        raise RunFailed("numerical_instability",
                        f"kinetic energy {ke:.3g} J exceeds {energy_scale:.3g} J (target stress x volume, more than the "
                        f"boundary can supply) during {stage} at step {O.iter}: reduce timestep_safety or the rate")
    last = getattr(check_finite, "_last_ke", None)
    check_finite._last_ke = ke
    if last is not None and ke > 100.0 * max(last, 1e-30):
        worst = max_overlap_ratio()
        elastic = float("inf")
        if quasi_static:
            law = law or _first_law()
            elastic = float(law.elasticEnergy()) if law is not None else 0.0
        if ke > elastic or worst > MAX_OVERLAP_RATIO:
            raise RunFailed("numerical_instability",
                            f"kinetic energy x{ke / max(last, 1e-30):.0f} to {ke:.3g} J (elastic {elastic:.3g} J), "
                            f"largest overlap {worst:.2f} of a radius, during {stage} at step {O.iter}: reduce "
                            "timestep_safety or the loading rate (inertial_number)")


def _first_law():
    Y = load_yade()
    for e in Y.O.engines:
        if isinstance(e, Y.InteractionLoop) and e.lawDispatcher.functors:
            return e.lawDispatcher.functors[0]
    return None


def max_overlap_ratio() -> float:
    """Largest sphere-sphere penetration depth over the smaller radius."""
    Y = load_yade()
    O = Y.O
    worst = 0.0
    for i in O.interactions:
        if not i.isReal:
            continue
        b1, b2 = O.bodies[i.id1], O.bodies[i.id2]
        if isinstance(b1.shape, Y.Sphere) and isinstance(b2.shape, Y.Sphere):
            worst = max(worst, i.geom.penetrationDepth / min(b1.shape.radius, b2.shape.radius))
    return worst


def run_steps(n: int) -> None:
    """Advance the scene ``n`` steps with ``O.step()`` in the calling thread. ``O.run(n, True)`` hands the loop to
    YADE's simulation thread and waits for it: measured on the quick box, 50 x ``O.run(20, True)`` took 2.01 s
    where one ``O.run(1000, True)`` and 1,000 x ``O.step()`` took 1.69-1.74 s (the shear loop's servo chunks lost
    ~15 % to it)."""
    step = load_yade().O.step
    for _ in range(int(n)):
        step()


def interleaved_ratio(lab_segment, bare_segment, repeats: int = 2) -> dict:
    """Lab against bare YADE alternated A B B A (``repeats`` = 2) in one process, so that a drift of the machine's
    speed cancels. ``lab_segment() -> (steps, particle-steps/s)`` runs the lab's stage; ``bare_segment(steps) ->
    particle-steps/s`` runs a bare loop for the lab segment's steps (the first segment is always the lab's).
    Returns the per-segment rates and ratio = mean(lab) / mean(bare)."""
    order = []
    for i in range(int(repeats)):
        order += ["lab", "bare"] if i % 2 == 0 else ["bare", "lab"]
    segments, steps = [], None
    for kind in order:
        if kind == "lab":
            steps, rate = lab_segment()
        else:
            rate = bare_segment(steps)
        segments.append({"kind": kind, "steps": steps, "particle_steps_per_s": rate})
    lab = [s["particle_steps_per_s"] for s in segments if s["kind"] == "lab"]
    bare = [s["particle_steps_per_s"] for s in segments if s["kind"] == "bare"]
    return {"order": order, "segments": segments, "lab_particle_steps_per_s": float(np.mean(lab)),
            "bare_particle_steps_per_s": float(np.mean(bare)), "lab_over_bare": float(np.mean(lab) / np.mean(bare))}


def interleaved_stage_throughput(run_test, bare_throughput, strain_key, card, params, seed, cache_dir, strain,
                                 repeats=2) -> dict:
    """``interleaved_ratio`` of an experiment: the lab segment is ``run_test(card, p, seed, cache_dir)`` with
    ``p[strain_key]`` = ``strain`` (and ``records`` scaled to that share of the test), timed over its shear stage;
    the bare segment is ``bare_throughput(card, p, seed, cache_dir, steps)`` for as many steps."""
    p = dict(params, **{strain_key: float(strain)})
    p["records"] = max(5, int(round(params["records"] * float(strain) / params[strain_key])))

    def lab():
        info = run_test(card, p, seed, cache_dir)["info"]
        return info["stage_steps"]["shear"], info["shear_particle_steps_per_s"]

    def bare(steps):
        return bare_throughput(card, p, seed, cache_dir, steps)["particle_steps_per_s"]

    return dict(interleaved_ratio(lab, bare, repeats), strain=float(strain))


def total_force(ids) -> np.ndarray:
    """Total force (N) the spheres exert on the bodies ``ids`` (walls, plates, facets)."""
    O = load_yade().O
    f = np.zeros(3)
    for i in ids:
        v = O.forces.f(i)
        f += (v[0], v[1], v[2])
    return f


def check_timestep(dt: float, critical: float, what: str) -> None:
    """Refuse a time step beyond the stable one (sqrt(m_min / k_max) of a single contact)."""
    if dt > critical:
        raise RunFailed("timestep_beyond_stable",
                        f"time step {dt:.3g} s exceeds the stable {critical:.3g} s ({what}): set timestep_safety "
                        "below 1 (default 0.3)")


class Stopwatch:
    """Wall time per stage (s)."""

    def __init__(self):
        self.stages = {}
        self._t = None
        self._name = None

    def start(self, name):
        self.stop()
        self._name, self._t = name, time.perf_counter()

    def stop(self):
        if self._name is not None:
            self.stages[self._name] = self.stages.get(self._name, 0.0) + time.perf_counter() - self._t
        self._name = None

    @property
    def total(self):
        return sum(self.stages.values())


def shear_rate_for_inertial_number(inertial_number: float, diameter: float, density: float, pressure: float) -> float:
    """Strain rate (1/s) giving inertial number I = rate * d * sqrt(rho / p)."""
    return inertial_number / (diameter * math.sqrt(density / pressure))


def inertial_number(rate: float, diameter: float, density: float, pressure: float) -> float:
    if pressure <= 0:
        return float("inf")
    return abs(rate) * diameter * math.sqrt(density / pressure)
