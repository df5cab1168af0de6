"""Engine helpers shared by the experiments: stepping in chunks, stress from contacts, energy, checks.

The lab keeps Python out of YADE's per-step loop: it advances the scene in chunks (``run_steps``: ``O.step()``
in the calling thread, which costs less than ``O.run(n, True)`` on small scenes) and samples between chunks, so a
lab run costs the same per step as a bare YADE loop. The one exception is ``ColliderSchedule`` (the periodic
true-triaxial cell), a per-step PyRunner of about 1 ms that saves the collider run YADE would make at every step.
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


class ColliderSchedule:
    """Runs YADE's InsertionSortCollider in a deforming periodic cell of spheres only when a body may have moved
    by its sweep distance since the collider's last run, as YADE intends, instead of at every step.

    Why: YADE 2023.02a's NewtonIntegrator seeds the collider's trigger (``maxVelocitySq``, a displacement over
    the sweep distance: the collider runs when it reaches 1) with the periodic cell's size change per step as a
    squared speed in m^2/s^2 ("account for motion of the periodic boundary", NewtonIntegrator.cpp). Once the cell
    boundary moves faster than 1 m/s the collider runs at every step whatever the bodies do; in the true-triaxial
    shear at 2.4 MPa (8,927 spheres, 1.6 m/s) it ran 499 times in 500 steps, a third of the step's cost.

    Rule (a PyRunner after NewtonIntegrator, every step; the collider is ``dead`` between its runs): each body's
    displacement since the last run is bounded by D, with D += dt (|L|_F X + v_f) each step, where L is the
    cell's velocity gradient, X bounds |position| (YADE's aabbExtrema at the last run, plus D and one sweep) and
    v_f = sqrt(2 E_max / m_min) bounds every body's fluctuation speed (E_max the largest kinetic energy of one
    body: YADE's kineticEnergy(findMaxId=True), whose fluctuation velocity is v - L x; m_min the lightest body):
    |v| <= |L x| + |v - L x|. The collider runs at the next step (alive, and the trigger it reads from
    NewtonIntegrator set to 2) once D reaches ``safety`` x its sweep
    (verletDist; ``targetInterv`` off, so every bound has that sweep), which is stricter than YADE's own
    per-body test. It also runs when YADE asks for a re-sort or the body count changes. Spheres only: clump
    members turn with their clump, which this bound does not cover (the caller does not install it then).
    """

    LABEL = "colliderschedule"

    def __init__(self, safety: float = 0.9):
        self.safety = float(safety)
        self.runs_seen = -1
        self.displacement = float("inf")  # run at the next step: every sweep set to verletDist first
        self.position_bound = 0.0
        self.mass_min = 0.0
        self.n_bodies = -1
        self.sweep = 0.0
        self.collider = None
        self.newton = None
        self.saved = {}

    def _refresh_bodies(self, O):
        masses = [b.state.mass for b in O.bodies if b is not None and b.dynamic]
        self.mass_min = min(masses) if masses else 1.0
        self.n_bodies = len(O.bodies)

    def install(self, sweep: float | None = None):
        """Put the schedule into YADE's loop with the collider's sweep ``sweep`` (m; default: its verletDist).
        ``remove`` gives the collider back its settings."""
        Y = load_yade()
        O = Y.O
        col = [e for e in O.engines if isinstance(e, Y.InsertionSortCollider)][0]
        if any(b.isClump for b in O.bodies):
            raise ValueError("ColliderSchedule: the scene has clumps (member displacement not bounded)")
        ColliderSchedule.remove()
        self.saved = {"verletDist": col.verletDist, "targetInterv": col.targetInterv}
        if sweep is not None:
            col.verletDist = float(sweep)
        elif col.verletDist < 0:  # YADE's automatic value: |verletDist| x the smallest sphere radius
            col.verletDist = abs(col.verletDist) * min(b.shape.radius for b in O.bodies
                                                        if isinstance(b.shape, Y.Sphere))
        if col.verletDist <= 0:
            raise ValueError("ColliderSchedule: the collider has no sweep distance (verletDist 0)")
        col.targetInterv = -1
        self.newton = [e for e in O.engines if isinstance(e, Y.NewtonIntegrator)][0]
        self.collider, self.sweep = col, float(col.verletDist)
        self._run_next_step()
        self.runs_seen = col.numAction
        self.displacement = float("inf")
        self._refresh_bodies(O)
        import __main__
        __main__._yade_lab_collider_schedule = self
        O.engines = [e for e in O.engines if e.label != self.LABEL] + [
            Y.PyRunner(iterPeriod=1, label=self.LABEL, command="_yade_lab_collider_schedule()")]

    def __call__(self):
        Y = load_yade()
        O = Y.O
        col = self.collider
        L = O.cell.velGrad
        norm_L = math.sqrt(sum(float(L[i, j]) ** 2 for i in range(3) for j in range(3)))
        _, imax = Y.utils.kineticEnergy(True)
        v_f = 0.0
        if imax >= 0:
            b = O.bodies[imax]
            st = b.state
            f = st.vel - L * (st.pos - st.vel * O.dt)
            # YADE's rotational term uses angVel - cell spin; |angVel| + |spin| over-bounds it (spin <= |L|_F)
            w = st.angVel.norm() + norm_L
            e_max = 0.5 * st.mass * f.squaredNorm() + 0.5 * max(float(st.inertia[k]) for k in range(3)) * w * w
            v_f = math.sqrt(2.0 * e_max / self.mass_min)
        if col.numAction != self.runs_seen:  # it ran in this step, from the positions before this step's motion
            self.runs_seen = col.numAction
            lo, hi = Y.utils.aabbExtrema(0.0, True)
            self.position_bound = max(max(abs(float(lo[k])), abs(float(hi[k]))) for k in range(3)) * math.sqrt(3.0)
            self.displacement = 0.0
        step = 1.05 * O.dt * (norm_L * (self.position_bound + self.displacement + self.sweep) + v_f)
        self.displacement += step
        due = (self.displacement + step >= self.safety * self.sweep or col.doSort
               or len(O.bodies) != self.n_bodies)
        if len(O.bodies) != self.n_bodies:
            self._refresh_bodies(O)
        if due:
            self._run_next_step()
        else:
            col.dead = True

    def _run_next_step(self):
        """The collider runs at the next step: alive, and YADE's trigger (read from NewtonIntegrator) set above 1."""
        self.collider.dead = False
        self.newton.maxVelocitySq = max(float(self.newton.maxVelocitySq), 2.0)

    @staticmethod
    def remove():
        """Take the schedule out of YADE's loop (if there) and give the collider back its own trigger, sweep and
        targetInterv."""
        Y = load_yade()
        O = Y.O
        import __main__
        if not any(e.label == ColliderSchedule.LABEL for e in O.engines):
            return
        O.engines = [e for e in O.engines if e.label != ColliderSchedule.LABEL]
        installed = getattr(__main__, "_yade_lab_collider_schedule", None)
        for e in O.engines:
            if isinstance(e, Y.InsertionSortCollider):
                e.dead = False
                if installed is not None and installed.collider is not None:
                    e.verletDist = installed.saved["verletDist"]
                    e.targetInterv = installed.saved["targetInterv"]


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
